"""``mks match``: match feature models (a table with don't-care cells) to detected feature vectors."""
from __future__ import annotations

from mks.cli._common import parse_key_values, print_json


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "match", help="match feature models to detected feature vectors",
        description="MODELS is a CSV/TSV table with the data's fields ('*' = don't care), an optional 'name' "
                    "column and a 'tolerance' column (the dissimilarity threshold on the model's defined "
                    "fields). DATA is a table (or any frame file) of detected vectors. A row matches a model "
                    "when its Euclidean distance over the model's defined fields (divided by --scale) is <= "
                    "the tolerance.")
    p.add_argument("models", metavar="MODELS", help="models table (.csv/.tsv)")
    p.add_argument("data", metavar="DATA", help="detected vectors (.csv/.tsv/.npy or a point cloud)")
    p.add_argument("--json", action="store_true",
                   help='print {"models": [{"name": ..., "matches": [{"row": i, "dissimilarity": d}, ...]}, ...], '
                        '"rows": [{"row": i, "model": name|null, "dissimilarity": d|null}, ...]}')
    p.add_argument("--method", choices=("tree", "spg"), default="tree",
                   help="models in k-d trees (default, faster) or inserted into the data's SPG")
    p.add_argument("--scale", metavar="a=S,b=S", help="divide field a by S before distances are taken")
    p.set_defaults(func=run)


def run(args) -> int:
    from mks.cli.spg import read_input
    from mks.io.table import read_table
    from mks.models.feature import match_models, models_from_frame

    models = models_from_frame(read_table(args.models))
    data = read_input(args.data)
    scale = parse_key_values(args.scale, "--scale") if args.scale else None
    result = match_models(models, data, scale=scale, method=args.method)
    if args.json:
        out = result.to_dict()
        print_json(out)
        return 0
    for mdl, rows, dis in zip(result.models, result.rows, result.dissimilarity):
        listed = ", ".join(f"{r} ({d:.4g})" for r, d in zip(rows.tolist(), dis.tolist())) or "-"
        print(f"{mdl.name}: {len(rows)} match(es): {listed}")
    unmatched = int((result.best_model < 0).sum())
    print(f"{data.n} data row(s), {data.n - unmatched} matched, {unmatched} unmatched")
    return 0

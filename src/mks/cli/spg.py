"""``mks spg``: the spatial proximity graph of a feature table, NPY array or point cloud."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mks.cli._common import atomic_writer, check_output_path, parse_key_values, print_json
from mks.errors import ConfigError, FormatError, InputError

_TABLES = (".csv", ".tsv")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "spg", help="build the spatial proximity graph (SPG) of a table or point cloud",
        description="Build the SPG: an edge joins rows i and j when their scaled key-field distance is <= T and "
                    "one is among the other's M nearest neighbours (ties included). INPUT is a CSV/TSV table "
                    "with a header ('*' = don't care), an .npy array (fields f0, f1, ...) or a point cloud "
                    "(.pcd, .ply, .npz). Default key fields: for tables, the fields with no don't-care value; "
                    "for point clouds, x y z.")
    p.add_argument("input", metavar="INPUT", help="table, .npy array or point-cloud file")
    p.add_argument("--neighbors", "-m", required=True, metavar="M",
                   help="neighbours per node, an integer >= 1 or 'inf' (a radius graph)")
    p.add_argument("--threshold", "-t", default="inf", metavar="T",
                   help="distance threshold on scaled key fields (default inf: a pure m-NN graph)")
    p.add_argument("--fields", metavar="a,b", help="comma-separated key fields")
    p.add_argument("--scale", metavar="a=S,b=S", help="divide key field a by S before distances are taken")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true",
                     help='print {"fields": [...], "neighbors": [[j, ...], ...]} (ascending neighbours per row)')
    out.add_argument("--out", metavar="graph.npz", help="write the CSR matrix with scipy.sparse.save_npz")
    p.add_argument("--locations", action="store_true",
                   help="the compact graph over distinct locations (coincident rows are one node): --json prints "
                        '{"fields", "node", "multiplicity", "neighbors"} (neighbours per location), --out writes '
                        "the location CSR plus 'node' and 'multiplicity' arrays; exact for any number of copies")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--workers", type=int, default=1, help="threads for the k-d tree queries (-1: all)")
    p.set_defaults(func=run)


def read_input(path: str):
    """A frame from a table, an .npy array (fields f0, f1, ...) or any point-cloud file."""
    from mks.frame import Frame
    from mks.io import check_input_path, read

    p = Path(path)
    if p.suffix.lower() == ".npy":
        check_input_path(p)
        try:
            arr = np.load(p, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise FormatError(p, f"not a readable .npy array: {exc}") from None
        if arr.dtype.names is not None:
            return Frame.from_structured(arr.reshape(-1), meta={"format": "npy"})
        if arr.dtype.kind not in "biuf":
            raise FormatError(p, f"array dtype {arr.dtype} is not numeric")
        if arr.ndim == 1:
            arr = arr[:, None]
        if arr.ndim != 2:
            raise FormatError(p, f"expected a 2-D array (rows x fields), got shape {arr.shape}")
        return Frame({f"f{j}": arr[:, j] for j in range(arr.shape[1])}, meta={"format": "npy"})
    return read(p)


def _parse_neighbors(text: str):
    from mks.spatial.graph import check_neighbors

    if str(text).strip().lower() in ("inf", "infinity"):
        return math.inf
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(f"--neighbors: expected an integer >= 1 or 'inf', got {text!r}") from None
    return check_neighbors(value)


def parse_fields(text: str | None) -> list[str] | None:
    if text is None:
        return None
    fields = [f.strip() for f in text.split(",") if f.strip()]
    if not fields:
        raise ConfigError("--fields: no field names given")
    return fields


def run(args) -> int:
    import scipy.sparse as sp

    from mks.spatial.graph import check_threshold, connected_components, key_matrix, neighbor_lists, \
        proximity_graph

    m = _parse_neighbors(args.neighbors)
    try:
        T = check_threshold(float(args.threshold))
    except ValueError:
        raise ConfigError(f"--threshold: expected a number >= 0 or 'inf', got {args.threshold!r}") from None
    out = check_output_path(args.out, force=args.force) if args.out else None
    if out is not None and out.suffix != ".npz":
        raise ConfigError(f"--out {out}: the file name must end in .npz (scipy.sparse.save_npz)")
    frame = read_input(args.input)
    scale = parse_key_values(args.scale, "--scale") if args.scale else None
    X, col_scale, fields = key_matrix(frame, parse_fields(args.fields), scale)
    if args.locations:
        return _run_locations(args, X, col_scale, fields, m, T, out)
    try:
        G = proximity_graph(X, m=m, threshold=T, scale=col_scale, workers=args.workers)
    except InputError as exc:
        if "max_edges=" not in str(exc):
            raise
        raise InputError(f"{args.input}: {exc}; mks spg --locations gives that compact graph, exactly") from None
    if args.json:
        print_json({"fields": fields, "neighbors": [nb.tolist() for nb in neighbor_lists(G)]})
    elif out is not None:
        with atomic_writer(out, force=args.force) as fh:
            sp.save_npz(fh, G, compressed=True)
        print(f"{out}: {G.shape[0]} nodes, {G.nnz // 2} edges")
    else:
        n_comp, _ = connected_components(G)
        print(f"{args.input}: {G.shape[0]} nodes, {G.nnz // 2} edges, {n_comp} connected components "
              f"(key fields {', '.join(fields)}; m={m}, T={T})")
    return 0


def _save_locations(fh, H, node, mult) -> None:
    """One .npz that ``scipy.sparse.load_npz`` reads as H and ``np.load`` as H's arrays plus node/multiplicity."""
    np.savez_compressed(fh, format=np.array("csr"), shape=np.array(H.shape), data=H.data, indices=H.indices,
                        indptr=H.indptr, node=node, multiplicity=mult)


def _run_locations(args, X, col_scale, fields, m, T, out) -> int:
    from mks.spatial.graph import connected_components, location_graph, neighbor_lists

    H, node, mult = location_graph(X, m=m, threshold=T, scale=col_scale, workers=args.workers)
    if args.json:
        print_json({"fields": fields, "node": node.tolist(), "multiplicity": mult.tolist(),
                    "neighbors": [nb.tolist() for nb in neighbor_lists(H)]})
        return 0
    if out is not None:
        with atomic_writer(out, force=args.force) as fh:
            _save_locations(fh, H, node, mult)
        print(f"{out}: {len(node)} rows at {H.shape[0]} locations, {H.nnz // 2} location edges")
        return 0
    # Rows at one location are joined, so the row graph's components are H's plus one per non-finite row.
    n_comp = connected_components(H)[0] + int(np.count_nonzero(node < 0))
    print(f"{args.input}: {len(node)} rows at {H.shape[0]} distinct locations, {H.nnz // 2} location edges, "
          f"{n_comp} connected components (key fields {', '.join(fields)}; m={m}, T={T})")
    return 0


__all__ = ["register", "run", "read_input", "parse_fields"]

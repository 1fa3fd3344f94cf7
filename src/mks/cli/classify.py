"""``mks classify train|predict|eval``: shape classification of segments with CSH (or another descriptor) and SVMs.

A DATA item is a segments npz (the layout of ``classify/mosd_learn_segments_box_vs_cylinder.npz``) or
``LABEL=FILE`` for one cloud of class LABEL in any format ``mks.io.read`` knows.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mks.cli._common import check_output_path, print_json
from mks.errors import ConfigError, InputError

DATA_HELP = ("training or test data: a segments npz (arrays points, offsets, cls, class_names[, scene]) or "
             "LABEL=FILE for a single cloud of class LABEL")


def register(subparsers) -> None:
    parser = subparsers.add_parser("classify", help="train, apply and evaluate shape classifiers (CSH + SVM)",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="classify_command", metavar="ACTION")
    parser.set_defaults(func=lambda args: (parser.print_help(), 2)[1])

    # The model's defaults are read only when this command's help is shown: importing scikit-learn to build
    # the parser would slow every other command down.
    tr = sub.add_parser("train", help="train a classifier on labelled segments and save it",
                        formatter_class=_ModelDefaultsHelp,
                        description="Train a shape classifier on labelled segments and write it as a skops file. "
                                    "Defaults are the best configuration measured (docs/classification.md).")
    tr.add_argument("data", nargs="+", metavar="DATA", help=DATA_HELP)
    tr.add_argument("--out", required=True, metavar="MODEL", help="model file to write (.skops)")
    tr.add_argument("--descriptor", help="csh, ppf, esf, or names joined by '+'")
    tr.add_argument("--kernel", choices=("linear", "rbf"), help="SVM kernel")
    tr.add_argument("-C", "--C", dest="C", type=float, help="SVM penalty")
    tr.add_argument("--gamma", help="RBF width: a number, 'scale' or 'auto'")
    tr.add_argument("--param", action="append", default=[], metavar="KEY=VALUE[,KEY=VALUE...]",
                    help="descriptor setting, e.g. n_angle_bins=8 or distance=absolute (repeatable)")
    tr.add_argument("--views", type=int, default=8, metavar="N",
                    help="a class given by one cloud is trained on N partial views sampled from it (default 8)")
    tr.add_argument("--cv", type=int, default=0, metavar="K",
                    help="also report K-fold cross-validated accuracy, folds grouped by scene")
    tr.add_argument("--json", action="store_true", help="print a JSON summary")
    tr.add_argument("--force", action="store_true", help="overwrite MODEL if it exists")
    tr.set_defaults(func=run_train)

    pr = sub.add_parser("predict", help="classify clouds with a trained model",
                        description="Print the class and class probabilities of each cloud (or each segment "
                                    "of a segments npz, or each segment field value with --segment-field).")
    pr.add_argument("model", metavar="MODEL", help="model file written by 'mks classify train'")
    pr.add_argument("clouds", nargs="+", metavar="CLOUD", help="point cloud file, or a segments npz")
    pr.add_argument("--segment-field", metavar="FIELD",
                    help="classify each segment of a cloud, by this integer per-point field (-1 = none)")
    pr.add_argument("--json", action="store_true", help="print JSON")
    pr.set_defaults(func=run_predict)

    ev = sub.add_parser("eval", help="accuracy, per-class precision and recall of a model on labelled data",
                        description="Evaluate a trained model on labelled data: accuracy, per-class precision "
                                    "and recall, confusion matrix.")
    ev.add_argument("model", metavar="MODEL", help="model file written by 'mks classify train'")
    ev.add_argument("data", nargs="+", metavar="DATA", help=DATA_HELP)
    ev.add_argument("--json", action="store_true",
                    help='print JSON: {"accuracy", "per_class": {class: {precision, recall, f1, support}}, ...}')
    ev.add_argument("--plot", metavar="FILE", help="write the confusion matrix as a PNG image")
    ev.add_argument("--force", action="store_true", help="overwrite the plot file if it exists")
    ev.set_defaults(func=run_eval)


_MODEL_DEFAULTS = ("descriptor", "kernel", "C", "gamma")


def _model_defaults() -> dict:
    from mks.models.classifier import ShapeClassifier

    model = ShapeClassifier()
    return {name: getattr(model, name) for name in _MODEL_DEFAULTS}


class _ModelDefaultsHelp(argparse.HelpFormatter):
    """Help that names the classifier's defaults, looked up only when the help is printed."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.dest in _MODEL_DEFAULTS:
            value = _model_defaults()[action.dest]
            text += f" (default {value:g})" if isinstance(value, float) else f" (default {value})"
        return text


# ------------------------------------------------------------------------------------------------ data
def load_data_items(items: list[str]):
    """Labelled segments from DATA items (segments npz files or LABEL=FILE)."""
    from mks.io import read
    from mks.models.shape_data import is_segments_npz, join_segments, labelled_cloud, load_segments

    sets = []
    for item in items:
        path = Path(item)
        if path.is_file():
            if not is_segments_npz(path):
                raise InputError(f"{item}: not a segments npz (arrays points, offsets, cls, class_names); "
                                 "give a single cloud as LABEL=FILE")
            sets.append(load_segments(path))
            continue
        label, sep, file = item.partition("=")
        if not sep:
            raise InputError(f"{item}: no such file; a DATA item is a segments npz or LABEL=FILE")
        if not label or not file:
            raise InputError(f"{item}: expected LABEL=FILE with a non-empty label and file")
        sets.append(labelled_cloud(label, read(file), group=file))
    return join_segments(sets)


def partial_views(points: np.ndarray, n: int, *, seed: int = 0, keep: float = 0.6) -> list[np.ndarray]:
    """``n`` partial views of one cloud: for each of ``n`` seeded directions, the ``keep`` fraction of its points
    lying farthest along it (the side a sensor there would face), as a real view of a single object shows it."""
    pts = np.asarray(points, dtype=np.float64)
    pts = pts[np.isfinite(pts).all(axis=1)]
    rng = np.random.default_rng(seed)
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    centred = pts - pts.mean(axis=0)
    views = []
    for d in dirs:
        depth = centred @ d
        views.append(pts[depth >= np.quantile(depth, 1.0 - keep)])
    return views


def with_partial_views(data, n: int):
    """The training data with every class of a single cloud replaced by ``n`` partial views of it (said on
    stderr); a class needs at least 2 segments, for the probability calibration."""
    import sys

    from mks.models.shape_data import LabelledSegments

    classes, counts = np.unique(data.labels, return_counts=True)
    single = [str(c) for c, k in zip(classes, counts) if k == 1]
    if not single:
        return data
    if n < 2:
        raise ConfigError(f"class {single[0]!r} has one training cloud: give at least 2 segments per class, or "
                          "--views N (N >= 2) to train on partial views sampled from the cloud")
    clouds, labels, groups = [], [], []
    for cloud, label, group in zip(data.clouds, data.labels, data.groups):
        if str(label) in single:
            pts = cloud.xyz if hasattr(cloud, "xyz") else np.asarray(cloud)
            views = partial_views(pts, n, seed=len(clouds))
            clouds += views
            labels += [label] * len(views)
            groups += [f"{group}:view{k}" for k in range(len(views))]
        else:
            clouds.append(cloud)
            labels.append(label)
            groups.append(group)
    print(f"mks: class(es) {', '.join(single)} given by one cloud each: training on {n} partial views sampled "
          "from each (--views N to change)", file=sys.stderr)
    return LabelledSegments(clouds, np.asarray(labels), np.asarray(groups))


def _model_args(args) -> dict:
    from mks.models.descriptors import parse_params

    items = {}
    for text in args.param:
        for part in filter(None, (p.strip() for p in text.split(","))):
            key, sep, value = part.partition("=")
            if not sep or not key.strip():
                raise ConfigError(f"--param: expected KEY=VALUE, got {part!r}")
            items[key.strip()] = value
    defaults = _model_defaults()
    settings = {name: defaults[name] if getattr(args, name) is None else getattr(args, name)
                for name in _MODEL_DEFAULTS}
    gamma: str | float = settings["gamma"]
    if isinstance(gamma, str) and gamma not in ("scale", "auto"):
        try:
            gamma = float(gamma)
        except ValueError:
            raise ConfigError(f"--gamma: expected a number, 'scale' or 'auto', got {args.gamma!r}") from None
    params = parse_params(settings["descriptor"], items) if items else None
    return {"descriptor": settings["descriptor"], "kernel": settings["kernel"], "C": settings["C"], "gamma": gamma,
            "descriptor_params": params}


# --------------------------------------------------------------------------------------------- actions
def run_train(args) -> int:
    from sklearn.model_selection import StratifiedGroupKFold, cross_val_score

    from mks.models.classifier import ShapeClassifier, save_model

    from mks.cli._models import model_output

    out = model_output(args.out, "classifier", force=args.force)
    model = ShapeClassifier(**_model_args(args))
    data = with_partial_views(load_data_items(args.data), args.views)
    classes, counts = np.unique(data.labels, return_counts=True)
    F = model.transform(data.clouds)  # computed once, for the folds and the final fit
    model.fit_from_descriptors(F, data.labels)
    summary = {"model": str(out), "descriptor": model.descriptor, "kernel": model.kernel, "C": model.C,
               "segments": len(data), "classes": dict(zip(classes.tolist(), counts.tolist())),
               "training_accuracy": float(np.mean(model.pipeline_.predict(F) == data.labels))}
    if args.cv:
        n_groups = len(np.unique(data.groups))
        if not 2 <= args.cv <= n_groups:
            raise ConfigError(f"--cv: need 2 <= K <= {n_groups} (the number of scenes), got {args.cv}")
        on_descriptors = model.__class__(**{**model.get_params(), "descriptor": "precomputed",
                                            "descriptor_params": None})
        scores = cross_val_score(on_descriptors, F, data.labels, groups=data.groups,
                                 cv=StratifiedGroupKFold(args.cv, shuffle=True, random_state=0))
        summary["cv_accuracy"] = float(scores.mean())
        summary["cv_folds"] = scores.tolist()
    save_model(model, out, force=args.force)
    if args.json:
        print_json(summary)
    else:
        text = ", ".join(f"{c} {n}" for c, n in summary["classes"].items())
        print(f"trained {model.descriptor}/{model.kernel} (C={model.C:g}) on {len(data)} segments ({text})")
        print(f"training accuracy {summary['training_accuracy']:.3f}")
        if args.cv:
            print(f"{args.cv}-fold cross-validated accuracy (folds grouped by scene) {summary['cv_accuracy']:.3f}")
        print(f"wrote {out}")
    return 0


def _predict_items(model, paths: list[str], segment_field: str | None) -> list[dict]:
    from mks.io import read
    from mks.models.classifier import classify_segments
    from mks.models.shape_data import is_segments_npz, load_segments

    rows = []
    for path in paths:
        if Path(path).is_file() and is_segments_npz(path):
            segs = load_segments(path)
            labels, proba = model.predict_with_proba(segs.clouds)
            rows += [{"file": path, "segment": k, "label": lab, "proba": pr}
                     for k, (lab, pr) in enumerate(zip(labels, proba))]
            continue
        frame = read(path)
        if segment_field is not None:
            res = classify_segments(frame, model, segment_field=segment_field)
            rows += [{"file": path, "segment": int(i), "label": lab, "proba": pr}
                     for i, lab, pr in zip(res["segments"], res["labels"], res["proba"])]
            continue
        labels, proba = model.predict_with_proba([frame])
        rows.append({"file": path, "label": labels[0], "proba": proba[0]})
    classes = [str(c) for c in model.classes_]
    for r in rows:
        r["label"] = r["label"].item() if hasattr(r["label"], "item") else r["label"]
        r["proba"] = {c: float(p) for c, p in zip(classes, r["proba"])}
    return rows


def run_predict(args) -> int:
    from mks.models.classifier import load_model

    model = load_model(args.model)
    rows = _predict_items(model, args.clouds, args.segment_field)
    if args.json:
        print_json(rows)
        return 0
    for r in rows:
        where = r["file"] if "segment" not in r else f"{r['file']}[{r['segment']}]"
        print(f"{where}: {r['label']} (p={r['proba'][str(r['label'])]:.3f})")
    return 0


def run_eval(args) -> int:
    from mks.models.classifier import evaluation_report, load_model

    model = load_model(args.model)
    plot = check_output_path(args.plot, force=args.force) if args.plot else None
    data = load_data_items(args.data)
    predicted = model.predict(data.clouds)
    report = evaluation_report(data.labels, predicted, classes=model.classes_)
    if plot is not None:
        write_confusion_png(report, plot)
        report["plot"] = str(plot)
    if args.json:
        print_json(report)
        return 0
    print(f"accuracy {report['accuracy']:.3f} on {report['n']} segments")
    width = max(len(c) for c in report["per_class"])
    print(f"{'class':<{width}}  precision  recall  support")
    for c, m in report["per_class"].items():
        prec = "-" if m["precision"] is None else f"{m['precision']:.3f}"
        rec = "-" if m["recall"] is None else f"{m['recall']:.3f}"
        print(f"{c:<{width}}  {prec:>9}  {rec:>6}  {m['support']:>7}")
    if plot is not None:
        print(f"wrote {plot}")
    return 0


def write_confusion_png(report: dict, path: Path) -> None:
    """Draw ``report["confusion"]`` (rows true, columns predicted) with matplotlib's Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    labels = report["labels"]
    cm = np.asarray(report["confusion"])
    size = 2.5 + 0.6 * len(labels)
    fig = Figure(figsize=(size, size), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.imshow(cm, cmap="Blues", vmin=0)
    ax.set_xticks(range(len(labels)), labels, rotation=45, ha="right")
    ax.set_yticks(range(len(labels)), labels)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(f"accuracy {report['accuracy']:.3f}")
    top = cm.max() if cm.size else 0
    for (i, j), v in np.ndenumerate(cm):
        ax.text(j, i, str(v), ha="center", va="center", color="white" if v > top / 2 else "black")
    fig.tight_layout()
    fig.savefig(path, format="png")

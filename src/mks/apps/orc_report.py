"""The ORC demo's outputs: ``report.json``, the scene picture ``scene.png``, and the short table ``mks demo``
prints."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mks.frame import Frame
from mks.io import to_jsonable
from mks.transform import transform_points

__all__ = ["build_report", "format_report", "render", "write_report"]


def build_report(settings, spec_path: Path, acquired, segments: list[dict], entries: list[dict], searched: str,
                 seconds: dict, detect_seconds: dict) -> dict:
    """The content of ``report.json`` (its ``seconds`` get ``report`` and ``total`` from :func:`write_report`).

    Keys: ``scene``, ``seed``, ``spec``, ``points`` (``acquired``, ``filtered``, ``objects``), ``objects``
    (the segments), ``detections`` (the target first, then every posed object, each with ``object``, ``class``,
    ``found``), ``found`` (the target's), ``searched``, ``events``, ``seconds`` and, when the scene holds the
    target, ``truth`` (``name``, ``T_world_object``).
    """
    report = {
        "scene": settings.scene, "seed": settings.seed, "spec": str(spec_path),
        "points": {"acquired": acquired.acquired_points, "filtered": int(acquired.filtered.n),
                   "objects": int(acquired.objects.n)},
        "objects": segments,
        "detections": entries,
        "found": bool(entries) and bool(entries[0].get("found", True)),
        "searched": searched,
        "events": list(acquired.events),
        "seconds": {**seconds, "detect_match": detect_seconds["match"], "detect_refine": detect_seconds["refine"]},
    }
    names = [o.name for o in acquired.truth.objects]
    if settings.target in names:
        report["truth"] = {"name": settings.target,
                           "T_world_object": np.asarray(acquired.truth.object(settings.target).T_world_object)
                           .tolist()}
    return report


def _labels_on(full: Frame, classified: Frame, T_world_frame: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Segment ids of the classified points carried onto the filtered cloud (nearest point within 1 mm)."""
    from mks.spatial.kdtree import build_tree

    labels = np.full(full.n, -1, dtype=np.int64)
    ok = seg >= 0
    if not ok.any() or full.n == 0:
        return labels
    pts = transform_points(T_world_frame, np.asarray(classified.xyz, dtype=np.float64)[ok])
    d, j = build_tree(pts).query(np.asarray(full.xyz, dtype=np.float64), distance_upper_bound=1e-3)
    hit = np.isfinite(d)
    labels[hit] = seg[ok][j[hit]]
    return labels


def render(path: Path, settings, acquired, segments: list[dict], entries: list[dict], model_points: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray | None]:
    """Draw ``scene.png``: the filtered cloud coloured by segment, the detected model, class labels.

    Returns
    -------
    labels : ndarray of int64, shape (N,)
        Segment id of each classified point.
    target_points : ndarray, shape (M, 3), or None
        The model's points in the world at the detected pose.
    """
    from mks.apps.render import Overlay, render_scene

    classified = acquired.classified
    seg = np.asarray(classified["segment"])
    labels = seg.astype(np.int64)
    target_points = None
    if entries and entries[0].get("found", True):
        target_points = transform_points(np.asarray(entries[0]["T_world_object"]), model_points)
    overlays = [Overlay(target_points, f"{settings.target} (detected pose)")] if target_points is not None else []
    notes = [(np.asarray(o["centroid_world"]) + [0, 0, 0.12], o["class"] or "?") for o in segments]
    full = acquired.filtered.transformed(acquired.T_world_filtered)
    scene_labels = _labels_on(full, classified, acquired.T_world_frame, seg)
    title = (f"mks demo — seed {settings.seed}: " + (f"{settings.target} found, score {entries[0]['score']:.2f}"
                                                    if target_points is not None
                                                    else f"{settings.target} not found"))
    xyz_world = transform_points(acquired.T_world_frame, np.asarray(classified.xyz, dtype=np.float64))
    seg_pts = xyz_world[seg >= 0]
    focus = None
    if len(seg_pts):
        # Frame the objects with some of their surroundings, so that the objects are what the picture shows.
        focus = (seg_pts.min(axis=0) - [0.35, 0.35, 0.8], seg_pts.max(axis=0) + [0.35, 0.35, 0.25])
    render_scene(full.xyz, scene_labels, path, overlays=overlays, title=title, annotations=notes, focus=focus)
    return labels, target_points


def write_report(report: dict, path: Path, seconds: dict) -> None:
    """Add the ``report`` and ``total`` seconds and write ``report.json``."""
    report["seconds"]["report"] = seconds["report"]
    report["seconds"]["total"] = float(sum(v for k, v in seconds.items()))
    with open(path, "w") as fh:
        json.dump(to_jsonable(report), fh, indent=2)
        fh.write("\n")


def format_report(report: dict) -> str:
    """The short table ``mks demo`` prints."""
    lines = [f"scene {report['scene']} (seed {report['seed']}): {report['points']['filtered']} points after "
             f"filtering, {len(report['objects'])} objects on the support planes", "",
             f"{'segment':>7}  {'class':<12} {'conf':>5} {'points':>6}  {'true object':<12}"]
    for o in report["objects"]:
        lines.append(f"{o['segment']:>7}  {str(o['class']):<12} {o['confidence']:>5.2f} {o['points']:>6}  "
                     f"{str(o['true_object']):<12}")
    lines.append("")
    if not report["detections"]:
        lines.append(f"{report.get('truth', {}).get('name', 'drill')} not found")
    for d in report["detections"]:
        name = d.get("object", d.get("name"))
        if not d.get("found", True):
            best, why = d.get("best_rejected_score"), d.get("reason")
            lines.append(f"{name} not found" + (f" (best rejected score {best:.2f}" + (f": {why})" if why else ")")
                                                if best is not None else ""))
            continue
        T = np.asarray(d["T_world_object"])
        lines.append(f"{name} found: score {d['score']:.2f}, position [{T[0, 3]:.3f}, {T[1, 3]:.3f}, "
                     f"{T[2, 3]:.3f}] m")
        if "error" in d:
            e = d["error"]
            turn = (f" (of its symmetry axis; ADD-S {e['adds_m'] * 100:.2f} cm)" if "axis_deg" in e and "adds_m" in e
                    else "")
            lines.append(f"  error against ground truth: rotation {e['rotation_deg']:.2f} deg{turn}, "
                         f"translation {e['translation_m'] * 100:.2f} cm")
    if report.get("classification", {}).get("accuracy") is not None:
        c = report["classification"]
        lines.append(f"classes: {100 * c['accuracy']:.0f} % of {c['segments']} segments right")
    lines.append("")
    lines.append("time per stage: " + ", ".join(f"{k} {v:.2f} s" for k, v in report["seconds"].items()))
    return "\n".join(lines)

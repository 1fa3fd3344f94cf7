"""Recognition you can trust: the scores of right and wrong poses, the precision-recall of ``min_score``, and stairs.

Cases:

- the cases of ``bench_ppf`` (real scans with ground truth);
- simulated DRC work sites (``load_scene("drc", seed=s)``, the 640x480 RGB-D camera from the scene's view) for
  seeds 0-49 (``--quick``: 0-2): the drill, the valve and the hose nozzle, each detected in the points above the
  table, each trained from its procedural mesh; the door and its handle in the whole view by
  ``mks.models.door.detect_door`` (its depth step in the wall and its lever; no PPF model);
- the rubble scene (``load_scene("rubble", seed=s)``) for the stairs model.

For every case the measured detectors run with ``min_score=0``, up to 5 instances and the ambiguity, pinning,
occlusion-aware flip, seen-through and segment tests off, so that the wrong hypotheses are seen too; ``shipped``
is what a user gets, with one instance: ``PPFDetector()`` with every default, or for the drill and the hose nozzle
the demo's settings for them (``mks.apps.orc_models.DETECTOR_SETTINGS``: the segment test, more candidates
refined, a lower ``min_occlusion_score`` and the occlusion-aware flip test; for the drill a cap on the fraction
seen through).
A pose is *right* when its rotation error is at most 10 degrees, its centroid error at most 2 cm and its ADD-S (mean
distance of the moved model to the true one, nearest points) at most 0.1 of the diameter; it is *within target* at 5
degrees and 1 cm. The hose nozzle is a body of revolution about its x axis (only its thin bail handle breaks that),
so its rotation error is the angle between the estimated and the true x axis, as directed vectors: turned end to end
(tip where the hose is) it is wrong. The valve is not symmetric: the wheel turns about x, but the pipe and base
plate of the mesh fix the roll, so its full rotation error counts. Each verification mode of ``PPFDetector``
(``plain``, ``auto``: occlusion-aware with a viewpoint) and the correspondence-grouping method are measured.

The report for each method: the score distributions of right and wrong hypotheses, and for the *top* hypothesis of
every case (what a detector reports) the precision and recall at each threshold, with the smallest threshold above
which no wrong top hypothesis remains (the safe ``min_score``). ``docs/images/recognition-scores.png`` shows both.
"""
from __future__ import annotations

import dataclasses
import inspect
import os
import time
from pathlib import Path

import numpy as np

from bench.harness import Measurement

ROOT = Path(__file__).resolve().parents[1]
FIGURE = ROOT / "docs" / "images" / "recognition-scores.png"
#: Scene object -> (library name, parameters, symmetry axis in the model frame or None).
SIM_OBJECTS = {
    "drill": ("drill", {}, None),
    "valve": ("valve_wheel", {}, None),  # the pipe and base plate fix the wheel's roll
    "nozzle": ("hose_nozzle", {"hose_length": 0.2}, (1.0, 0.0, 0.0)),  # a body of revolution, its bail handle aside
}
RIGHT_DEG, RIGHT_M, RIGHT_ADDS = 10.0, 0.02, 0.1
TARGET_DEG, TARGET_M = 5.0, 0.01
_WITH_CG = True
#: Two poses are rivals when the model surfaces lie this far apart on average (ADD-S), relative to the diameter.
RIVAL = 0.1


@dataclasses.dataclass(frozen=True)
class Hypothesis:
    """One verified hypothesis; ``rotation_deg`` is symmetry-aware (a symmetric object's axis angle); ``margin``
    (rank 0 only) is its lead over the best rival that puts the model elsewhere (ADD-S between the poses above
    0.1 diameter), 1 when there is none."""

    case: str
    method: str
    rank: int
    score: float
    rotation_deg: float
    translation_m: float
    adds: float
    right: bool
    margin: float = 1.0

    @property
    def on_target(self) -> bool:
        """Within 5 degrees (symmetry-aware) and 1 cm."""
        return self.right and self.rotation_deg <= TARGET_DEG and self.translation_m <= TARGET_M


def pose_error(T: np.ndarray, T_true: np.ndarray, model_points: np.ndarray, diameter: float,
               axis=None) -> tuple[float, float, float, bool]:
    """(rotation error in degrees, centroid error in metres, ADD-S / diameter, right). With a symmetry ``axis``
    (model frame) the rotation error is the angle between the axis under both poses (directed)."""
    from scipy.spatial import cKDTree

    from mks.transform import rotation_angle_deg, transform_points

    c = model_points.mean(axis=0)
    trans = float(np.linalg.norm(T[:3, :3] @ c + T[:3, 3] - T_true[:3, :3] @ c - T_true[:3, 3]))
    if axis is None:
        rot = rotation_angle_deg(T, T_true)
    else:
        a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
        rot = float(np.degrees(np.arccos(np.clip((T[:3, :3] @ a) @ (T_true[:3, :3] @ a), -1.0, 1.0))))
    moved, truth = transform_points(T, model_points), transform_points(T_true, model_points)
    adds = float(cKDTree(truth).query(moved)[0].mean()) / diameter
    right = rot <= RIGHT_DEG and trans <= RIGHT_M and adds <= RIGHT_ADDS
    return rot, trans, adds, right


def _verify_modes() -> list[str]:
    from mks.models.ppf import PPFDetector

    return ["plain", "auto"] if "verify" in inspect.signature(PPFDetector.detect).parameters else ["default"]


def _detectors(model_source, name: str = ""):
    """Fitted detectors on one model: {method: (detector, detect kwargs)}. The measured ones have the ambiguity,
    pinning, occlusion-aware flip, seen-through and segment tests off so that every hypothesis is seen; ``shipped``
    is what a user gets: ``PPFDetector()`` as is, or for a DRC object its settings in the demo
    (``mks.apps.orc_models.DETECTOR_SETTINGS``)."""
    from mks.apps.orc_models import object_detector
    from mks.models.local import CGDetector

    ppf = object_detector(name, model_source, min_margin=0.0, min_slide_drop=0.0, min_occlusion_flip_margin=0.0,
                          max_violation_fraction=1.0, min_segment_explained=0.0)
    out = {f"ppf:{m}": (ppf, {} if m == "default" else {"verify": m}) for m in _verify_modes()}
    if _WITH_CG:
        out["cg"] = (CGDetector().fit(model_source), {})
    out["shipped"] = (object_detector(name, ppf.model_), {})
    return out


def _settings_line() -> str:
    from mks.apps.orc_models import DETECTOR_SETTINGS

    return "; ".join(f"{name}: " + ", ".join(f"{k}={v}" for k, v in d.get("match", {}).items())
                     for name, d in DETECTOR_SETTINGS.items())


def _margin(instances, pts, diameter) -> float:
    from scipy.spatial import cKDTree

    from mks.transform import transform_points

    if not instances:
        return 0.0
    top = transform_points(np.asarray(instances[0].T_scene_model), pts)
    tree = cKDTree(top)
    for d in instances[1:]:
        if float(tree.query(transform_points(np.asarray(d.T_scene_model), pts))[0].mean()) > RIVAL * diameter:
            return float(instances[0].score - d.score)
    return 1.0


def _run_case(name, dets, scene, viewpoint, T_true, axis, out: list, seconds: dict) -> None:
    for method, (det, kw) in dets.items():
        t0 = time.perf_counter()
        args = dict(kw)
        if viewpoint is not None:
            args["viewpoint"] = viewpoint
        if method == "shipped":
            res = det.detect(scene, instances=1, **args)  # every default: what a user gets
        else:
            res = det.detect(scene, min_score=0.0, instances=5, **args)
        seconds.setdefault(method, []).append(time.perf_counter() - t0)
        m = det.model_
        pts = m.dense_points if hasattr(m, "dense_points") else m.points
        margin = _margin(res.instances, pts, m.diameter)
        if method == "shipped" and not res.instances:
            b = res.best_rejected
            out.append(Hypothesis(name, method, -1, float(b.score) if b is not None else 0.0, np.nan, np.nan,
                                  np.nan, False))
        for rank, d in enumerate(res.instances):
            rot, trans, adds, right = pose_error(np.asarray(d.T_scene_model), T_true, pts, m.diameter, axis)
            out.append(Hypothesis(name, method, rank, float(d.score), rot, trans, adds, right,
                                  margin if rank == 0 else 1.0))


def bench_cases(quick: bool, out: list, seconds: dict) -> None:
    from bench.bench_ppf import cases

    for name, model_src, scene, T_true in cases(quick):
        _run_case(name, _detectors(model_src), scene, "auto", T_true, None, out, seconds)


def sim_cases(seeds, out: list, seconds: dict) -> None:
    from mks.sim import RGBDCamera, load_scene, look_at
    from mks.sim.objects import library_mesh

    dets = {k: _detectors(library_mesh(lib, **params), k) for k, (lib, params, _) in SIM_OBJECTS.items()}
    for seed in seeds:
        scene = load_scene("drc", seed=seed)
        frame = RGBDCamera().capture(scene, look_at(scene.view["eye"], scene.view["target"]), seed=seed)
        p = np.asarray(frame.xyz[frame.finite_mask()], dtype=np.float64)
        lo, hi = scene.object("table").world_bounds()
        # What stands on the table: the table top itself removed, as the demo's plane removal does.
        above = np.all((p[:, :2] >= lo[:2] - 0.05) & (p[:, :2] <= hi[:2] + 0.05), axis=1) & \
            (p[:, 2] > hi[2] + 0.005) & (p[:, 2] < hi[2] + 0.6)
        for name, (_, _, axis) in SIM_OBJECTS.items():
            pts = p if name == "door" else p[above]
            _run_case(f"drc{seed}:{name}", dets[name], pts, np.asarray(frame.sensor_origin),
                      scene.object(name).T_world_object, axis, out, seconds)


def stairs_sweep(seeds) -> list[dict]:
    """Tread heights of the rubble scene's stairs per seed: errors against ``(k + 1) * rise``."""
    from mks.geometry.horizontal import segment_horizontal
    from mks.sim import RGBDCamera, load_scene, look_at

    rise, run = 0.18, 0.28  # src/mks/sim/data/rubble.toml
    rows = []
    for seed in seeds:
        scene = load_scene("rubble", seed=seed)
        frame = RGBDCamera().capture(scene, look_at(scene.view["eye"], scene.view["target"]), seed=seed)
        t0 = time.perf_counter()
        seg = segment_horizontal(frame)
        dt = time.perf_counter() - t0
        st = seg.stairs
        base = scene.object("stairs").T_world_object[2, 3]
        if st is None:
            rows.append({"seed": seed, "found": False, "seconds": dt})
            continue
        k = np.maximum(np.round((st.heights - base) / rise), 1)
        rows.append({"seed": seed, "found": True, "steps": len(st.treads), "seconds": dt,
                     "max_height_error": float(np.abs(st.heights - base - k * rise).max()),
                     "rise_error": abs(st.rise - rise), "depth_error": abs(st.depth - run)})
    return rows


def door_sweep(seeds) -> list[dict]:
    """The door and its handle per seed (``mks.models.door.detect_door`` on the whole RGB-D view): found or not,
    and each pose's error against the simulator's (the handle on the face towards the camera)."""
    from mks.apps.orc_door import true_handle_pose
    from mks.models.door import detect_door
    from mks.sim import RGBDCamera, load_scene, look_at
    from mks.transform import rotation_angle_deg

    rows = []
    for seed in seeds:
        scene = load_scene("drc", seed=seed)
        frame = RGBDCamera().capture(scene, look_at(scene.view["eye"], scene.view["target"]), seed=seed)
        p = np.asarray(frame.xyz[frame.finite_mask()], dtype=np.float64)
        vp = np.asarray(frame.sensor_origin, dtype=np.float64)
        t0 = time.perf_counter()
        res = detect_door(p, viewpoint=vp)
        dt = time.perf_counter() - t0
        T_door = np.asarray(scene.object("door").T_world_object)
        row = {"seed": seed, "seconds": dt, "reason": res.reason}
        centre = np.array([0.45, 0.0, 1.0, 1.0])  # the leaf's centre (door frame)
        for obj, found, T, score, T_true, c in (
                ("door", res.door_found, res.T_scene_door, res.door_score, T_door, centre),
                ("door_handle", res.handle_found, res.T_scene_handle, res.handle_score,
                 true_handle_pose(T_door, vp), np.array([-0.06, 0.055, 0.0, 1.0]))):  # the lever's middle
            e = {"found": bool(found), "score": float(score)}
            if found:
                e["rotation_deg"] = rotation_angle_deg(T, T_true)
                e["translation_m"] = float(np.linalg.norm((T @ c - T_true @ c)[:3]))
            row[obj] = e
        rows.append(row)
    return rows


def door_notes(rows: list[dict]) -> list[str]:
    """Summary lines of :func:`door_sweep`: found, within 5 deg and 1 cm, and wrong (> 10 deg or > 2 cm)."""
    notes = []
    for obj in ("door", "door_handle"):
        es = [r[obj] for r in rows]
        found = [e for e in es if e["found"]]
        good = [e for e in found if e["rotation_deg"] <= 5 and e["translation_m"] <= 0.01]
        wrong = [e for e in found if e["rotation_deg"] > 10 or e["translation_m"] > 0.02]
        worst = (f"; worst {max(e['rotation_deg'] for e in found):.2f} deg, "
                 f"{1000 * max(e['translation_m'] for e in found):.1f} mm" if found else "")
        rejected = [e["score"] for e in es if not e["found"]]
        notes.append(f"{obj} (detect_door, RGB-D 640x480): found on {len(found)} of {len(es)} seeds, within 5 deg "
                     f"and 1 cm on {len(good)}, WRONG {len(wrong)}{worst}"
                     + (f"; not found on {len(rejected)} (best rejected scores {min(rejected):.2f}-"
                        f"{max(rejected):.2f})" if rejected else ""))
    return notes


def precision_recall(hyps: list[Hypothesis], method: str):
    """Thresholds, precision and recall of the top hypothesis per case, and the safe threshold.

    Recall is over the cases where the method produced a right hypothesis at any rank (what a perfect
    threshold could keep). The safe threshold is just above the best-scoring wrong top hypothesis.
    """
    top = [h for h in hyps if h.method == method and h.rank == 0]
    reachable = {h.case for h in hyps if h.method == method and h.right}
    if not top:
        return np.zeros(0), np.zeros(0), np.zeros(0), None, 0
    scores = np.array([h.score for h in top])
    right = np.array([h.right for h in top])
    thr = np.unique(np.concatenate([scores, [0.0, 1.0]]))
    prec = np.array([right[scores >= t].mean() if (scores >= t).any() else 1.0 for t in thr])
    rec = np.array([right[scores >= t].sum() / max(len(reachable), 1) for t in thr])
    wrong = scores[~right]
    safe = float(wrong.max()) + 1e-3 if len(wrong) else 0.0
    return thr, prec, rec, safe, len(reachable)


def plot(hyps: list[Hypothesis], methods: list[str], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(methods), figsize=(4.2 * len(methods), 7.0), squeeze=False)
    bins = np.linspace(0, 1, 26)
    for j, m in enumerate(methods):
        ax = axes[0, j]
        r = [h.score for h in hyps if h.method == m and h.right]
        w = [h.score for h in hyps if h.method == m and not h.right]
        ax.hist(w, bins=bins, alpha=0.6, color="tab:red", label=f"wrong ({len(w)})")
        ax.hist(r, bins=bins, alpha=0.6, color="tab:green", label=f"right ({len(r)})")
        ax.set_title(m)
        ax.set_xlabel("score")
        ax.legend(fontsize=8)
        thr, prec, rec, safe, _ = precision_recall(hyps, m)
        ax = axes[1, j]
        ax.plot(rec, prec, marker=".", lw=1)
        ax.set_xlabel("recall (top hypothesis)")
        ax.set_ylabel("precision")
        ax.set_xlim(0, 1.02)
        ax.set_ylim(0, 1.02)
        if safe is not None:
            ax.set_title(f"no wrong top pose above {safe:.2f}", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def safe_rule(hyps: list[Hypothesis], method: str):
    """The (min_score, min_margin) pair on a grid that accepts no wrong top hypothesis and the most right ones:
    ``(min_score, min_margin, right accepted, right top hypotheses)``."""
    top = [h for h in hyps if h.method == method and h.rank == 0]
    best = (1.0, 1.0, 0, sum(h.right for h in top))
    for m in np.round(np.arange(0.0, 0.31, 0.01), 2):
        for t in np.round(np.arange(0.3, 1.001, 0.01), 2):
            acc = [h for h in top if h.score >= t and h.margin >= m]
            if any(not h.right for h in acc):
                continue
            n = len(acc)
            if n > best[2] or (n == best[2] and (m, t) < (best[1], best[0])):
                best = (float(t), float(m), n, best[3])
    return best


def per_object(hyps: list[Hypothesis], method: str = "shipped") -> dict[str, list[int]]:
    """Per object (``bench`` for the bench ppf cases): [cases, found, on target, wrong] of ``method``'s top
    hypothesis (a measured method always "finds" its top hypothesis)."""
    out: dict[str, list[int]] = {}
    for h in hyps:
        if h.method != method or h.rank > 0:
            continue
        obj = h.case.split(":")[1] if h.case.startswith("drc") else "bench"
        row = out.setdefault(obj, [0, 0, 0, 0])
        row[0] += 1
        if h.rank == 0:
            row[1] += 1
            row[2] += int(h.on_target)
            row[3] += int(not h.right)
    return out


def per_object_summary(hyps: list[Hypothesis]) -> list[str]:
    """One line per method and object: cases, found, on target (5 deg, 1 cm), wrong."""
    lines = []
    for m in sorted({h.method for h in hyps}):
        for obj, (n, f, ok, bad) in sorted(per_object(hyps, m).items()):
            what = "found" if m == "shipped" else "top hypothesis"
            lines.append(f"{m} {obj}: {n} cases, {what} {f}, within 5 deg and 1 cm {ok}, wrong {bad}")
    return lines


def run(quick: bool, *, seeds: range | None = None, with_cg: bool = True):
    """The sweep: seeds 0-49 (``quick``: 0-2, or ``seeds``); ``with_cg=False`` leaves the slower
    correspondence-grouping method out."""
    seeds = seeds if seeds is not None else (range(3) if quick else range(50))
    global _WITH_CG
    _WITH_CG = with_cg
    notes = [f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared machine)",
             f"right: within {RIGHT_DEG:.0f} deg, {100 * RIGHT_M:.0f} cm and ADD-S <= {RIGHT_ADDS} diameter (nozzle: "
             "the angle of its x axis, directed); on target: 5 deg and 1 cm; measured methods with min_score=0, up "
             "to 5 instances and the ambiguity, pinning, occlusion-aware flip, seen-through and segment tests off; "
             "'shipped' is PPFDetector() "
             "with every default "
             "(the drill and the nozzle: mks.apps.orc_models.DETECTOR_SETTINGS, "
             f"{_settings_line()}), one instance"]
    hyps: list[Hypothesis] = []
    seconds: dict[str, list[float]] = {}
    t0 = time.perf_counter()
    bench_cases(quick, hyps, seconds)
    sim_cases(seeds, hyps, seconds)
    methods = sorted({h.method for h in hyps} - {"shipped"})
    rows = [Measurement(f"detect, {len(v)} cases (median per case)", m, float(np.median(v)), len(v), "", True)
            for m, v in sorted(seconds.items())]
    for m in methods:
        thr, prec, rec, safe, reachable = precision_recall(hyps, m)
        top = [h for h in hyps if h.method == m and h.rank == 0]
        n_right = sum(h.right for h in top)
        kept = sum(h.right and h.score >= safe for h in top)
        r = [h.score for h in hyps if h.method == m and h.right]
        w = [h.score for h in hyps if h.method == m and not h.right]
        t, mm, n_acc, _ = safe_rule(hyps, m)
        notes.append(f"{m}: {len(top)} cases, top hypothesis right in {n_right}; a right one at any rank in "
                     f"{reachable}; right scores median {np.median(r) if r else float('nan'):.2f} "
                     f"(min {min(r) if r else float('nan'):.2f}), wrong scores median "
                     f"{np.median(w) if w else float('nan'):.2f} (max {max(w) if w else float('nan'):.2f}); "
                     f"score alone: no wrong top pose above {safe:.2f}, which keeps {kept} right; score >= {t:.2f} "
                     f"with margin >= {mm:.2f}: no wrong, {n_acc} of {n_right} right kept")
    shipped = [h for h in hyps if h.method == "shipped"]
    if shipped:
        found = [h for h in shipped if h.rank == 0]
        wrong = [h for h in found if not h.right]
        notes.append(f"shipped detectors: {len(shipped)} cases, found {len(found)} "
                     f"({len(found) - len(wrong)} right, {len(wrong)} WRONG"
                     + (": " + ", ".join(f"{h.case} {h.score:.2f} {h.rotation_deg:.0f} deg {h.translation_m:.3f} m"
                                          for h in wrong) if wrong else "") + ")")
    for line in per_object_summary(hyps):
        notes.append(line)
    if not quick:  # the documented figure comes from a full sweep only
        plot(hyps, methods, FIGURE, f"right and wrong hypotheses: bench ppf cases + DRC seeds "
                                    f"{seeds.start}-{seeds.stop - 1} ({len({h.case for h in hyps})} cases)")
        notes.append(f"figure: {FIGURE.relative_to(ROOT)}")
    notes.append(f"detection sweep {time.perf_counter() - t0:.0f} s")
    st = stairs_sweep(seeds)
    found = [r for r in st if r["found"]]
    if found:
        notes.append(f"stairs (rubble, RGB-D 640x480): found on {len(found)} of {len(st)} seeds, "
                     f"{min(r['steps'] for r in found)}-{max(r['steps'] for r in found)} treads; worst tread "
                     f"height error {1000 * max(r['max_height_error'] for r in found):.1f} mm, worst rise error "
                     f"{1000 * max(r['rise_error'] for r in found):.1f} mm, worst depth error "
                     f"{1000 * max(r['depth_error'] for r in found):.1f} mm")
    else:
        notes.append(f"stairs: not found on any of {len(st)} seeds")
    doors = door_sweep(seeds)
    notes += door_notes(doors)
    rows.append(Measurement(f"door and handle (detect_door), RGB-D 640x480, {len(doors)} seeds (median)", "mks",
                            float(np.median([r["seconds"] for r in doors])), len(doors), "", True))
    rows.append(Measurement(f"horizontal surfaces + stairs, rubble 640x480, {len(st)} seeds (median)", "mks",
                            float(np.median([r["seconds"] for r in st])), len(st), "", True))
    return rows, notes

"""Tasks: what the system is for. A task names the models (or features) it needs and what to do with matches.

The kernel resolves which sensors to run: a model's sensor is the one it names, or else the sensor whose output
vector holds every field the model defines (the most derived one when several do). Each pass acquires through the
graph, builds the spec's low-level representation (the SPG) over the frame, and matches the models.

**Active acquisition** (MKS sections II and V: "a high-level model is used to control the acquisition of data so
that as time goes on, less data is demanded from the sensors"). With ``[tasks.NAME.active]``, the first pass sees
the whole field of view; each later pass asks the sensors only for the region of interest around the previous
pass's matches of the active model, with a margin that shrinks as the answer settles. Drivers that can aim (the
simulated sensors) then cast fewer rays, so the points acquired drop from pass to pass while the answer (the
matched surface) stays the same.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from mks.errors import ConfigError, InputError
from mks.frame import Frame
from mks.sensors.logical import LogicalSensor
from mks.sensors.driver import FULL, Request
from mks.sensors.spec import FeatureModelSpec, HoughModelSpec, PPFModelSpec, TaskSpec
from mks.transform import transform_points


@dataclasses.dataclass
class Pass:
    """One pass of a task: the request, the data it cost, the matches and the answer."""

    index: int
    request: Request
    acquired_points: int
    matches: dict[str, list[dict]]
    answer: dict[str, dict]
    spg: dict | None = None


@dataclasses.dataclass
class TaskResult:
    """What :func:`run_task` returns.

    Attributes
    ----------
    task : str
    matches : dict of model name to list of dict
        The final pass's matched items (a feature model: its rows with their dissimilarity and fields; a PPF
        model: its instances with pose and score).
    passes : list of Pass
    events : list of Event
        The kernel events logged during the task (switches to alternates, failures).
    sensors : dict of model name to sensor name
        Which sensor each model was matched on.
    plan : list of str
        The sensors the first pass ran, inputs first.
    """

    task: str
    matches: dict[str, list[dict]]
    passes: list[Pass]
    events: list
    sensors: dict[str, str]
    plan: list[str]

    @property
    def acquired_points(self) -> list[int]:
        """Points the physical sensors acquired for each pass (rows or rays cast; a frame the pass found in
        the cache counts too, since the pass used it)."""
        return [p.acquired_points for p in self.passes]

    @property
    def answers(self) -> list[dict]:
        return [p.answer for p in self.passes]

    @property
    def stable(self) -> bool:
        """Whether every pass gave the same answer as the first."""
        return all(_same_answer(self.passes[0].answer, p.answer) for p in self.passes[1:])

    def to_dict(self, *, action: str = "report") -> dict:
        out = {"task": self.task, "matches": self.matches, "events": [e.to_dict() for e in self.events],
               "acquired_points": self.acquired_points, "sensors": self.sensors, "plan": self.plan,
               "answers": self.answers, "stable": self.stable}
        if action == "count":
            out["matches"] = {m: len(v) for m, v in self.matches.items()}
        spg = [p.spg for p in self.passes if p.spg is not None]
        if spg:
            out["spg"] = spg
        rois = [None if p.request.roi is None else [p.request.roi[0], p.request.roi[1]] for p in self.passes]
        if any(r is not None for r in rois):
            out["roi"] = rois
        return out


def resolve_sensor(kernel, model, *, task: TaskSpec | None = None) -> str:
    """The sensor a model is matched on: its own, the task's, or the one whose output vector holds every field
    the model defines (preferring logical sensors, then the most derived: one no other candidate reads)."""
    if model.sensor:
        return model.sensor
    if task is not None and task.sensor:
        return task.sensor
    need = set(model.defined)
    cands = [n for n in kernel.sensors if (v := kernel.output_vector(n)) is not None and need <= set(v)]
    if not cands:
        raise ConfigError(f"{model.where or model.name}: no sensor's output vector holds the model's fields "
                          f"{sorted(need)}; name one with 'sensor'")
    logical = [n for n in cands if isinstance(kernel.sensors[n], LogicalSensor)]
    cands = logical or cands
    top = [n for n in cands if not any(n in kernel.sensors[c].dependencies() for c in cands)]
    if len(top) > 1:
        raise ConfigError(f"{model.where or model.name}: sensors {top} all provide the fields {sorted(need)}; "
                          "name one with 'sensor'")
    return top[0]


def resolve_feature_sensor(kernel, features, *, task: TaskSpec) -> str:
    """The sensor that provides every feature a task names ("activate the appropriate sensors for missing
    features"): the task's own, or the most derived sensor whose vector has them all."""
    if task.sensor:
        vec = kernel.output_vector(task.sensor)
        missing = [] if vec is None else [f for f in features if f not in vec]
        if missing:
            raise ConfigError(f"{task.where} sensor: {task.sensor!r} does not provide {missing}")
        return task.sensor
    probe = FeatureModelSpec(name=task.name, reference={f: 0.0 for f in features}, where=task.where)
    return resolve_sensor(kernel, probe)


def run_task(kernel, name: str | None = None, *, iterations: int | None = None) -> TaskResult:
    """Run a task of the kernel's spec.

    Parameters
    ----------
    kernel : Kernel
    name : str, optional
        The task; may be omitted when the spec has exactly one.
    iterations : int, optional
        Override the number of passes.

    Returns
    -------
    TaskResult

    Raises
    ------
    ConfigError
        For an unknown task, or a model no sensor can feed.
    SensorUnavailable
        If a needed sensor cannot deliver even through its alternates.
    """
    if name is None:
        if len(kernel.tasks) != 1:
            raise ConfigError(f"the spec has tasks {', '.join(sorted(kernel.tasks))}; name one: pass name=TASK")
        name = next(iter(kernel.tasks))
    if name not in kernel.tasks:
        raise ConfigError(f"unknown task {name!r}; tasks are {sorted(kernel.tasks)}")
    task = kernel.tasks[name]
    models = {m: kernel.models[m] for m in task.models}
    sensors = {m: resolve_sensor(kernel, spec, task=task) for m, spec in models.items()}
    if task.features:
        sensors.setdefault("features", resolve_feature_sensor(kernel, task.features, task=task))
    n_pass = iterations if iterations is not None else task.iterations
    if n_pass < 1:
        raise ConfigError(f"iterations must be >= 1, got {n_pass}")
    first_event = len(kernel.events)
    passes: list[Pass] = []
    request = FULL
    plan: list[str] = []
    for k in range(n_pass):
        if k > 0:
            kernel.tick()
            if task.active is not None:
                request = _next_request(kernel, task, passes[-1], request, k)
        frames: dict[str, Frame] = {}
        kernel.start_trace()
        try:
            for sensor in dict.fromkeys(sensors.values()):
                if k == 0:
                    plan += [s for s in kernel.plan(sensor) if s not in plan]
                frames[sensor] = kernel.acquire(sensor, request=request)
        finally:
            used = kernel.stop_trace()
        matches, answer = {}, {}
        for mname, spec in models.items():
            frame = frames[sensors[mname]]
            items = match_model(kernel, spec, frame)
            matches[mname] = items
            answer[mname] = _answer(kernel, frame, items, spec)
        if task.features:
            fr = frames[sensors["features"]]
            answer["features"] = {"sensor": sensors["features"], "rows": fr.n,
                                  "fields": [f for f in task.features if f in fr]}
        spg = _spg_summary(kernel, frames, models, sensors)
        passes.append(Pass(k, request, sum(used.values()), matches, answer, spg))
    return TaskResult(name, passes[-1].matches, passes, kernel.events[first_event:], sensors, plan)


# -------------------------------------------------------------------------------------------- matching
def match_model(kernel, spec, frame: Frame) -> list[dict]:
    """The items of ``frame`` that match a model, best first for PPF, in row order for feature models."""
    if isinstance(spec, PPFModelSpec):
        return _match_ppf(kernel, spec, frame)
    if isinstance(spec, HoughModelSpec):
        return _match_hough(kernel, spec, frame)
    return _match_feature(kernel, spec, frame)


def _match_hough(kernel, spec: HoughModelSpec, frame: Frame) -> list[dict]:
    """The shapes Hough voting finds in the frame's points (base frame), most inliers first."""
    from mks.models.hough import HoughSettings, hough_shapes

    missing = [f for f in spec.defined if f not in frame]
    if missing:
        raise InputError(f"model {spec.name!r}: the frame of its sensor lacks field(s) {missing}")
    pts = np.column_stack([np.asarray(frame[f], dtype=np.float64) for f in ("x", "y", "z") if f in frame])
    if pts.shape[1] == 3:
        pts = transform_points(kernel.pose(frame.frame_id), pts)
    settings = spec.settings if spec.settings is not None else HoughSettings(shape=spec.shape, **spec.params)
    return [h.to_dict() for h in hough_shapes(pts, settings)]


def _match_feature(kernel, spec: FeatureModelSpec, frame: Frame) -> list[dict]:
    """Match a feature model the way the representation says: the paper's SPG with the model vector inserted
    (``match = "spg"``, with the representation's m) or the k-d tree of models (``match = "tree"``)."""
    from mks.models.feature import FeatureModel, match_models

    rep = kernel.representation
    missing = [f for f in spec.defined if f not in frame]
    if missing:
        raise InputError(f"model {spec.name!r}: the frame of its sensor lacks field(s) {missing}")
    tol = spec.tolerance if spec.tolerance is not None else rep.threshold
    if not math.isfinite(tol):
        raise ConfigError(f"{spec.where}: set a tolerance for the model (or a finite [representation] threshold)")
    scales = {**{k: v for k, v in rep.scales.items() if k in spec.defined}, **spec.scales}
    model = FeatureModel(spec.name, {k: v for k, v in spec.reference.items() if v is not None}, tolerance=tol)
    result = match_models([model], frame, scale=scales, method=rep.match, m=rep.m)
    return [_item(frame, int(r), float(d)) for r, d in zip(result.rows[0], result.dissimilarity[0])]


def ppf_detector(spec: PPFModelSpec, cache=None):
    """The fitted PPF detector of a model declaration, from the kernel's ``cache`` when it holds one.

    The cache key holds everything that changes the detector: the file (path and modification time), the scale
    and every model and match setting, so a changed parameter fits anew instead of returning a stale model.
    """
    from mks.sensors.spec import ppf_settings

    model_settings, match_settings = spec.model_settings, spec.match_settings
    if model_settings is None or match_settings is None:
        model_settings, match_settings = ppf_settings(spec.params, where=spec.where or f"model {spec.name!r}")
    key = (str(Path(spec.file).resolve()), Path(spec.file).stat().st_mtime_ns, float(spec.scale),
           model_settings, match_settings)

    def fit():
        from mks.models.ppf import PPFDetector, PPFModel

        det = PPFDetector(model_settings=model_settings, match_settings=match_settings)
        try:
            model = PPFModel.load(spec.file)
        except Exception:  # not a trained model file: a mesh or a cloud
            import mks.io

            try:
                model = mks.io.read_mesh(spec.file)
            except Exception:
                model = mks.io.read(spec.file)
        return det.fit(model, scale=spec.scale)

    return fit() if cache is None else cache.get("ppf_model", key, fit)


def _match_ppf(kernel, spec: PPFModelSpec, frame: Frame) -> list[dict]:
    det = ppf_detector(spec, kernel.cache)
    T_base_frame = kernel.pose(frame.frame_id)
    res = det.detect(frame)
    return [{"T_base_model": T_base_frame @ d.T_scene_model, "score": d.score,
             "inlier_fraction": d.inlier_fraction} for d in res.instances]


def _item(frame: Frame, row: int, dissimilarity: float) -> dict:
    item = {"row": row, "dissimilarity": dissimilarity}
    for name in frame.names:
        if frame.schema[name].count == 1:
            item[name] = frame[name][row].item()
    return item


# -------------------------------------------------------------------------------------------- answers
def _answer(kernel, frame: Frame, items: list[dict], spec) -> dict:
    """What a pass concluded about a model.

    Always the count of matches. For 3-D matches, the matched points are grouped by the connectivity of their
    SPG on x y z (the representation's m and threshold; MKS separates objects this way): the answer gives each
    group's size, centroid and box in the base frame, largest first, and the largest group is the *target*
    whose centroid and box are the located answer.
    """
    out: dict = {"count": len(items)}
    if isinstance(spec, HoughModelSpec):
        out["shapes"] = items
        return out
    if isinstance(spec, PPFModelSpec):
        if items:
            out["position"] = np.asarray(items[0]["T_base_model"])[:3, 3].tolist()
        return out
    if items and frame.has_xyz:
        rows = np.array([it["row"] for it in items])
        pts = transform_points(kernel.pose(frame.frame_id), np.asarray(frame.xyz[rows], dtype=np.float64))
        groups = _groups(kernel, pts)
        out["groups"] = groups
        out["centroid"] = groups[0]["centroid"]
        out["box"] = groups[0]["box"]
    if items and "object" in frame and not frame.has_xyz:
        out["objects"] = [it["object"] for it in items]
    return out


def _groups(kernel, pts: np.ndarray, *, keep: int = 5) -> list[dict]:
    """Connected groups of matched points under the SPG on x y z, largest first (at most ``keep``)."""
    from mks.spatial.graph import connected_components, proximity_graph

    rep = kernel.representation
    spatial = set(rep.key) <= {"x", "y", "z"} and bool(rep.key)
    T = rep.threshold if spatial and math.isfinite(rep.threshold) else math.inf
    if math.isinf(T):
        labels = np.zeros(len(pts), dtype=np.int64)
    else:
        G = proximity_graph(pts, m=math.inf if rep.m is None else rep.m, threshold=T)
        _, labels = connected_components(G)
    sizes = np.bincount(labels)
    out = []
    for g in np.argsort(-sizes, kind="stable")[:keep]:
        p = pts[labels == g]
        out.append({"size": int(len(p)), "centroid": p.mean(axis=0).tolist(),
                    "box": [p.min(axis=0).tolist(), p.max(axis=0).tolist()]})
    return out


def _same_answer(a: Mapping, b: Mapping, *, tolerance: float = 0.005) -> bool:
    """The same answer: matches in both or neither, the same objects, located centroids within ``tolerance``
    metres (sensor noise changes the exact points from pass to pass, not where the target is)."""
    if a.keys() != b.keys():
        return False
    for k in a:
        x, y = a[k], b[k]
        if (x.get("count", 0) > 0) != (y.get("count", 0) > 0) or x.get("objects") != y.get("objects"):
            return False
        for key in ("centroid", "position"):
            if (key in x) != (key in y):
                return False
            if key in x and np.linalg.norm(np.subtract(x[key], y[key])) > tolerance:
                return False
    return True


def _next_request(kernel, task: TaskSpec, last: Pass, request: Request, k: int) -> Request:
    """The region of interest of pass ``k``: the box of the active model's matches, grown by a margin that
    shrinks each pass, and never larger than the previous region."""
    act = task.active
    box = last.answer.get(act.model, {}).get("box")
    if box is None:  # nothing matched: keep looking where we looked
        return request
    margin = max(act.min_margin, act.margin * act.shrink ** (k - 1))
    lo = np.asarray(box[0]) - margin
    hi = np.asarray(box[1]) + margin
    if request.roi is not None:
        lo = np.maximum(lo, request.roi[0])
        hi = np.minimum(hi, request.roi[1])
        hi = np.maximum(hi, lo)
    return Request(roi=(lo, hi), resolution=request.resolution, fields=request.fields)


def _spg_summary(kernel, frames: Mapping[str, Frame], models, sensors) -> dict | None:
    """The spec's low-level representation built over the frame the task matched on: node, edge and component
    counts of the SPG on the representation's key fields (only when the spec names key fields)."""
    rep = kernel.representation
    if not rep.key:
        return None
    from mks.spatial.graph import connected_components, frame_proximity_graph

    for sensor, frame in frames.items():
        if all(f in frame for f in rep.key):
            sub = frame.finite() if frame.has_xyz and not frame.dont_care else frame
            G = frame_proximity_graph(sub, fields=list(rep.key), scale=dict(rep.scales),
                                      m=math.inf if rep.m is None else rep.m, threshold=rep.threshold)
            n_comp, _ = connected_components(G)
            return {"sensor": sensor, "nodes": int(G.shape[0]), "edges": int(G.nnz // 2),
                    "components": int(n_comp)}
    return None

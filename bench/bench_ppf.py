"""PPF detection and 6-D pose: mks against OpenCV's ``cv2.ppf_match_3d.PPF3DDetector`` on the same cases, and
mks's correspondence-grouping method (``mks detect --method cg``) beside them.

Cases, with ground truth from ``../shared/data`` (README there):

- ``milk``: PCL's milk-carton model (13,704 points) in its 640x480 organized Kinect scene (307,200 points,
  241,407 finite); the pose is the identity. ``milk_moved``: the scene moved by a seeded random rigid transform.
- ``bun0_bun4``: PCL's two small bunny scans (397 and 361 points) and its registration pose.
- ``bun000``, ``bun045``: the Stanford range scans (40k points) against the reconstructed mesh (bun_zipper_res2),
  poses from bun.conf (p_mesh = R(q)^T p_scan + t).
- ``mosd_*``: an object cut from a mOSD Kinect tabletop scene by its labels, found in that scene (identity), the
  same kind of case as the milk carton on other scenes (boxes, occluded objects, cylinders).

Success: rotation error < 5 degrees and centroid error < 5 % of the model diameter.

The timed unit is the whole pipeline on one case: train + match + refine (ICP and verification), from clouds in
memory. Both libraries get the same inputs: OpenCV needs oriented normals for model and scene, and gets the ones
mks computes (the model's dense level, the scene's dense level), which leaves normal estimation out of its time
and in mks's. OpenCV runs with Drost's defaults (sampling and distance step 0.05, 30 angles, every 5th scene
point a reference), then its ICP (100 iterations, 8 levels) on its 5 best poses; its best is the refined pose
with the most votes (the notes also say whether any of the 5 was correct). OpenCV runs once per case in a
subprocess capped at ``OPENCV_LIMIT_S`` seconds (its trainer is slow on big models); mks is timed as a median of
repeated runs.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from bench.harness import Measurement, measure, optional_import

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
OPENCV_LIMIT_S = 600.0
T_BUN4_BUN0 = np.array([[0.825336, 0, -0.564642, 0.037267], [0, 1, 0, 0],
                        [0.564642, 0, 0.825336, 0.038325], [0, 0, 0, 1]])


def _bun_pose(name: str) -> np.ndarray:
    from mks.transform import invert

    for line in (DATA / "bunny" / "bun.conf").read_text().splitlines():
        parts = line.split()
        if parts[:2] == ["bmesh", name]:
            v = np.array([float(x) for x in parts[2:]])
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat(v[3:]).as_matrix().T
            T[:3, 3] = v[:3]
            return invert(T)  # T_scan_mesh
    raise KeyError(name)


def cases(quick: bool):
    """(name, model source, scene frame, T_scene_model) for each case."""
    import mks.io

    milk = mks.io.read(DATA / "pcl" / "milk.pcd")
    scene = mks.io.read(DATA / "pcl" / "milk_cartoon_all_small_clorox.pcd")
    yield "milk", milk, scene, np.eye(4)
    b0, b4 = mks.io.read(DATA / "pcl" / "bun0.pcd"), mks.io.read(DATA / "pcl" / "bun4.pcd")
    yield "bun0_bun4", b0, b4, T_BUN4_BUN0
    if quick:
        return
    rng = np.random.default_rng(7)
    A = np.eye(4)
    A[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    A[:3, 3] = rng.uniform(-1, 1, 3)
    yield "milk_moved", milk, scene.transformed(A), A
    mesh = mks.io.read_mesh(DATA / "bunny" / "bun_zipper_res2.ply")
    for name in ("bun000", "bun045"):
        yield name, mesh, mks.io.read(DATA / "bunny" / f"{name}.ply"), _bun_pose(f"{name}.ply")
    # Other Kinect tabletops: an object cut from a mOSD scene by its labels, found in that scene (identity).
    for scene_name, obj in (("learn0", 2), ("learn25", 3), ("learn33", 2)):
        frame = mks.io.read(DATA / "mosd" / f"{scene_name}.pcd")
        label = frame["label"]
        model = frame.select((label >= 20) & (label // 10 == obj)).without_fields("label", "rgb", "alpha")
        yield f"mosd_{scene_name}_object{obj}", model, frame, np.eye(4)


def errors(T: np.ndarray, T_true: np.ndarray, centroid: np.ndarray, diameter: float) -> tuple[float, float]:
    """(rotation error in degrees, centroid error as a fraction of the diameter)."""
    from mks.transform import rotation_angle_deg

    c = (T[:3, :3] @ centroid + T[:3, 3]) - (T_true[:3, :3] @ centroid + T_true[:3, 3])
    return rotation_angle_deg(T, T_true), float(np.linalg.norm(c)) / diameter


def _opencv_worker(model_pc, scene_pc, queue):
    import cv2

    t0 = time.perf_counter()
    det = cv2.ppf_match_3d.PPF3DDetector(0.05, 0.05, 30)
    det.trainModel(model_pc)
    t1 = time.perf_counter()
    poses = det.match(scene_pc, 1.0 / 5.0, 0.05)
    t2 = time.perf_counter()
    poses = list(poses[:5])
    if poses:
        icp = cv2.ppf_match_3d.ICP(100, 0.005, 2.5, 8)
        _, poses = icp.registerModelToScene(model_pc, scene_pc, poses)
    t3 = time.perf_counter()
    best = max(poses, key=lambda p: p.numVotes) if poses else None
    queue.put((t1 - t0, t2 - t1, t3 - t2, None if best is None else np.array(best.pose),
               [np.array(p.pose) for p in poses]))


def run_opencv(model_pc: np.ndarray, scene_pc: np.ndarray, limit_s: float):
    """OpenCV's train, match and ICP times and best pose, or None past the time limit."""
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    proc = ctx.Process(target=_opencv_worker, args=(model_pc, scene_pc, queue))
    proc.start()
    proc.join(limit_s)
    if proc.is_alive():
        proc.terminate()
        proc.join()
        return None
    return queue.get() if not queue.empty() else None


def _run_cg(name, model_src, scene, T_true, repeat, notes) -> Measurement:
    """The correspondence-grouping method (FPFH, geometric consistency, RANSAC, ICP) on the same case."""
    from mks.models.local import CGDetector

    out = {}

    def pipeline():
        det = CGDetector().fit(model_src)
        out["det"], out["res"] = det, det.detect(scene)

    row = measure(f"{name}: train+match+refine", "mks cg (FPFH)", pipeline, repeat=repeat, warmup=0, is_mks=True)
    det, res = out["det"], out["res"]
    m, s = det.model_, res.seconds
    if res.instances:
        rot, cen = errors(res.instances[0].T_scene_model, T_true, m.centroid, m.diameter)
        ok = rot < 5 and cen < 0.05
        notes.append(f"{name}: mks cg {'success' if ok else 'FAIL'}: rotation {rot:.2f} deg, centroid "
                     f"{100 * cen:.2f} % of diameter, score {res.instances[0].score:.3f}; train {s['train']:.2f} s, "
                     f"match {s['match']:.2f} s, refine {s['refine']:.2f} s (last run)")
    else:
        notes.append(f"{name}: mks cg FAIL: no instance")
    return row


#: k-d trees one ``PPFDetector.detect`` call built before the index was passed down (every stage built its own:
#: normal estimation, orientation, each ICP refinement, verification), counted at commit 03c0e20 by wrapping
#: cKDTree and pykdtree construction. The bench reports the count of the current code beside it.
TREE_BUILDS_BEFORE = {"milk": 7, "bun0_bun4": 8, "milk_moved": 8, "bun000": 11, "bun045": 9,
                      "mosd_learn0_object2": 10, "mosd_learn25_object3": 13, "mosd_learn33_object2": 8}


#: What limits the rows above the target (<= 0.2 x OpenCV), from ``python -m bench ppf --profile`` (milk_moved) and
#: per-stage CPU times.
ANALYSIS = [
    "target <= 0.2 x OpenCV on every case where both run: met on the bunny scans and the mOSD cases; milk and "
    "milk_moved sit at the target (their rows above; 0.16-0.29 over the quiet runs of the last two stops); missed "
    "on bun0_bun4 (its row). Profile of milk_moved at d271d82 (CPU): voting about 320 ms (2 "
    "threads), scene preparation about 165 ms (normal estimation and a second dense k-d tree built in "
    "models/ppf/cloud.py), refinement about 180 ms (ICP 111 ms: 27 calls of about 10 iterations, each query about "
    "0.25 ms), verification about 53 ms. bun0_bun4 (91 ms against OpenCV's 229 ms) is per-call overhead: training "
    "29 ms (view coverage), 37 verification calls 22 ms, ICP 20 ms. What would get there: fewer ICP chains in the "
    "flip check (6 ICP runs per surviving candidate, and in occlusion-aware mode every candidate survives the plain "
    "pre-filter), the surviving candidates refined on both cores, and one dense scene tree shared by cloud "
    "preparation and refinement.",
]


def run(quick: bool):
    from mks.models.ppf import PPFDetector
    from mks.models.ppf.cloud import prepare_cloud
    from mks.models.ppf.detector import scene_viewpoint

    from mks.models.ppf.kernels import n_threads

    cv2 = optional_import("cv2")
    has_ppf = cv2 is not None and hasattr(cv2, "ppf_match_3d")
    rows: list[Measurement] = []
    threads = n_threads()
    notes = list(ANALYSIS) + [f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared machine)",
             f"threads: mks votes and trains on {threads} thread(s) (numba NUMBA_NUM_THREADS); its ICP, "
             "verification and occlusion test run on 1; OpenCV as it is built (cv2.getNumThreads() in its row)",
             "success: rotation error < 5 deg and centroid error < 5 % of the model diameter"]
    repeat = 1 if quick else 3
    for name, model_src, scene, T_true in cases(quick):
        results = {}

        def pipeline():
            det = PPFDetector().fit(model_src)
            results["det"] = det
            results["res"] = det.detect(scene)

        rows.append(measure(f"{name}: train+match+refine", f"mks ({threads} threads)", pipeline, repeat=repeat,
                            warmup=1, is_mks=True))
        det, res = results["det"], results["res"]
        m = det.model_
        s = res.seconds
        if res.instances:
            rot, cen = errors(res.instances[0].T_scene_model, T_true, m.centroid, m.diameter)
            ok = rot < 5 and cen < 0.05
            notes.append(f"{name}: mks {'success' if ok else 'FAIL'}: rotation {rot:.2f} deg, centroid "
                         f"{100 * cen:.2f} % of diameter, score {res.instances[0].score:.3f}, "
                         f"{len(res.instances)} instance(s); train {s['train']:.2f} s, match {s['match']:.2f} s, "
                         f"refine {s['refine']:.2f} s (last run); model {len(m.points)} PPF points, scene "
                         f"{scene.n} points")
        else:
            notes.append(f"{name}: mks FAIL: no instance")
        notes.append(f"{name}: k-d tree builds per detect call: {res.tree_builds} "
                     f"(before the index was passed down: {TREE_BUILDS_BEFORE.get(name, 'not counted')})")
        rows.append(_run_cg(name, model_src, scene, T_true, repeat, notes))
        if name == "milk":
            rows.append(measure("milk: 307k-point organized scene, match+refine only", "mks",
                                lambda: det.detect(scene), repeat=repeat, warmup=0, is_mks=True))
            rows.append(measure("milk: train on the 13,704-point model", "mks",
                                lambda: PPFDetector().fit(model_src), repeat=repeat, warmup=0, is_mks=True))
        if not has_ppf:
            rows.append(measure(f"{name}: train+match+refine", "opencv PPF3DDetector", None,
                                note="opencv-contrib-python-headless not installed"))
            continue
        vp = scene_viewpoint(scene)
        step = m.step
        sc = prepare_cloud(scene.xyz, scene.normals if scene.has_normals else None, step=step,
                           dense_fraction=m.settings.dense_fraction, normal_radius=m.settings.normal_radius * step,
                           normal_cluster_deg=m.settings.normal_cluster_deg, viewpoint=vp)
        model_pc = np.hstack([m.dense_points, m.dense_normals]).astype(np.float32)
        scene_pc = np.hstack([sc.dense_points, sc.dense_normals]).astype(np.float32)
        out = run_opencv(model_pc, scene_pc, OPENCV_LIMIT_S)
        if out is None:
            rows.append(measure(f"{name}: train+match+refine", "opencv PPF3DDetector", None,
                                note=f"over the {OPENCV_LIMIT_S:.0f} s cap"))
            notes.append(f"{name}: opencv did not finish within {OPENCV_LIMIT_S:.0f} s "
                         f"({len(model_pc)} model points)")
            continue
        t_train, t_match, t_icp, T, refined = out
        rows.append(Measurement(f"{name}: train+match+refine", "opencv PPF3DDetector", t_train + t_match + t_icp, 1,
                                f"{len(model_pc)} model / {len(scene_pc)} scene points, "
                                f"{cv2.getNumThreads()} threads"))
        if T is None:
            notes.append(f"{name}: opencv FAIL: no pose")
            continue
        rot, cen = errors(T, T_true, m.centroid, m.diameter)
        ok = rot < 5 and cen < 0.05
        # The most generous reading: any of its 5 refined poses, picked with the ground truth.
        any_ok = any(r < 5 and c < 0.05 for r, c in (errors(P, T_true, m.centroid, m.diameter) for P in refined))
        notes.append(f"{name}: opencv {'success' if ok else 'FAIL'}: rotation {rot:.2f} deg, centroid "
                     f"{100 * cen:.2f} % of diameter (a correct pose among its 5 refined: "
                     f"{'yes' if any_ok else 'no'}); train {t_train:.2f} s, match {t_match:.2f} s, "
                     f"ICP {t_icp:.2f} s")
    return rows, notes


def profile_case(quick: bool = False):
    """milk_moved (the case farthest from its target): train, match and refine with the shipped detector."""
    from mks.models.ppf import PPFDetector

    name, model_src, scene, _ = next(c for c in cases(False) if c[0] == "milk_moved")
    return f"{name}: train+match+refine", lambda: PPFDetector().fit(model_src).detect(scene)

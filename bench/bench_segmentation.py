"""Segmentation: organized frames per second, DBSCAN against Open3D, Euclidean clustering against PCL, and the
quality figures of docs/segmentation.md (mOSD object recall, ISPRS ground-filter errors).

Inputs: the organized 640x480 Kinect scenes of ``mosd/`` (``learn0`` for the timings) and the ISPRS samples of
``terrain/``. PCL tools run as subprocesses on a PCD of the finite points; their time is the compute time they
print. ``pcl_pcd_organized_multi_plane_segmentation`` opens a viewer, so without a display it is reported as
skipped.
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.bench_geometry import _pcl
from bench.harness import measure, optional_import

DATA = Path(os.environ.get("MKS_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
SCENES = ("learn0", "learn17", "learn25", "learn33")
SAMPLES = (11, 12, 21, 22, 23)


def _truth(frame) -> np.ndarray:
    lab = np.asarray(frame["label"]).astype(np.int64)
    return np.where(lab >= 20, lab // 10, -1)


def mosd_quality(scenes=SCENES, organized: bool = True) -> list[str]:
    """One line per scene: recall, IoU per object, over- and under-segmentation of the default tabletop."""
    import mks.io
    from mks.geometry.segments import score_segmentation
    from mks.geometry.tabletop import segment_tabletop

    lines, recovered, total = [], 0, 0
    for name in scenes:
        fr = mks.io.read(DATA / "mosd" / f"{name}.pcd")
        if not organized:
            fr = fr.finite()
        sc = score_segmentation(segment_tabletop(fr).labels, _truth(fr))
        d = sc.to_dict()
        recovered += d["recovered"]
        total += d["objects"]
        lines.append(f"mOSD {name} ({'organized' if organized else 'unorganized'}): recall {d['recovered']}/"
                     f"{d['objects']}, IoU {' '.join(f'{v:.2f}' for v in d['iou'])}, over-segmented objects "
                     f"{d['over_segmented']}, under-segmenting segments {d['under_segmented']}, mean over-/under-"
                     f"segmentation error {d['mean_over_error']:.3f} / {d['mean_under_error']:.3f}")
    lines.append(f"mOSD all ({'organized' if organized else 'unorganized'}): recall {recovered}/{total} = "
                 f"{recovered / total:.1%} (target >= 90%)")
    return lines


def terrain_quality(samples=SAMPLES) -> list[str]:
    """One line per ISPRS sample: type I, type II and total error of the default ground filter."""
    import mks.io
    from mks.geometry.ground import classify_ground, filter_errors, membership_mask

    lines, totals = [], []
    for s in samples:
        full = mks.io.read(DATA / "terrain" / f"samp{s}-utm.pcd")
        truth = membership_mask(full, mks.io.read(DATA / "terrain" / f"samp{s}-utm-ground.pcd"))
        e = filter_errors(classify_ground(full), truth)
        totals.append(e["total"])
        lines.append(f"terrain samp{s} ({full.n} pts): type I {e['type1']:.2%}, type II {e['type2']:.2%}, "
                     f"total {e['total']:.2%}")
    lines.append(f"terrain mean total error {np.mean(totals):.2%} (target < 5%)")
    return lines


def _wall(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _cpu(fn) -> float:
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


#: What limits the organized-pipeline targets, from ``python -m bench segmentation --profile`` and CPU-time
#: profiles of each stage (printed with every run).
ANALYSIS = [
    "target tabletop >= 30 frames/s with normals: every stage is a numba pass now. Organized normals: row-block "
    "integral image (one write instead of two passes), window sizes and the exact chessboard chamfer in numba "
    "(was numpy + scipy), and one fused pass per pixel for the window moments, the smallest eigenpair (Newton "
    "on the characteristic polynomial, trigonometric fallback), orientation, curvature and float32 output (no "
    "(N, 6) / (N, 3) temporaries). Segmentation: the plane and Euclidean/stack comparator graphs, a two-pass "
    "union-find, relabelling, a flood-fill refinement, a counting sort of the plane rows and one grouped plane "
    "fit. CPU time per frame (learn0, 2 threads): about 80 ms, of which the window pass (eigen solver about 60 "
    "ns per valid pixel) is 20-25 ms, the integral image 4, the window sizes 3-5, multi-plane 25 and the "
    "tabletop steps 15. 30 frames/s (33 ms wall on 2 cores) needs about half of that CPU time: normals at every "
    "second pixel (PCL's organized multi-plane segmentation subsamples), which changes the results.",
    "target multi-plane >= 60 frames/s (normals given): about 25 ms of CPU per frame, now split over many "
    "1-3 ms pieces (comparator graph, union-find, three relabellings, the component moments, refinement, the "
    "plane fits, the hulls through qhull, the Python merge loop); the labels, models, hulls and boundaries are "
    "bit-for-bit those of the numpy implementation. 60 frames/s needs the stages merged into one or two passes "
    "over the image (comparator + union-find + moments in one, refinement + boundaries + fits in another).",
]


def run(quick: bool = False):
    import mks.io
    from mks.frame import Frame
    from mks.geometry.clustering import EuclideanClustering
    from mks.geometry.organized import EuclideanComparator, PlaneComparator, segment_organized
    from mks.geometry.planes import segment_planes, with_normals
    from mks.geometry.tabletop import segment_tabletop

    import numba

    rows, notes = [], list(ANALYSIS)
    notes.append("load average at start (1/5/15 min): " + " ".join(f"{v:.1f}" for v in os.getloadavg())
                 + f" on {os.cpu_count()} cores (other jobs share the machine: timings are upper bounds); "
                 f"numba kernels on {numba.get_num_threads()} threads")
    repeat = 3 if quick else 7
    scene = mks.io.read(DATA / "mosd" / "learn0.pcd")
    with_nrm, _ = with_normals(scene)
    size = f"{scene.shape[1]}x{scene.shape[0]}"

    # ------------------------------------------------------------------------------ organized frames per second
    cases = [
        (f"organized CC, Euclidean comparator ({size})", lambda: segment_organized(with_nrm, EuclideanComparator())),
        (f"organized CC, plane comparator ({size}, normals given)",
         lambda: segment_organized(with_nrm, PlaneComparator())),
        (f"multi-plane segmentation ({size}, normals given)", lambda: segment_planes(with_nrm)),
        (f"tabletop ({size}, normals given)", lambda: segment_tabletop(with_nrm)),
        (f"tabletop ({size}, with normal estimation)", lambda: segment_tabletop(scene)),
    ]
    for case, fn in cases:
        m = measure(case, "mks", fn, repeat=repeat, is_mks=True)
        m.note = f"{1 / m.median_s:.1f} frames/s"
        rows.append(m)
    for case, fn in cases[:3]:
        # The machine is shared: the best of many runs shows the cost without the other jobs' interference.
        best = min(_wall(fn) for _ in range(5 if quick else 30))
        notes.append(f"{case}: best of {5 if quick else 30} runs {best * 1e3:.1f} ms = {1 / best:.0f} frames/s")
    for case, fn in cases[2:]:
        # CPU time of the process (all threads together) is less sensitive to other jobs than wall time.
        cpu = min(_cpu(fn) for _ in range(3 if quick else 10))
        notes.append(f"{case}: CPU time per frame, all threads together, best of {3 if quick else 10}: "
                     f"{cpu * 1e3:.1f} ms")
    notes.append("organized segmentation target: >= 30 frames/s at 640x480 (the comparator + connected-component "
                 "step); the frames/s of each stage are in the table notes")
    tmp = Path(tempfile.mkdtemp(prefix="mks_bench_segmentation_"))
    case = f"multi-plane segmentation ({size}, normals given)"
    if os.environ.get("DISPLAY"):
        org_pcd = tmp / "organized.pcd"
        mks.io.write(scene.without_fields("label"), org_pcd, encoding="binary")
        m, _ = _pcl(case, "pcl_pcd_organized_multi_plane_segmentation", [str(org_pcd)], r"took ([\d.]+) ?ms", 1)
    else:
        m = measure(case, "PCL pcl_pcd_organized_multi_plane_segmentation", None,
                    note="skipped: the tool opens a PCL viewer and needs a display")
    rows.append(m)

    # ------------------------------------------------------------------------------------- DBSCAN vs Open3D
    pts = np.asarray(scene.finite().xyz, dtype=np.float64)
    if quick:
        pts = pts[::8]
    n = len(pts)
    eps, min_pts = 0.01, 10
    case = f"DBSCAN eps={eps} min_points={min_pts} ({n} pts)"
    mine = EuclideanClustering(tolerance=eps, dbscan=True, min_samples=min_pts)
    rows.append(measure(case, "mks EuclideanClustering(dbscan=True)", lambda: mine.fit(pts), repeat=repeat,
                        is_mks=True, note=f"{mine.fit(pts).labels_.max() + 1} clusters"))
    o3d = optional_import("open3d")
    if o3d is None:
        rows.append(measure(case, "Open3D cluster_dbscan", None, note="open3d not installed"))
    else:
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        ref = np.asarray(pc.cluster_dbscan(eps, min_pts))
        rows.append(measure(case, "Open3D cluster_dbscan", lambda: pc.cluster_dbscan(eps, min_pts), repeat=repeat,
                            note=f"{ref.max() + 1} clusters"))
        notes.append(f"Open3D {o3d.__version__}")

    # ------------------------------------------------------------------------ Euclidean clustering vs PCL
    tol, min_size = 0.01, 300
    case = f"Euclidean clusters tol={tol} min={min_size} ({n} pts)"
    eu = EuclideanClustering(tolerance=tol, min_size=min_size)
    rows.append(measure(case, "mks EuclideanClustering", lambda: eu.fit(pts), repeat=repeat, is_mks=True,
                        note=f"{eu.fit(pts).labels_.max() + 1} clusters"))
    unorg_pcd = tmp / "unorganized.pcd"
    mks.io.write(Frame.from_xyz(pts.astype(np.float32)), unorg_pcd, encoding="binary")
    m, _ = _pcl(case, "pcl_cluster_extraction",
                [str(unorg_pcd), str(tmp / "clusters.pcd"), "-tolerance", str(tol), "-min", str(min_size),
                 "-max", str(n)], r"\[done, ([\d.]+) ms : \d+ clusters\]", 1 if quick else 3)
    rows.append(m)

    # ------------------------------------------------------------------------------------- quality figures
    notes += mosd_quality(SCENES[:1] if quick else SCENES)
    if not quick:
        notes += mosd_quality(SCENES, organized=False)
    notes += terrain_quality(SAMPLES[2:3] if quick else SAMPLES)
    return rows, notes


def profile_case(quick: bool = False):
    """Tabletop segmentation of mOSD learn0 (640x480), normals estimated."""
    import mks.io
    from mks.geometry.tabletop import segment_tabletop

    scene = mks.io.read(DATA / "mosd" / "learn0.pcd")
    return "tabletop (640x480, with normal estimation)", lambda: segment_tabletop(scene)

"""Normals, voxel-grid downsampling and RANSAC plane fitting: mks against Open3D and PCL's command-line tools.

Input: the organized 640x480 stereo scene ``pcl/table_scene_mug_stereo_textured.pcd`` (its finite points for the
unorganized cases). PCL tools run as subprocesses on a PCD written once; their time is the compute time each tool
prints itself (file input and output excluded), the median over the repeats.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from bench.harness import Measurement, measure, optional_import

DATA = Path(os.environ.get("MKS_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
SCENE = DATA / "pcl" / "table_scene_mug_stereo_textured.pcd"


def _pcl_time(cmd: list[str], pattern: str, repeat: int) -> tuple[float | None, str]:
    """Median of the compute time (ms) a PCL tool prints, and its last output line."""
    times, last = [], ""
    for _ in range(repeat):
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        text = proc.stdout + proc.stderr
        m = re.search(pattern, text)
        if proc.returncode != 0 or m is None:
            return None, text.strip().splitlines()[-1] if text.strip() else f"exit {proc.returncode}"
        times.append(float(m.group(1)) / 1000.0)
        last = text
    return float(np.median(times)), last


def _pcl(case: str, tool: str, args: list[str], pattern: str, repeat: int, note: str = "") -> tuple[Measurement, str]:
    exe = shutil.which(tool)
    if exe is None:
        return measure(case, f"PCL {tool}", None, note="pcl-tools not installed"), ""
    t, out = _pcl_time([exe, *args], pattern, repeat)
    if t is None:
        return measure(case, f"PCL {tool}", None, note=f"failed: {out}"), ""
    return Measurement(case, f"PCL {tool}", t, repeat, note or "compute time printed by the tool"), out


#: What limits the normal-estimation targets, from ``python -m bench geometry --profile`` (printed with every run).
ANALYSIS = [
    "target unorganized normals <= 0.8 x Open3D (209k and 1M): k-NN on a grid of cells with the covariance "
    "fused into the scan (mks.spatial._gridknn: no tree, no neighbour index array; exact k nearest, ties at the "
    "k-th distance to the lower row), then the parallel closed-form eigen solver. Open3D and the k-d tree paths "
    "cut ties at the k-th distance by their trees' leaf order, so where the 16th distance is tied (about 2 % "
    "of this stereo scene's points: quantised depths) the neighbourhoods may differ; the note below gives the "
    "agreement on all points and on the points without such a tie (PCL and Open3D agree with each other on "
    "99.70 % of this scene's points, the k-d tree path of mks with Open3D on 99.91 %, the grid with either on "
    "99.66-99.67 %; where the 16 nearest are unique the grid's covariances equal the tree path's bit for bit). "
    "CPU time, one loaded machine, 209k points: mks 0.54 s (tree path 0.57 s), Open3D 0.47 s: the grid scan "
    "costs about 1.9 us per point against Open3D's whole estimate at 2.3 us, so 0.8 x needs a cheaper scan per "
    "query (fewer box tests per cell, a heap for the k best) rather than fewer distances.",
    "target organized normals <= 1.0 x PCL: integral images summed in row blocks in one parallel pass (10 "
    "channels, pixel-major), then one fused pass per pixel for the window moments (O(1), window size scaled "
    "with depth), the smallest eigenpair, orientation and curvature, written as float32; float64 arithmetic "
    "throughout (the window sums of squares lose about 6 digits to cancellation).",
]


def run(quick: bool = False):
    import mks.io
    from mks.frame import Frame
    from mks.geometry.filters import voxel_down_sample
    from mks.geometry.normals import estimate_normals, estimate_normals_array
    from mks.geometry.ransac import fit_plane

    import numba

    o3d = optional_import("open3d")
    rows: list[Measurement] = []
    notes: list[str] = ANALYSIS + [
        f"threads: mks numba kernels {numba.get_num_threads()}, pykdtree and Open3D their OpenMP default "
        f"({os.cpu_count()} cores); PCL tools single-threaded; load average at start "
        + " ".join(f"{v:.1f}" for v in os.getloadavg())]
    repeat = 2 if quick else 5
    scene = mks.io.read(SCENE).without_fields("rgb", "alpha")
    pts = np.asarray(scene.finite().xyz, dtype=np.float64)
    if quick:
        pts = pts[:: max(1, len(pts) // 20000)]
    n = len(pts)
    cloud = Frame.from_xyz(pts)
    tmp = Path(tempfile.mkdtemp(prefix="mks_bench_geometry_"))
    unorg_pcd = tmp / "unorganized.pcd"
    org_pcd = tmp / "organized.pcd"
    mks.io.write(Frame.from_xyz(pts.astype(np.float32)), unorg_pcd, encoding="binary")  # PCL tools want float32
    mks.io.write(scene, org_pcd, encoding="binary")
    pc = None
    if o3d is not None:
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        notes.append(f"Open3D {o3d.__version__}")
    else:
        notes.append("Open3D not installed: its rows are skipped")

    # ------------------------------------------------------------------------------------------- normals
    case = f"normals k=16 ({n} pts)"
    nthreads = numba.get_num_threads()
    rows.append(measure(case, "mks estimate_normals_array", lambda: estimate_normals_array(pts, k=16),
                        repeat=repeat, is_mks=True, note=f"oriented to the viewpoint; {nthreads} threads"))
    if pc is not None:
        def o3d_normals():
            p = o3d.geometry.PointCloud(pc)
            p.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(16))
        rows.append(measure(case, "Open3D estimate_normals", o3d_normals, repeat=repeat,
                            note=f"not oriented; OpenMP default, {os.cpu_count()} cores"))
        mine, _ = estimate_normals_array(pts, k=16)
        p = o3d.geometry.PointCloud(pc)
        p.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(16))
        agree = np.abs(np.einsum("ij,ij->i", mine, np.asarray(p.normals)))
        from scipy.spatial import cKDTree
        d17, _ = cKDTree(pts).query(pts, 17, workers=-1)
        tie = d17[:, 16] <= d17[:, 15] * (1 + 1e-12)  # the 16th neighbour is not unique
        notes.append(f"normals k=16: |cos| between mks and Open3D normals: median {np.median(agree):.6f}, "
                     f"{np.mean(agree > 0.999) * 100:.2f}% above 0.999; {np.mean(tie) * 100:.1f}% of the points "
                     f"have a tie at the 16th distance, on the others {np.mean(agree[~tie] > 0.999) * 100:.2f}% "
                     f"above 0.999")
    m, _ = _pcl(case, "pcl_normal_estimation", [str(unorg_pcd), str(tmp / "ne.pcd"), "-k", "16"],
                r"Computed normals in ([\d.]+) ms", repeat)
    rows.append(m)
    if not quick:
        # About 1M points: five copies of the scene side by side (the same density, 2 m apart).
        big = np.concatenate([pts + [2.0 * c, 0.0, 0.0] for c in range(5)])
        case = f"normals k=16 ({len(big)} pts)"
        rows.append(measure(case, "mks estimate_normals_array", lambda: estimate_normals_array(big, k=16),
                            repeat=3, is_mks=True, note=f"oriented to the viewpoint; {nthreads} threads"))
        if o3d is not None:
            pc_big = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(big))

            def o3d_big():
                p = o3d.geometry.PointCloud(pc_big)
                p.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(16))
            rows.append(measure(case, "Open3D estimate_normals", o3d_big, repeat=3,
                                note=f"not oriented; OpenMP default, {os.cpu_count()} cores"))

    if not quick:
        case = "normals organized 640x480"
        rows.append(measure(case, "mks estimate_normals (integral images)", lambda: estimate_normals(scene),
                            repeat=repeat, is_mks=True, note="depth-dependent window 4 px at 1 m"))
        m, _ = _pcl(case, "pcl_normal_estimation", [str(org_pcd), str(tmp / "ne_org.pcd"), "-radius", "10"],
                    r"Computed normals in ([\d.]+) ms", repeat,
                    note="IntegralImageNormalEstimation, smoothing 10; compute time printed by the tool")
        rows.append(m)
        rows.append(measure(case, "Open3D", None, note="no organized-image normal estimation"))

    # --------------------------------------------------------------------------------------------- voxel
    case = f"voxel 0.01 m ({n} pts)"
    out, _ = voxel_down_sample(cloud, 0.01)
    rows.append(measure(case, "mks voxel_down_sample", lambda: voxel_down_sample(cloud, 0.01), repeat=repeat,
                        is_mks=True, note=f"{out.n} voxels"))
    if pc is not None:
        o = pc.voxel_down_sample(0.01)
        rows.append(measure(case, "Open3D voxel_down_sample", lambda: pc.voxel_down_sample(0.01), repeat=repeat,
                            note=f"{len(o.points)} voxels"))
    m, text = _pcl(case, "pcl_voxel_grid", [str(unorg_pcd), str(tmp / "vg.pcd"), "-leaf", "0.01,0.01,0.01"],
                   r"Computing \[done, ([\d.]+) ms", repeat)
    if text:
        k = re.search(r"Computing \[done, [\d.]+ ms : (\d+) points", text)
        m.note = f"{k.group(1) if k else '?'} voxels; compute time printed by the tool"
    rows.append(m)

    # --------------------------------------------------------------------------------------------- plane
    case = f"RANSAC plane t=0.01 ({n} pts)"
    res = fit_plane(pts, threshold=0.01)
    rows.append(measure(case, "mks fit_plane", lambda: fit_plane(pts, threshold=0.01), repeat=repeat,
                        is_mks=True, note=f"{res.inlier_count} inliers, {res.iterations} iterations"))
    if pc is not None:
        _, inl = pc.segment_plane(distance_threshold=0.01, ransac_n=3, num_iterations=1000)
        rows.append(measure(case, "Open3D segment_plane", lambda: pc.segment_plane(
            distance_threshold=0.01, ransac_n=3, num_iterations=1000), repeat=repeat,
            note=f"{len(inl)} inliers, up to 1000 iterations"))
        res_eq = fit_plane(pts, threshold=0.01, max_iterations=1000, confidence=0.99999999)
        rows.append(measure(case, "mks fit_plane confidence=0.99999999", lambda: fit_plane(
            pts, threshold=0.01, max_iterations=1000, confidence=0.99999999), repeat=repeat, is_mks=True,
            note=f"{res_eq.inlier_count} inliers, {res_eq.iterations} iterations (Open3D's default confidence)"))
    m, text = _pcl(case, "pcl_sac_segmentation_plane", [str(unorg_pcd), str(tmp / "sac.pcd"), "-thresh", "0.01"],
                   r"\[done, ([\d.]+) ms, plane has", repeat)
    if text:
        k = re.search(r"plane has : (\d+) points", text)
        m.note = f"{k.group(1) if k else '?'} inliers, up to 1000 iterations; compute time printed by the tool"
    rows.append(m)
    shutil.rmtree(tmp, ignore_errors=True)
    return rows, notes


def profile_case(quick: bool = False):
    """Unorganized k = 16 normals of the table scene's finite points (209k)."""
    import mks.io
    from mks.geometry.normals import estimate_normals_array

    pts = np.asarray(mks.io.read(SCENE).finite().xyz, dtype=np.float64)
    return f"normals k=16 ({len(pts)} pts)", lambda: estimate_normals_array(pts, k=16)

"""``mks normals`` and ``mks filter`` in-process, against the library functions they wrap (and one subprocess)."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from mks.cli import main
from mks.frame import Frame
from mks.geometry.filters import statistical_outlier_mask, voxel_down_sample
from mks.geometry.normals import estimate_normals

mks_io = pytest.importorskip("mks.io")


@pytest.fixture
def cloud(tmp_path, rng):
    xy = rng.uniform(-1, 1, size=(2000, 2))
    pts = np.column_stack([xy, 0.1 * xy[:, 0] + 0.001 * rng.normal(size=2000)])
    pts = np.vstack([pts, rng.uniform(-3, 3, size=(20, 3)), [[np.nan] * 3]])
    fr = Frame.from_xyz(pts.astype(np.float32), fields={"intensity": rng.uniform(0, 1, len(pts)).astype(np.float32)})
    path = tmp_path / "in.pcd"
    mks_io.write(fr, path)
    return path, mks_io.read(path)


def test_normals_knn_matches_library(cloud, tmp_path, capsys):
    """Oracle: the library call estimate_normals(frame, k=10) on the same file."""
    path, fr = cloud
    out = tmp_path / "out.pcd"
    assert main(["normals", str(path), str(out), "--k", "10", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    got = mks_io.read(out)
    assert got.n == fr.n and {"normal_x", "normal_y", "normal_z", "curvature", "intensity"} <= set(got.names)
    ref = estimate_normals(fr, k=10)
    np.testing.assert_allclose(got.normals, ref.normals, atol=1e-6)
    np.testing.assert_array_equal(got.xyz, fr.xyz)  # input order kept
    assert summary["with_normal"] == fr.n - 1 and summary["method"] == "knn"


def test_normals_radius_flat_and_refusals(cloud, tmp_path, capsys):
    path, fr = cloud
    out = tmp_path / "out.ply"
    assert main(["normals", str(path), str(out), "--radius", "0.2", "--flat", "0.005"]) == 0
    got = mks_io.read(out)
    assert got["flat"].dtype == np.uint8 and got["flat"][:2000].mean() > 0.95
    # Refuses to overwrite without --force, and rejects --k with --radius.
    assert main(["normals", str(path), str(out), "--radius", "0.2"]) == 2
    assert "already exists" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["normals", str(path), str(out), "--k", "5", "--radius", "0.2"])
    assert main(["normals", str(path), str(tmp_path / "o2.pcd"), "--window", "3"]) == 2
    assert "organized" in capsys.readouterr().err


def test_normals_organized(tmp_path):
    """Oracle: the library's organized (integral image) path on the same frame; the layout is kept."""
    u, v = np.meshgrid(np.linspace(-0.3, 0.3, 40), np.linspace(-0.2, 0.2, 30))
    img = np.stack([u, v, 1.0 + 0.2 * u], axis=-1).astype(np.float32)
    img[0, :5] = np.nan
    path, out = tmp_path / "org.pcd", tmp_path / "org_n.pcd"
    mks_io.write(Frame.from_xyz(img), path)
    assert main(["normals", str(path), str(out)]) == 0
    got = mks_io.read(out)
    assert got.shape == (30, 40)
    ref = estimate_normals(mks_io.read(path))
    np.testing.assert_allclose(got.normals, ref.normals, atol=1e-6)


def test_filter_pipeline_matches_library(cloud, tmp_path):
    """Oracle: the library filters applied in the documented order; --index maps back to input rows."""
    path, fr = cloud
    out, idx_file, js = tmp_path / "f.pcd", tmp_path / "rows.txt", tmp_path / "f.json"
    assert main(["filter", str(path), str(out), "--pass", "intensity:0.1,", "--crop=-1,-1,-1,1,1,1",
                 "--outliers", "statistical:k=10,std=2", "--voxel", "0.1", "--index", str(idx_file),
                 "--json", str(js)]) == 0
    pts = fr.xyz.astype(np.float64)
    with np.errstate(invalid="ignore"):
        keep = fr.finite_mask() & (fr["intensity"] >= 0.1) & (np.abs(pts) <= 1).all(axis=1)
    rows = np.flatnonzero(keep)
    rows = rows[statistical_outlier_mask(pts[rows], k=10, std_ratio=2)]
    ref, ridx = voxel_down_sample(fr.select(rows), 0.1)
    got = mks_io.read(out)
    np.testing.assert_allclose(got.xyz, ref.xyz, atol=1e-6)
    np.testing.assert_array_equal(np.loadtxt(idx_file, dtype=np.int64), rows[ridx])
    summary = json.loads(js.read_text())
    assert [s["stage"].split()[0] for s in summary["stages"]] == ["finite", "pass", "crop", "outliers", "voxel"]
    assert summary["output_points"] == got.n


def test_filter_keep_organized_and_errors(tmp_path, capsys):
    img = np.random.default_rng(0).uniform(0, 1, size=(6, 8, 3)).astype(np.float32)
    path, out = tmp_path / "org.pcd", tmp_path / "o.pcd"
    mks_io.write(Frame.from_xyz(img), path)
    assert main(["filter", str(path), str(out), "--pass", "z:0,0.5", "--keep-organized"]) == 0
    got = mks_io.read(out)
    assert got.shape == (6, 8)
    np.testing.assert_array_equal(np.isfinite(got["z"]), img[..., 2].ravel() <= 0.5)
    for argv, msg in ((["--voxel", "0"], "voxel size"), ([], "at least one"),
                      (["--outliers", "median"], "statistical or radius"),
                      (["--outliers", "radius:k=3"], "unknown key"), (["--pass", "z"], "FIELD:MIN,MAX"),
                      (["--crop", "1,2,3"], "6 numbers"), (["--pass", "nope:0,1"], "no field")):
        assert main(["filter", str(path), str(tmp_path / "x.pcd"), *argv]) == 2
        assert msg in capsys.readouterr().err


def test_filter_subprocess_smoke(cloud, tmp_path):
    """One real process: the console entry point runs and writes the file."""
    path, _ = cloud
    out = tmp_path / "sp.pcd"
    proc = subprocess.run([sys.executable, "-m", "mks", "filter", str(path), str(out), "--voxel", "0.5"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert mks_io.read(out).n > 0

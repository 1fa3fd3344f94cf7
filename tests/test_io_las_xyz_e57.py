"""LAS/LAZ, XYZ/PTS and E57 files: round trips of every field, the samples against their source cloud, and one
clear FormatError line for damaged files."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mks.io
from mks import Frame
from mks.cli import main
from mks.errors import FormatError, InputError

DATA = Path(__file__).parent / "data"
SAMPLES = DATA / "formats"


def _source() -> np.ndarray:
    """The points the samples were made from: every 4th point of PCL's bun0.pcd."""
    return mks.io.read(DATA / "pcl" / "bun0.pcd").xyz.astype(np.float64)[::4]


def _cloud(rng, n=200):
    xyz = rng.uniform(-50, 50, (n, 3)) + [500_000.0, 4_000_000.0, 100.0]  # UTM-like
    return Frame.from_numpy(xyz, rgb=rng.integers(0, 256, (n, 3), dtype=np.uint8),
                            intensity=rng.integers(0, 65536, n).astype(np.float32),
                            classification=rng.integers(0, 32, n).astype(np.uint8),
                            label=rng.integers(0, 2**31, n).astype(np.uint32),
                            curvature=rng.random(n).astype(np.float32))


@pytest.mark.parametrize("ext", ["las", "laz"])
def test_las_round_trips_every_field(rng, tmp_path, ext):
    f = _cloud(rng)
    out = mks.io.write(f, tmp_path / f"c.{ext}")
    g = mks.io.read(out)
    assert g.meta["format"] == ext and g.n == f.n
    np.testing.assert_allclose(g.xyz, f.xyz, rtol=0, atol=0.5e-4 + 1e-9)  # half the 0.1 mm step
    for name in ("rgb", "intensity", "classification", "label", "curvature"):
        np.testing.assert_array_equal(g[name], f[name], err_msg=name)
        assert g[name].dtype == f[name].dtype


def test_laz_is_compressed_and_read_by_laspy_alike(rng, tmp_path):
    import laspy

    f = _cloud(rng, 2000)
    las, laz = mks.io.write(f, tmp_path / "c.las"), mks.io.write(f, tmp_path / "c.laz")
    assert laz.stat().st_size < las.stat().st_size
    ref = laspy.read(laz)  # the library's own reading of the file, as the oracle
    np.testing.assert_array_equal(mks.io.read(laz).xyz, np.column_stack([ref.x, ref.y, ref.z]))


def test_las_refuses_nan_points(tmp_path):
    f = Frame.from_numpy(np.array([[0.0, 0, 0], [np.nan, 0, 0]]))
    with pytest.raises(InputError, match="1 point\\(s\\) with NaN"):
        mks.io.write(f, tmp_path / "c.las")


@pytest.mark.parametrize("ext", ["xyz", "pts"])
def test_text_round_trip_is_bit_exact(rng, tmp_path, ext):
    f = Frame.from_numpy(rng.normal(size=(100, 3)).astype(np.float32), rgb=rng.integers(0, 256, (100, 3)),
                         intensity=rng.normal(size=100).astype(np.float32))
    g = mks.io.read(mks.io.write(f, tmp_path / f"c.{ext}"))
    np.testing.assert_array_equal(g.xyz.astype(np.float32), f.xyz)  # 9 digits identify a float32
    np.testing.assert_array_equal(g["rgb"], f["rgb"])
    np.testing.assert_array_equal(g["intensity"], f["intensity"])


def test_xyz_against_numpy_loadtxt(rng, tmp_path):
    rows = np.column_stack([rng.normal(size=(30, 3)), rng.integers(0, 256, (30, 3))])
    spaced, commas = tmp_path / "a.xyz", tmp_path / "b.xyz"
    np.savetxt(spaced, rows, fmt="%.17g", header="x y z r g b")
    np.savetxt(commas, rows, fmt="%.17g", delimiter=",")
    ref = np.loadtxt(spaced)
    for path in (spaced, commas):
        f = mks.io.read(path)
        np.testing.assert_array_equal(f.xyz, ref[:, :3])
        np.testing.assert_array_equal(f["rgb"], ref[:, 3:].astype(np.uint8))


@pytest.mark.parametrize("ext", ["las", "laz", "pts", "xyz"])
def test_samples_hold_the_source_points(ext):
    f = mks.io.read(SAMPLES / f"bun0.{ext}")
    np.testing.assert_allclose(f.xyz, _source(), rtol=0, atol=0.5e-4 + 1e-7)


def test_e57_sample_is_the_source_moved_by_its_scan_pose():
    f = mks.io.read(SAMPLES / "bun0.e57")
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)  # the sample's pose: 45 degrees about z, then (1, 2, 0.5)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    np.testing.assert_allclose(f.xyz, _source() @ R.T + [1.0, 2.0, 0.5], atol=1e-9)
    np.testing.assert_allclose(f.T_frame_sensor[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(f.sensor_origin, [1.0, 2.0, 0.5])
    assert f["rgb"].dtype == np.uint8 and "intensity" in f


def test_e57_is_read_only(tmp_path):
    with pytest.raises(InputError, match="does not write"):
        mks.io.write(Frame.from_numpy(np.zeros((1, 3))), tmp_path / "c.e57")


@pytest.mark.parametrize("ext", ["las", "laz", "pts", "xyz", "e57"])
def test_info_describes_each_format(ext, capsys):
    assert main(["info", "--json", str(SAMPLES / f"bun0.{ext}")]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["format"] == ext and d["points"] == 100 and d["finite"] == 100


@pytest.mark.parametrize("text, match", [("1 2 3\n4 5\n", ":2: 2 values, but the first point has 3"),
                                         ("1 2 x\n", ":1: 'x' is not a number"),
                                         ("1 2\n", ":1: 2 columns"),
                                         ("1 2 3 4 5 300\n", ":1: columns 4-6 are read as colours")])
def test_bad_xyz_names_the_line(tmp_path, text, match):
    path = tmp_path / "bad.xyz"
    path.write_text(text)
    with pytest.raises(FormatError, match=match):
        mks.io.read(path)


def test_pts_count_must_match(tmp_path):
    path = tmp_path / "bad.pts"
    path.write_text("5\n1 2 3\n")
    with pytest.raises(FormatError, match="declares 5 points, the file holds 1"):
        mks.io.read(path)


@settings(max_examples=25)
@given(ext=st.sampled_from(["las", "laz", "e57", "pts"]), cut=st.floats(0.0, 0.99), flip=st.integers(0, 10**6))
def test_damaged_files_give_one_format_error_line(tmp_path_factory, ext, cut, flip):
    data = bytearray((SAMPLES / f"bun0.{ext}").read_bytes())
    data = data[:int(len(data) * cut)]
    if data and flip % 3 == 0:
        data[flip % len(data)] ^= 0xFF
    path = tmp_path_factory.mktemp("bad") / f"bad.{ext}"
    path.write_bytes(bytes(data))
    try:
        mks.io.read(path)  # a cut at the very end, or a flipped bit in a value, may still read
    except FormatError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)


def test_e57_with_two_scans_stacks_them_in_the_common_frame(tmp_path, rng):
    import pye57

    path = tmp_path / "two.e57"
    a, b = rng.normal(size=(30, 3)), rng.normal(size=(20, 3))
    e = pye57.E57(str(path), mode="w")
    for pts, t in ((a, [0.0, 0.0, 0.0]), (b, [5.0, 0.0, 0.0])):
        e.write_scan_raw({"cartesianX": pts[:, 0], "cartesianY": pts[:, 1], "cartesianZ": pts[:, 2]},
                         rotation=np.array([1.0, 0, 0, 0]), translation=np.array(t))
    e.close()
    f = mks.io.read(path)
    assert f.n == 50 and f.meta["scans"] == 2
    np.testing.assert_array_equal(f["scan"], np.r_[np.zeros(30), np.ones(20)])
    np.testing.assert_allclose(f.xyz, np.r_[a, b + [5.0, 0, 0]], atol=1e-12)

"""NPZ, CSV/TSV feature tables, meshes and the extension dispatch of mks.io."""
from __future__ import annotations

import numpy as np
import pytest

import mks.io
from mks.errors import FormatError, InputError
from mks.frame import Frame
from mks.io.npz import read_npz, write_npz
from mks.io.table import read_table, write_table
from mks.schema import FieldSchema

from test_io_pcd import assert_same_frame


def rich_frame(rng) -> Frame:
    """Every kind of content a frame holds: organized shape with NaN, pose, counts, units, masks, index map."""
    from mks.transform import from_quaternion

    pts = rng.normal(size=(4, 6, 3)).astype(np.float32)
    pts[2, 3] = np.nan
    frame = Frame.from_xyz(
        pts, fields={"hist": rng.random((24, 5)), "label": rng.integers(0, 9, 24).astype(np.uint32),
                     "range": rng.random(24).astype(np.float32) * 30, "rgb": rng.integers(0, 256, (24, 3), np.uint8)},
        schema=[FieldSchema("range", "float32", unit="m", valid_min=0, valid_max=30, resolution=0.001)],
        T_frame_sensor=from_quaternion([0.1, 0.2, 0.3, np.sqrt(1 - 0.14)], [1, 2, 3]), frame_id="base", stamp=1.5,
        dont_care={"label": np.arange(24) % 5 == 0}, meta={"names": [f"r{i}" for i in range(24)], "note": "x"})
    return frame


def test_npz_is_lossless(tmp_path, rng):
    """Oracle: the frame written — every field, schema, shape, pose, mask, index map and meta entry."""
    frame = rich_frame(rng).select(np.arange(23, -1, -2))
    frame = frame.with_meta(meta={**frame.meta, "names": frame.meta["names"][:12], "faces": np.arange(6).reshape(2, 3)})
    for compressed in (True, False):
        path = tmp_path / f"f{compressed}.npz"
        write_npz(frame, path, compressed=compressed)
        back = read_npz(path)
        assert_same_frame(frame, back)
        assert back.schema == frame.schema
        assert back.frame_id == "base" and back.stamp == 1.5
        assert np.array_equal(back.T_frame_sensor, frame.T_frame_sensor)
        assert np.array_equal(back.source_index, frame.source_index)
        assert back.dont_care.keys() == frame.dont_care.keys()
        assert np.array_equal(back.dont_care["label"], frame.dont_care["label"])
        assert np.array_equal(back.meta["faces"], frame.meta["faces"])
        assert back.meta["note"] == "x" and back.meta["encoding"] == ("compressed" if compressed else "uncompressed")


def test_npz_organized_shape(tmp_path, rng):
    frame = rich_frame(rng)
    write_npz(frame, tmp_path / "o.npz")
    assert read_npz(tmp_path / "o.npz").shape == (4, 6)


def test_bad_npz(tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(FormatError, match="junk.npz"):
        read_npz(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", points=np.zeros((3, 3)))
    with pytest.raises(FormatError, match="not an mks frame archive"):
        read_npz(tmp_path / "other.npz")
    (tmp_path / "empty.npz").write_bytes(b"")
    with pytest.raises(FormatError, match="empty"):
        read_npz(tmp_path / "empty.npz")


def test_table_reads_dont_care_and_names(tmp_path):
    """Oracle: a hand-written model reference table as in the MKS paper (`*` = don't care)."""
    path = tmp_path / "models.csv"
    path.write_text("name,radius,height,label\ncup,0.04,*,3\nbox,*,0.2,*\n\"plate, big\",0.12,0.02,7\n")
    frame = read_table(path)
    assert frame.meta["names"] == ["cup", "box", "plate, big"]
    assert frame.names == ["radius", "height", "label"]
    assert frame.dont_care["height"].tolist() == [True, False, False]
    assert frame.dont_care["radius"].tolist() == [False, True, False]
    assert np.isnan(frame["height"][0]) and frame["radius"][2] == 0.12
    # An integer column without '*' stays integer; with '*' it becomes float with NaN.
    assert frame["label"].dtype == np.float64 and np.isnan(frame["label"][1])
    tsv = tmp_path / "t.tsv"
    tsv.write_text("a\tb\n1\t2\n3\t4\n")
    t = read_table(tsv)
    assert t["a"].dtype == np.int64 and t["b"].tolist() == [2, 4]


def test_table_round_trip_is_exact(tmp_path, rng):
    """Oracle: the frame written; float32 values pass through 9-digit text unchanged."""
    frame = rich_frame(rng)
    for ext in ("csv", "tsv"):
        path = tmp_path / f"r.{ext}"
        write_table(frame, path)
        back = read_table(path)
        assert back.names == frame.names and back.shape == frame.shape
        assert back.meta["names"] == frame.meta["names"]
        assert np.array_equal(back.T_frame_sensor, frame.T_frame_sensor)
        assert back.schema["range"] == frame.schema["range"]
        for name in frame.names:
            if name in frame.dont_care:
                keep = ~frame.dont_care[name]
                assert np.array_equal(back[name][keep], frame[name][keep])
                assert np.array_equal(back.dont_care[name], frame.dont_care[name])
            else:
                assert back[name].dtype == frame[name].dtype
                assert np.array_equal(back[name], frame[name], equal_nan=True), name


def test_random_float32_bits_survive_text(tmp_path, rng):
    """Oracle: 200,000 random float32 bit patterns (all exponents, subnormals, NaN) compared bit for bit."""
    raw = rng.integers(0, 2**32, 200_000, dtype=np.uint64).astype(np.uint32).view(np.float32)
    raw = np.where(np.isnan(raw), np.float32(np.nan), raw)  # text keeps NaN, not its payload
    frame = Frame({"v": raw})
    write_table(frame, tmp_path / "bits.csv")
    back = read_table(tmp_path / "bits.csv")["v"]
    assert np.array_equal(back.view(np.uint32), raw.view(np.uint32))


@pytest.mark.parametrize("text,message,line", [
    ("a,b\n1,2\n3,x\n", r"column 2 \(b\): 'x' is not a number", 3),
    ("a,b\n1,2\n3\n", "row has 1 cells, the header has 2", 3),
    ("a,a\n1,2\n", "repeats column name", 1),
    ("a,,c\n1,2,3\n", "empty column name", 1),
    ("a,b\n1,\n", r"column 2 \(b\): an empty cell is not a number", 2),
    ("", "empty", None),
    ("# only a comment\n", "no header row", None),
])
def test_bad_tables(tmp_path, text, message, line):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(FormatError, match=message) as err:
        read_table(path)
    assert "bad.csv" in str(err.value)
    if line is not None:
        assert err.value.line == line


def test_zero_row_table(tmp_path):
    (tmp_path / "z.csv").write_text("x,y,z\n")
    frame = read_table(tmp_path / "z.csv")
    assert frame.n == 0 and frame.names == ["x", "y", "z"]


# --------------------------------------------------------------------------------------------- meshes
def test_read_mesh_every_format(shared_data):
    """Oracle: trimesh's own loader and the files' known face counts."""
    for name in ("meshes/teapot.stl", "meshes/box.STL", "meshes/fandisk.obj", "meshes/featuretype.ply",
                 "bunny/bun_zipper_res3.ply"):
        mesh = mks.io.read_mesh(shared_data / name)
        assert len(mesh.faces) > 0 and mesh.area > 0
    assert len(mks.io.read_mesh(shared_data / "bunny/bun_zipper_res3.ply").faces) == 3851


def test_read_mesh_off(tmp_path):
    path = tmp_path / "tet.off"
    path.write_text("OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n")
    mesh = mks.io.read_mesh(path)
    assert mesh.faces.shape == (4, 3)
    assert mesh.area == pytest.approx(1.5 + np.sqrt(3) / 2)


def test_read_mesh_bad_input(tmp_path, shared_data):
    (tmp_path / "e.obj").write_text("")
    with pytest.raises(FormatError, match="empty"):
        mks.io.read_mesh(tmp_path / "e.obj")
    with pytest.raises(FormatError, match="no triangles"):
        mks.io.read_mesh(shared_data / "bunny/bun000.ply")
    with pytest.raises(InputError, match="no such file"):
        mks.io.read_mesh(tmp_path / "none.stl")


def test_sample_mesh_is_area_weighted_with_face_normals():
    """Oracle: a box 1 x 1 x 4 — each face's share of samples equals its share of the area (binomial bounds),
    every point lies on the surface, and each normal is its face's outward normal."""
    import trimesh

    mesh = trimesh.creation.box(extents=(1.0, 1.0, 4.0))
    frame = mks.io.sample_mesh(mesh, 20_000, seed=3, with_face_index=True)
    assert frame.n == 20_000 and frame.has_normals and frame["x"].dtype == np.float32
    p, nrm = frame.xyz.astype(float), frame.normals.astype(float)
    assert np.allclose(np.abs(nrm).max(axis=1), 1.0)
    # The axis of the normal is the axis where the point is on the face: |p| = half extent there.
    axis = np.abs(nrm).argmax(axis=1)
    half = np.array([0.5, 0.5, 2.0])
    assert np.allclose(np.abs(p[np.arange(len(p)), axis]), half[axis], atol=1e-6)
    assert np.all(np.sign(p[np.arange(len(p)), axis]) == np.sign(nrm[np.arange(len(p)), axis]))
    # Area shares: the 4 long sides hold 16/18 of the area.
    share = np.mean(axis != 2)
    sigma = np.sqrt(16 / 18 * 2 / 18 / 20_000)
    assert abs(share - 16 / 18) < 5 * sigma
    same = mks.io.sample_mesh(mesh, 100, seed=3)
    assert np.array_equal(same.xyz, mks.io.sample_mesh(mesh, 100, seed=3).xyz)
    assert not np.array_equal(same.xyz, mks.io.sample_mesh(mesh, 100, seed=4).xyz)


def test_sample_mesh_bad_input():
    import trimesh

    with pytest.raises(InputError):
        mks.io.sample_mesh(trimesh.creation.box(), -1)
    with pytest.raises(InputError):
        mks.io.sample_mesh("not a mesh", 10)


# ------------------------------------------------------------------------------------------- dispatch
def test_dispatch_by_extension_and_errors(tmp_path, rng):
    frame = Frame.from_xyz(rng.normal(size=(5, 3)).astype(np.float32))
    for ext in mks.io.FORMATS:
        if mks.io.FORMATS[ext] in mks.io.READ_ONLY:
            continue
        out = mks.io.write(frame, tmp_path / f"f{ext.upper()}")
        assert mks.io.read(out).meta["format"] == ext[1:]
    with pytest.raises(InputError, match="unknown file extension '.obj'"):
        mks.io.write(frame, tmp_path / "f.obj")
    with pytest.raises(InputError, match="cannot be written with encoding 'binary'"):
        mks.io.write(frame, tmp_path / "g.csv", encoding="binary")
    with pytest.warns(UserWarning, match="cannot hold don't-care marks of field"):
        mks.io.write(Frame({"a": [1.0, 2.0]}, dont_care={"a": [True, False]}), tmp_path / "d.pcd")

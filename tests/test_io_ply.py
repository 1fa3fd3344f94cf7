"""PLY reading and writing (plyfile header and binary, numpy ascii bodies): real files and bad input."""
from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np
import pytest

import mks.io
from mks.errors import FormatError
from mks.frame import Frame
from mks.io.ply import read_ply, write_ply

from test_io_pcd import assert_same_frame


def declared_vertices(path: Path) -> int:
    """The vertex count of a PLY header, read independently of plyfile and mks."""
    with open(path, "rb") as fh:
        for raw in fh:
            parts = raw.split()
            if parts[:2] == [b"element", b"vertex"]:
                return int(parts[2])
            if parts[:1] == [b"end_header"]:
                break
    raise AssertionError(f"{path}: no vertex element")


def test_every_real_ply_reads_with_its_header_count_and_round_trips(shared_data, tmp_path):
    """Oracle: each header's vertex count; then the frame read, through every writer (bytes compared)."""
    files = sorted(shared_data.glob("*/*.ply"))
    assert len(files) >= 7
    for path in files:
        frame = mks.io.read(path)
        assert frame.n == declared_vertices(path), path.name
        assert frame.meta["format"] == "ply"
        for k, (fmt, enc) in enumerate([("ply", "binary"), ("ply", "ascii"), ("ply", "binary_big_endian"),
                                        ("pcd", "binary_compressed"), ("pcd", "ascii"), ("npz", None),
                                        ("csv", None)]):
            out = tmp_path / f"{path.stem}_{k}.{fmt}"
            with pytest.warns(UserWarning) if (fmt in ("pcd", "csv") and "faces" in frame.meta) else contextlib.nullcontext():
                mks.io.write(frame, out, encoding=enc)
            assert_same_frame(frame, mks.io.read(out))
            out.unlink()


def test_ply_values_match_plyfile(shared_data):
    """Oracle: plyfile's own full reader (slow in ascii, so only on a small file)."""
    from plyfile import PlyData

    path = shared_data / "bunny/bun_zipper_res3.ply"
    ref = PlyData.read(str(path))
    frame = read_ply(path)
    for name in ("x", "y", "z", "confidence", "intensity"):
        assert np.array_equal(frame[name], ref["vertex"][name])
    assert np.array_equal(frame.meta["faces"], np.vstack(ref["face"]["vertex_indices"]))


def test_property_mapping_normals_colour_and_faces(shared_data):
    """Oracle: the files' headers (nx ny nz; red green blue alpha; triangle faces)."""
    feat = read_ply(shared_data / "meshes/featuretype.ply")
    assert feat.has_normals and feat.meta["faces"].shape == (3476, 3)
    fuze = read_ply(shared_data / "meshes/fuze.ply")
    assert fuze.schema["rgb"].count == 3 and "alpha" in fuze and fuze.meta["encoding"] == "binary_little_endian"
    assert "face.texcoord" in fuze.meta["dropped"]
    scan = read_ply(shared_data / "bunny/bun000.ply")
    assert scan.meta["dropped"] == ["range_grid"]


def test_frame_metadata_survives_ply(tmp_path, rng):
    """Oracle: the frame written — pose, id, stamp, organized shape and a 33-bin field via the mks comment."""
    from mks.transform import from_quaternion

    T = from_quaternion([0.0, 0.0, np.sin(0.3), np.cos(0.3)], [1.0, 2.0, 3.0])
    pts = rng.normal(size=(3, 4, 3)).astype(np.float32)
    pts[0, 0] = np.nan
    frame = Frame.from_xyz(pts, fields={"fpfh": rng.random((12, 33)).astype(np.float32),
                                        "intensity": rng.random(12).astype(np.float32)},
                           T_frame_sensor=T, frame_id="lidar", stamp=3.5)
    for enc in ("ascii", "binary", "binary_big_endian"):
        out = tmp_path / f"m_{enc}.ply"
        write_ply(frame, out, encoding=enc)
        back = read_ply(out)
        assert back.shape == (3, 4) and back.frame_id == "lidar" and back.stamp == 3.5
        assert np.array_equal(back.T_frame_sensor, T)
        assert_same_frame(frame, back)


def test_zero_vertices_and_nan(tmp_path):
    """Oracle: the issue — an empty cloud is valid; NaN coordinates are kept and counted as non-finite."""
    empty = Frame({"x": np.zeros(0, np.float32), "y": np.zeros(0, np.float32), "z": np.zeros(0, np.float32)})
    for enc in ("ascii", "binary"):
        write_ply(empty, tmp_path / f"e_{enc}.ply", encoding=enc)
        assert read_ply(tmp_path / f"e_{enc}.ply").n == 0
    path = tmp_path / "nan.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                    "property float z\nend_header\n1 2 3\nnan inf 0\n")
    assert read_ply(path).finite_mask().tolist() == [True, False]


HEAD = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n"


@pytest.mark.parametrize("text,message,line", [
    (HEAD + "1 2 3\n4 5 6\n", "truncated", None),
    (HEAD + "1 2 3\n4 5\n7 8 9\n", "row 1 has 2 values, expected 3", 9),
    (HEAD + "1 2 3\n4 x 6\n7 8 9\n", "property 'y': 'x' is not a valid f4 value", 9),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float32x x\nend_header\n1\n", "not a valid PLY header",
     None),
    ("ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n3 0 1 2\n",
     "no vertex element", None),
    ("ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nend_header\n\x00\x00", "PLY", None),
    ("not a ply file\n", "not a valid PLY header", None),
    # Found by hypothesis: an element without properties made numpy's memory map divide by zero (SIGFPE).
    ("ply\nformat binary_little_endian 1.0\nelement vertex 2\nend_header\n", "have no properties", None),
])
def test_bad_ply(tmp_path, text, message, line):
    path = tmp_path / "bad.ply"
    path.write_bytes(text.encode("latin-1"))
    with pytest.raises(FormatError, match=message) as err:
        read_ply(path)
    assert "bad.ply" in str(err.value)
    if line is not None:
        assert err.value.line == line


def test_empty_ply_file(tmp_path):
    (tmp_path / "e.ply").write_bytes(b"")
    with pytest.raises(FormatError, match="empty"):
        mks.io.read(tmp_path / "e.ply")


def test_face_index_out_of_range(tmp_path):
    path = tmp_path / "f.ply"
    path.write_text(HEAD.replace("end_header", "element face 1\nproperty list uchar int vertex_indices\nend_header")
                    + "0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
    with pytest.raises(FormatError, match="out of range"):
        read_ply(path)

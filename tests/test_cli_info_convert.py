"""``mks info`` and ``mks convert``: JSON keys, text output, conversions and every error case, in-process."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import mks.io
from mks.cli import main
from mks.data import sample_path
from mks.frame import Frame

from test_io_pcd import assert_same_frame, header_of


def run(capsys, *argv):
    status = main(list(argv))
    out, err = capsys.readouterr()
    return status, out, err


def test_info_json_single_file(capsys, shared_data):
    """Oracle: the file header (POINTS, WIDTH, HEIGHT, FIELDS) and numpy's count of finite rows."""
    path = shared_data / "mosd/learn0.pcd"
    status, out, _ = run(capsys, "info", "--json", str(path))
    assert status == 0
    d = json.loads(out)
    h = header_of(path)
    frame = mks.io.read(path)
    assert d["points"] == h.points and d["organized"] == [h.height, h.width]
    assert d["finite"] == int(np.isfinite(frame.xyz).all(axis=1).sum())
    assert d["encoding"] == "binary_compressed" and d["format"] == "pcd"
    assert [f["name"] for f in d["fields"]] == ["label", "x", "y", "z", "rgb", "alpha"]
    assert {"name": "x", "dtype": "float32", "count": 1, "unit": "m"} in d["fields"]
    xyz = frame.xyz[frame.finite_mask()]
    assert np.allclose(d["bbox"]["min"], xyz.min(axis=0)) and np.allclose(d["bbox"]["max"], xyz.max(axis=0))


def test_info_json_several_files_is_a_list(capsys, shared_data):
    files = [shared_data / "pcl/bun0.pcd", shared_data / "bunny/bun_zipper_res3.ply"]
    status, out, _ = run(capsys, "info", "--json", *map(str, files))
    d = json.loads(out)
    assert status == 0 and isinstance(d, list) and [x["points"] for x in d] == [397, 1889]
    assert d[0]["organized"] is None and d[1]["encoding"] == "ascii" and d[1]["faces"] == 3851


def test_info_text(capsys, shared_data):
    status, out, _ = run(capsys, "info", str(shared_data / "pcl/table_scene_mug_stereo_textured.pcd"))
    assert status == 0
    assert "PCD (binary_compressed), 307200 points" in out and "organized 480 x 640" in out
    assert "rgb" in out and "bounding box" in out


def test_info_counts_nan_and_inf_and_empty(capsys, tmp_path):
    """Oracle: hand-made frames — 2 of 4 rows non-finite; an empty frame is valid."""
    pts = np.array([[0, 0, 0], [np.nan, 0, 0], [np.inf, 1, 1], [1, 1, 1]], np.float32)
    mks.io.write(Frame.from_xyz(pts), tmp_path / "n.pcd")
    mks.io.write(Frame.from_xyz(np.zeros((0, 3), np.float32)), tmp_path / "e.ply")
    status, out, _ = run(capsys, "info", "--json", str(tmp_path / "n.pcd"), str(tmp_path / "e.ply"))
    d = json.loads(out)
    assert status == 0 and d[0]["points"] == 4 and d[0]["finite"] == 2
    assert d[1]["points"] == 0 and d[1]["finite"] == 0 and d[1]["bbox"] is None


@pytest.mark.parametrize("content,message", [
    (b"", "empty"),
    (b"VERSION 0.7\nFIELDS x\nSIZE 4\nTYPE F\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary\n\x00\x00", "truncated"),
    (b"VERSION 0.7\nFIELDS x\nSIZE 4\nTYPE F\nWIDTH 2\nHEIGHT 2\nPOINTS 2\nDATA ascii\n1\n2\n", "WIDTH x HEIGHT"),
    (b"VERSION 0.7\nFIELDS x\nSIZE 4\nTYPE F\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA lz4\n", "unknown DATA encoding"),
    (b"VERSION 0.7\nFIELDS x\nSIZE 4\nTYPE F\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\nabc\n", "not a number"),
])
def test_info_bad_files_exit_2_with_one_line(capsys, tmp_path, content, message):
    path = tmp_path / "bad.pcd"
    path.write_bytes(content)
    status, out, err = run(capsys, "info", str(path))
    assert status == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("mks: error: ") and "bad.pcd" in err and message in err
    assert "Traceback" not in err


def test_info_missing_path_and_directory(capsys, tmp_path):
    status, _, err = run(capsys, "info", str(tmp_path / "none.pcd"))
    assert status == 2 and "none.pcd: no such file" in err
    status, _, err = run(capsys, "info", str(tmp_path))
    assert status == 2 and "is a directory" in err


def test_convert_every_pair_is_lossless_and_keeps_nan_and_shape(capsys, tmp_path):
    """Oracle: the bundled organized sample frame (NaN no-returns, colour, labels, pose) read directly."""
    src = sample_path()
    ref = mks.io.read(src)
    assert ref.shape is not None and not ref.finite_mask().all()
    prev = src
    for k, (ext, enc) in enumerate([("ply", "ascii"), ("npz", None), ("csv", None), ("pcd", "ascii"),
                                    ("tsv", None), ("ply", "binary"), ("pcd", "binary")]):
        out = tmp_path / f"s{k}.{ext}"
        argv = ["convert", str(prev), str(out)] + (["--encoding", enc] if enc else [])
        status, stdout, err = run(capsys, *argv)
        assert status == 0, err
        assert err == ""  # nothing dropped between these formats
        back = mks.io.read(out)
        assert_same_frame(ref, back)
        assert back.frame_id == ref.frame_id and np.allclose(back.T_frame_sensor, ref.T_frame_sensor, atol=1e-12)
        prev = out


def test_convert_never_overwrites_without_force(capsys, tmp_path):
    out = tmp_path / "o.pcd"
    out.write_bytes(b"precious")
    status, _, err = run(capsys, "convert", str(sample_path()), str(out))
    assert status == 2 and "already exists" in err and "--force" in err
    assert out.read_bytes() == b"precious"
    status, _, _ = run(capsys, "convert", str(sample_path()), str(out), "--force", "--encoding", "binary")
    assert status == 0 and header_of(out).encoding == "binary"


def test_convert_warns_naming_what_is_dropped(capsys, shared_data, tmp_path):
    """Oracle: fuze.ply's header (faces with texture coordinates and colours); PCD cannot hold faces."""
    status, _, err = run(capsys, "convert", str(shared_data / "meshes/fuze.ply"), str(tmp_path / "f.pcd"))
    assert status == 0
    assert "mks: warning:" in err and "face.texcoord" in err and "cannot hold faces" in err
    tab = tmp_path / "t.csv"
    tab.write_text("name,a\nfoo,*\nbar,2\n")
    status, _, err = run(capsys, "convert", str(tab), str(tmp_path / "t.ply"))
    assert status == 0 and "don't-care marks of field(s) a" in err and "row names" in err


def test_convert_errors(capsys, tmp_path):
    status, _, err = run(capsys, "convert", str(sample_path()), str(tmp_path / "no" / "x.ply"))
    assert status == 2 and "output folder" in err and "does not exist" in err
    status, _, err = run(capsys, "convert", str(sample_path()), str(tmp_path / "x.ply"), "--encoding",
                         "binary_compressed")
    assert status == 2 and "PLY takes one of" in err
    status, _, err = run(capsys, "convert", str(tmp_path / "missing.pcd"), str(tmp_path / "x.ply"))
    assert status == 2 and "no such file" in err
    status, _, err = run(capsys, "convert", str(sample_path()), str(tmp_path / "x.obj"))
    assert status == 2 and "unknown file extension" in err


def test_help_everywhere(capsys):
    for argv in (["info", "--help"], ["convert", "--help"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 0
        assert "usage: mks" in capsys.readouterr().out


def test_bundled_sample_matches_its_generator():
    """Oracle: regenerating the sample with its own code gives the bundled file's values (float32 rounding)."""
    from mks.data.make_sample import make_tabletop

    ref, fresh = mks.io.read(sample_path()), make_tabletop()
    assert ref.shape == fresh.shape == (96, 128)
    assert np.array_equal(ref["label"], fresh["label"]) and np.array_equal(ref["rgb"], fresh["rgb"])
    assert np.allclose(ref.xyz, fresh.xyz, equal_nan=True, atol=1e-6)
    assert set(np.unique(ref["label"])) == {0, 1, 2, 3}
    assert sample_path().stat().st_size < 200_000


def test_cli_smoke_subprocess():
    """One real process: the installed entry point prints JSON and exits 0."""
    res = subprocess.run([sys.executable, "-m", "mks", "info", "--json", str(sample_path())],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["organized"] == [96, 128]


def test_output_cut_short_by_its_reader_is_not_an_error(shared_data):
    """`mks spg ... --json | head`: a closed pipe ends the command quietly (oracle: exit status and stderr)."""
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "mks", "spg", str(shared_data / "pcl" / "milk.pcd"),
                             "--neighbors", "12", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout.read(100)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 0, err
    assert "error" not in err and "Traceback" not in err

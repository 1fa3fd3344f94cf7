"""Batch runs of the file commands, per-file reports of ``mks info``, negative number lists and summary lines."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import mks.io
from mks.cli import main

DATA = Path(__file__).parent / "data" / "pcl"
SMALL = [DATA / "bun0.pcd", DATA / "bun4.pcd"]


@pytest.fixture
def folder(tmp_path):
    d = tmp_path / "in"
    d.mkdir()
    for p in SMALL:
        shutil.copyfile(p, d / p.name)
    (d / "notes.txt").write_text("not a cloud\n")
    return d


def test_normals_over_an_input_dir(folder, tmp_path, capsys):
    assert main(["normals", "--input-dir", str(folder), "--out-dir", str(tmp_path / "out"), "--k", "8"]) == 0
    out = capsys.readouterr().out
    assert "2 of 2 file(s) written" in out
    for p in SMALL:
        got = mks.io.read(tmp_path / "out" / p.name)
        assert got.has_normals and got.n == mks.io.read(p).n


def test_single_file_run_gives_the_same_result_as_the_batch(folder, tmp_path):
    assert main(["filter", str(SMALL[0]), str(tmp_path / "one.pcd"), "--voxel", "0.01"]) == 0
    assert main(["filter", *map(str, SMALL), "--out-dir", str(tmp_path / "many"), "--voxel", "0.01"]) == 0
    np.testing.assert_array_equal(mks.io.read(tmp_path / "one.pcd").xyz,
                                  mks.io.read(tmp_path / "many" / SMALL[0].name).xyz)


def test_convert_batch_needs_to_and_keeps_names(tmp_path):
    assert main(["convert", *map(str, SMALL), "--out-dir", str(tmp_path), "--to", "ply"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bun0.ply", "bun4.ply"]


def test_batch_does_not_replace_outputs_without_force(folder, tmp_path, capsys):
    args = ["ground", "--input-dir", str(folder), "--out-dir", str(tmp_path / "g"), "--cell", "0.01",
            "--window", "0.05"]
    assert main(args) == 0
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("mks: error:") == 2 and "exists" in err
    assert main([*args, "--force"]) == 0


@pytest.mark.parametrize("argv, match", [
    (["normals", "a.pcd"], "give IN OUT"),
    (["normals", "--input-dir", "x", "a.pcd", "b.pcd"], "--input-dir needs --out-dir"),
    (["segment", "a.pcd", "b.pcd", "--out-dir", "o", "--json", "s.json"], "cannot be used with several inputs"),
])
def test_batch_usage_errors(argv, match, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert match in capsys.readouterr().err


def test_output_that_would_replace_its_input_is_refused(folder, capsys):
    assert main(["normals", str(folder / "bun0.pcd"), "--out-dir", str(folder), "--force"]) == 2
    assert "would replace the input" in capsys.readouterr().err


def test_info_reports_the_good_file_before_the_error(tmp_path, capsys):
    assert main(["info", str(SMALL[1]), str(tmp_path / "missing.pcd")]) == 2
    captured = capsys.readouterr()
    assert "bun4.pcd: PCD (ascii), 361 points" in captured.out
    assert "missing.pcd" in captured.err and captured.err.count("\n") == 1


def test_info_input_dir_json(folder, capsys):
    assert main(["info", "--json", "--input-dir", str(folder)]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [Path(r["file"]).name for r in rows] == ["bun0.pcd", "bun4.pcd"]


def test_crop_with_a_negative_first_number_parses(tmp_path, capsys):
    out = tmp_path / "roi.pcd"
    assert main(["filter", str(SMALL[0]), str(out), "--crop", "-0.05,-1e-1,-.5,0.05,0.5,0.5"]) == 0
    pts = mks.io.read(out).xyz
    src = mks.io.read(SMALL[0]).xyz
    inside = (src[:, 0] >= -0.05) & (src[:, 0] <= 0.05) & (src[:, 1] >= -0.1)
    assert len(pts) == int(inside.sum()) > 0
    assert f"{out}: {len(pts)} of 397 points kept (crop)" in capsys.readouterr().out


def test_normals_prints_a_summary_line(tmp_path, capsys):
    out = tmp_path / "n.pcd"
    assert main(["normals", str(SMALL[0]), str(out), "--k", "8"]) == 0
    assert capsys.readouterr().out.strip() == f"{out}: 397 points, 397 with a normal (knn)"

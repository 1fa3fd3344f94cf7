"""``mks spg`` and ``mks match``, in process (one subprocess smoke test). Oracles: the paper's Tables I-II and
the library functions' own (separately tested) results."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import scipy.sparse as sp

from mks.cli import main

TABLE_I_CSV = """x,y,radius
*,*,2
256,86,0
371,137,0
269,171,0
397,223,1
320,224,2
128,240,3
230,257,5
358,309,0.5
333,343,0.5
256,429,0.5
384,429,4
"""
# Table II; Table I's objects 10 and 11 corrected as in tests/test_spatial_paper.py.
TABLE_II = [[5], [2, 3], [1, 3], [1, 2], [], [0], [], [], [9, 10], [8, 10], [8, 9], []]


@pytest.fixture
def table_i(tmp_path):
    p = tmp_path / "circles.csv"
    p.write_text(TABLE_I_CSV)
    return p


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_spg_json_reproduces_table_ii(capsys, table_i):
    code, out, _ = _run(capsys, "spg", table_i, "--neighbors", 12, "--threshold", 0.1, "--json")
    assert code == 0
    assert json.loads(out) == {"fields": ["radius"], "neighbors": TABLE_II}


def test_spg_out_npz_and_overwrite(capsys, table_i, tmp_path):
    out = tmp_path / "g.npz"
    assert _run(capsys, "spg", table_i, "--neighbors", 12, "--threshold", 0.1, "--out", out)[0] == 0
    G = sp.load_npz(out)
    assert [G.indices[G.indptr[i]:G.indptr[i + 1]].tolist() for i in range(12)] == TABLE_II
    assert np.all(G.data == 0.0)  # every Table II edge joins equal radii: explicit zeros survive the file
    code, _, err = _run(capsys, "spg", table_i, "--neighbors", 12, "--out", out)
    assert code == 2 and "already exists" in err and "--force" in err
    assert _run(capsys, "spg", table_i, "--neighbors", 12, "--out", out, "--force")[0] == 0
    assert sp.load_npz(out).nnz == 12 * 11  # T = inf, m = 12 >= 11 others: complete graph


def test_spg_npy_fields_and_scale(capsys, tmp_path):
    p = tmp_path / "a.npy"
    np.save(p, np.array([[0.0, 0.0], [1.0, 10.0], [2.0, 0.0]]))
    code, out, _ = _run(capsys, "spg", p, "--neighbors", 1, "--json")
    # Row 1 has rows 0 and 2 tied as nearest, so both edges exist; 0 and 2 are each other's nearest.
    assert json.loads(out) == {"fields": ["f0", "f1"], "neighbors": [[1, 2], [0, 2], [0, 1]]}
    code, out, _ = _run(capsys, "spg", p, "--neighbors", 1, "--scale", "f1=100", "--json")
    assert json.loads(out)["neighbors"] == [[1], [0, 2], [1]]  # f1 shrunk: 1 is now nearest to both
    code, out, _ = _run(capsys, "spg", p, "--neighbors", 1, "--fields", "f1", "--json")
    assert json.loads(out) == {"fields": ["f1"], "neighbors": [[1, 2], [0, 2], [0, 1]]}


def test_spg_point_cloud_defaults_to_xyz(capsys, tmp_path):
    from mks.frame import Frame
    from mks.io import write

    pts = np.array([[0, 0, 0], [0.1, 0, 0], [5, 5, 5], [5.1, 5, 5]], dtype=np.float32)
    p = tmp_path / "c.pcd"
    write(Frame.from_xyz(pts, fields={"intensity": np.array([1, 2, 3, 4], np.float32)}), p)
    code, out, _ = _run(capsys, "spg", p, "--neighbors", 1, "--json")
    assert json.loads(out) == {"fields": ["x", "y", "z"], "neighbors": [[1], [0], [3], [2]]}
    code, out, _ = _run(capsys, "spg", p, "--neighbors", 1)
    assert code == 0 and "4 nodes, 2 edges, 2 connected components" in out


def test_spg_empty_table_is_empty_graph(capsys, tmp_path):
    p = tmp_path / "e.csv"
    p.write_text("a,b\n")
    code, out, _ = _run(capsys, "spg", p, "--neighbors", 3, "--json")
    assert code == 0 and json.loads(out) == {"fields": ["a", "b"], "neighbors": []}


def test_spg_nan_row_warns_and_is_isolated(capsys, tmp_path):
    p = tmp_path / "n.csv"
    p.write_text("a\n0\nnan\n1\n")
    code, out, err = _run(capsys, "spg", p, "--neighbors", 1, "--json")
    assert code == 0 and json.loads(out)["neighbors"] == [[2], [], [0]]
    assert "warning" in err and "1 row(s)" in err


@pytest.mark.parametrize("args, message", [
    (["--neighbors", "12", "--fields", "radius,size"], "unknown key field"),
    (["--neighbors", "12", "--fields", "x,radius"], "don't-care"),
    (["--neighbors", "0"], "neighbors"),
    (["--neighbors", "-2"], "neighbors"),
    (["--neighbors", "two"], "neighbors"),
    (["--neighbors", "3", "--threshold", "-1"], "threshold"),
    (["--neighbors", "3", "--threshold", "abc"], "threshold"),
    (["--neighbors", "3", "--scale", "radius=0"], "scale"),
    (["--neighbors", "3", "--scale", "radius"], "--scale"),
])
def test_spg_bad_options(capsys, table_i, args, message):
    code, out, err = _run(capsys, "spg", table_i, *args)
    assert code == 2 and err.startswith("mks: error:") and message in err and "Traceback" not in err


def test_spg_non_numeric_cell_names_file_and_line(capsys, tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("a,b\n1,2\n3,oops\n")
    code, _, err = _run(capsys, "spg", p, "--neighbors", 1)
    assert code == 2 and "bad.csv:3" in err and "oops" in err


def test_spg_missing_file(capsys, tmp_path):
    code, _, err = _run(capsys, "spg", tmp_path / "nope.npy", "--neighbors", 1)
    assert code == 2 and "nope.npy" in err


MODELS_CSV = """name,x,y,radius,tolerance
circle2,*,*,2,0.1
small,*,*,0.5,0.6
here,256,86,*,20
"""


def test_match_json(capsys, table_i, tmp_path):
    models = tmp_path / "models.csv"
    models.write_text(MODELS_CSV)
    data = tmp_path / "data.csv"
    data.write_text("\n".join(TABLE_I_CSV.splitlines()[:1] + TABLE_I_CSV.splitlines()[2:]) + "\n")
    for method in ("tree", "spg"):
        code, out, _ = _run(capsys, "match", models, data, "--json", "--method", method)
        assert code == 0
        got = json.loads(out)
        assert [m["name"] for m in got["models"]] == ["circle2", "small", "here"]
        assert got["models"][0]["matches"] == [{"row": 4, "dissimilarity": 0.0}]
        assert [m["row"] for m in got["models"][1]["matches"]] == [0, 1, 2, 3, 7, 8, 9]
        assert got["models"][2]["matches"] == [{"row": 0, "dissimilarity": 0.0}]
        assert got["rows"][0] == {"row": 0, "model": "here", "dissimilarity": 0.0}  # ties: first model wins
        assert got["rows"][5] == {"row": 5, "model": None, "dissimilarity": None}
    code, out, _ = _run(capsys, "match", models, data)
    assert code == 0 and out.startswith("circle2: 1 match(es): 4 (0)")


def test_match_errors(capsys, table_i, tmp_path):
    models = tmp_path / "models.csv"
    models.write_text(MODELS_CSV)
    code, _, err = _run(capsys, "match", models, table_i)  # the data's row 0 holds '*' in x
    assert code == 2 and "only model rows" in err
    no_tol = tmp_path / "m2.csv"
    no_tol.write_text("x,radius\n*,2\n")
    code, _, err = _run(capsys, "match", no_tol, table_i)
    assert code == 2 and "tolerance" in err
    unknown = tmp_path / "m3.csv"
    unknown.write_text("depth,tolerance\n3,1\n")
    data = tmp_path / "d.csv"
    data.write_text("x,radius\n1,2\n")
    code, _, err = _run(capsys, "match", unknown, data)
    assert code == 2 and "depth" in err


def test_spg_subprocess_smoke(table_i):
    proc = subprocess.run([sys.executable, "-m", "mks", "spg", str(table_i), "--neighbors", "12",
                           "--threshold", "0.1", "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["neighbors"] == TABLE_II

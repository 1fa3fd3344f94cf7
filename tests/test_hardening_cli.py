"""Regression tests of the command-line findings of the fuzz audit: one line and exit 2 for every bad input,
no output written before every output path is checked, no partial output after a failed write, no hang on a
FIFO, no leftover ``.part`` files.

Oracles: the CLI contract (exit status, one ``mks: error:`` line naming the file), the files present in the
output folder afterwards, and a real EFBIG failure under RLIMIT_FSIZE in a subprocess.
"""
from __future__ import annotations

import os
import resource
import subprocess
import sys

import numpy as np
import pytest

import _hostile as H
import mks.io
import mks.io.atomic as atomic
from mks.cli import main
from mks.frame import Frame


@pytest.fixture
def cloud(tmp_path):
    rng = np.random.default_rng(0)
    xyz = np.r_[rng.normal(0, 0.01, (60, 3)), rng.normal(1, 0.01, (60, 3))].astype(np.float32)
    p = tmp_path / "in.pcd"
    mks.io.write(Frame.from_xyz(xyz), p)
    return p


def _one_line(capsys, *names) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("mks: error: "), err
    for n in names:
        assert n in err[0], (n, err[0])
    return err[0]


def _listing(folder):
    return sorted(p.name for p in folder.iterdir())


# ------------------------------------------------------------------------------- outputs checked first
@pytest.mark.parametrize("kind", ["exists", "directory", "no folder"])
def test_filter_json_bad_writes_no_output(tmp_path, cloud, capsys, kind):
    out = tmp_path / "out.pcd"
    j = {"exists": tmp_path / "j.json", "directory": tmp_path / "jdir", "no folder": tmp_path / "nope" / "j.json"}[kind]
    if kind == "exists":
        j.write_text("{}")
    elif kind == "directory":
        j.mkdir()
    assert main(["filter", str(cloud), str(out), "--voxel", "0.1", "--json", str(j)]) == 2
    _one_line(capsys, str(j))
    assert not out.exists()


def test_two_outputs_naming_one_file_refused(tmp_path, cloud, capsys):
    out = tmp_path / "o.pcd"
    assert main(["filter", str(cloud), str(out), "--voxel", "0.1", "--json", str(out)]) == 2
    _one_line(capsys, "o.pcd")
    assert not out.exists()


# ------------------------------------------------------------------------------------- atomic writers
def _failing_fsync(fd):
    raise OSError(27, "File too large")


@pytest.mark.parametrize("argv, outputs", [
    (["spg", "{in}", "-m", "4", "--out", "{d}/g.npz"], ["g.npz"]),
    (["segment", "{in}", "{d}/s.pcd", "--method", "euclidean", "--tolerance", "0.1", "--json", "{d}/s.json"],
     ["s.pcd", "s.json"]),
    (["filter", "{in}", "{d}/f.pcd", "--voxel", "0.1", "--json", "{d}/f.json"], ["f.pcd", "f.json"]),
    (["convert", "{in}", "{d}/c.ply"], ["c.ply"]),
    (["train", "{model}", "--out", "{d}/m.ppf.npz"], ["m.ppf.npz"]),
    (["sensors", "--example", "paper-circles", "--dot", "{d}/k.dot"], ["k.dot"]),
])
def test_failed_write_leaves_no_partial_file_and_names_the_output(tmp_path, cloud, capsys, monkeypatch, argv,
                                                                  outputs):
    d = tmp_path / "outs"
    d.mkdir()
    model = tmp_path / "box.obj"
    model.write_text("v 0 0 0\nv 0.1 0 0\nv 0.1 0.1 0\nv 0 0.1 0\nv 0 0 0.1\nv 0.1 0 0.1\nv 0.1 0.1 0.1\n"
                     "v 0 0.1 0.1\nf 1 3 2\nf 1 4 3\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\nf 2 3 7\nf 2 7 6\n"
                     "f 3 4 8\nf 3 8 7\nf 4 1 5\nf 4 5 8\n")
    monkeypatch.setattr(atomic.os, "fsync", _failing_fsync)
    args = [a.format(**{"in": cloud, "d": d, "model": model}) for a in argv]
    assert main(args) == 2
    line = _one_line(capsys, "File too large")
    assert any(o in line for o in outputs), line
    assert _listing(d) == []  # neither the output nor its temporary file


def test_real_efbig_under_rlimit_fsize(tmp_path):
    """A real 'File too large' (RLIMIT_FSIZE) in a subprocess: one line naming the output, no partial file."""
    frame = Frame.from_xyz(np.random.default_rng(0).normal(size=(20000, 3)).astype(np.float32))
    src = tmp_path / "big.npz"
    mks.io.write(frame, src)
    out = tmp_path / "o" / "big.pcd"
    out.parent.mkdir()

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (50_000, 50_000))

    env = dict(os.environ, PYTHONPATH=str(H.ROOT / "src"))
    proc = subprocess.run([sys.executable, "-m", "mks", "convert", str(src), str(out), "--encoding", "ascii"],
                          capture_output=True, text=True, timeout=120, preexec_fn=limit, env=env)
    H.one_line_error(proc, str(out))
    assert _listing(out.parent) == []


def test_stale_part_files_cleaned_at_the_next_run(tmp_path, cloud):
    dead = tmp_path / ".o.pcd.999999999.x1y2.part"
    dead.write_bytes(b"partial")
    alive = tmp_path / f".o.pcd.{os.getppid()}.a1b2.part"  # a writer that is still running
    alive.write_bytes(b"partial")
    other = tmp_path / ".p.pcd.999999999.zz.part"  # another output's: not ours to judge
    other.write_bytes(b"partial")
    assert main(["convert", str(cloud), str(tmp_path / "o.pcd")]) == 0
    assert not dead.exists() and alive.exists() and other.exists()


def test_atomic_writer_keeps_old_file_on_error(tmp_path):
    p = tmp_path / "keep.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic.atomic_writer(p, force=True, text=True) as fh:
            fh.write("new, half")
            raise RuntimeError("boom")
    assert p.read_text() == "old" and _listing(tmp_path) == ["keep.txt"]
    atomic.write_text(p, "new", force=True)
    assert p.read_text() == "new"
    assert oct(p.stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def _umask():
    m = os.umask(0)
    os.umask(m)
    return m


# --------------------------------------------------------------------------------------- regular files
def test_fifo_input_from_the_cli_and_a_spec(tmp_path, capsys):
    fifo = tmp_path / "a.pcd"
    os.mkfifo(fifo)
    assert main(["info", str(fifo)]) == 2
    _one_line(capsys, "a.pcd", "FIFO")
    spec = tmp_path / "s.toml"
    spec.write_text('[spec]\nname = "t"\n[physical.laser]\ndriver = "file"\nparams = { path = "a.pcd" }\n'
                    'output = ["x", "y", "z"]\n')
    assert main(["acquire", str(spec), "laser", "--out", str(tmp_path / "o.pcd")]) == 2
    _one_line(capsys, "a.pcd", "FIFO")


def test_fifo_never_blocks_in_a_capped_subprocess(tmp_path):
    # The PCD reader blocked forever opening a FIFO (no writer ever comes); PLY and NPZ must not either.
    for name in ("f.pcd", "f.ply", "f.npz"):
        fifo = tmp_path / name
        os.mkfifo(fifo)
        H.one_line_error(H.run_cli(["info", str(fifo)], timeout=60), name, "FIFO")


# --------------------------------------------------------------------------- memory and recursion errors
@pytest.mark.parametrize("exc, word", [(MemoryError, "out of memory"), (RecursionError, "nested too deeply")])
def test_memory_and_recursion_errors_exit_2_naming_the_file(cloud, capsys, monkeypatch, exc, word):
    real = mks.io.read

    def boom(path, **kw):
        mks.io.check_input_path(path)
        raise exc()

    monkeypatch.setattr(mks.io, "read", boom)
    assert main(["info", str(cloud)]) == 2
    _one_line(capsys, str(cloud), word)
    monkeypatch.setattr(mks.io, "read", real)


# ------------------------------------------------------------------------------ the file at fault named
def test_detect_names_the_file_at_fault(tmp_path, cloud, capsys):
    junk = tmp_path / "junk.obj"
    junk.write_text("v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n")
    assert main(["detect", "--model", str(junk), "--scene", str(cloud)]) == 2
    _one_line(capsys, "junk.obj")
    few = tmp_path / "few.pcd"
    mks.io.write(Frame.from_xyz(np.zeros((2, 3), np.float32)), few)
    model = H.ppf_model_file(tmp_path / "m.npz")
    assert main(["detect", "--model", str(model), "--scene", str(few)]) == 2
    line = _one_line(capsys, "few.pcd")
    assert "m.npz" not in line


def test_ground_far_outlier_and_one_cell_from_the_cli(tmp_path, capsys):
    rng = np.random.default_rng(0)
    xyz = np.c_[rng.uniform(0, 50, (3000, 2)), rng.normal(0, 0.05, 3000)]
    far = np.r_[xyz, [[10_000.0, 10_000.0, 0.0]]].astype(np.float32)
    src = tmp_path / "far.pcd"
    mks.io.write(Frame.from_xyz(far), src)
    out = tmp_path / "g.pcd"
    assert main(["ground", str(src), str(out), "--cell", "0.5"]) == 0
    assert "from the bulk of the cloud" in capsys.readouterr().err
    g = mks.io.read(out)["ground"]
    assert g[-1] == 0 and g[:-1].mean() > 0.95
    one = tmp_path / "one.pcd"
    mks.io.write(Frame.from_xyz(rng.uniform(0, 0.2, (50, 3)).astype(np.float32)), one)
    assert main(["ground", str(one), str(tmp_path / "g1.pcd")]) == 0
    huge = tmp_path / "huge.pcd"
    mks.io.write(Frame.from_xyz(np.array([[0, 0, 0], [1e30, 1e30, 0], [5e29, 1, 0], [1, 5e29, 0]], np.float32)),
                 huge)
    assert main(["ground", str(huge), str(tmp_path / "g2.pcd"), "--cell", "0.05"]) == 0
    assert "from the bulk of the cloud" in capsys.readouterr().err


def test_simulate_sidecar_failure_leaves_no_partial_sidecar(tmp_path, capsys, monkeypatch):
    real = atomic.os.fsync

    def second_fails(fd):  # the sidecar's temporary file fails, the frame's does not
        if ".f.json." in os.readlink(f"/proc/self/fd/{fd}"):
            raise OSError(27, "File too large")
        real(fd)

    monkeypatch.setattr(atomic.os, "fsync", second_fails)
    out = tmp_path / "f.npz"
    assert main(["simulate", "--example", "tabletop", "--sensor", "rgbd", "--set", "width=32,height=24",
                 "--out", str(out)]) == 2
    _one_line(capsys, "f.json", "File too large")
    assert not (tmp_path / "f.json").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".part")]


def test_data_errors_name_the_input(tmp_path, capsys):
    # An algorithm's "too few points" says nothing of files; the command line names the input it read.
    two = tmp_path / "two.pcd"
    mks.io.write(Frame.from_xyz(np.zeros((2, 3), np.float32)), two)
    assert main(["segment", str(two), str(tmp_path / "s.pcd"), "--method", "planes"]) == 2
    _one_line(capsys, "two.pcd")
    # A settings error is not blamed on the file.
    assert main(["ground", str(two), str(tmp_path / "g.pcd"), "--cell", "0"]) == 2
    assert "two.pcd" not in _one_line(capsys, "cell")

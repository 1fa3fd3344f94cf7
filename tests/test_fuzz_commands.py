"""Fuzzing the commands after reading: normals, segment, ground, spg, detect, classify, simulate and run, on
hostile clouds (coincident points, NaN and inf rows, huge and tiny coordinates, collinear and planar sets,
empty and one-point clouds) and hostile settings.

Contract (see tests/_fuzz.py): exit 0 or 2 with one ``mks: error:`` line (CLI), or a result or one-line
MksError (library), within a 2 GB address-space cap; never a traceback.
"""
from __future__ import annotations

import contextlib
import io

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

import _fuzz as F
import _hostile as H
import mks.io
from mks.cli import main
from mks.frame import Frame


@st.composite
def clouds(draw, max_n=300):
    n = draw(st.integers(0, max_n))
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    kind = draw(st.sampled_from(["normal", "same", "few", "line", "plane", "grid"]))
    scale = draw(st.sampled_from([1e-6, 1e-2, 1.0, 100.0, 1e8]))
    if kind == "normal":
        pts = rng.normal(size=(n, 3))
    elif kind == "same":
        pts = np.zeros((n, 3)) + rng.normal(size=3)
    elif kind == "few":
        pts = rng.normal(size=(max(draw(st.integers(1, 4)), 1), 3))[rng.integers(0, 4, n) % 1]
    elif kind == "line":
        pts = np.outer(rng.uniform(size=n), rng.normal(size=3))
    elif kind == "plane":
        pts = np.c_[rng.uniform(size=(n, 2)), np.zeros(n)]
    else:
        pts = (rng.integers(0, 5, (n, 3)) * 0.1).astype(float)
    pts = pts * scale
    if n and draw(st.booleans()):
        bad = rng.integers(0, n, draw(st.integers(1, 3)))
        pts[bad] = draw(st.sampled_from([np.nan, np.inf, 1e30, -1e30]))
    return pts.astype(np.float32 if draw(st.booleans()) else np.float64)


def _cli(argv):
    if F.stopped():  # a long run past its deadline
        return 0
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        with F.memory_cap():
            status = main(argv)
    lines = [ln for ln in err.getvalue().splitlines() if not ln.startswith("mks: warning:")]
    assert status in (0, 2), (status, err.getvalue()[-2000:])
    if status == 2:
        assert len(lines) == 1 and lines[0].startswith("mks: error: "), err.getvalue()[-2000:]
    return status


def _write(pts, name="in.npz"):
    p = F.DIR / name
    if F.stopped():
        return p
    mks.io.write(Frame.from_xyz(np.asarray(pts)), p, force=True)
    return p


def _out(name):
    p = F.DIR / name
    p.unlink(missing_ok=True)
    return p


@given(pts=clouds(), how=st.sampled_from([["--k", "3"], ["--k", "16"], ["--radius", "0.05"],
                                          ["--radius", "1e-9"], ["--radius", "10"]]))
@F.budget(40)
def test_fuzz_normals(pts, how):
    _cli(["normals", str(_write(pts)), str(_out("n.npz")), *how])


@given(pts=clouds(), how=st.sampled_from([["--method", "euclidean", "--tolerance", "0.05"],
                                          ["--method", "euclidean", "--tolerance", "1e9"],
                                          ["--method", "euclidean", "--tolerance", "1e-9"],
                                          ["--method", "planes"], ["--method", "horizontal"],
                                          ["--method", "tabletop"]]))
@F.budget(40)
def test_fuzz_segment(pts, how):
    _cli(["segment", str(_write(pts)), str(_out("s.npz")), *how])


@given(pts=clouds(), cell=st.sampled_from(["1", "0.05", "1e-6", "100", "1e30"]))
@F.budget(40)
def test_fuzz_ground(pts, cell):
    _cli(["ground", str(_write(pts)), str(_out("g.npz")), "--cell", cell])


@given(pts=clouds(max_n=400), m=st.sampled_from(["1", "8", "0.5", "1000"]),
       t=st.sampled_from(["inf", "0", "0.1"]))
@F.budget(40)
def test_fuzz_spg(pts, m, t):
    _cli(["spg", str(_write(pts)), "-m", m, "--threshold", t])


_MODEL = {}


def _ppf_model():
    if "p" not in _MODEL:
        _MODEL["p"] = H.ppf_model_file(F.DIR / "fuzz_model.ppf.npz")
    return _MODEL["p"]


@given(pts=clouds(max_n=200))
@F.budget(15)
def test_fuzz_detect(pts):
    _cli(["detect", "--model", str(_ppf_model()), "--scene", str(_write(pts)), "--json", "-"])


@given(pts=clouds(max_n=200), seg=st.integers(0, 4))
@F.budget(20)
def test_fuzz_classify(pts, seg):
    from mks.models.classifier import ShapeClassifier, classify_segments
    from mks.models.descriptors import descriptor_length

    if "clf" not in _MODEL:
        rng = np.random.default_rng(0)
        _MODEL["clf"] = ShapeClassifier(descriptor="esf", descriptor_params={"n_points": 100}).fit_from_descriptors(
            rng.normal(size=(8, descriptor_length("esf"))), ["a", "b"] * 4)
    labels = np.arange(len(pts)) % max(seg, 1) - (seg == 0)
    frame = Frame.from_xyz(np.asarray(pts), fields={"segment": labels.astype(np.int32)})
    F.contract(classify_segments, frame, _MODEL["clf"])


@given(settings_=st.sampled_from(["width=8,height=6", "width=0,height=6", "width=60000,height=60000",
                                  "fx=-1", "width=16,height=12,fx=1e30", "bogus=1"]),
       sensor=st.sampled_from(["rgbd", "stereo", "laser", "tactile"]))
@F.budget(15)
def test_fuzz_simulate(settings_, sensor):
    _cli(["simulate", "--example", "tabletop", "--sensor", sensor, "--set", settings_,
          "--out", str(_out("sim.npz")), "--force"])
    _out("sim.json")


@given(pts=clouds(max_n=200), m=st.sampled_from(["1", "8", "1000"]))
@F.budget(15)
def test_fuzz_run(pts, m):
    _write(pts, "run_in.npz")
    spec = F.DIR / "run.toml"
    spec.write_text('[spec]\nname = "f"\n[physical.laser]\ndriver = "file"\nparams = { path = "run_in.npz" }\n'
                    'output = ["x", "y", "z"]\n[representation]\nkey = ["x", "y", "z"]\n'
                    f'm = {m}\nthreshold = 0.05\n[models.high]\nsensor = "laser"\n'
                    'reference = { x = "*", y = "*", z = 1.0 }\ntolerance = 0.2\n[tasks.find]\nmodels = ["high"]\n')
    _cli(["run", str(spec)])

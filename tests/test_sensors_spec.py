"""Spec validation: each kind of error names the file, the table and the key.

Oracle: each case breaks one known thing in an otherwise valid spec; the message must name the file, the table,
the key and the offending value.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import mks.io
from mks.errors import ConfigError, FormatError
from mks.frame import Frame
from mks.sensors.kernel import Kernel
from mks.sensors.spec import examples, load_spec, parse_pose

VALID = """
[spec]
name = "t"

[physical.laser]
driver = "file"
params = { path = "a.npz" }
rate = 10.0
pose = { translation = [0.1, 0.0, 1.0], rpy_deg = [0.0, 10.0, 0.0] }
output = ["x", "y", "z"]

[physical.cam]
driver = "file"
params = { path = "a.npz" }
output = ["x", "y", "z"]

[logical.cloud]
inputs = ["laser"]
program = "to_base"
[[logical.cloud.alternates]]
inputs = ["cam"]
program = "to_base"

[logical.sel]
inputs = ["cloud"]
program = "select"
params = { fields = ["x", "y", "z"] }

[physical.paint]
driver = "file"
params = { path = "a.npz" }
output = ["x", "y", "z", "rgb"]

[representation]
key = ["x", "y", "z"]
scales = { x = 1.0 }
m = 8
threshold = 0.05

[models.high]
sensor = "cloud"
reference = { x = "*", y = "*", z = 1.0 }
tolerance = 0.2

[tasks.find]
models = ["high"]
"""


@pytest.fixture
def write(tmp_path):
    mks.io.write(Frame.from_xyz(np.zeros((3, 3), dtype=np.float32)), tmp_path / "a.npz")

    def _write(text: str):
        p = tmp_path / "robot.toml"
        p.write_text(text)
        return p

    return _write


def test_valid_spec_loads(write):
    k = Kernel.load(write(VALID))
    assert sorted(k.sensors) == ["cam", "cloud", "laser", "paint", "sel"]
    assert k.representation.m == 8 and k.representation.threshold == 0.05
    assert k.models["high"].defined == ("z",)
    assert k.tasks["find"].models == ("high",)


# (what to replace, with what, fragments the message must hold)
CASES = [
    ("rate = 10.0", "rate = \"fast\"", ["[physical.laser]", "rate", "'fast'"]),
    ("rate = 10.0", "rate = -1.0", ["[physical.laser]", "rate", "> 0"]),
    ("rate = 10.0", "rte = 10.0", ["[physical.laser]", "unknown key 'rte'", "did you mean 'rate'"]),
    ('driver = "file"\nparams = { path = "a.npz" }\nrate', 'driver = "flie"\nparams = { path = "a.npz" }\nrate',
     ["[physical.laser]", "driver", "unknown driver 'flie'", "did you mean 'file'"]),
    ('params = { path = "a.npz" }\nrate', 'params = { pth = "a.npz" }\nrate',
     ["[physical.laser] params", "unknown parameter 'pth'", "did you mean 'path'"]),
    ('program = "select"', 'program = "selekt"', ["[logical.sel]", "program", "unknown program 'selekt'",
                                                  "did you mean 'select'"]),
    ('params = { fields = ["x", "y", "z"] }', 'params = { fields = "x" }',
     ["[logical.sel] params", "parameter 'fields'", "expected a list"]),
    ('inputs = ["cloud"]', 'inputs = ["clod"]', ["[logical.sel]", "inputs", "unknown sensor 'clod'",
                                                 "did you mean 'cloud'"]),
    ('inputs = ["cloud"]', 'inputs = ["cloud", "cam"]', ["[logical.sel]", "inputs", "takes 1 input"]),
    ('inputs = ["cloud"]', 'inputs = ["sel"]', ["[logical.sel] inputs", "cannot read itself"]),
    ('inputs = ["cam"]\nprogram = "to_base"', 'inputs = ["sel"]\nprogram = "to_base"',
     ["cycle", "cloud -> sel -> cloud"]),
    ('params = { fields = ["x", "y", "z"] }', 'params = { fields = ["x", "y", "normal_z"] }',
     ["[logical.sel]", "reads field(s) ['normal_z']", "from input 'input'"]),
    ("[[logical.cloud.alternates]]\ninputs = [\"cam\"]\nprogram = \"to_base\"",
     "output = [\"x\", \"y\", \"z\", \"rgb\"]\n[[logical.cloud.alternates]]\ninputs = [\"cam\"]\nprogram = \"to_base\"",
     ["[logical.cloud]", "lacks field(s) ['rgb']", "output vector of 'cloud'"]),
    ('output = ["x", "y", "z"]\n\n[physical.cam]', 'output = ["x", "y", "height"]\n\n[physical.cam]',
     ["[physical.laser] output[2]", "'height' is not a standard field"]),
    ('output = ["x", "y", "z"]\n\n[physical.cam]', 'output = ["x", "y", {name = "z", dtype = "complex"}]\n\n[physical.cam]',
     ["[physical.laser] output[2]", "dtype complex128 is not numeric"]),
    ("rpy_deg = [0.0, 10.0, 0.0]", "rpy_deg = [0.0, 10.0]", ["[physical.laser] pose", "rpy_deg",
                                                            "3 finite numbers"]),
    ("pose = { translation = [0.1, 0.0, 1.0], rpy_deg = [0.0, 10.0, 0.0] }",
     "pose = { matrix = [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]] }",
     ["[physical.laser] pose", "not a proper rotation"]),
    ("m = 8", "m = 0", ["[representation]", "m", ">= 1"]),
    ("threshold = 0.05", "threshold = -1.0", ["[representation]", "threshold", ">= 0"]),
    ("scales = { x = 1.0 }", "scales = { w = 1.0 }", ["[representation] scales", "['w']", "not SPG key"]),
    ("scales = { x = 1.0 }", "scales = { x = 0.0 }", ["[representation] scales.x", "> 0"]),
    ('reference = { x = "*", y = "*", z = 1.0 }', 'reference = { x = "*", y = "*", z = "one" }',
     ["[models.high]", "reference.z", "'one'"]),
    ('reference = { x = "*", y = "*", z = 1.0 }', 'reference = { x = "*", y = "*", w = 1.0 }',
     ["[models.high]", "reference", "['w']", "not in the output vector of sensor 'cloud'"]),
    ('sensor = "cloud"\nreference = { x = "*", y = "*", z = 1.0 }',
     'sensor = "paint"\nreference = { x = "*", rgb = 1.0 }',
     ["[models.high]", "reference", "['rgb'] have several components"]),
    ('reference = { x = "*", y = "*", z = 1.0 }', 'reference = { x = "*", y = "*", z = "*" }',
     ["[models.high]", "reference", "every field"]),
    ('sensor = "cloud"', 'sensor = "clouds"', ["[models.high]", "sensor", "unknown sensor 'clouds'"]),
    ('sensor = "cloud"', 'sensor = "cloud"\nkind = "ppf"\nfile = "missing.ply"',
     ["[models.high]", "unknown key 'reference'"]),
    ('models = ["high"]', 'models = ["low"]', ["[tasks.find]", "models", "unknown model 'low'"]),
    ('models = ["high"]', 'models = ["high"]\naction = "dance"', ["[tasks.find]", "action", "'dance'"]),
    ('models = ["high"]', 'models = ["high"]\nactive = { iterations = 1 }',
     ["[tasks.find.active]", "iterations", ">= 2"]),
    ("[spec]", "[specs]", ["top level", "unknown table 'specs'", "did you mean 'spec'"]),
    ('program = "select"\n', "", ["[logical.sel]", "missing key 'program'"]),
    ("[physical.cam]", "[physical.laser2]\ndriver = \"file\"\nparams = { path = \"a.npz\" }\n[logical.laser]",
     ["[logical.laser]", "'laser' is already declared as a physical sensor"]),
]


@pytest.mark.parametrize("old,new,fragments", CASES, ids=[c[2][1] if len(c[2]) > 1 else c[2][0] for c in CASES])
def test_each_error_names_file_table_and_key(write, old, new, fragments):
    assert old in VALID, old
    path = write(VALID.replace(old, new, 1))
    with pytest.raises(ConfigError) as err:
        Kernel.load(path)
    msg = str(err.value)
    assert str(path) in msg
    for frag in fragments:
        assert frag in msg, f"{frag!r} not in {msg!r}"


def test_toml_syntax_error_gives_line(write):
    path = write(VALID.replace("rate = 10.0", "rate = = 10"))
    with pytest.raises(FormatError) as err:
        load_spec(path)
    line = VALID.splitlines().index("rate = 10.0") + 1
    assert err.value.line == line and f"{path}:{line}" in str(err.value)


def test_missing_file_for_sequence_pattern(write):
    path = write(VALID.replace('params = { path = "a.npz" }\nrate', 'driver_x = 1\nparams = { pattern = "*.pcd" }\nrate'))
    with pytest.raises(ConfigError, match="unknown key 'driver_x'"):
        Kernel.load(path)
    path = write(VALID.replace('driver = "file"\nparams = { path = "a.npz" }\nrate',
                               'driver = "sequence"\nparams = { pattern = "*.pcd" }\nrate'))
    with pytest.raises(ConfigError, match=r"\[physical.laser\] params: pattern '\*.pcd' matches no file"):
        Kernel.load(path)


def test_no_code_is_executed_by_a_spec(write, tmp_path):
    """A program name that looks like Python is just an unknown name."""
    path = write(VALID.replace('program = "select"', 'program = "os:system"'))
    with pytest.raises(ConfigError, match="unknown program 'os:system'"):
        Kernel.load(path)


def test_bundled_examples_all_validate():
    """Every bundled example loads and validates (no data is acquired: drivers load their scenes lazily)."""
    from mks.sensors.spec import example_path

    names = examples()
    assert {"paper-circles", "paper-nut", "paper-curvature", "drc-head", "active-search"} <= set(names)
    for name in names:
        k = Kernel.load(example_path(name))
        assert k.tasks and k.models, name
        for task in k.tasks.values():
            for m in task.models:
                assert k.output_vector(k.models[m].sensor) is not None


@given(st.lists(st.floats(-180, 180), min_size=3, max_size=3), st.lists(st.floats(-5, 5), min_size=3, max_size=3))
def test_rpy_pose_is_rep103_fixed_axes(rpy, t):
    """Oracle: R = Rz(yaw) Ry(pitch) Rx(roll) built by hand (REP 103 fixed-axis roll, pitch, yaw)."""
    T = parse_pose({"rpy_deg": rpy, "translation": t}, where="w")
    r, p, y = np.radians(rpy)
    Rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    np.testing.assert_allclose(T[:3, :3], Rz @ Ry @ Rx, atol=1e-9)
    np.testing.assert_allclose(T[:3, 3], t)

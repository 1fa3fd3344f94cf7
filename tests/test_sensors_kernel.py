"""The kernel: lazy acquisition, caching, alternates, reconfiguration and the event log.

Oracles: the synthetic frames written by each test (their rows and coordinates are known), counts of program
runs and driver reads that follow from the graph's definition, and the declared output vectors.
"""
from __future__ import annotations

import textwrap

import numpy as np
import pytest

import mks.io
from mks.errors import ConfigError
from mks.frame import Frame
from mks.schema import FieldSchema
from mks.sensors import programs, registry
from mks.sensors.kernel import Kernel, SensorUnavailable
from mks.sensors.logical import Alternate, LogicalSensor
from mks.sensors.drivers.file import FileDriver
from mks.sensors.physical import PhysicalSensor
from mks.sensors.programs import Program, Request, same_as_input
from mks.sensors.spec import parse_spec


@pytest.fixture
def flaky():
    """A program that fails on demand (the oracle for program-failure fallbacks)."""
    state = {"fail": False, "runs": 0}

    def fn(inputs, settings, ctx):
        state["runs"] += 1
        if state["fail"]:
            raise RuntimeError("simulated program fault")
        return inputs["input"]

    programs.register(Program("test_flaky", fn, output=same_as_input()), replace=True)
    yield state
    programs.unregister("test_flaky")


def _write(path, n, *, offset=0.0, seed=0, intensity=None):
    rng = np.random.default_rng(seed)
    pts = (rng.random((n, 3)) + offset).astype(np.float32)
    fields = {} if intensity is None else {"intensity": np.full(n, intensity, dtype=np.float32)}
    mks.io.write(Frame.from_xyz(pts, fields=fields), path, force=True)
    return pts


SPEC = """
[physical.laser]
driver = "file"
params = {{ path = "laser.npz" }}
pose = {{ translation = [1.0, 0.0, 0.0] }}
output = ["x", "y", "z"]

[physical.stereo]
driver = "file"
params = {{ path = "stereo.npz" }}
pose = {{ translation = [0.0, 2.0, 0.0], rpy_deg = [0.0, 0.0, 90.0] }}
output = ["x", "y", "z"]

[physical.spare]
driver = "file"
params = {{ path = "spare.npz" }}
output = ["x", "y", "z"]

[logical.cloud]
inputs = ["laser"]
program = "{primary}"
output = ["x", "y", "z"]
[[logical.cloud.alternates]]
inputs = ["stereo"]
program = "to_base"

[logical.fused]
inputs = ["laser", "stereo"]
program = "fuse"

[logical.spare_base]
inputs = ["spare"]
program = "to_base"
"""


@pytest.fixture
def kernel(tmp_path):
    _write(tmp_path / "laser.npz", 20, seed=1)
    _write(tmp_path / "stereo.npz", 12, seed=2)
    _write(tmp_path / "spare.npz", 7, seed=3)
    path = tmp_path / "k.toml"
    path.write_text(SPEC.format(primary="to_base"))
    return Kernel.load(path)


def test_lazy_acquisition_runs_only_what_is_needed(kernel):
    """Acquiring 'cloud' reads the laser and runs 'cloud' once; stereo, spare and the fusion never run."""
    kernel.acquire("cloud")
    assert dict(kernel.counts) == {"laser": 1, "cloud": 1}
    assert dict(kernel.acquired) == {"laser": 20}
    assert kernel.plan("fused") == ["laser", "stereo", "fused"]
    kernel.acquire("fused")
    # The laser frame is cached for this time stamp: only stereo is read and only the fusion runs.
    assert dict(kernel.counts) == {"laser": 1, "cloud": 1, "stereo": 1, "fused": 1}


def test_cache_per_timestamp_follows_sensor_rate(kernel):
    """Rate 10 Hz: t = 0 and t = 0.05 are the same frame (no rerun); t = 0.1 is a new frame."""
    a = kernel.acquire("cloud", stamp=0.0)
    b = kernel.acquire("cloud", stamp=0.05)
    assert a is b and kernel.counts["laser"] == 1 and kernel.counts["cloud"] == 1
    c = kernel.acquire("cloud", stamp=0.1)
    assert kernel.counts["laser"] == 2 and kernel.counts["cloud"] == 2
    assert c.stamp == pytest.approx(0.1) and a.stamp == 0.0


def test_pose_brings_frames_into_base(kernel, tmp_path):
    """to_base applies T_base_laser = translation (1, 0, 0): base points = file points + (1, 0, 0)."""
    pts = mks.io.read(tmp_path / "laser.npz").xyz
    out = kernel.acquire("cloud")
    assert out.frame_id == "base"
    np.testing.assert_allclose(out.xyz, pts + [1.0, 0.0, 0.0], atol=1e-6)


def test_alternate_takes_over_when_marked_non_operational(kernel):
    """Marking the laser failed switches 'cloud' to stereo within the next frame, same output vector."""
    first = kernel.acquire("cloud")
    kernel.set_operational("laser", False, reason="test")
    second = kernel.acquire("cloud")  # same time stamp: the cache was invalidated by the reconfiguration
    assert second.n == 12 and first.n == 20
    assert second.schema == first.schema
    kinds = [e.kind for e in kernel.events]
    assert kinds == ["disabled", "alternate"]
    assert "alternate" in kernel.events[-1].message and "'laser' is non-operational" in kernel.events[-1].message
    assert kernel.sensors["cloud"].active == 1
    kernel.set_operational("laser", True)
    kernel.tick()
    assert kernel.acquire("cloud").n == 20
    assert kernel.events[-1].kind == "primary"


def test_alternate_takes_over_when_driver_raises(kernel, tmp_path):
    """Deleting the laser's file makes its driver raise: a failure event, then the stereo alternate."""
    kernel.acquire("cloud")
    (tmp_path / "laser.npz").unlink()
    kernel.tick()
    out = kernel.acquire("cloud")
    assert out.n == 12 and list(out.schema) == ["x", "y", "z"]
    assert [e.kind for e in kernel.events] == ["failure", "alternate"]
    assert kernel.events[0].sensor == "laser" and "laser.npz" in kernel.events[0].message
    # Within this frame the failing driver is not read again.
    reads = kernel.counts["laser"]
    with pytest.raises(SensorUnavailable, match="laser"):
        kernel.acquire("fused")  # the fusion has no alternate: it cannot deliver
    assert kernel.counts["laser"] == reads


def test_alternate_takes_over_when_program_raises(tmp_path, flaky):
    """A failing primary program hands over to the alternate; the output vector is unchanged."""
    _write(tmp_path / "laser.npz", 20, seed=1)
    _write(tmp_path / "stereo.npz", 12, seed=2)
    _write(tmp_path / "spare.npz", 7, seed=3)
    path = tmp_path / "k.toml"
    path.write_text(SPEC.format(primary="test_flaky"))
    k = Kernel.load(path)
    good = k.acquire("cloud")
    flaky["fail"] = True
    k.tick()
    out = k.acquire("cloud")
    assert out.schema == good.schema and out.n == 12
    assert [e.kind for e in k.events] == ["failure", "alternate"]
    assert "simulated program fault" in k.events[0].message
    runs = flaky["runs"]
    k.acquire("cloud")  # same frame: neither the failed primary nor the alternate runs again
    assert flaky["runs"] == runs


def test_output_vector_enforced_on_alternates(tmp_path):
    """An alternate whose frame lacks a declared field fails, so the next one delivers the declared vector."""
    _write(tmp_path / "a.npz", 5, seed=1)
    _write(tmp_path / "b.npz", 6, seed=2, intensity=0.5)
    doc = {
        "physical": {"a": {"driver": "file", "params": {"path": "a.npz"}},
                     "b": {"driver": "file", "params": {"path": "b.npz"}}},
        "logical": {"s": {"inputs": ["a"], "program": "passthrough", "output": ["x", "y", "z", "intensity"],
                          "alternates": [{"inputs": ["b"], "program": "passthrough"}]}},
    }
    k = Kernel.load(parse_spec(doc, base_dir=tmp_path))
    out = k.acquire("s")
    assert out.n == 6 and out.names == ["x", "y", "z", "intensity"]
    assert k.events[0].kind == "failure" and "intensity" in k.events[0].message


def test_all_alternates_failing_is_a_clear_error(kernel):
    kernel.set_operational("laser", False)
    kernel.set_operational("stereo", False)
    with pytest.raises(SensorUnavailable) as err:
        kernel.acquire("cloud")
    msg = str(err.value)
    assert "'laser' is non-operational" in msg and "'stereo' is non-operational" in msg
    assert kernel.events[-1].kind == "failure"


def test_remove_and_add_sensors_at_run_time(kernel, tmp_path):
    """Removal of a sensor that others read needs force; its consumers fall back; a new sensor is usable."""
    with pytest.raises(ConfigError, match="is read by"):
        kernel.remove_sensor("laser")
    kernel.remove_sensor("spare_base")
    kernel.remove_sensor("spare")
    assert "spare" not in kernel.sensors
    kernel.remove_sensor("laser", force=True)
    assert kernel.acquire("cloud").n == 12  # the alternate on stereo
    assert any(e.kind == "alternate" for e in kernel.events)
    # Add a new physical sensor and a logical one reading it, while running.
    _write(tmp_path / "tof.npz", 9, seed=4)
    kernel.add_sensor(PhysicalSensor("tof", FileDriver(tmp_path / "tof.npz"), T_base_sensor=np.eye(4)))
    kernel.add_sensor(LogicalSensor("tof_base", [Alternate.build("to_base", ["tof"])]))
    assert kernel.acquire("tof_base").n == 9
    # Re-adding a laser under the removed name makes the primary usable again.
    _write(tmp_path / "laser2.npz", 4, seed=5)
    kernel.add_sensor(PhysicalSensor("laser", FileDriver(tmp_path / "laser2.npz")))
    kernel.tick()
    assert kernel.acquire("cloud").n == 4
    assert [e.kind for e in kernel.events].count("added") == 3


def test_add_sensor_rejects_bad_graph_and_keeps_old(kernel):
    bad = LogicalSensor("bad", [Alternate.build("to_base", ["nowhere"])])
    with pytest.raises(ConfigError, match="unknown sensor 'nowhere'"):
        kernel.add_sensor(bad)
    assert "bad" not in kernel.sensors
    kernel.acquire("cloud")


def test_replace_sensor_keeps_consumers(kernel, tmp_path):
    _write(tmp_path / "laser3.npz", 3, seed=6)
    kernel.replace_sensor("laser", PhysicalSensor("laser", FileDriver(tmp_path / "laser3.npz"),
                                                  T_base_sensor=np.eye(4)))
    assert kernel.acquire("cloud").n == 3
    assert kernel.events[-1].kind == "replaced"


def test_set_params_at_run_time(tmp_path):
    """Changing the fusion's 'fields' parameter changes its output at the next frame."""
    _write(tmp_path / "a.npz", 5, seed=1, intensity=1.0)
    _write(tmp_path / "b.npz", 6, seed=2, intensity=2.0)
    doc = {"physical": {"a": {"driver": "file", "params": {"path": "a.npz"}},
                        "b": {"driver": "file", "params": {"path": "b.npz"}}},
           "logical": {"f": {"inputs": ["a", "b"], "program": "fuse"}}}
    k = Kernel.load(parse_spec(doc, base_dir=tmp_path))
    assert k.acquire("f").names == ["x", "y", "z", "intensity"]
    k.set_params("f", {"fields": ["x", "y", "z"]})
    assert k.acquire("f").names == ["x", "y", "z"]
    with pytest.raises(ConfigError, match="unknown parameter 'feilds'"):
        k.set_params("f", {"feilds": []})
    k.set_params("a", {"path": "b.npz"})  # a physical sensor's driver parameters
    assert k.acquire("f").n == 12


def test_unknown_sensor_and_dot(kernel):
    with pytest.raises(ConfigError, match="unknown sensor 'nope'"):
        kernel.acquire("nope")
    kernel.set_operational("laser", False)
    dot = kernel.to_dot()
    assert '"laser" -> "cloud";' in dot and '"stereo" -> "cloud" [style=dashed, label="alt 1"];' in dot
    assert 'color="grey"' in dot


def test_plugin_programs_from_entry_points(tmp_path, monkeypatch):
    """A program published under the entry-point group mks.programs is registered by name."""
    import importlib.metadata
    import sys

    (tmp_path / "mks_test_plugin.py").write_text(textwrap.dedent("""
        from mks.sensors.programs import Program, same_as_input
        def _double(inputs, settings, ctx):
            fr = inputs["input"]
            return fr.with_fields({"intensity": fr["intensity"] * 2})
        PROGRAM = Program("plugin_double", _double, output=same_as_input())
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    ep = importlib.metadata.EntryPoint("plugin_double", "mks_test_plugin:PROGRAM", programs.ENTRY_POINT_GROUP)
    registry.PROGRAMS.add_entry_points([ep])
    try:
        assert programs.get("plugin_double").name == "plugin_double"
        _write(tmp_path / "a.npz", 4, intensity=1.5)
        doc = {"physical": {"a": {"driver": "file", "params": {"path": "a.npz"}}},
               "logical": {"d": {"inputs": ["a"], "program": "plugin_double"}}}
        out = Kernel.load(parse_spec(doc, base_dir=tmp_path)).acquire("d")
        np.testing.assert_array_equal(out["intensity"], np.full(4, 3.0, dtype=np.float32))
    finally:
        programs.unregister("plugin_double")
        sys.modules.pop("mks_test_plugin", None)


def test_request_roi_crops_after_reading_for_non_aiming_drivers(kernel, tmp_path):
    """A file driver cannot aim: the frame is cropped to the ROI (in base) and the full read still counts."""
    pts = mks.io.read(tmp_path / "laser.npz").xyz.astype(np.float64) + [1, 0, 0]
    lo, hi = np.array([1.2, 0.0, 0.0]), np.array([2.0, 0.5, 1.0])
    out = kernel.acquire("cloud", request=Request(roi=(lo, hi)))
    inside = np.all((pts >= lo) & (pts <= hi), axis=1)
    assert out.n == inside.sum() and 0 < out.n < 20
    assert kernel.acquired["laser"] == 20


def test_output_vector_check_casts_dtype(tmp_path):
    """A declared float64 field holds the frame to float64, whichever alternate produced it."""
    _write(tmp_path / "a.npz", 5)
    doc = {"physical": {"a": {"driver": "file", "params": {"path": "a.npz"},
                              "output": [{"name": "x", "dtype": "float64"}, "y", "z"]}}}
    k = Kernel.load(parse_spec(doc, base_dir=tmp_path))
    fr = k.acquire("a")
    assert fr.schema["x"] == FieldSchema("x", "float64", unit="m") and fr["x"].dtype == np.float64

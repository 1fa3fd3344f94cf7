"""The kernel owns its runtime: independent kernels from one frozen spec, closing drivers, driver liveness, the end
of a finite source, and the registries filled from entry points.

Oracles: the files written here, the counts of a recording driver, and the registered names in pyproject.toml.
"""
from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest

import mks.io
from mks.errors import ConfigError
from mks.frame import Frame
from mks.sensors import EndOfStream, Kernel, SensorUnavailable
from mks.sensors.driver import Driver, DriverType
from mks.sensors.registry import DRIVERS, drivers, get_driver, register_driver, unregister_driver
from mks.sensors.spec import LogicalSpec, PhysicalSpec, load_spec

SPEC = """
[physical.laser]
driver = "file"
params = { path = "laser.npz" }
pose = { translation = [1.0, 0.0, 0.0] }

[physical.range_finder]
driver = "file"
params = { path = "range.npz" }

[logical.cloud]
inputs = ["laser"]
program = "to_base"
[[logical.cloud.alternates]]
inputs = ["range_finder"]
program = "to_base"

[logical.sub]
inputs = ["cloud"]
program = "voxel_grid"
params = { voxel_size = 0.05 }
"""


def _write(path: Path, n: int, seed: int) -> np.ndarray:
    pts = np.random.default_rng(seed).random((n, 3)).astype(np.float32)
    mks.io.write(Frame.from_xyz(pts), path, force=True)
    return pts


@pytest.fixture
def spec_path(tmp_path):
    _write(tmp_path / "laser.npz", 40, 1)
    _write(tmp_path / "range.npz", 9, 2)
    p = tmp_path / "robot.toml"
    p.write_text(SPEC)
    return p


def test_the_spec_is_frozen_and_builds_nothing(spec_path):
    spec = load_spec(spec_path)
    laser = spec.physical["laser"]
    assert isinstance(laser, PhysicalSpec) and isinstance(spec.logical["cloud"], LogicalSpec)
    assert not hasattr(laser, "driver_instance") and laser.driver == "file"
    assert laser.driver_type is get_driver("file") and laser.settings.path == "laser.npz"
    with pytest.raises(dataclasses.FrozenInstanceError):
        laser.operational = False
    with pytest.raises(TypeError):
        spec.physical["x"] = laser
    with pytest.raises(ValueError):
        laser.T_base_sensor[0, 3] = 5.0
    with pytest.raises(TypeError):
        spec.logical["cloud"].primary.inputs["input"] = "range_finder"


def test_two_kernels_from_one_spec_are_independent(spec_path):
    """The issue's case: disabling range_finder (or the laser) in one kernel, or changing a parameter, leaves the
    other kernel unchanged."""
    spec = load_spec(spec_path)
    a, b = Kernel.load(spec), Kernel.load(spec)
    assert a.sensor("laser") is not b.sensor("laser")
    assert a.sensor("laser").driver is not b.sensor("laser").driver
    assert a.cache is not b.cache

    a.set_operational("laser", False)
    assert not a.sensor("laser").operational and b.sensor("laser").operational
    assert a.acquire("cloud").n == 9 and b.acquire("cloud").n == 40  # a fell back to the range finder
    assert spec.physical["laser"].operational

    a.set_operational("range_finder", False)
    with pytest.raises(SensorUnavailable):
        a.acquire("cloud")
    assert b.sensor("range_finder").operational and b.acquire("cloud").n == 40

    b.set_params("sub", {"voxel_size": 10.0})
    assert b.sensor("sub").primary.settings.voxel_size == 10.0
    assert a.sensor("sub").primary.settings.voxel_size == 0.05
    assert spec.logical["sub"].primary.settings.voxel_size == 0.05
    assert b.acquire("sub").n == 1

    b.set_pose("laser", np.eye(4))
    np.testing.assert_array_equal(a.sensor("laser").T_base_sensor[:3, 3], [1.0, 0.0, 0.0])
    assert a.events and all(e.sensor != "sub" for e in a.events)


def test_a_third_kernel_starts_from_the_spec_not_from_the_others(spec_path):
    spec = load_spec(spec_path)
    a = Kernel.load(spec)
    a.set_operational("laser", False)
    a.remove_sensor("sub")
    c = Kernel.load(spec)
    assert c.sensor("laser").operational and "sub" in c.sensors


class _Recording(Driver):
    """Counts reads and closes; its liveness is whatever the test sets."""

    def __init__(self, n_frames: int | None = None):
        self.reads = 0
        self.closed = 0
        self.alive: tuple[bool, str] | None = None
        self.n_frames = n_frames

    def read(self, acq):
        if self.n_frames is not None and acq.index >= self.n_frames:
            raise EndOfStream(f"no frame {acq.index}")
        self.reads += 1
        return Frame.from_xyz(np.full((3, 3), float(acq.index), dtype=np.float32))

    def health(self):
        return self.alive

    def close(self):
        self.closed += 1


@dataclasses.dataclass(frozen=True)
class _RecSettings:
    frames: int = -1


@pytest.fixture
def recording():
    made: list[_Recording] = []

    def factory(s: _RecSettings, base):
        d = _Recording(None if s.frames < 0 else s.frames)
        made.append(d)
        return d

    register_driver(DriverType("test_recording", factory, _RecSettings, "test driver"), replace=True)
    yield made
    unregister_driver("test_recording")


REC_SPEC = """
[physical.remote]
driver = "test_recording"
params = { frames = FRAMES }
rate = 1.0

[physical.local]
driver = "test_recording"
rate = 1.0

[logical.cloud]
inputs = ["remote"]
program = "passthrough"
[[logical.cloud.alternates]]
inputs = ["local"]
program = "passthrough"
"""


def _rec_kernel(tmp_path, frames: int = -1) -> Kernel:
    p = tmp_path / "rec.toml"
    p.write_text(REC_SPEC.replace("FRAMES", str(frames)))
    return Kernel.load(p)


def test_close_and_with_release_every_driver(tmp_path, recording):
    with _rec_kernel(tmp_path) as k:
        k.acquire("cloud")
        assert [d.closed for d in recording] == [0, 0]
    assert [d.closed for d in recording] == [1, 1] and k.closed
    with pytest.raises(SensorUnavailable, match="closed kernel"):
        k.acquire("cloud")


def test_set_params_and_replace_close_the_old_driver(tmp_path, recording):
    with _rec_kernel(tmp_path) as k:
        first = k.sensor("local").driver
        k.set_params("local", {"frames": 5})
        assert first.closed == 1 and k.sensor("local").driver is not first
        spec = load_spec(tmp_path / "rec.toml")
        old = k.sensor("remote").driver
        k.replace_sensor("remote", spec.physical["remote"])
        assert old.closed == 1 and k.sensor("remote").driver.closed == 0


def test_a_failed_load_closes_the_drivers_it_built(tmp_path, recording):
    p = tmp_path / "bad.toml"
    p.write_text(REC_SPEC.replace("FRAMES", "-1") + '\n[logical.broken]\ninputs = ["nowhere"]\nprogram = "passthrough"\n')
    with pytest.raises(ConfigError, match="unknown sensor 'nowhere'"):
        Kernel.load(p)
    assert recording and all(d.closed == 1 for d in recording)


def test_driver_health_switches_to_the_alternate_and_back(tmp_path, recording):
    """A driver reporting its source gone makes the sensor non-operational (event 'failed'); the alternate
    delivers; when the source is back (event 'restored') the primary delivers again."""
    k = _rec_kernel(tmp_path)
    remote, local = recording
    k.acquire("cloud")
    assert remote.reads == 1 and local.reads == 0
    remote.alive = (False, "station 'head' went away")
    k.tick()
    assert not k.sensor("remote").operational
    failed = [e for e in k.events if e.kind == "failed"]
    assert len(failed) == 1 and failed[0].sensor == "remote" and "station 'head' went away" in failed[0].message
    k.acquire("cloud")
    assert local.reads == 1 and remote.reads == 1
    remote.alive = (True, "station 'head' is back")
    k.tick()
    assert k.sensor("remote").operational
    assert [e.kind for e in k.events if e.sensor == "remote"] == ["failed", "restored"]
    k.acquire("cloud")
    assert remote.reads == 2
    # without a tick, the acquisition itself asks: the source goes away between two frames
    remote.alive = (False, "gone again")
    k.acquire("cloud", stamp=k.now + 1.0)
    assert local.reads == 2 and [e.kind for e in k.events if e.sensor == "remote"][-1] == "failed"


def test_health_does_not_override_an_explicit_decision(tmp_path, recording):
    k = _rec_kernel(tmp_path)
    remote, _ = recording
    k.set_operational("remote", False)
    remote.alive = (True, "up")
    k.tick()
    assert not k.sensor("remote").operational  # marked off by hand: a live source does not turn it on


def test_end_of_stream_reaches_the_caller_and_is_no_failure(tmp_path, recording):
    k = _rec_kernel(tmp_path, frames=2)
    assert k.acquire("cloud").xyz[0, 0] == 0.0
    k.tick()
    assert k.acquire("cloud").xyz[0, 0] == 1.0
    k.tick()
    with pytest.raises(EndOfStream):
        k.acquire("cloud")
    assert not [e for e in k.events if e.kind in ("failure", "failed")]
    assert recording[1].reads == 0  # the alternate did not take over


def test_sequence_driver_ends_with_end_of_stream(tmp_path):
    for i in range(2):
        _write(tmp_path / f"f{i}.npz", 5, i)
    p = tmp_path / "seq.toml"
    p.write_text('[physical.s]\ndriver = "sequence"\nparams = { pattern = "f*.npz" }\nrate = 1.0\n')
    k = Kernel.load(p)
    k.acquire("s", stamp=1.0)
    with pytest.raises(EndOfStream, match="ended"):
        k.acquire("s", stamp=2.0)


def test_builtins_come_from_the_entry_points_in_pyproject():
    """Oracle: pyproject.toml itself. Every driver named there is registered under its name."""
    root = Path(__file__).resolve().parents[1]
    eps = tomllib.loads((root / "pyproject.toml").read_text())["project"]["entry-points"]
    for name in ("file", "sequence", "sim", "scene2d"):
        assert name in eps["mks.drivers"]
    assert {"builtins", "wrappers", "detect2d"} <= set(eps["mks.programs"])
    assert set(eps["mks.drivers"]) <= set(DRIVERS.names())
    assert {"file", "sequence", "sim", "scene2d"} <= set(drivers())

"""The kernel: a sensor graph built from a spec, lazy acquisition, alternates, reconfiguration and an event log.

>>> from mks.sensors import Kernel
>>> with Kernel.load("robot.toml") as k:               # builds fresh drivers; closes them on exit  # doctest: +SKIP
...     frame = k.acquire("cloud")                     # runs only what "cloud" needs
...     k.set_operational("laser", False)              # the next frame comes from an alternate
...     result = k.run_task("find_drill")

The kernel owns its runtime: the sensors, their drivers, the frame cache, the caches of built things
(:class:`~mks.sensors.cache.Cache`: simulated scenes, classifiers, PPF models), the operational states and the
event log. The :class:`~mks.sensors.spec.Spec` it was loaded from is a frozen declaration it never changes, so
kernels loaded from one spec are independent.

Time is the kernel's clock ``now`` (seconds); :meth:`Kernel.tick` advances it. A physical sensor of rate r
delivers frame ``floor(now * r)``; every sensor's latest frame is cached, keyed by the frames it was computed
from, so asking twice within one frame runs nothing twice.
"""
from __future__ import annotations

import dataclasses
import itertools
from collections import Counter
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from mks.errors import ConfigError, MksError, SchemaError
from mks.frame import Frame
from mks.schema import Schema
from mks.sensors.logical import Alternate, LogicalSensor
from mks.sensors.cache import Cache
from mks.sensors.driver import FULL, EndOfStream, Request
from mks.sensors.physical import PhysicalSensor
from mks.sensors.program_type import Context
from mks.sensors.registry import make_driver
from mks.sensors.registry import build_driver
from mks.sensors.spec import (
    FeatureModelSpec,
    LogicalSpec,
    PhysicalSpec,
    PPFModelSpec,
    Representation,
    Spec,
    TaskSpec,
    load_spec,
)
from mks.sensors.vector import conform, describe_mismatch, same_vector
from mks.transform import check_transform, invert

Sensor = PhysicalSensor | LogicalSensor

#: Event kinds.
FAILURE, ALTERNATE, PRIMARY, DISABLED, ENABLED, ADDED, REMOVED, REPLACED, PARAMS, POSE, FAILED, RESTORED = (
    "failure", "alternate", "primary", "disabled", "enabled", "added", "removed", "replaced", "params", "pose",
    "failed", "restored")


@dataclasses.dataclass(frozen=True)
class Event:
    """One entry of the kernel's event log.

    Attributes
    ----------
    stamp : float
        Kernel time, seconds.
    kind : str
        ``failure`` (a driver or program raised, or no alternate could deliver), ``alternate`` (a logical sensor
        switched to an alternate), ``primary`` (it switched back), ``disabled`` / ``enabled``, ``added`` /
        ``removed`` / ``replaced``, ``params``, ``pose``; ``failed`` / ``restored`` when a driver's own liveness
        (:meth:`~mks.sensors.driver.Driver.health`) reports its source gone or back.
    sensor : str
    message : str
    alternate : int or None
        For switches, the index of the alternate now in use (0 = primary).
    """

    stamp: float
    kind: str
    sensor: str
    message: str
    alternate: int | None = None

    def to_dict(self) -> dict:
        d = {"stamp": self.stamp, "kind": self.kind, "sensor": self.sensor, "message": self.message}
        if self.alternate is not None:
            d["alternate"] = self.alternate
        return d

    def __str__(self) -> str:
        return f"[{self.stamp:.3f} s] {self.kind} {self.sensor}: {self.message}"


class SensorUnavailable(MksError):
    """A sensor could not deliver a frame: it is non-operational, missing, or every alternate failed."""

    def __init__(self, sensor: str, reason: str):
        self.sensor = sensor
        self.reason = reason
        super().__init__(f"sensor {sensor!r} {reason}")


@dataclasses.dataclass
class _Entry:
    key: tuple
    frame: Frame
    serial: int
    cost: int = 0


class Kernel:
    """A sensor graph with lazy, cached acquisition and run-time reconfiguration.

    Parameters
    ----------
    base_frame : str
        Name of the robot base frame every fused frame is expressed in.
    representation : Representation, optional
        The low-level representation (SPG key fields, scales, m, threshold).
    base_dir : path
        Folder that relative paths in parameters resolve against (the spec's folder).
    name : str
    """

    def __init__(self, *, base_frame: str = "base", representation: Representation | None = None,
                 base_dir: str | Path = ".", name: str = ""):
        self.name = name
        self.base_frame = base_frame
        self.representation = representation or Representation()
        self.base_dir = Path(base_dir)
        self.spec: Spec | None = None
        self.models: dict[str, FeatureModelSpec | PPFModelSpec] = {}
        self.tasks: dict[str, TaskSpec] = {}
        self.events: list[Event] = []
        #: Program runs and driver reads, per sensor.
        self.counts: Counter[str] = Counter()
        #: Rows delivered by each physical sensor's driver (the data acquired).
        self.acquired: Counter[str] = Counter()
        self.now = 0.0
        #: Named frames besides the base and the sensors' own: ``T_base_frame`` (simulators report in "world").
        self.frames: dict[str, np.ndarray] = {"world": np.eye(4)}
        #: What this kernel built once and shares: simulated scenes, classifiers, PPF models.
        self.cache = Cache()
        self._sensors: dict[str, Sensor] = {}
        self._vectors: dict[str, Schema | None] = {}
        self._removed: set[str] = set()
        self._cache: dict[str, _Entry] = {}
        # Failures of the current frames, so that a second pull within a frame does not rerun a failing program.
        self._failed: dict[str, dict[tuple, str]] = {}
        self._serial = itertools.count(1)
        self._trace: dict[str, int] | None = None
        # Sensors that are non-operational because their driver's health said so (not by set_operational).
        self._unhealthy: set[str] = set()
        #: True once :meth:`close` ran.
        self.closed = False

    # ------------------------------------------------------------------------------------------ loading
    @classmethod
    def load(cls, spec: str | Path | Spec) -> "Kernel":
        """A kernel from a spec file (or a parsed :class:`Spec`), with its graph validated.

        Raises
        ------
        FormatError, ConfigError
            For a malformed spec, an unknown name, a cycle or a schema mismatch; messages name the file, the
            table and the key.
        """
        if not isinstance(spec, Spec):
            spec = load_spec(spec)
        k = cls(base_frame=spec.base_frame, representation=spec.representation,
                base_dir=spec.base_dir, name=spec.name)
        try:
            for name, decl in spec.sensors.items():
                k._sensors[name] = k.build_sensor(decl)
            k.models = dict(spec.models)
            k.tasks = dict(spec.tasks)
            k.spec = spec
            k.frames["world"] = invert(spec.robot_pose)
            k.validate()
        except BaseException:
            try:
                k.close()  # release the drivers built before the failure
            except MksError:
                pass  # the load error is the one to report
            raise
        return k

    def build_sensor(self, decl: PhysicalSpec | LogicalSpec) -> Sensor:
        """A fresh runtime sensor from a declaration: a physical sensor gets a new driver (relative paths resolve
        against this kernel's ``base_dir``), a logical sensor its own list of alternates."""
        if isinstance(decl, PhysicalSpec):
            drv = build_driver(decl.driver_type, decl.settings, base_dir=self.base_dir, where=f"{decl.where} params")
            return PhysicalSensor(name=decl.name, driver=drv, T_base_sensor=np.array(decl.T_base_sensor),
                                  rate=decl.rate, operational=decl.operational, output=decl.output,
                                  params=dict(decl.params), driver_name=decl.driver, frame_id=decl.frame_id,
                                  where=decl.where)
        if isinstance(decl, LogicalSpec):
            alts = [Alternate(a.program, a.settings, dict(a.inputs), a.where) for a in decl.alternates]
            return LogicalSensor(name=decl.name, alternates=alts, output=decl.output,
                                 operational=decl.operational, where=decl.where)
        raise ConfigError(f"expected a PhysicalSpec or LogicalSpec, got {type(decl).__name__}")

    # ------------------------------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Release every driver (files, bags, network sessions) and the caches. Idempotent; a closed kernel
        delivers nothing.

        Raises
        ------
        MksError
            Naming the sensors whose driver failed to close (every driver is closed first).
        """
        if self.closed:
            return
        errors = []
        for s in self._physical():
            try:
                s.driver.close()
            except Exception as exc:  # close every driver even when one fails
                errors.append(f"{s.name}: {_why(exc)}")
        self._invalidate()
        self.cache.clear()
        self.closed = True
        if errors:
            raise MksError("closing drivers failed: " + "; ".join(errors))

    def __enter__(self) -> "Kernel":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self.close()
        except MksError:
            if exc_type is None:  # do not hide the error that ended the block
                raise

    # ------------------------------------------------------------------------------------------- graph
    @property
    def sensors(self) -> Mapping[str, Sensor]:
        """The sensors by name (read-only view; reconfigure through the methods)."""
        return dict(self._sensors)

    def sensor(self, name: str) -> Sensor:
        try:
            return self._sensors[name]
        except KeyError:
            raise ConfigError(f"unknown sensor {name!r}; sensors are {sorted(self._sensors)}") from None

    def consumers(self, name: str) -> list[str]:
        """The sensors that read ``name`` in any alternate."""
        return [n for n, s in self._sensors.items() if name in s.dependencies()]

    def output_vector(self, name: str) -> Schema | None:
        """The characteristic output vector of a sensor (declared, or inferred from its primary); None if it
        is only known once a frame arrives."""
        self.sensor(name)
        return self._vectors.get(name)

    def topological_order(self) -> list[str]:
        """Sensors with every input before its consumers."""
        order, state = [], {}

        def visit(n, path):
            st = state.get(n)
            if st == 2:
                return
            if st == 1:
                cyc = path[path.index(n):] + [n]
                where = getattr(self._sensors[n], "where", "") or n
                raise ConfigError(f"{where}: the sensor graph has a cycle: {' -> '.join(reversed(cyc))}")
            state[n] = 1
            for d in sorted(self._sensors[n].dependencies()):
                if d in self._sensors:
                    visit(d, path + [n])
            state[n] = 2
            order.append(n)

        for n in self._sensors:
            visit(n, [])
        return order

    def validate(self) -> None:
        """Check the graph: unknown names, cycles, and output vectors against what each consumer reads.

        Raises
        ------
        ConfigError
            Naming where the faulty sensor, alternate, model or task was declared.
        """
        for name, s in self._sensors.items():
            if isinstance(s, LogicalSensor):
                for alt in s.alternates:
                    for role, src in alt.inputs.items():
                        if src not in self._sensors and src not in self._removed:
                            hint = _close(src, self._sensors)
                            raise ConfigError(f"{alt.where or name} inputs: unknown sensor {src!r}{hint}")
                        if src == name:
                            raise ConfigError(f"{alt.where or name} inputs: a sensor cannot read itself")
        order = self.topological_order()
        vectors: dict[str, Schema | None] = {}
        for name in order:
            s = self._sensors[name]
            if isinstance(s, PhysicalSensor):
                vectors[name] = s.output
                continue
            first: Schema | None = None
            for k, alt in enumerate(s.alternates):
                ins = {role: vectors.get(src) for role, src in alt.inputs.items()}
                try:
                    out = alt.program.check(ins, alt.settings)
                except SchemaError as exc:
                    raise ConfigError(f"{alt.where or name}: {exc}") from None
                if out is None:
                    continue
                if s.output is not None:
                    why = describe_mismatch(out, s.output)
                    if why:
                        raise ConfigError(f"{alt.where or name}: program {alt.program.name!r} delivers a vector "
                                          f"that {why}; the output vector of {name!r} is {list(s.output)}")
                elif first is None:
                    first = out
                elif not same_vector(first, out):
                    raise ConfigError(f"{alt.where or name}: this alternate delivers {list(out)}, another "
                                      f"{list(first)}; alternates must deliver the same output vector (declare "
                                      f"'output' to hold them to one)")
            vectors[name] = s.output if s.output is not None else first
        self._vectors = vectors
        self._validate_models()

    def _validate_models(self) -> None:
        for name, m in self.models.items():
            if m.sensor and m.sensor not in self._sensors:
                raise ConfigError(f"{m.where or name} sensor: unknown sensor {m.sensor!r}{_close(m.sensor, self._sensors)}")
            if isinstance(m, FeatureModelSpec) and m.sensor:
                vec = self._vectors.get(m.sensor)
                if vec is not None:
                    missing = [f for f in m.reference if f not in vec]
                    if missing:
                        raise ConfigError(f"{m.where or name} reference: field(s) {missing} are not in the output "
                                          f"vector of sensor {m.sensor!r} ({list(vec)})")
                    multi = [f for f in m.defined if vec[f].count != 1]
                    if multi:
                        raise ConfigError(f"{m.where or name} reference: field(s) {multi} have several components; "
                                          "feature models compare scalar fields")
        for name, t in self.tasks.items():
            for mn in t.models:
                if mn not in self.models:
                    raise ConfigError(f"{t.where or name} models: unknown model {mn!r}")
            if t.sensor and t.sensor not in self._sensors:
                raise ConfigError(f"{t.where or name} sensor: unknown sensor {t.sensor!r}")

    # -------------------------------------------------------------------------------------------- poses
    def pose(self, frame_id: str) -> np.ndarray:
        """``T_base_frame`` of a frame id: the base, a physical sensor's frame, or a named frame (``world``)."""
        if frame_id == self.base_frame:
            return np.eye(4)
        for s in self._sensors.values():
            if isinstance(s, PhysicalSensor) and s.frame_id == frame_id:
                return s.T_base_sensor
        if frame_id in self.frames:
            return self.frames[frame_id]
        raise SchemaError(f"no pose is known for frame {frame_id!r}; known frames are "
                          f"{[self.base_frame] + [s.frame_id for s in self._physical()] + list(self.frames)}")

    @property
    def T_world_base(self) -> np.ndarray:
        """The robot's pose in the world (``robot_pose`` of the spec)."""
        return invert(self.frames["world"])

    def set_robot_pose(self, T_world_base: np.ndarray) -> None:
        """Move the robot in the world (simulated drivers then see the world from there)."""
        self.frames["world"] = invert(check_transform(T_world_base, "robot pose"))
        self._invalidate()
        self._log(POSE, "robot", "robot pose changed")

    def set_pose(self, name: str, T_base_sensor: np.ndarray) -> None:
        """Move a physical sensor on the robot (a pan-tilt head, a re-calibration)."""
        s = self.sensor(name)
        if not isinstance(s, PhysicalSensor):
            raise ConfigError(f"sensor {name!r} is logical; only physical sensors have a pose")
        s.T_base_sensor = check_transform(T_base_sensor, f"pose of sensor {name!r}")
        self._invalidate()
        self._log(POSE, name, "pose changed")

    def _physical(self) -> list[PhysicalSensor]:
        return [s for s in self._sensors.values() if isinstance(s, PhysicalSensor)]

    # --------------------------------------------------------------------------------------------- time
    def tick(self, dt: float | None = None) -> float:
        """Advance the clock by ``dt`` seconds (default: one period of the slowest physical sensor, so that
        every sensor delivers a new frame). Returns the new time."""
        if dt is None:
            rates = [s.rate for s in self._physical()]
            dt = 1.0 / min(rates) if rates else 1.0
        if not dt > 0:
            raise ConfigError(f"tick: dt must be > 0, got {dt}")
        self.now += float(dt)
        for s in self._physical():
            self._check_health(s)
        return self.now

    def _check_health(self, s: PhysicalSensor) -> None:
        """Follow the driver's own liveness: a source that went away makes the sensor non-operational (its
        consumers switch to alternates); one that came back makes it operational again."""
        state = s.driver.health()
        if state is None:
            return
        alive, reason = bool(state[0]), str(state[1])
        if not alive and s.operational:
            s.operational = False
            self._unhealthy.add(s.name)
            self._invalidate()
            self._log(FAILED, s.name, f"driver {s.driver_name or s.driver.describe()} reports its source gone"
                      + (f": {reason}" if reason else ""))
        elif alive and s.name in self._unhealthy:
            self._unhealthy.discard(s.name)
            s.operational = True
            self._invalidate()
            self._log(RESTORED, s.name, f"driver {s.driver_name or s.driver.describe()} reports its source back"
                      + (f": {reason}" if reason else ""))

    # ----------------------------------------------------------------------------------------- acquire
    def acquire(self, name: str, *, stamp: float | None = None, request: Request | None = None) -> Frame:
        """Pull a frame of sensor ``name`` through the graph.

        Only the sensors ``name`` needs run: the primary's inputs, and an alternate's only when the primary cannot
        deliver. Results are cached per frame, so a second call at the same time runs nothing.

        Parameters
        ----------
        name : str
        stamp : float, optional
            Kernel time to acquire at (default ``now``).
        request : Request, optional
            Region of interest, resolution or fields for active acquisition; passed to every sensor below.

        Raises
        ------
        SensorUnavailable
            If the sensor is non-operational, or no alternate could deliver (the reasons are in the message and
            the event log).
        """
        self.sensor(name)
        if self.closed:
            raise SensorUnavailable(name, "belongs to a closed kernel")
        t = self.now if stamp is None else float(stamp)
        return self._pull(name, t, request or FULL)[0]

    def _pull(self, name: str, t: float, request: Request) -> tuple[Frame, int]:
        s = self._sensors.get(name)
        if s is None:
            raise SensorUnavailable(name, "was removed" if name in self._removed else "does not exist")
        if isinstance(s, PhysicalSensor):
            self._check_health(s)
        if not s.operational:
            raise SensorUnavailable(name, "is non-operational")
        if isinstance(s, PhysicalSensor):
            return self._read_physical(s, t, request)
        return self._evaluate(s, t, request)

    def _read_physical(self, s: PhysicalSensor, t: float, request: Request) -> tuple[Frame, int]:
        index = s.sample_index(t)
        key = (index, request.key)
        hit = self._cache.get(s.name)
        if hit is not None and hit.key == key:
            if self._trace is not None:
                self._trace[s.name] = hit.cost
            return hit.frame, hit.serial
        known = self._failed.get(s.name, {}).get(key)
        if known is not None:
            raise SensorUnavailable(s.name, known)
        try:
            frame, rows = s.read(index, request, pose=self.pose, T_world_base=self.T_world_base, cache=self.cache)
        except EndOfStream:
            raise  # a finite source ran out: the caller's loop ends, no sensor failed
        except Exception as exc:  # any driver fault is a sensor failure: consumers fall back to alternates
            self.counts[s.name] += 1
            self._log(FAILURE, s.name, f"driver {s.driver_name or s.driver.describe()} failed: {_why(exc)}",
                      stamp=t)
            reason = f"failed: its driver raised {_why(exc)}"
            self._remember_failure(s.name, key, reason)
            raise SensorUnavailable(s.name, reason) from exc
        self.counts[s.name] += 1
        self.acquired[s.name] += rows
        entry = _Entry(key, frame, next(self._serial), rows)
        self._cache[s.name] = entry
        if self._trace is not None:
            self._trace[s.name] = rows
        return frame, entry.serial

    def _evaluate(self, s: LogicalSensor, t: float, request: Request) -> tuple[Frame, int]:
        reasons = []
        for k, alt in enumerate(s.alternates):
            label = "the primary" if k == 0 else f"alternate {k}"
            inputs, serials = {}, []
            try:
                for role, src in alt.inputs.items():
                    fr, ser = self._pull(src, t, request)
                    inputs[role] = fr
                    serials.append(ser)
            except SensorUnavailable as exc:
                reasons.append(f"{label} ({alt.describe()}): input {exc.sensor!r} {exc.reason}")
                continue
            key = (k, tuple(serials), request.key)
            hit = self._cache.get(s.name)
            if hit is not None and hit.key == key:
                return hit.frame, hit.serial
            known = self._failed.get(s.name, {}).get(key)
            if known is not None:
                reasons.append(known)
                continue
            ctx = Context(sensor=s.name, base_frame=self.base_frame, pose=self.pose, request=request,
                          base_dir=self.base_dir, cache=self.cache)
            try:
                out = alt.program.run(inputs, alt.settings, ctx)
                vector = s.output if s.output is not None else self._vectors.get(s.name)
                if vector is not None:
                    out = conform(out, vector, where=f"sensor {s.name!r}")
            except Exception as exc:  # Henderson's fault tolerance: a failing program hands over to the next
                self.counts[s.name] += 1
                msg = f"{label} ({alt.describe()}) failed: {_why(exc)}"
                self._log(FAILURE, s.name, msg, stamp=t)
                self._remember_failure(s.name, key, msg)
                reasons.append(msg)
                continue
            self.counts[s.name] += 1
            if self._vectors.get(s.name) is None:
                self._vectors[s.name] = out.schema  # the first frame fixes an undeclared vector
            if s.active != k:
                if k > 0:
                    self._log(ALTERNATE, s.name, f"switched to alternate {k} ({alt.describe()}) because "
                              + "; ".join(reasons), stamp=t, alternate=k)
                elif s.active is not None:
                    self._log(PRIMARY, s.name, f"back to the primary ({alt.describe()})", stamp=t, alternate=0)
                s.active = k
            entry = _Entry(key, out, next(self._serial))
            self._cache[s.name] = entry
            return out, entry.serial
        s.active = None
        why = "; ".join(reasons)
        self._log(FAILURE, s.name, f"no alternate could deliver: {why}", stamp=t)
        raise SensorUnavailable(s.name, f"could not deliver: {why}")

    def _remember_failure(self, name: str, key: tuple, reason: str) -> None:
        known = self._failed.setdefault(name, {})
        if len(known) >= 16:  # only the latest frames matter
            known.pop(next(iter(known)))
        known[key] = reason

    def start_trace(self) -> None:
        """Start recording which physical frames acquisitions use (fresh or cached), with their cost."""
        self._trace = {}

    def stop_trace(self) -> dict[str, int]:
        """The physical sensors used since :meth:`start_trace`, with the points their frames cost."""
        out, self._trace = self._trace or {}, None
        return out

    def plan(self, name: str) -> list[str]:
        """The sensors an acquisition of ``name`` would run now (operational primaries, or the first alternate
        whose inputs are all available), inputs first. It reads no data: a program that would fail is not
        foreseen."""
        out: list[str] = []

        def ok(n) -> bool:
            s = self._sensors.get(n)
            if s is None or not s.operational:
                return False
            if isinstance(s, PhysicalSensor):
                if n not in out:
                    out.append(n)
                return True
            for alt in s.alternates:
                mark = len(out)
                if all(ok(src) for src in alt.sources):
                    if n not in out:
                        out.append(n)
                    return True
                del out[mark:]
            return False

        ok(name)
        return out

    # ------------------------------------------------------------------------------------ reconfiguring
    def add_sensor(self, sensor: Sensor | PhysicalSpec | LogicalSpec) -> None:
        """Add a sensor (or build one from a declaration) at run time; the graph is re-validated (and left
        unchanged if that fails)."""
        if sensor.name in self._sensors:
            raise ConfigError(f"a sensor named {sensor.name!r} exists; use replace_sensor")
        if isinstance(sensor, (PhysicalSpec, LogicalSpec)):
            sensor = self.build_sensor(sensor)
        if sensor.name in self._sensors:
            raise ConfigError(f"a sensor named {sensor.name!r} exists; use replace_sensor")
        self._sensors[sensor.name] = sensor
        was_removed = sensor.name in self._removed
        self._removed.discard(sensor.name)
        try:
            self.validate()
        except MksError:
            del self._sensors[sensor.name]
            if was_removed:
                self._removed.add(sensor.name)
            self.validate()
            raise
        self._invalidate()
        self._log(ADDED, sensor.name, sensor.describe())

    def remove_sensor(self, name: str, *, force: bool = False) -> None:
        """Remove a sensor at run time.

        A sensor that others read is removed only with ``force=True``; their alternates that read it then count
        as unavailable, so the next alternate takes over.
        """
        self.sensor(name)
        users = self.consumers(name)
        models = [m for m, spec in self.models.items() if spec.sensor == name]
        if (users or models) and not force:
            raise ConfigError(f"sensor {name!r} is read by {users + [f'model {m}' for m in models]}; pass "
                              f"force=True to remove it anyway (their alternates that read it become unavailable)")
        old = self._sensors.pop(name)
        self._cache.pop(name, None)
        if isinstance(old, PhysicalSensor):
            old.driver.close()
        if users or models:
            self._removed.add(name)
        self.validate()
        self._invalidate()
        self._log(REMOVED, name, "removed" + (f"; consumers {users} fall back to alternates" if users else ""))

    def replace_sensor(self, name: str, sensor: Sensor | PhysicalSpec | LogicalSpec) -> None:
        """Swap in a new definition (or one built from a declaration) under the same name, keeping its
        consumers (re-validated; unchanged on failure)."""
        old = self.sensor(name)
        if sensor.name != name:
            raise ConfigError(f"replace_sensor: the new sensor is named {sensor.name!r}, expected {name!r}")
        if isinstance(sensor, (PhysicalSpec, LogicalSpec)):
            sensor = self.build_sensor(sensor)
        self._sensors[name] = sensor
        try:
            self.validate()
        except MksError:
            self._sensors[name] = old
            self.validate()
            if isinstance(sensor, PhysicalSensor) and sensor.driver is not getattr(old, "driver", None):
                sensor.driver.close()
            raise
        if isinstance(old, PhysicalSensor) and old.driver is not getattr(sensor, "driver", None):
            old.driver.close()
        self._unhealthy.discard(name)
        self._invalidate()
        self._log(REPLACED, name, sensor.describe())

    def set_operational(self, name: str, operational: bool, *, reason: str = "") -> None:
        """Mark a sensor operational or not; consumers switch to alternates within the next frame."""
        s = self.sensor(name)
        self._unhealthy.discard(name)  # an explicit decision overrides the driver's last report
        if s.operational == bool(operational):
            return
        s.operational = bool(operational)
        self._invalidate()
        tail = f": {reason}" if reason else ""
        self._log(ENABLED if operational else DISABLED, name,
                  ("marked operational" if operational else "marked non-operational") + tail)

    def set_params(self, name: str, params: Mapping, *, alternate: int = 0) -> None:
        """Change parameters at run time (the ROS parameter server's role): a logical sensor's program
        parameters (of its primary, or of ``alternate``), or a physical sensor's driver parameters."""
        s = self.sensor(name)
        where = f"set_params({name!r})"
        if isinstance(s, PhysicalSensor):
            merged = {**s.params, **params}
            drv = make_driver(s.driver_name, merged, base_dir=self.base_dir, where=where)
            old, s.driver, s.params = s.driver, drv, merged
            old.close()
        else:
            if not 0 <= alternate < len(s.alternates):
                raise ConfigError(f"{where}: sensor has no alternate {alternate}")
            alt = s.alternates[alternate]
            raw = {**dataclasses.asdict(alt.settings), **params}
            new = Alternate(alt.program, alt.program.make_settings(raw, where=where), alt.inputs, alt.where)
            old = s.alternates[alternate]
            s.alternates[alternate] = new
            try:
                self.validate()
            except MksError:
                s.alternates[alternate] = old
                raise
        self._invalidate()
        self._log(PARAMS, name, ", ".join(f"{k}={v!r}" for k, v in params.items()))

    def _invalidate(self) -> None:
        self._cache.clear()
        self._failed.clear()

    # ------------------------------------------------------------------------------------------- events
    def _log(self, kind: str, sensor: str, message: str, *, stamp: float | None = None,
             alternate: int | None = None) -> None:
        self.events.append(Event(self.now if stamp is None else stamp, kind, sensor, message, alternate))

    # -------------------------------------------------------------------------------------------- tasks
    def run_task(self, name: str | None = None, **kwargs):
        """Run a task of the spec (the only one when ``name`` is None); see :func:`mks.sensors.task.run_task`."""
        from mks.sensors.task import run_task

        return run_task(self, name, **kwargs)

    # ---------------------------------------------------------------------------------------- listings
    def describe(self) -> list[str]:
        """One line per sensor, inputs first."""
        lines = []
        for n in self.topological_order():
            s = self._sensors[n]
            vec = self._vectors.get(n)
            lines.append(s.describe() + (f" -> ({', '.join(vec)})" if vec is not None else ""))
        return lines

    def to_dot(self) -> str:
        """The sensor graph in Graphviz DOT: physical sensors as boxes, logical ones as ellipses, models as
        notes; primary inputs solid, alternates dashed; non-operational sensors grey."""
        lines = ["digraph mks {", "  rankdir=LR;", '  node [fontname="Helvetica"];']
        for n, s in self._sensors.items():
            shape = "box" if isinstance(s, PhysicalSensor) else "ellipse"
            style = 'style="filled", fillcolor="#dce9f7"' if isinstance(s, PhysicalSensor) else 'style="solid"'
            if not s.operational:
                style = 'style="dashed", color="grey", fontcolor="grey"'
            label = n if isinstance(s, PhysicalSensor) else f"{n}\\n{s.primary.program.name}"
            lines.append(f'  "{n}" [shape={shape}, {style}, label="{label}"];')
        for n, s in self._sensors.items():
            if isinstance(s, LogicalSensor):
                for k, alt in enumerate(s.alternates):
                    for role, src in alt.inputs.items():
                        attrs = [] if k == 0 else ["style=dashed", f'label="alt {k}"']
                        lines.append(f'  "{src}" -> "{n}"' + (f" [{', '.join(attrs)}]" if attrs else "") + ";")
        for mn, m in self.models.items():
            lines.append(f'  "model:{mn}" [shape=note, label="{mn}\\n({m.kind} model)"];')
            if m.sensor:
                lines.append(f'  "{m.sensor}" -> "model:{mn}" [style=dotted];')
        lines.append("}")
        return "\n".join(lines) + "\n"


def _why(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return text if isinstance(exc, MksError) else f"{type(exc).__name__}: {text}"


def _close(name: str, options: Iterable[str]) -> str:
    import difflib

    hint = difflib.get_close_matches(name, list(options), n=1)
    return f" (did you mean {hint[0]!r}?)" if hint else f"; sensors are {sorted(options)}"

"""The kernel's own cost: what the sensor graph adds on top of the programs it runs, and active acquisition.

Cases:

1. A cached acquisition: ``acquire`` of the end of a chain of 5 logical sensors when every frame is cached (the
   per-call overhead of the graph walk and the cache keys).
2. A new frame through that chain (100k points; each program a ``to_base`` transform), against calling the same
   transforms directly (the peer "direct calls"): the kernel's overhead per frame.
3. Fusion of a 100k-point laser frame and a 100k-point stereo frame in the base frame, with precision coercion,
   against the same transforms and a plain ``numpy.concatenate`` without coercion (peer "numpy").
4. The bundled ``active-search`` example: each pass's time; the notes give the points acquired per pass.
"""
from __future__ import annotations

import numpy as np

from bench.harness import Measurement, measure
from mks.frame import Frame
from mks.schema import FieldSchema
from mks.sensors.fusion import fuse
from mks.sensors.kernel import Kernel
from mks.sensors.logical import Alternate, LogicalSensor
from mks.sensors.physical import Driver, PhysicalSensor
from mks.sensors.spec import example_path
from mks.transform import from_rotation_translation, transform_points


class _Memory(Driver):
    """Delivers one in-memory frame (no I/O in the timing)."""

    def __init__(self, frame):
        self.frame = frame

    def read(self, acq):
        return self.frame


def _chain(n_points: int, depth: int = 5) -> Kernel:
    rng = np.random.default_rng(0)
    frame = Frame.from_xyz(rng.random((n_points, 3)).astype(np.float32))
    k = Kernel()
    T = from_rotation_translation(np.eye(3), [0.1, 0.0, 0.0])
    k.add_sensor(PhysicalSensor("cam", _Memory(frame), T_base_sensor=T, rate=1000.0))
    prev = "cam"
    for i in range(depth):
        k.add_sensor(LogicalSensor(f"l{i}", [Alternate.build("to_base", [prev])]))
        prev = f"l{i}"
    return k


def run(quick: bool = False):
    n = 20_000 if quick else 100_000
    rows: list[Measurement] = []
    notes: list[str] = []

    k = _chain(n)
    k.acquire("l4")
    rows.append(measure("cached acquire, 5-sensor chain", "mks Kernel.acquire", lambda: k.acquire("l4"),
                        repeat=200, is_mks=True))

    def new_frame():
        k.tick(0.001)
        return k.acquire("l4")

    frame = k.sensors["cam"].driver.frame
    T = k.sensors["cam"].T_base_sensor

    def direct():
        fr = frame.with_meta(frame_id="cam")
        for _ in range(5):
            fr = fr.transformed(T if fr.frame_id == "cam" else np.eye(4), frame_id="base")
        return fr

    case = f"new frame, 5-sensor chain, {n // 1000}k points"
    rows.append(measure(case, "mks Kernel.acquire", new_frame, repeat=20, is_mks=True))
    rows.append(measure(case, "direct calls", direct, repeat=20))

    rng = np.random.default_rng(1)
    fine = [FieldSchema(c, "float32", unit="m", resolution=0.001) for c in "xyz"]
    coarse = [FieldSchema(c, "float32", unit="m", resolution=0.01) for c in "xyz"]
    a = rng.uniform(-2, 2, (n, 3)).astype(np.float32)
    b = rng.uniform(-2, 2, (n, 3)).astype(np.float32)
    laser = Frame({c: a[:, i] for i, c in enumerate("xyz")}, schema=fine, frame_id="laser")
    stereo = Frame({c: b[:, i] for i, c in enumerate("xyz")}, schema=coarse, frame_id="stereo")
    Tl = from_rotation_translation(np.eye(3), [0.1, 0, 1.5])
    Ts = from_rotation_translation(np.eye(3), [0.0, 0.05, 1.5])
    case = f"fuse 2 x {n // 1000}k points, coerce to 1 cm"
    rows.append(measure(case, "mks fuse", lambda: fuse([laser, stereo], [Tl, Ts]), repeat=10, is_mks=True))
    rows.append(measure(case, "numpy (no coercion)",
                        lambda: np.concatenate([transform_points(Tl, a), transform_points(Ts, b)]), repeat=10,
                        note="transform + concatenate only"))

    if not quick:
        ka = Kernel.load(example_path("active-search"))
        res = ka.run_task("find_ball")  # warm: loads the scene, builds the ray-casting structures
        notes.append(f"active-search points acquired per pass: {res.acquired_points} (answer stable: "
                     f"{res.stable})")
        import time

        ka2 = Kernel.load(example_path("active-search"))
        t0 = time.perf_counter()
        res2 = ka2.run_task("find_ball")
        total = time.perf_counter() - t0
        notes.append(f"active-search, one run of {len(res2.passes)} passes: {total:.2f} s")
    return rows, notes

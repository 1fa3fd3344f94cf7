"""Helpers of the distributed tests: free loopback ports, station processes stopped by their own pid, waiting for
liveliness tokens, and small spec files served by the ``file`` driver."""
from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from mks.frame import Frame
from mks.io import write
from mks.schema import FieldSchema

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A TCP port that is free on 127.0.0.1 now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cloud(n: int, *, seed: int = 0, offset=(0.0, 0.0, 0.0)) -> Frame:
    """A frame of n points with a schema that PointCloud2 alone cannot carry (units, ranges, resolution)."""
    rng = np.random.default_rng(seed)
    xyz = (rng.uniform(-1, 1, size=(n, 3)) + np.asarray(offset)).astype(np.float32)
    schema = [FieldSchema("x", "float32", unit="m", resolution=0.0005), FieldSchema("y", "float32", unit="m"),
              FieldSchema("z", "float32", unit="m"),
              FieldSchema("intensity", "float32", valid_min=0.0, valid_max=1.0, resolution=0.001)]
    return Frame.from_xyz(xyz, fields={"intensity": rng.uniform(0, 1, n).astype(np.float32)}, schema=schema)


def write_station_spec(folder: Path, sensors: dict[str, tuple[Frame, float]], *, name: str = "stations") -> Path:
    """A spec whose physical sensors read one npz file each (``file`` driver) at the given rates."""
    lines = [f'[spec]\nname = "{name}"\n']
    for k, (sensor, (frame, rate)) in enumerate(sensors.items()):
        write(frame, folder / f"{sensor}.npz")
        lines.append(f'[physical.{sensor}]\ndriver = "file"\nrate = {rate}\n'
                     f'pose = {{ translation = [{0.5 + k}, -0.25, 1.5], rpy_deg = [0.0, 25.0, {90 * k + 10}] }}\n'
                     f'params = {{ path = "{sensor}.npz" }}\n')
    path = folder / f"{name}.toml"
    path.write_text("\n".join(lines))
    return path


class StationProcess:
    """An ``mks station`` process; :meth:`stop` ends it by its own pid."""

    def __init__(self, args: list[str], log: Path):
        self.log = log
        self._fh = open(log, "wb")
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen([sys.executable, "-m", "mks", "station", *args], stdout=self._fh,
                                     stderr=subprocess.STDOUT, cwd=ROOT, env=env)
        self.pid = self.proc.pid

    def kill9(self) -> None:
        os.kill(self.pid, signal.SIGKILL)
        self.proc.wait(10)

    def terminate(self, timeout: float = 15.0) -> int:
        """SIGTERM and wait; the exit status."""
        if self.proc.poll() is None:
            os.kill(self.pid, signal.SIGTERM)
        return self.proc.wait(timeout)

    def stop(self) -> None:
        if self.proc.poll() is None:
            try:
                os.kill(self.pid, signal.SIGTERM)
                self.proc.wait(10)
            except (subprocess.TimeoutExpired, ProcessLookupError):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self.pid, signal.SIGKILL)
                self.proc.wait(10)
        self._fh.close()

    def output(self) -> str:
        self._fh.flush()
        return self.log.read_text(errors="replace")


def wait_token(session, key: str, *, timeout: float = 30.0, proc: StationProcess | None = None) -> None:
    """Wait until the liveliness token ``key`` is alive (a station has delivered its first frame)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc is not None and proc.proc.poll() is not None:
            raise AssertionError(f"station exited with {proc.proc.returncode}:\n{proc.output()}")
        if any(r.ok is not None for r in session.liveliness().get(key, timeout=1.0)):
            return
        time.sleep(0.1)
    raise AssertionError(f"no token {key} within {timeout} s" + (f":\n{proc.output()}" if proc else ""))


def client(port: int, **kw):
    """A Zenoh session connected to a station on 127.0.0.1:port, with the project's defaults."""
    from mks.net import SessionSettings, open_session

    return open_session(SessionSettings(connect=(f"tcp/127.0.0.1:{port}",), **kw))

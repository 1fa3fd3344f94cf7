"""Distributed sensing over Zenoh on loopback: a station's 300k-point frames against raw ``put`` of the same bytes.

Each side runs in a publisher process that connects to this process's subscriber, with the same QoS (reliable,
blocking congestion control):

- **mks**: a :class:`~mks.sensors.station.Station` over a ``file`` sensor of 300k points (x y z intensity), each
  frame acquired through the kernel, encoded (ROS 2 CDR PointCloud2 + JSON header) and published; the subscriber decodes
  every frame back into a :class:`~mks.frame.Frame` (more than the ``zenoh`` driver does, which decodes only the
  frames the kernel reads). Two sources of the same points: a binary PCD file, whose frame is a view on the file's
  point records (laid out as PointCloud2 lays them, in a ``bytes`` object of their own, so each frame's points are
  written straight into the shared-memory buffer: one copy, see :func:`mks.net.codec.encode_frame_parts`), and an
  npz file, whose frame holds one array per field (interleaved into a payload buffer on every frame, which is then
  copied into shared memory). The ``file`` driver keeps the file's frame in memory, as a sensor's driver holds its latest frame; every
  published frame is still encoded anew: its stamp, points and ``is_dense`` are written into the payload (a buffer
  Zenoh has finished copying may be written over, but no encoded bytes are reused);
  The station puts each payload from its shared-memory pool (:mod:`mks.net.shm`), as it does by default;
- **raw zenoh put**: the same payload bytes, serialized once, put with a small JSON attachment; the subscriber
  takes the bytes;
- **raw zenoh put from shared memory**: the same, each put from a fresh shared-memory buffer holding a copy of the
  bytes: the cost floor of a publisher that writes each frame once (as mks does for the PCD source; for the npz
  source it writes it twice, encoding it, then into the pool, because a Zenoh shared-memory buffer takes only
  ``bytes`` from Python, not a numpy view).

Each burst also reports the CPU time per frame of the publisher process (all its threads) and of the subscriber.

Cases: *throughput* (frames sent back to back; the time per frame, the median of bursts that alternate between
mks and raw, with frames/s and MB/s in the note) and
*latency* at 10 Hz (p50 and p99 from acquisition, or from just before ``put`` for raw, to arrival after
decoding). Targets: mks at least 0.8x raw throughput, p99 at most 2x raw.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench.harness import Measurement

N_POINTS = 300_000
ROOT = Path(__file__).resolve().parents[1]


def _cloud(n: int):
    from mks.frame import Frame

    rng = np.random.default_rng(0)
    xyz = rng.uniform(-10, 10, size=(n, 3)).astype(np.float32)
    return Frame.from_xyz(xyz, fields={"intensity": rng.uniform(0, 1, n).astype(np.float32)})


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ------------------------------------------------------------------------------------------------ publishers
def _wait_matching(pub, timeout: float = 20.0) -> None:
    end = time.monotonic() + timeout
    while not pub.matching_status.matching and time.monotonic() < end:
        time.sleep(0.01)


def _report_cpu(c0: float, frames: int) -> None:
    """The publisher process's CPU time per frame (all its threads: encoding, the sender, Zenoh's), for the
    subscriber to read from this process's stdout."""
    print(json.dumps({"cpu_per_frame_s": (time.process_time() - c0) / max(frames, 1)}), flush=True)


def _publish_raw(port: int, spec: Path, frames: int, rate: float, shm: bool = False) -> None:
    """Put the same payload ``frames`` times; with ``shm``, each put from a fresh shared-memory buffer holding a
    copy of it (what a publisher that writes its bytes once, into shared memory, pays)."""
    import zenoh

    from mks.io import read
    from mks.net import SessionSettings, open_session
    from mks.ros.pointcloud2 import serialize_pointcloud2

    payload = serialize_pointcloud2(read(spec.with_name("lidar.npz")), stamp_ns=0, frame_id="lidar")
    session = open_session(SessionSettings(connect=(f"tcp/127.0.0.1:{port}",)))
    pub = session.declare_publisher("bench/raw", congestion_control=zenoh.CongestionControl.BLOCK,
                                    reliability=zenoh.Reliability.RELIABLE)
    _wait_matching(pub)
    pool = None
    if shm:
        from mks.net.shm import ShmPool

        pool, payload = ShmPool(), bytearray(payload)
    t0 = time.monotonic()
    c0 = time.process_time()
    for seq in range(frames):
        if rate:
            time.sleep(max(0.0, t0 + seq / rate - time.monotonic()))
        att = json.dumps({"seq": seq, "stamp_ns": time.time_ns()}).encode()
        pub.put(payload if pool is None else pool.wrap(payload), attachment=att)
    _report_cpu(c0, frames)
    time.sleep(0.5)
    session.close()


def _publish_mks(port: int, spec: Path, frames: int, rate: float) -> None:
    from mks.net import SessionSettings
    from mks.sensors.station import Station
    from mks.sensors.kernel import Kernel

    kernel = Kernel.load(spec)
    station = Station(kernel, name="bench", session=SessionSettings(listen=(f"tcp/127.0.0.1:{_free_port()}",),
                                                                  connect=(f"tcp/127.0.0.1:{port}",)))
    station.start()
    station.publish("lidar", 0)  # warm up (the typestore, the file cache); the subscriber may not see it
    _wait_matching(station._served["lidar"].publisher)
    t0 = time.monotonic()
    c0 = time.process_time()
    for k in range(frames):
        if rate:
            time.sleep(max(0.0, t0 + k / rate - time.monotonic()))
        station.publish("lidar", k + 1)
    _report_cpu(c0, frames)
    time.sleep(0.5)
    station.close()
    kernel.close()


# ----------------------------------------------------------------------------------------------- subscriber
def _receive(impl: str, frames: int, rate: float, spec: Path) -> dict:
    """Run a publisher process for ``impl`` ("mks" or "raw", serving ``spec``) and collect arrival times here;
    returns timing statistics."""
    import zenoh

    from mks.net import SessionSettings, decode_frame, open_session

    port = _free_port()
    session = open_session(SessionSettings(listen=(f"tcp/127.0.0.1:{port}",)))
    arrivals: list[tuple[float, int, int, float]] = []  # (arrival monotonic, latency ns, bytes, process CPU s)
    done = threading.Event()
    # The mks publisher sends one warm-up frame first, which may or may not arrive: count what the run sends.
    key = "bench/raw" if impl.startswith("raw") else "mks/bench/lidar"

    def on_sample(sample: zenoh.Sample) -> None:
        if impl.startswith("raw"):
            data = sample.payload.to_bytes()
            stamp = json.loads(sample.attachment.to_bytes())["stamp_ns"]
            size = len(data)
        else:
            frame, header = decode_frame(sample.payload.to_bytes(), sample.attachment.to_bytes())
            stamp, size = header.stamp_ns, len(sample.payload)
            if header.seq == 0:  # the warm-up frame
                return
        now = time.time_ns()
        arrivals.append((time.monotonic(), now - stamp, size, time.process_time()))
        if len(arrivals) >= frames:
            done.set()

    sub = session.declare_subscriber(key, on_sample)
    proc = subprocess.Popen([sys.executable, "-m", "bench.bench_distributed", "--publish", impl, "--port",
                             str(port), "--spec", str(spec), "--frames", str(frames), "--rate", str(rate)],
                            cwd=ROOT, stdout=subprocess.PIPE, text=True)
    out = ""
    try:
        done.wait(120)
    finally:
        try:
            out, _ = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        sub.undeclare()
        session.close()
    if len(arrivals) < 2:
        raise RuntimeError(f"{impl}: only {len(arrivals)} frame(s) arrived")
    t = np.array([a[0] for a in arrivals])
    lat = np.array([a[1] for a in arrivals]) / 1e9
    per_frame = (t[-1] - t[0]) / (len(t) - 1)
    pub_cpu = next((json.loads(line)["cpu_per_frame_s"] for line in reversed(out.splitlines())
                    if line.startswith("{")), float("nan"))
    return {"frames": len(arrivals), "per_frame_s": per_frame, "bytes": arrivals[0][2],
            "p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
            "pub_cpu": pub_cpu, "sub_cpu": (arrivals[-1][3] - arrivals[0][3]) / (len(t) - 1)}


_SOURCES = {"mks": "lidar.pcd", "mks-columns": "lidar.npz"}
_LABELS = {"mks": "mks station, PCD source (records) -> decoded Frame",
           "mks-columns": "mks station, npz source (columns) -> decoded Frame", "raw": "raw zenoh put -> bytes",
           "raw-shm": "raw zenoh put from shared memory -> bytes"}


def run(quick: bool = False):
    n = 50_000 if quick else N_POINTS
    burst, paced = (10, 10) if quick else (200, 200)  # p99 of 200 paced frames, not the maximum of a few
    rounds = 1 if quick else 7
    from mks.io import read, write

    rows: list[Measurement] = []
    notes: list[str] = []
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        cloud = _cloud(n)
        write(cloud, Path(tmp) / "lidar.npz")
        write(cloud, Path(tmp) / "lidar.pcd", encoding="binary")
        specs = {}
        for impl, source in (*_SOURCES.items(), ("raw", "lidar.npz"), ("raw-shm", "lidar.npz")):
            specs[impl] = Path(tmp) / f"{impl}.toml"
            specs[impl].write_text('[spec]\nname = "bench"\n\n[physical.lidar]\ndriver = "file"\nrate = 10.0\n'
                                   f'params = {{ path = "{source}" }}\n')
        # Bursts alternate between the three, so that a change in the machine's load falls on all alike.
        bursts: dict[str, list[dict]] = {"mks": [], "mks-columns": [], "raw": [], "raw-shm": []}
        for _ in range(rounds):
            for impl in bursts:
                bursts[impl].append(_receive(impl, burst, 0.0, specs[impl]))
        paced_runs = {impl: _receive(impl, paced, 10.0, specs[impl]) for impl in bursts}
        rows += _codec_rows(read(Path(tmp) / "lidar.npz"), read(Path(tmp) / "lidar.pcd"), quick)
    load1 = os.getloadavg()[0]
    case = f"{n // 1000}k-point frame"
    per_frame = {impl: float(np.median([b["per_frame_s"] for b in runs])) for impl, runs in bursts.items()}
    for impl, runs in bursts.items():
        mb = runs[0]["bytes"] / 2**20
        pub_cpu = np.median([b["pub_cpu"] for b in runs]) * 1e3
        sub_cpu = np.median([b["sub_cpu"] for b in runs]) * 1e3
        rows.append(Measurement(f"throughput, {case} (time per frame)", _LABELS[impl], per_frame[impl],
                                sum(b["frames"] for b in runs), f"{1 / per_frame[impl]:.1f} frames/s, "
                                f"{mb / per_frame[impl]:.0f} MB/s; CPU per frame: publisher {pub_cpu:.2f} ms, "
                                f"subscriber {sub_cpu:.2f} ms", is_mks=impl.startswith("mks")))
    for q in ("p50", "p99"):
        for impl, lat in paced_runs.items():
            rows.append(Measurement(f"latency {q} at 10 Hz, {case}", _LABELS[impl], lat[q], lat["frames"],
                                    is_mks=impl.startswith("mks")))
    r = paced_runs["raw"]
    notes.append(f"payload {bursts['mks'][0]['bytes'] / 2**20:.2f} MiB per frame (PointCloud2 CDR, x y z intensity "
                 f"float32); the mks subscriber decodes every frame into a Frame (views on the received bytes)")
    for impl in _SOURCES:
        each = ", ".join(f"{rb['per_frame_s'] / mb_['per_frame_s']:.2f}"
                         for mb_, rb in zip(bursts[impl], bursts["raw"]))
        notes.append(f"{_LABELS[impl].split(' -> ')[0]}: throughput mks / raw = "
                     f"{per_frame['raw'] / per_frame[impl]:.2f} (target >= 0.8; median of {rounds} alternating "
                     f"bursts of {burst} frames, per burst: {each}); p99 latency mks / raw = "
                     f"{paced_runs[impl]['p99'] / r['p99']:.2f} (target <= 2); throughput against raw put from "
                     f"shared memory = {per_frame['raw-shm'] / per_frame[impl]:.2f}")
    notes.append(f"load average {load0:.1f} at the start, {load1:.1f} at the end ({os.cpu_count()} CPUs)")
    return rows, notes


def _codec_rows(columns, records, quick: bool) -> list[Measurement]:
    """In one process: the station's encoding (of a frame of columns and of one of records) and the subscriber's
    decoding of one frame, against a plain copy of the payload's bytes (what raw Zenoh does on each side)."""
    from bench.harness import measure
    from mks.net import decode_frame, encode_frame

    T = np.eye(4)

    def encoder(frame):
        return lambda: encode_frame(frame, station="bench", sensor="lidar", seq=1, stamp_ns=time.time_ns(),
                                    T_world_sensor=T)

    payload, att = encoder(columns)()
    raw = bytes(payload)
    case = f"one {columns.n // 1000}k-point frame, in process"
    repeat = 5 if quick else 30
    return [measure(case, "mks encode_frame, columns (Frame -> CDR payload + header)", encoder(columns),
                    repeat=repeat, is_mks=True),
            measure(case, "mks encode_frame, records (Frame -> CDR payload + header)", encoder(records),
                    repeat=repeat, is_mks=True),
            measure(case, "mks decode_frame (payload -> Frame of views)", lambda: decode_frame(raw, att),
                    repeat=repeat, is_mks=True),
            measure(case, "bytes(payload) (one copy)", lambda: bytes(payload), repeat=repeat)]


def _main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--publish", choices=["mks", "mks-columns", "raw", "raw-shm"], required=True)
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--spec", type=Path, required=True)
    parser.add_argument("--frames", type=int, required=True)
    parser.add_argument("--rate", type=float, default=0.0)
    a = parser.parse_args()
    if a.publish.startswith("raw"):
        _publish_raw(a.port, a.spec, a.frames, a.rate, shm=a.publish == "raw-shm")
    else:
        _publish_mks(a.port, a.spec, a.frames, a.rate)


if __name__ == "__main__":
    _main()


def profile_case(quick: bool = False):
    """A station's main thread publishing 200 frames of 300k points (PCD source) to a session with no subscriber:
    acquisition and encoding; the sender thread's copy into shared memory and Zenoh's threads are not in a
    cProfile summary (they show as the main thread's waits)."""
    from mks.io import write
    from mks.net import SessionSettings
    from mks.sensors.kernel import Kernel
    from mks.sensors.station import Station

    tmp = Path(tempfile.mkdtemp())
    write(_cloud(N_POINTS), tmp / "lidar.pcd", encoding="binary")
    spec = tmp / "s.toml"
    spec.write_text('[spec]\nname = "bench"\n\n[physical.lidar]\ndriver = "file"\nrate = 10.0\n'
                    'params = { path = "lidar.pcd" }\n')
    kernel = Kernel.load(spec)
    station = Station(kernel, name="bench", session=SessionSettings(listen=(f"tcp/127.0.0.1:{_free_port()}",)))
    station.start()
    count = [0]

    def publish():
        for _ in range(200):
            count[0] += 1
            station.publish("lidar", count[0])

    return "station.publish, 200 frames of 300k points (PCD source), no subscriber", publish

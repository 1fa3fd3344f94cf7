"""A station process serving file sensors over Zenoh on loopback, read by raw sessions and by the ``zenoh`` driver.

Oracles: the npz files the station serves (read back with mks.io) and the spec's poses; a brute-force crop of
the file's points for the region-of-interest queries.
"""
from __future__ import annotations

import time
import warnings

import numpy as np
import pytest

from _stations import StationProcess, client, cloud, free_port, wait_token, write_station_spec
from mks.io import read, write
from mks.net import decode_frame, encode_request
from mks.sensors.station import inside_box
from mks.sensors.driver import Request
from mks.sensors.kernel import Kernel
from mks.transform import invert, transform_points

N_A, N_B = 3000, 1200


@pytest.fixture(scope="module")
def station(tmp_path_factory):
    folder = tmp_path_factory.mktemp("station")
    spec = write_station_spec(folder, {"a": (cloud(N_A, seed=1), 5.0), "b": (cloud(N_B, seed=2, offset=(3, 0, 0)),
                                                                            5.0)})
    port = free_port()
    proc = StationProcess([str(spec), "--name", "st", "--listen", f"tcp/127.0.0.1:{port}"], folder / "station.log")
    try:
        session = client(port)
        try:
            wait_token(session, "mks/st/a/alive", proc=proc)
            wait_token(session, "mks/st/b/alive", proc=proc)
            yield {"folder": folder, "spec": spec, "port": port, "proc": proc, "session": session,
                   "T_base": {n: Kernel.load(spec).sensor(n).T_base_sensor for n in ("a", "b")}}
        finally:
            session.close()
    finally:
        proc.stop()


def _kernel_spec(folder, port, *, mode="subscribe", output_a=None, extra_connect=(), max_payload_mb=64.0,
                 name="remote", logical=True):
    """A kernel spec reading sensors a and b of the station through the zenoh driver; cloud = a, else b."""
    connect = ", ".join(f'"{e}"' for e in (f"tcp/127.0.0.1:{port}", *extra_connect))
    out_a = f"output = {output_a}\n" if output_a else ""
    text = f"""
[spec]
name = "{name}"

[physical.a]
driver = "zenoh"
rate = 5.0
pose = {{ translation = [0.5, -0.25, 1.5], rpy_deg = [0.0, 25.0, 10.0] }}
{out_a}
[physical.a.params]
key = "mks/st/a"
mode = "{mode}"
timeout_ms = 3000
connect = [{connect}]
max_payload_mb = {max_payload_mb}

[physical.b]
driver = "zenoh"
rate = 5.0
params = {{ key = "mks/st/b", mode = "{mode}", timeout_ms = 3000, connect = [{connect}] }}

"""
    if logical:
        text += """
[logical.cloud]
inputs = ["a"]
program = "to_base"
output = ["x", "y", "z", "intensity"]

[[logical.cloud.alternates]]
inputs = ["b"]
program = "to_base"
"""
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path


def _same_fields(got, want):
    assert got.names == want.names
    assert got.schema == want.schema
    for n in want.names:
        assert got[n].tobytes() == want[n].tobytes(), n


def test_frames_arrive_bit_exact_with_schema_and_pose(station):
    want = read(station["folder"] / "a.npz")
    got = []
    sub = station["session"].declare_subscriber(
        "mks/st/a", lambda s: got.append((s.payload.to_bytes(), s.attachment.to_bytes())))
    try:
        end = time.monotonic() + 20
        while len(got) < 2 and time.monotonic() < end:
            time.sleep(0.05)
    finally:
        sub.undeclare()
    assert len(got) >= 2
    frames = [decode_frame(p, a) for p, a in got[:2]]
    for frame, header in frames:
        _same_fields(frame, want)
        assert frame.frame_id == "a" and header.station == "st" and header.sensor == "a"
        assert np.array_equal(header.T_world_sensor, station["T_base"]["a"])  # robot at the world origin
        assert header.acquired == N_A
    assert frames[1][1].seq == frames[0][1].seq + 1


def test_the_zenoh_driver_serves_a_remote_sensor_to_a_kernel(station, tmp_path):
    with Kernel.load(_kernel_spec(tmp_path, station["port"])) as k:
        frame = k.acquire("a")
        _same_fields(frame, read(station["folder"] / "a.npz"))
        assert frame.frame_id == "a"
        # In the base frame, through the kernel's own pose of the sensor.
        base = k.acquire("cloud")
        np.testing.assert_allclose(base.xyz, transform_points(k.sensor("a").T_base_sensor, frame.xyz), atol=1e-5)
        ok, reason = k.sensor("a").driver.health()
        assert ok and "station 'st' sensor 'a'" in reason
        assert not [e for e in k.events if e.kind in ("failure", "failed", "alternate")]


def test_a_query_with_an_roi_returns_only_points_inside_it(station, tmp_path):
    want = read(station["folder"] / "a.npz")
    lo, hi = np.array([-0.5, -0.8, -0.2]), np.array([0.6, 0.3, 0.9])
    replies = list(station["session"].get("mks/st/a/acquire", payload=encode_request(roi=(lo, hi)), timeout=10))
    assert len(replies) == 1 and replies[0].ok is not None
    frame, header = decode_frame(replies[0].ok.payload.to_bytes(), replies[0].ok.attachment.to_bytes())
    inside = inside_box(want.xyz, (lo, hi))
    assert 0 < frame.n == inside.sum() < want.n
    assert np.all((frame.xyz >= lo) & (frame.xyz <= hi))
    assert frame.xyz.tobytes() == want.xyz[inside].tobytes()  # exactly the brute-force crop
    assert header.acquired == N_A  # a file sensor cannot aim: the whole frame was read

    # Through a kernel in query mode: the request's ROI (base frame) goes to the station in the sensor frame.
    with Kernel.load(_kernel_spec(tmp_path, station["port"], mode="query")) as k:
        T = k.sensor("a").T_base_sensor
        base_lo, base_hi = np.array([0.0, -1.0, 1.0]), np.array([1.0, 0.0, 2.0])
        got = k.acquire("a", request=Request(roi=(base_lo, base_hi)))
        corners = np.array([[x, y, z] for x in (base_lo[0], base_hi[0]) for y in (base_lo[1], base_hi[1])
                            for z in (base_lo[2], base_hi[2])])
        c = transform_points(invert(T), corners)
        expect = inside_box(want.xyz, (c.min(axis=0), c.max(axis=0)))
        assert got.n == expect.sum() > 0
        assert got.xyz.tobytes() == want.xyz[expect].tobytes()
        assert k.acquire("a").n == N_A  # no ROI: the whole frame


def test_a_bad_request_is_refused_with_one_warning_and_the_station_keeps_running(station):
    session = station["session"]
    for body in (b"{not json", b'{"roi": {"min": [1, 1, 1], "max": [0, 0, 0]}}'):
        replies = list(session.get("mks/st/b/acquire", payload=body, timeout=10))
        assert len(replies) == 1 and replies[0].ok is None
        assert "query on mks/st/b/acquire" in replies[0].err.payload.to_string()
    replies = list(session.get("mks/st/b/acquire", payload=encode_request(), timeout=10))
    assert replies[0].ok is not None
    assert decode_frame(replies[0].ok.payload.to_bytes(), replies[0].ok.attachment.to_bytes())[0].n == N_B
    assert station["proc"].proc.poll() is None
    log = station["proc"].output()
    assert log.count("request dropped") == 1, log


def test_a_message_whose_attachment_does_not_parse_is_dropped_with_one_warning(station, tmp_path):
    from mks.net import SessionSettings, open_session

    port = free_port()  # the test's own session, which the driver also connects to, publishes the bad messages
    bad = open_session(SessionSettings(listen=(f"tcp/127.0.0.1:{port}",)))
    try:
        spec = _kernel_spec(tmp_path, station["port"], extra_connect=(f"tcp/127.0.0.1:{port}",))
        with Kernel.load(spec) as k:
            drv = k.sensor("a").driver
            k.acquire("a")
            start = drv.received
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                for att in (b"\xff\xfe not json", b'{"version": 1}', None):
                    if att is None:
                        bad.put("mks/st/a", b"payload without a header")
                    else:
                        bad.put("mks/st/a", b"x" * 100, attachment=att)
                end = time.monotonic() + 15
                while (drv.dropped < 3 or drv.received < start + 2) and time.monotonic() < end:
                    time.sleep(0.05)
            assert drv.dropped == 3
            assert drv.received >= start + 2  # good frames keep coming and are kept
            dropped = [w for w in caught if "message dropped" in str(w.message)]
            assert len(dropped) == 1 and "station 'st' sensor 'a'" in str(dropped[0].message)
            _same_fields(k.acquire("a", stamp=10.0), read(station["folder"] / "a.npz"))
    finally:
        bad.close()


@pytest.mark.parametrize("output, field, logical", [
    ('[{ name = "x", unit = "mm" }, "y", "z", "intensity"]', "x", False),  # the station says metres
    ('["x", "y", "z", "intensity", "rgb"]', "rgb", True),  # the station sends no colour
    ('["x", "y", "z", { name = "intensity", valid_max = 0.5 }]', "intensity", True),  # values up to 1
])
def test_a_frame_that_disagrees_with_the_declared_output_vector_is_refused(station, tmp_path, output, field,
                                                                           logical):
    from mks.sensors.kernel import SensorUnavailable

    with Kernel.load(_kernel_spec(tmp_path, station["port"], output_a=output, logical=logical)) as k:
        with pytest.raises(SensorUnavailable, match=repr(field)):
            k.acquire("a")
        fail = [e for e in k.events if e.kind == "failure" and e.sensor == "a"]
        assert len(fail) == 1 and repr(field) in fail[0].message
        if logical:
            assert k.acquire("cloud").n == N_B  # from the alternate: a's frame was never fused
            assert [e.alternate for e in k.events if e.kind == "alternate" and e.sensor == "cloud"] == [1]


def test_a_payload_above_the_limit_is_refused(station, tmp_path):
    spec = _kernel_spec(tmp_path, station["port"], max_payload_mb=0.01)  # 10 KiB; a's frames are ~48 kB
    with Kernel.load(spec) as k:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            frame = k.acquire("cloud")
        assert frame.n == N_B
        fail = [e for e in k.events if e.kind == "failure" and e.sensor == "a"]
        assert fail and "above the limit" in fail[0].message
        assert k.sensor("a").driver.refused >= 1


def test_an_in_process_station_refuses_oversized_frames_and_releases_its_token(tmp_path):
    from mks.sensors.station import Station
    from mks.net import SessionSettings

    spec = write_station_spec(tmp_path, {"a": (cloud(500, seed=3), 20.0)}, name="local")
    port = free_port()
    with Kernel.load(spec) as k:
        station = Station(k, name="loc", session=SessionSettings(listen=(f"tcp/127.0.0.1:{port}",)),
                          max_payload=1000)
        with station:
            with pytest.warns(UserWarning, match="frame not sent.*above the limit of 1000 bytes"):
                assert station.publish("a", 0) is False
            assert station.publish("a", 1) is False  # still refused, but warned only once
            station.max_payload = 1 << 20
            session = client(port)
            try:
                assert station.publish("a", 2) is True
                wait_token(session, "mks/loc/a/alive", timeout=10)
                assert station.run(frames=3) == 3
            finally:
                session.close()
        assert station.session is None


def test_a_station_serves_a_logical_sensor_in_its_base_frame(tmp_path):
    from mks.net import SessionSettings
    from mks.sensors.station import Station

    spec = write_station_spec(tmp_path, {"a": (cloud(400, seed=4), 4.0)}, name="logic")
    with open(spec, "a") as fh:
        fh.write('\n[logical.in_base]\ninputs = ["a"]\nprogram = "to_base"\n')
    port = free_port()
    with Kernel.load(spec) as k:
        station = Station(k, name="lg", sensors=["in_base"],
                          session=SessionSettings(listen=(f"tcp/127.0.0.1:{port}",)))
        with station:
            assert station.keys == {"in_base": "mks/lg/in_base"}
            assert station._served["in_base"].rate == 4.0  # the rate of the physical sensor below it
            payload, att = station.acquire_for("in_base")
        frame, header = decode_frame(payload, att)
        want = k.acquire("in_base", stamp=0.0)
        assert frame.frame_id == "base" and header.frame_id == "base"
        assert frame.xyz.tobytes() == want.xyz.tobytes()
        assert np.array_equal(header.T_world_sensor, np.eye(4))  # the base frame, robot at the world origin


@pytest.mark.parametrize("output, refused", [
    # the station's x is resolved to 0.5 mm: coarser than a declared 0.1 mm
    ('[{ name = "x", resolution = 0.0001 }, "y", "z", "intensity"]', True),
    # full float64 precision declared, float32 sent
    ('[{ name = "x", dtype = "float64" }, "y", "z", "intensity"]', True),
    # intensity resolved to 0.001, declared 0.0002
    ('["x", "y", "z", { name = "intensity", resolution = 0.0002 }]', True),
    # finer than declared (0.5 mm for 1 mm, 0.001 for 0.01): accepted and coerced to the declared vector
    ('[{ name = "x", unit = "m", resolution = 0.001 }, "y", "z", { name = "intensity", resolution = 0.01 }]', False),
])
def test_a_frame_coarser_than_the_declared_vector_is_refused_a_finer_one_is_coerced(station, tmp_path, output,
                                                                                    refused):
    from mks.sensors.kernel import SensorUnavailable

    want = read(station["folder"] / "a.npz")
    with Kernel.load(_kernel_spec(tmp_path, station["port"], output_a=output)) as k:
        if not refused:
            got = k.acquire("a")
            assert got.schema["x"].resolution == 0.001 and got.schema["intensity"].resolution == 0.01
            for n in ("x", "y", "z", "intensity"):
                assert got[n].tobytes() == want[n].tobytes(), n
            assert not [e for e in k.events if e.kind == "failure"]
            return
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with pytest.raises(SensorUnavailable, match="coarser"):
                k.acquire("a")
            fail = [e for e in k.events if e.kind == "failure" and e.sensor == "a"]
            assert len(fail) == 1
            assert "station 'st'" in fail[0].message and "sensor 'a'" in fail[0].message
            assert k.acquire("cloud").n == N_B  # from the alternate: a's frame was never fused
            assert k.sensor("a").driver.refused >= 1


def test_precision_rule_on_schemas():
    from mks.schema import FieldSchema, Schema
    from mks.sensors.drivers.zenoh import precision_mismatch

    def vec(**kw):
        return Schema([FieldSchema("v", **kw)])

    assert precision_mismatch(vec(resolution=0.01), vec(resolution=0.001)) is not None  # coarser
    assert precision_mismatch(vec(resolution=0.001), vec(resolution=0.01)) is None  # finer
    assert precision_mismatch(vec(resolution=0.01), vec(resolution=0.01)) is None  # equal
    assert precision_mismatch(vec(), vec(resolution=0.01)) is None  # a float32 resolves any step
    assert precision_mismatch(vec(dtype="int16"), vec(resolution=0.01)) is not None  # integer steps of 1
    assert precision_mismatch(vec(dtype="int16"), vec(resolution=2.0)) is None
    assert precision_mismatch(vec(dtype="float32"), vec(dtype="float64")) is not None
    assert precision_mismatch(vec(dtype="float64"), vec(dtype="float32")) is None  # finer: cast down
    assert precision_mismatch(vec(resolution=0.5), vec()) is None  # a declared 0 states no bound
    assert precision_mismatch(Schema([FieldSchema("w")]), vec(resolution=0.001)) is None  # missing: conform's job


def test_two_drivers_on_one_endpoint_share_one_session(station, tmp_path):
    from mks.net.session import shared_sessions

    with Kernel.load(_kernel_spec(tmp_path, station["port"], logical=False)) as k:
        da, db = k.sensor("a").driver, k.sensor("b").driver
        assert k.acquire("a").n == N_A and k.acquire("b").n == N_B
        session = da._session
        assert session is not None and session is db._session
        key = (da.session_settings, ())
        assert shared_sessions()[key] == 2
        da.close()
        assert shared_sessions()[key] == 1 and not session.is_closed()
        n = db.received
        end = time.monotonic() + 10
        while db.received <= n and time.monotonic() < end:  # b still receives on the shared session
            time.sleep(0.05)
        assert db.received > n
        db.close()
        assert key not in shared_sessions() and session.is_closed()


class _SlowPublisher:
    """A stand-in for a Zenoh publisher: records what it is given (a copy, as Zenoh takes one), slowly."""

    key_expr = "mks/test/a"

    def __init__(self, fail_on=()):
        self.got, self.fail_on = [], set(fail_on)

    def put(self, payload, *, attachment):
        time.sleep(0.002)
        if attachment in self.fail_on:
            raise RuntimeError("session closed")
        self.got.append((bytes(payload), attachment))


def test_the_sender_puts_every_message_in_order_and_recycles_buffers():
    from mks.sensors.station import _Sender

    pub, lines = _SlowPublisher(fail_on={b"7"}), []
    sender = _Sender(pub, name="test-sender", log=lines.append)
    sent, seen, last_use = [], set(), {}
    for k in range(40):
        buf = sender.spare()
        if buf is not None:
            # Never one still queued or being put: the message it last carried has been put (a failed put, as 7's,
            # keeps its buffer).
            assert len(buf) == 8 and last_use[id(buf)] in {a for _, a in pub.got}
            seen.add(id(buf))
        buf = buf if buf is not None else bytearray(8)
        buf[:] = k.to_bytes(8, "little")
        sender.send(buf, str(k).encode())
        sent.append((buf, str(k).encode()))
        last_use[id(buf)] = str(k).encode()
    sender.close()  # puts what is still queued
    assert [a for _, a in pub.got] == [str(k).encode() for k in range(40) if k != 7]
    assert all(p == int(a).to_bytes(8, "little") for p, a in pub.got)  # each payload as it was when sent
    assert seen and len(lines) == 1 and "session closed" in lines[0]


@pytest.mark.parametrize("source", ["npz", "pcd"])
@pytest.mark.parametrize("pool", ["default", "off", "one frame"])
def test_an_in_process_station_sends_back_to_back_frames_in_order_and_bit_exact(tmp_path, pool, source):
    """Frames published faster than one at a time (the sender puts one while the next is encoded) all arrive,
    in order, each equal to the file's points: through the shared-memory pool, without it, and with a pool of
    one frame's size (most frames then find it still held by the subscriber and go as bytes); from a file of
    columns and from a binary PCD file, whose records go into the pool in pieces (encode_frame_parts)."""
    from mks.net import SessionSettings
    from mks.net.shm import DEFAULT_SHM_POOL
    from mks.sensors.station import Station

    spec = write_station_spec(tmp_path, {"a": (cloud(20_000, seed=5), 50.0)}, name="burst")
    want = read(tmp_path / "a.npz")
    if source == "pcd":
        write(want, tmp_path / "a.pcd", encoding="binary")
        spec.write_text(spec.read_text().replace('"a.npz"', '"a.pcd"'))
    port = free_port()
    got = []
    with Kernel.load(spec) as k:
        size = {"default": DEFAULT_SHM_POOL, "off": 0, "one frame": 20_000 * 16 + 4096}[pool]
        station = Station(k, name="bu", session=SessionSettings(listen=(f"tcp/127.0.0.1:{port}",)),
                          shared_memory=size)
        with station:
            session = client(port)
            try:
                sub = session.declare_subscriber(
                    "mks/bu/a", lambda s: got.append(decode_frame(s.payload.to_bytes(), s.attachment.to_bytes())))
                pub = station._served["a"].publisher
                end = time.monotonic() + 20
                while not pub.matching_status.matching and time.monotonic() < end:
                    time.sleep(0.01)
                for index in range(30):
                    assert station.publish("a", index)
                end = time.monotonic() + 20
                while len(got) < 30 and time.monotonic() < end:
                    time.sleep(0.02)
                sub.undeclare()
            finally:
                session.close()
            shm = station._served["a"].sender.shm
    assert [h.seq for _, h in got] == list(range(30))
    for frame, _ in got[::7]:
        _same_fields(frame, want)
    if source == "pcd":  # the file's records qualify for the one-copy pieces
        from mks.net import encode_frame_parts

        assert encode_frame_parts(read(tmp_path / "a.pcd"), station="bu", sensor="a", seq=0, stamp_ns=0,
                                  T_world_sensor=np.eye(4)) is not None
    assert shm.shared + shm.copied == 30
    if pool == "default":
        assert shm.shared == 30, shm.unavailable
    elif pool == "off":
        assert shm.shared == 0
    else:
        assert shm.shared >= 1


def test_the_shared_memory_pool_copies_what_fits_and_hands_back_the_rest():
    from mks.errors import ConfigError
    from mks.net.shm import ShmPool

    pool = ShmPool(1 << 20, min_payload=1024)
    small, big, too_big = bytearray(b"x" * 100), bytearray(range(256)) * 1024, bytearray(2 << 20)
    assert pool.wrap(small) is small and pool.wrap(too_big) is too_big
    buf = pool.wrap(big)
    assert buf is not big and bytes(buf) == bytes(big), pool.unavailable  # a copy in shared memory
    assert (pool.shared, pool.copied) == (1, 2)
    off = ShmPool(0)
    assert off.wrap(big) is big and off.unavailable
    pieces = (b"head", bytes(range(256)) * 64, b"\x01")  # encode_frame_parts' payload in three pieces
    assert bytes(pool.wrap(pieces)) == b"".join(pieces) and pool.shared == 2
    assert off.wrap(pieces) == b"".join(pieces) and off.copied == 2  # joined when it goes as bytes
    for bad in (-1, 1.5, True, "64", "abc"):
        with pytest.raises(ConfigError, match="shared-memory pool size"):
            ShmPool(bad)
    with pytest.raises(ConfigError, match="min_payload"):
        ShmPool(1 << 20, min_payload=0)


def test_a_pool_larger_than_half_the_free_shared_memory_is_not_made(monkeypatch):
    """A full tmpfs kills the writer (SIGBUS): with too little free in /dev/shm, payloads go as bytes and the
    pool says why."""
    import mks.net.shm as shm

    monkeypatch.setattr(shm, "_shm_free_bytes", lambda: 3 << 20)
    pool = shm.ShmPool(2 << 20, min_payload=1024)
    payload = bytearray(100_000)
    assert pool.wrap(payload) is payload and pool.copied == 1 and pool.shared == 0
    assert "3 MiB free" in pool.unavailable and "--shm-mb" in pool.unavailable

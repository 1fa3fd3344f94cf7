"""A kernel fusing two remote stations: ``kill -9`` of one switches to the alternate, its restart brings the primary
back; a clean stop releases the token. Multi-process, loopback only.

Oracles: the point counts of the files each station serves (the fused frame holds both, an alternate one), the
kernel's event log, and the liveliness tokens seen by an independent session.
"""
from __future__ import annotations

import time

import pytest

from _stations import StationProcess, client, cloud, free_port, wait_token, write_station_spec
from mks.sensors.kernel import Kernel

# Hz. The switch must come within two periods of the kill (4 s): a period long against the scheduling delays of a
# loaded 2-core machine (hundreds of ms), so that the bound tests the failover and not the scheduler.
RATE = 0.5
# A silent station is taken as gone after 1.5 periods: both ways of noticing the kill (its liveliness token going,
# or no frame within timeout_ms of the last one, which came at most one period before the kill) fit the bound
# with half a period to spare, and a station that is merely late by less than half a period is not dropped.
TIMEOUT_MS = 1500 / RATE
N_A, N_B = 2000, 800


def _kernel_spec(folder, port_a, port_b):
    text = f"""
[spec]
name = "fusing"

[physical.a]
driver = "zenoh"
rate = {RATE}
params = {{ key = "mks/sa/a", timeout_ms = {TIMEOUT_MS:g}, connect = ["tcp/127.0.0.1:{port_a}"] }}

[physical.b]
driver = "zenoh"
rate = {RATE}
params = {{ key = "mks/sb/b", timeout_ms = {TIMEOUT_MS:g}, connect = ["tcp/127.0.0.1:{port_b}"] }}

[logical.cloud]
inputs = ["a", "b"]
program = "fuse"
output = ["x", "y", "z"]

[[logical.cloud.alternates]]
inputs = ["b"]
program = "to_base"

[[logical.cloud.alternates]]
inputs = ["a"]
program = "to_base"
"""
    path = folder / "fusing.toml"
    path.write_text(text)
    return path


def _until(k, pred, *, timeout, dt=0.05):
    """Step the kernel in real time (acquiring the cloud) until ``pred(frame)``; the frame and the wall time."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        k.tick(dt)
        try:
            frame = k.acquire("cloud")
        except Exception:  # noqa: BLE001 - no alternate at this instant; keep stepping
            frame = None
        if frame is not None and pred(frame):
            return frame, time.monotonic()
        time.sleep(dt)
    raise AssertionError(f"condition not met within {timeout} s; events: {[str(e) for e in k.events]}")


@pytest.mark.slow
def test_kill_9_switches_to_the_alternate_and_a_restart_restores_the_primary(tmp_path):
    spec = write_station_spec(tmp_path, {"a": (cloud(N_A, seed=1), RATE), "b": (cloud(N_B, seed=2), RATE)})
    pa, pb = free_port(), free_port()
    args_a = [str(spec), "--sensors", "a", "--name", "sa", "--listen", f"tcp/127.0.0.1:{pa}"]
    sa = StationProcess(args_a, tmp_path / "a.log")
    sb = StationProcess([str(spec), "--sensors", "b", "--name", "sb", "--listen", f"tcp/127.0.0.1:{pb}"],
                        tmp_path / "b.log")
    sa2 = None
    try:
        # Both stations deliver before the kernel starts: on a loaded machine one may take seconds longer to start,
        # and the kernel would (rightly) fuse the other's alternate meanwhile.
        for port, key, proc in ((pa, "mks/sa/a/alive", sa), (pb, "mks/sb/b/alive", sb)):
            session = client(port)
            try:
                wait_token(session, key, proc=proc, timeout=60)
            finally:
                session.close()
        with Kernel.load(_kernel_spec(tmp_path, pa, pb)) as k:
            _until(k, lambda f: f.n == N_A + N_B, timeout=30)
            assert k.sensor("cloud").active == 0

            t_kill = time.monotonic()  # taken before the signal: the measured switch time is never short of it
            sa.kill9()
            frame, t_switch = _until(k, lambda f: f.n == N_B, timeout=4.0 / RATE)
            assert t_switch - t_kill <= 2.0 / RATE, f"switched after {t_switch - t_kill:.2f} s"
            failed = [e for e in k.events if e.kind == "failed" and e.sensor == "a"]
            assert failed and "station 'sa' sensor 'a'" in failed[0].message
            assert [e.alternate for e in k.events if e.kind == "alternate"] == [1]

            sa2 = StationProcess(args_a, tmp_path / "a2.log")
            frame, _ = _until(k, lambda f: f.n == N_A + N_B, timeout=40)
            kinds = [(e.kind, e.sensor) for e in k.events]
            assert ("restored", "a") in kinds and ("primary", "cloud") in kinds
            assert kinds.index(("restored", "a")) > kinds.index(("failed", "a"))
            restored = [e for e in k.events if e.kind == "restored"][0]
            assert "station 'sa' sensor 'a'" in restored.message
    finally:
        for p in (sa, sb, sa2):
            if p is not None:
                p.stop()


def test_sigterm_releases_the_token_and_closes_the_session(tmp_path):
    spec = write_station_spec(tmp_path, {"a": (cloud(100), 5.0)})
    port = free_port()
    st = StationProcess([str(spec), "--name", "s1", "--listen", f"tcp/127.0.0.1:{port}"], tmp_path / "s.log")
    try:
        session = client(port)
        try:
            wait_token(session, "mks/s1/a/alive", proc=st)
            gone = []
            sub = session.liveliness().declare_subscriber("mks/s1/a/alive", lambda s: gone.append(str(s.kind)))
            assert st.terminate() == 0
            end = time.monotonic() + 10
            while not gone and time.monotonic() < end:
                time.sleep(0.05)
            sub.undeclare()
            assert gone and gone[-1].endswith("DELETE")
            assert "tokens released, session closed" in st.output()
        finally:
            session.close()
    finally:
        st.stop()


@pytest.mark.parametrize("argv, match", [
    (["--example", "distributed-head"], "name one with --sensors"),
    (["--example", "distributed-head", "--sensors", "laser,stereo"], "different stations"),
    (["--example", "distributed-head", "--sensors", "head_cloud"], "no remote sensor"),
    (["{spec}", "--sensors", "nope"], "unknown sensor 'nope'"),
    (["{spec}", "--listen", "127.0.0.1"], "PROTOCOL/ADDRESS"),
    (["{spec}", "--max-payload-mb", "0"], "positive number of MiB"),
    (["{spec}", "--shm-mb", "-1"], "--shm-mb: expected MiB >= 0"),
    (["{spec}", "--shm-mb", "nan"], "--shm-mb: expected MiB >= 0"),
])
def test_bad_station_arguments_are_one_line_errors(argv, match, capsys, tmp_path):
    from mks.cli import main

    spec = write_station_spec(tmp_path, {"a": (cloud(10), 5.0)})
    assert main(["station", *(str(spec) if a == "{spec}" else a for a in argv)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0], err

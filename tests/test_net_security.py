"""Security defaults of stations: loopback-only listening, and TLS on loopback with a certificate made here.

Oracles: the kernel's socket tables (``/proc/PID/fd`` and ``/proc/net/tcp*``) for what the station process listens
on; plain TCP connections to this machine's non-loopback address; the frames the station serves, read back
through a TLS link (which Zenoh reports as ``tls/``), and a client without the CA that gets nothing.
"""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time

import pytest

from _stations import StationProcess, cloud, free_port, wait_token, write_station_spec
from mks.io import read
from mks.net import SessionSettings, open_session
from mks.sensors.kernel import Kernel

DEFAULT_PORT = 7447


def _non_loopback_ipv4() -> str | None:
    """An IPv4 address of this machine that is not loopback, or None."""
    try:
        out = subprocess.run(["ip", "-4", "-o", "addr"], capture_output=True, text=True, timeout=5).stdout
        for line in out.splitlines():
            addr = line.split()[3].split("/")[0]
            if not addr.startswith("127."):
                return addr
    except (OSError, IndexError, subprocess.SubprocessError):
        pass
    try:  # no packet is sent: a UDP connect only picks the outgoing interface
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))
            addr = s.getsockname()[0]
            return None if addr.startswith("127.") else addr
    except OSError:
        return None


def _listening_addresses(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every TCP socket the process listens on, from /proc (IPv4 and IPv6)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for table, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        try:
            lines = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            cols = line.split()
            local, state, inode = cols[1], cols[3], cols[9]
            if state != "0A" or inode not in inodes:  # 0A: LISTEN
                continue
            hexaddr, hexport = local.split(":")
            raw = bytes.fromhex(hexaddr)
            if v6:
                words = [raw[i:i + 4][::-1] for i in range(0, 16, 4)]  # each 32-bit word in host order
                addr = socket.inet_ntop(socket.AF_INET6, b"".join(words))
            else:
                addr = socket.inet_ntop(socket.AF_INET, raw[::-1])
            out.append((addr, int(hexport, 16)))
    return out


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def test_a_station_without_listen_accepts_no_connection_on_a_non_loopback_address(tmp_path):
    if not _port_free(DEFAULT_PORT):
        pytest.skip(f"port {DEFAULT_PORT} (the station's default) is in use on this machine")
    spec = write_station_spec(tmp_path, {"a": (cloud(50), 5.0)})
    st = StationProcess([str(spec), "--name", "dflt"], tmp_path / "s.log")
    try:
        session = open_session(SessionSettings(connect=(f"tcp/127.0.0.1:{DEFAULT_PORT}",)))
        try:
            wait_token(session, "mks/dflt/a/alive", proc=st)
        finally:
            session.close()
        # What the process listens on, as the kernel sees it: loopback only.
        listening = _listening_addresses(st.pid)
        assert (("127.0.0.1", DEFAULT_PORT) in listening), listening
        assert all(addr == "127.0.0.1" for addr, _ in listening), listening
        # From outside loopback, nothing answers; the same port on loopback does (the control).
        ip = _non_loopback_ipv4()
        if ip is not None:
            with pytest.raises(OSError):
                socket.create_connection((ip, DEFAULT_PORT), timeout=2).close()
        socket.create_connection(("127.0.0.1", DEFAULT_PORT), timeout=2).close()
    finally:
        st.stop()


def _openssl(*args, cwd):
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=30)


@pytest.fixture
def certificates(tmp_path):
    """A CA and a station certificate for 127.0.0.1 / localhost, made with openssl for this test."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not on PATH")
    d = tmp_path / "tls"
    d.mkdir()
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    _openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2", "-subj", "/CN=mks test CA",
             cwd=d)
    _openssl("req", *ec, "-keyout", "station.key", "-out", "station.csr", "-subj", "/CN=localhost", cwd=d)
    (d / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\nbasicConstraints=CA:FALSE\n"
                               "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth\n")
    _openssl("x509", "-req", "-in", "station.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
             "-days", "2", "-out", "station.pem", "-extfile", "ext.cnf", cwd=d)
    return d


def test_tls_on_loopback(tmp_path, certificates):
    port = free_port()
    station_conf = tmp_path / "station.json5"
    station_conf.write_text(
        f'{{ listen: {{ endpoints: ["tls/127.0.0.1:{port}"] }},\n'
        f'  transport: {{ link: {{ tls: {{ listen_certificate: "{certificates / "station.pem"}",\n'
        f'                                listen_private_key: "{certificates / "station.key"}" }} }} }} }}\n')
    kernel_conf = tmp_path / "kernel.json5"
    ca = certificates / "ca.pem"
    kernel_conf.write_text(f'{{ transport: {{ link: {{ tls: {{ root_ca_certificate: "{ca}" }} }} }} }}\n')
    spec = write_station_spec(tmp_path, {"a": (cloud(700, seed=5), 5.0)})
    (tmp_path / "kernel.toml").write_text(f"""
[spec]
name = "tls-kernel"

[physical.a]
driver = "zenoh"
rate = 5.0
params = {{ key = "mks/secure/a", connect = ["tls/127.0.0.1:{port}"], config = "kernel.json5", timeout_ms = 5000 }}
""")
    st = StationProcess([str(spec), "--name", "secure", "--config", str(station_conf)], tmp_path / "s.log")
    try:
        # The station delivers (seen over TLS with the CA) before the kernel starts: a loaded machine may take
        # longer than the driver's wait to start a process.
        trusting = open_session(SessionSettings(connect=(f"tls/127.0.0.1:{port}",), config=str(kernel_conf)))
        try:
            wait_token(trusting, "mks/secure/a/alive", proc=st, timeout=60)
        finally:
            trusting.close()
        with Kernel.load(tmp_path / "kernel.toml") as k:
            frame = k.acquire("a")
            want = read(tmp_path / "a.npz")
            assert frame.schema == want.schema
            assert all(frame[n].tobytes() == want[n].tobytes() for n in want.names)
            links = k.sensor("a").driver._session.info.links()
            assert links and all(str(link.dst).startswith("tls/127.0.0.1") for link in links)
        # Without the CA the station's certificate is not trusted: no link, no token.
        untrusting = open_session(SessionSettings(connect=(f"tls/127.0.0.1:{port}",)))
        try:
            time.sleep(1.0)
            assert not [r for r in untrusting.liveliness().get("mks/secure/**", timeout=1.0) if r.ok is not None]
        finally:
            untrusting.close()
        assert st.proc.poll() is None
    finally:
        st.stop()


def test_user_password_authentication_through_a_config_file(tmp_path):
    """A station that knows the kernel's user and password accepts it, and refuses a wrong password."""
    port = free_port()
    (tmp_path / "users.txt").write_text("kernel:s3cret\n")
    station_conf = tmp_path / "station.json5"
    station_conf.write_text(
        f'{{ listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }},\n'
        f'  transport: {{ auth: {{ usrpwd: {{ user: "station", password: "station-pw",\n'
        f'                                  dictionary_file: "{tmp_path / "users.txt"}" }} }} }} }}\n')
    station = open_session(SessionSettings(config=str(station_conf)))
    try:
        token = station.liveliness().declare_token("mks/auth/a/alive")
        seen = {}
        for password in ("s3cret", "wrong"):
            conf = tmp_path / f"kernel-{password}.json5"
            conf.write_text(f'{{ transport: {{ auth: {{ usrpwd: {{ user: "kernel", '
                            f'password: "{password}" }} }} }} }}\n')
            kernel = open_session(SessionSettings(connect=(f"tcp/127.0.0.1:{port}",), config=str(conf)))
            try:
                end = time.monotonic() + (5.0 if password == "s3cret" else 1.5)
                found = []
                while not found and time.monotonic() < end:
                    found = [r for r in kernel.liveliness().get("mks/auth/**", timeout=0.5) if r.ok is not None]
                seen[password] = bool(found)
            finally:
                kernel.close()
        assert seen == {"s3cret": True, "wrong": False}
        token.undeclare()
    finally:
        station.close()

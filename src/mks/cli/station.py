"""``mks station``: serve sensors of a spec over Zenoh (frames, liveliness, acquisition queries)."""
from __future__ import annotations

import argparse


def register(sub) -> None:
    p = sub.add_parser(
        "station", help="serve sensors of a spec over Zenoh to kernels elsewhere",
        description="Run the physical (or logical) sensors of a spec and publish each frame on "
                    "mks/<station>/<sensor> (ROS 2 CDR PointCloud2 with a JSON header), hold the liveliness token "
                    "mks/<station>/<sensor>/alive while the sensor delivers, and answer acquisition queries on "
                    "mks/<station>/<sensor>/acquire. Listens on 127.0.0.1 only unless --listen says otherwise; "
                    "multicast scouting is off. SIGINT or SIGTERM stops it cleanly.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  mks station --example distributed-head --sensors laser\n"
               "  mks station head.toml --sensors laser --name head --listen tcp/0.0.0.0:7447\n"
               "  mks station head.toml --config tls-station.json5")
    p.add_argument("spec", nargs="?", help="the spec file (TOML)")
    p.add_argument("--example", metavar="NAME", help="serve a bundled example (see mks sensors --list-examples)")
    p.add_argument("--sensors", metavar="A,B", help="the sensors to serve (default: every physical sensor)")
    p.add_argument("--name", metavar="NAME", help="the station name in the keys (default: the spec's name)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable; default tcp/127.0.0.1:7447, loopback only)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. a zenohd router (repeatable)")
    p.add_argument("--config", metavar="ZENOH.json5", help="a Zenoh config file (TLS, user-password, routers)")
    p.add_argument("--max-payload-mb", type=float, default=None, metavar="MB",
                   help="largest frame payload to send, MiB (default 64)")
    p.add_argument("--shm-mb", type=float, default=None, metavar="MB",
                   help="shared-memory pool per sensor, MiB: frames of 64 KiB or more reach subscribers on this "
                        "host without a copy in the transport (default 64; 0 turns it off)")
    p.set_defaults(func=run)


def run(args) -> int | None:
    import signal
    import sys
    import threading

    from mks.errors import ConfigError
    from mks.net.codec import DEFAULT_MAX_PAYLOAD, payload_limit
    from mks.net.session import SessionSettings
    from mks.net.shm import DEFAULT_SHM_POOL
    from mks.sensors.station import Station
    from mks.sensors.kernel import Kernel

    if bool(args.spec) == bool(args.example):
        raise ConfigError("give a spec file or --example NAME (one of them)")
    sensors = [s.strip() for s in (args.sensors or "").split(",") if s.strip()]
    spec_path, derived = _resolve(args.spec, args.example, sensors)
    name = args.name or derived.get("name")
    listen = tuple(args.listen or ()) or derived.get("listen", ())
    kernel = Kernel.load(spec_path)
    if not name:
        name = kernel.name or "station"
    max_payload = DEFAULT_MAX_PAYLOAD if args.max_payload_mb is None else payload_limit(args.max_payload_mb)
    session = SessionSettings(listen=listen, connect=tuple(args.connect or ()), config=args.config or "",
                              max_message=max_payload)

    def log(line: str) -> None:
        print(f"mks: {line}", file=sys.stderr, flush=True)

    if args.shm_mb is not None and not (args.shm_mb >= 0 and args.shm_mb * 2**20 < 2**40):
        raise ConfigError(f"--shm-mb: expected MiB >= 0, got {args.shm_mb!r}")
    shm = DEFAULT_SHM_POOL if args.shm_mb is None else int(args.shm_mb * 2**20)
    station = Station(kernel, name=name, sensors=sensors, session=session, max_payload=max_payload,
                      shared_memory=shm, log=log)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        station.start()
        from mks.net.session import listen_endpoints, make_config

        where = list(listen) or listen_endpoints(make_config(session, default_listen=("tcp/127.0.0.1:7447",)))
        log(f"station {name}: listening on {', '.join(where) or 'nothing'}; keys {', '.join(station.keys.values())}")
        station.run(stop)
    finally:
        station.close()
        if hasattr(kernel, "close"):
            kernel.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    log(f"station {name}: stopped after {station.published} frame(s); tokens released, session closed")
    return None


def _resolve(spec: str | None, example: str | None, sensors: list[str]):
    """The spec to serve and, for an example, the station name and listen endpoint its kernel spec fixes.

    A bundled example ``NAME`` whose stations live in ``NAME-stations`` is served from that spec; the kernel spec
    ``NAME`` reads each sensor through a ``zenoh`` driver, whose ``key`` names the station and whose ``connect``
    is where that station listens.
    """
    from mks.errors import ConfigError
    from mks.sensors.spec import example_path, examples

    if spec:
        return spec, {}
    names = examples()
    stations = f"{example}-stations"
    if stations not in names:
        return example_path(example), {}
    from mks.io.toml import read_toml
    from mks.net.keys import split_key

    kernel_path = example_path(example)
    doc = read_toml(kernel_path)
    remote = {n: t.get("params", {}) for n, t in doc.get("physical", {}).items() if t.get("driver") == "zenoh"}
    if not sensors:
        raise ConfigError(f"example {example!r} has one station per sensor: name one with --sensors "
                          f"(one of {sorted(remote)})")
    found = set()
    for s in sensors:
        if s not in remote:
            raise ConfigError(f"--sensors: example {example!r} reads no remote sensor {s!r}; remote sensors are "
                              f"{sorted(remote)}")
        station, _ = split_key(remote[s].get("key", ""))
        connect = remote[s].get("connect", ())
        connect = (connect,) if isinstance(connect, str) else tuple(connect)
        found.add((station, connect))
    if len(found) > 1:
        raise ConfigError(f"--sensors: {sensors} belong to different stations of example {example!r}; start one "
                          "mks station per station")
    station, connect = found.pop()
    return example_path(stations), {"name": station, "listen": connect}

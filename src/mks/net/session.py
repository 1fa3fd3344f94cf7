"""Zenoh sessions with the project's security defaults.

Defaults, applied unless the caller (or a Zenoh config file) says otherwise:

- listen on loopback only: a station listens on ``tcp/127.0.0.1:7447``, a kernel's driver on nothing (it only
  connects); Zenoh's own default (``tcp/[::]:0``, every interface) is never used silently;
- multicast scouting off, so a session neither announces itself on the LAN nor connects to what it hears;
- lost connections retried every second at most, so a station that restarts is found again quickly;
- a largest message the transport accepts (``transport/link/rx/max_message_size``), just above the largest frame
  payload, so an oversized message is refused by Zenoh itself before it is buffered.

TLS and user-password authentication are settings of a Zenoh JSON5 config file (``transport/link/tls``,
``transport/auth/usrpwd``), passed as ``config``; see ``docs/distributed.md`` for a tested example.
"""
from __future__ import annotations

import dataclasses
import json
import threading
from pathlib import Path

from mks.errors import ConfigError

#: Where a station listens when nothing else is said: loopback only.
DEFAULT_STATION_LISTEN = "tcp/127.0.0.1:7447"
MODES = ("peer", "client")
#: Reconnection to a lost endpoint: first retry after 200 ms, then at most every second.
RETRY = {"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2}
_HEADER_ALLOWANCE = 1 << 20  # room for the attachment and Zenoh's own framing above the largest payload


@dataclasses.dataclass(frozen=True)
class SessionSettings:
    """How to open a Zenoh session.

    Parameters
    ----------
    listen : tuple of str
        Endpoints to listen on (``tcp/127.0.0.1:7447``, ``tls/127.0.0.1:7448``). Empty means the default of the
        role: ``default_listen`` of :func:`make_config`, unless the config file sets ``listen/endpoints``.
    connect : tuple of str
        Endpoints to connect to (``tcp/HOST:PORT``); empty unless the config file sets them.
    config : str
        Path of a Zenoh JSON5 config file (TLS, user-password, routers); empty for none. Explicit ``listen`` and
        ``connect`` override the file's.
    mode : {"peer", "client"}
        Zenoh session mode. A peer accepts and makes connections; a client connects to one router or peer only.
    max_message : int
        Largest message the transport accepts, bytes; 0 keeps Zenoh's (or the file's) own limit.
    """

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config: str = ""
    mode: str = "peer"
    max_message: int = 0

    def __post_init__(self):
        for name in ("listen", "connect"):
            value = getattr(self, name)
            if isinstance(value, str):
                value = (value,) if value else ()
            value = tuple(value)
            for ep in value:
                _check_endpoint(ep, name)
            object.__setattr__(self, name, value)
        if self.mode not in MODES:
            raise ConfigError(f"mode: expected one of {MODES}, got {self.mode!r}")
        if int(self.max_message) != self.max_message or self.max_message < 0:
            raise ConfigError(f"max_message: expected a number of bytes >= 0, got {self.max_message!r}")
        object.__setattr__(self, "config", str(self.config or ""))


def _check_endpoint(ep, name: str) -> None:
    if not isinstance(ep, str) or "/" not in ep or ep.startswith("/") or ep.endswith("/"):
        raise ConfigError(f"{name}: endpoint {ep!r} is not of the form PROTOCOL/ADDRESS (tcp/127.0.0.1:7447)")


def make_config(settings: SessionSettings, *, default_listen: tuple[str, ...] = ()):
    """The ``zenoh.Config`` for ``settings``, with the security defaults filled in.

    Parameters
    ----------
    settings : SessionSettings
    default_listen : tuple of str
        Endpoints to listen on when neither ``settings.listen`` nor the config file name any (a station passes
        :data:`DEFAULT_STATION_LISTEN`; a driver passes nothing and listens nowhere).

    Raises
    ------
    ConfigError
        If the config file cannot be read or a setting is refused by Zenoh; the message names the file or key.
    """
    import zenoh

    fresh = zenoh.Config()
    if settings.config:
        path = Path(settings.config)
        if not path.is_file():
            raise ConfigError(f"config: Zenoh config file {path} not found")
        try:
            conf = zenoh.Config.from_file(str(path))
        except Exception as exc:  # Zenoh reports parse errors as ZError or ValueError
            raise ConfigError(f"{path}: not a valid Zenoh config: {exc}") from None
    else:
        conf = zenoh.Config()

    def unset(key: str) -> bool:
        return conf.get_json(key) == fresh.get_json(key)

    where = settings.config or "session settings"
    try:
        if settings.config == "" or unset("mode"):
            conf.insert_json5("mode", json.dumps(settings.mode))
        if settings.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
        elif unset("listen/endpoints"):
            conf.insert_json5("listen/endpoints", json.dumps(list(default_listen)))
        if settings.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
        if settings.connect and unset("connect/retry"):
            # Find a restarted station within about a second, not Zenoh's default of up to 4 s.
            conf.insert_json5("connect/retry", json.dumps(RETRY))
        if unset("scouting/multicast/enabled"):
            conf.insert_json5("scouting/multicast/enabled", "false")
        if settings.max_message and unset("transport/link/rx/max_message_size"):
            conf.insert_json5("transport/link/rx/max_message_size",
                              str(int(settings.max_message) + _HEADER_ALLOWANCE))
    except Exception as exc:
        raise ConfigError(f"{where}: Zenoh refused a setting: {exc}") from None
    return conf


def open_session(settings: SessionSettings, *, default_listen: tuple[str, ...] = ()):
    """Open a Zenoh session (see :func:`make_config`).

    Raises
    ------
    ConfigError
        If the session cannot be opened (a port in use, an unreachable endpoint, bad TLS files); the message
        names the endpoints.
    """
    import zenoh

    conf = make_config(settings, default_listen=default_listen)
    try:
        return zenoh.open(conf)
    except Exception as exc:
        listen = settings.listen or default_listen
        raise ConfigError(f"could not open a Zenoh session (listen {list(listen)}, connect "
                          f"{list(settings.connect)}{', config ' + settings.config if settings.config else ''}): "
                          f"{exc}") from None


# One session per endpoint in a process: opening a session costs a transport, threads and a handshake, and every
# declaration (subscriber, liveliness, query) can share it.
_SHARED: dict[tuple, list] = {}  # key -> [session, users]
_SHARED_LOCK = threading.Lock()


def acquire_session(settings: SessionSettings, *, default_listen: tuple[str, ...] = ()):
    """The process's session for ``settings``: opened on first use, then shared (reference-counted).

    Users with equal settings (the same ``listen``, ``connect``, ``config`` file, ``mode`` and ``max_message``)
    get the same session; each gives it back with :func:`release_session`, and the last one to do so closes it.

    Raises
    ------
    ConfigError
        As :func:`open_session`.
    """
    key = (settings, tuple(default_listen))
    with _SHARED_LOCK:
        entry = _SHARED.get(key)
        if entry is None:
            entry = _SHARED[key] = [open_session(settings, default_listen=default_listen), 0]
        entry[1] += 1
        return entry[0]


def release_session(session) -> bool:
    """Give back a session from :func:`acquire_session`; the last user closes it. Returns whether it was closed
    (False too for a session this registry does not hold)."""
    with _SHARED_LOCK:
        for key, entry in _SHARED.items():
            if entry[0] is session:
                entry[1] -= 1
                if entry[1] > 0:
                    return False
                del _SHARED[key]
                break
        else:
            return False
    try:
        session.close()
    except Exception:  # already closed by the interpreter shutting down
        pass
    return True


def shared_sessions() -> dict[tuple, int]:
    """The shared sessions open now: ``{(settings, default_listen): users}``."""
    with _SHARED_LOCK:
        return {k: e[1] for k, e in _SHARED.items()}


def listen_endpoints(conf) -> list[str]:
    """The listen endpoints a config holds (a list; Zenoh's per-mode defaults are returned as the peer's)."""
    value = json.loads(conf.get_json("listen/endpoints"))
    if isinstance(value, dict):
        value = value.get("peer", [])
    return list(value)


# Zenoh runs Python callbacks on a non-daemon thread, so an interpreter whose sessions are still open never exits:
# it waits for that thread before running atexit handlers. Objects holding sessions register here and are closed
# just before the interpreter joins its threads.
_OPEN: "weakref.WeakSet" = None  # type: ignore[assignment]


def close_at_exit(obj) -> None:
    """Call ``obj.close()`` when the interpreter shuts down, unless ``obj`` is gone by then (a weak reference)."""
    global _OPEN
    import threading
    import weakref

    if _OPEN is None:
        _OPEN = weakref.WeakSet()
        register = getattr(threading, "_register_atexit", None)
        if register is None:  # pragma: no cover - every CPython since 3.9 has it
            import atexit

            register = atexit.register
        register(_close_all)
    _OPEN.add(obj)


def _close_all() -> None:
    for obj in list(_OPEN or ()):
        try:
            obj.close()
        except Exception:  # shutting down: nothing more to do about a failing close
            pass

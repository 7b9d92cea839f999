"""Zenoh configurations with safe defaults.

Without a config file, :func:`make_config` builds one that

- turns multicast scouting **off** (it would send UDP to a multicast group),
- listens on ``tcp/127.0.0.1:7447`` only (peer and router modes; a peer would otherwise listen
  on every interface), unless ``listen`` says otherwise,
- connects where ``connect`` says (clients default to ``tcp/127.0.0.1:7447``),
- turns shared memory off (it can stall queries on a loaded host, zenoh issue 2628).

With a config file (``config_file``, else the ``ZENOH_CONFIG`` environment variable) the file
is used as written; ``mode``, ``listen`` and ``connect`` given explicitly still override it.
Zenoh's exceptions become :class:`~planner_svc.errors.BusConfigError` here.
:func:`free_port` is a free loopback TCP port (for a router or listener of a test, trial or demo).
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
from collections.abc import Mapping, Sequence
from typing import Any, cast

import zenoh

from planner_svc.errors import BusConfigError

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
MODES = ("peer", "client", "router")


def _insert(c: zenoh.Config, key: str, value: object) -> None:
    try:
        c.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise BusConfigError(f"zenoh config {key} = {value!r}: {exc}") from None


def make_config(
    *,
    mode: str | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    config_file: str | None = None,
    env: Mapping[str, str] | None = None,
    default_mode: str = "peer",
) -> zenoh.Config:
    """A zenoh config (module doc for the rules).  Raises :class:`BusConfigError`."""
    env = os.environ if env is None else env
    path = config_file or env.get("ZENOH_CONFIG") or None
    if mode is not None and mode not in MODES:
        raise BusConfigError(f"unknown zenoh mode {mode!r}; expected one of {', '.join(MODES)}")
    if path:
        try:
            c = zenoh.Config.from_file(path)
        except (zenoh.ZError, OSError, ValueError) as exc:
            raise BusConfigError(f"cannot use zenoh config {path}: {exc}") from None
        if mode is not None:
            _insert(c, "mode", mode)
        if listen is not None:
            _insert(c, "listen/endpoints", list(listen))
        if connect is not None:
            _insert(c, "connect/endpoints", list(connect))
        return c
    m = mode or default_mode
    c = zenoh.Config()
    _insert(c, "mode", m)
    _insert(c, "scouting/multicast/enabled", False)
    _insert(c, "transport/shared_memory/enabled", False)
    if m != "client":
        _insert(c, "listen/endpoints", list(listen) if listen is not None else [DEFAULT_ENDPOINT])
    else:
        _insert(c, "listen/endpoints", list(listen) if listen is not None else [])  # clients do not listen
    if connect is not None:
        _insert(c, "connect/endpoints", list(connect))
    elif m == "client":
        _insert(c, "connect/endpoints", [DEFAULT_ENDPOINT])
    return c


def open_session(config: zenoh.Config) -> zenoh.Session:
    """``zenoh.open`` with its errors translated (:class:`~planner_svc.errors.Unavailable`)."""
    from planner_svc.errors import Unavailable

    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise Unavailable(f"cannot open a zenoh session: {exc}") from None


def close_session(session: zenoh.Session) -> None:
    """Close ``session``, ignoring a session that is closed already."""
    with contextlib.suppress(zenoh.ZError):
        cast(Any, session).close()  # (untyped in the zenoh stubs)


def describe(c: zenoh.Config) -> str:
    """``mode, listen [...], connect [...]`` of a config, for log lines."""

    def get(key: str) -> object:
        try:
            return json.loads(c.get_json(key))
        except (zenoh.ZError, ValueError):
            return None

    return f"mode {get('mode')}, listen {get('listen/endpoints')}, connect {get('connect/endpoints')}"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the OS picks it; another process may
    still take it before it is listened on)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])

"""Real zenoh sessions on loopback: free ports, multicast scouting off, a key prefix per test."""

from __future__ import annotations

import io
import itertools
import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import pytest
import zenoh

from planner_svc import client
from planner_svc._jit import ensure_compiled
from planner_svc.bus.config import close_session, free_port, make_config
from planner_svc.bus.service import PlannerService
from planner_svc.fleet.engine import Engine
from planner_svc.model import MapSpec, load_map
from tests.paths import EXAMPLES, ROOT

_count = itertools.count()
OFFICE = load_map(EXAMPLES / "office.json")


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels() -> None:
    """The planner's kernels compiled into the cache once, before any test here starts a service,
    as a deployment does (``planner-svc warmup``; the Docker image runs it at build).  Otherwise
    the first plan in a fresh cache compiles inside whichever test comes first (a minute or more
    on a loaded 2-core machine), and a test that bounds a wait by seconds can fail for that alone:
    the suspected cause of the stop test's "hard plan never started", which failed in two CI
    rehearsals with a cold cache and was reproduced once with a fresh cache dir, never warm."""
    cmd = [sys.executable, "-m", "planner_svc", "warmup"]
    subprocess.run(cmd, check=True, timeout=1200, capture_output=True)
    # and loaded into this process, for the tests that run a PlannerService in it: the first plan
    # of a process loads numba and the cache (seconds under load), which a client's 10 s timeout
    # must not pay
    ensure_compiled(stream=io.StringIO())


@pytest.fixture
def prefix() -> str:
    return f"it{os.getpid()}x{next(_count)}/planner"


def serve_process(port: int, prefix: str, *args: str, output: bool = False) -> subprocess.Popen[str]:
    """``planner-svc serve`` in its own process, a zenoh client of the router on ``port``
    (fork+exec: no Python runs in the child before exec); ``output``: its stdout and stderr on
    a pipe (else discarded)."""
    cmd = [sys.executable, "-m", "planner_svc.cli", "serve", "--mode", "client"]
    return subprocess.Popen(
        [*cmd, "--connect", endpoint(port), "--prefix", prefix, *args],
        cwd=ROOT,
        stdout=subprocess.PIPE if output else subprocess.DEVNULL,
        stderr=subprocess.STDOUT if output else subprocess.DEVNULL,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )


def wait_for_service(session: zenoh.Session, prefix: str, timeout: float = 10.0) -> None:
    client.wait_for_service(session, prefix=prefix, timeout=timeout, poll=0.05)


@dataclass
class Running:
    service: PlannerService
    service_session: zenoh.Session
    agents: zenoh.Session
    port: int


@contextmanager
def running_service(
    prefix: str, maps: dict[str, MapSpec] | None = None, engine: Engine | None = None, workers: int = 2
) -> Iterator[Running]:
    """A service on a peer session listening on a free loopback port, and a client session for
    agents connected to it; everything is closed afterwards."""
    port = free_port()
    ss = zenoh.open(make_config(mode="peer", listen=[endpoint(port)]))
    svc = None
    agents = None
    try:
        svc = PlannerService(ss, engine, prefix=prefix, workers=workers).start()
        for map_id, spec in (maps or {"office": OFFICE.spec}).items():
            svc.load_map(map_id, spec)
        agents = zenoh.open(make_config(mode="client", connect=[endpoint(port)]))
        wait_for_service(agents, prefix)
        yield Running(svc, ss, agents, port)
    finally:
        if svc is not None:
            svc.close()
        if agents is not None:
            close_session(agents)
        close_session(ss)

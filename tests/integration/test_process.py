"""The service in its own process (``serve``), reached through a Python router-mode session."""

from __future__ import annotations

import signal
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from planner_svc.bus.config import close_session, make_config
from planner_svc.client import PlannerClient, status
from planner_svc.fleet.sim import World, walk

from .conftest import OFFICE, endpoint, free_port, serve_process, wait_for_service

ROOT = Path(__file__).resolve().parents[2]


def test_service_process_behind_a_router(prefix: str, tmp_path: Path) -> None:
    port = free_port()
    router = zenoh.open(make_config(mode="router", listen=[endpoint(port)]))
    proc = None
    lines: list[str] = []
    try:
        proc = serve_process(port, prefix, "--workers", "2", output=True)
        assert proc.stdout is not None
        reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)  # type: ignore[arg-type]
        reader.start()
        agents = zenoh.open(make_config(mode="client", connect=[endpoint(port)]))
        try:
            wait_for_service(agents, prefix, timeout=30)
            st = status(agents, prefix=prefix)
            assert st.protocol == "planner-svc/bus@1" and [m.map for m in st.fleet.maps] == [
                "figure2",
                "office",
            ]
            w = World(OFFICE, (1 << OFFICE.switch_index("yard-gate")))  # only the gate open
            with PlannerClient(agents, "far", prefix=prefix, timeout=20) as c:
                a = c.assign("office", "lobby", "lab")
                assert a.summary.expected_cost == pytest.approx(44.95)
                res = walk(lambda at, o: c.next_action(at, o), w, "lobby")
            assert res.outcome == "arrived"
            assert res.visited == ["lobby", "yard", "stairs", "workshop", "lab"]
            assert res.cost == 15 + 25 + 20 + 10
        finally:
            close_session(agents)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
        reader.join(5)
        text = "".join(lines)
        assert "serving" in text and "stopped cleanly" in text, text
    finally:
        if proc is not None:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
            if proc.stdout is not None:
                proc.stdout.close()
        close_session(router)


def _serve(port: int, prefix: str, sid: str) -> subprocess.Popen[str]:
    return serve_process(port, prefix, "--replicate", "--service-id", sid, "--no-record", output=True)


def _until(pred: Callable[[], bool], timeout: float) -> None:
    end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.05)


def test_serve_replicate_two_processes_the_follower_takes_over(prefix: str) -> None:
    """``serve --replicate`` twice: one leads, the other follows; the leader stops (SIGTERM)
    mid-task and the agent finishes with the one left, which knew the task."""
    port = free_port()
    router = zenoh.open(make_config(mode="router", listen=[endpoint(port)]))
    procs: list[subprocess.Popen[str]] = []
    lines: dict[str, list[str]] = {"r1": [], "r2": []}
    agents = None
    try:
        for sid in ("r1", "r2"):
            p = _serve(port, prefix, sid)
            procs.append(p)
            threading.Thread(target=lambda p=p, sid=sid: lines[sid].extend(p.stdout), daemon=True).start()
            if sid == "r1":
                _until(lambda: any("serving" in x for x in lines["r1"]), 30)
        _until(lambda: any("serving" in x for x in lines["r2"]), 30)
        assert "replica (leader)" in "".join(lines["r1"]) and "replica (follower)" in "".join(lines["r2"])
        agents = zenoh.open(make_config(mode="client", connect=[endpoint(port)]))
        wait_for_service(agents, prefix, timeout=30)
        w = World(OFFICE, (1 << OFFICE.switch_index("yard-gate")))  # only the gate open
        with PlannerClient(agents, "far", prefix=prefix, timeout=20, grace=10) as c:
            assert c.assign("office", "lobby", "lab").summary.expected_cost == pytest.approx(44.95)
            first = c.next_action("lobby", w.observe("lobby"))
            assert first.path == ("lobby", "yard")
            procs[0].send_signal(signal.SIGTERM)
            assert procs[0].wait(timeout=20) == 0
            _until(lambda: status(agents, prefix=prefix).leader == "r2", 30)
            res = walk(lambda at, o: c.next_action(at, o), w, "yard")
        assert res.outcome == "arrived" and res.visited == ["yard", "stairs", "workshop", "lab"]
    finally:
        if agents is not None:
            close_session(agents)
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(10)
            if p.stdout is not None:
                p.stdout.close()
        close_session(router)

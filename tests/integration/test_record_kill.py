"""Kill -9: a recording service (``serve --record DIR``, its own process) is SIGKILLed while
agents are asking; every answer an agent received before the kill is in the recovered file,
and the recovered file replays with zero mismatches (default flush policy)."""

from __future__ import annotations

import random
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgspec
import zenoh

from planner_svc.bus.config import close_session, make_config
from planner_svc.client import PlannerClient
from planner_svc.errors import PlannerError
from planner_svc.fleet.sim import World, sample_world
from planner_svc.messages import ANSWER_DECODER, Action, Answer
from planner_svc.record import open_recordings
from planner_svc.record.reader import Segment

from .conftest import OFFICE, endpoint, free_port, serve_process, wait_for_service

ROOT = Path(__file__).resolve().parents[2]
VERTICES = list(OFFICE.vertex_ids)


def _agent(
    agents: zenoh.Session,
    name: str,
    prefix: str,
    world: World,
    seed: int,
    stop: threading.Event,
    received: list[Answer],
    lock: threading.Lock,
) -> None:
    """Assign tasks and walk them, one decision at a time, until ``stop`` or the service dies."""
    rng = random.Random(seed)
    try:
        with PlannerClient(agents, name, prefix=prefix, timeout=15) as c:  # (a loaded CI machine)
            while not stop.is_set():
                start, goal = rng.sample(VERTICES, 2)
                a = c.assign("office", start, goal)
                with lock:
                    received.append(a)
                at = start
                while not stop.is_set():
                    r: Action = c.next_action(at, world.observe(at))
                    with lock:
                        received.append(r)
                    if r.kind != "move":
                        break
                    at = r.path[-1]
    except PlannerError:
        pass  # the service was killed: a timeout or an error reply


def test_kill_9_loses_nothing_that_was_answered(prefix: str, tmp_path: Path) -> None:
    port = free_port()
    router = zenoh.open(make_config(mode="router", listen=[endpoint(port)]))
    rec_dir = tmp_path / "rec"
    proc = serve_process(port, prefix, "--record", str(rec_dir), "--workers", "2")
    agents = None
    received: list[Answer] = []
    lock = threading.Lock()
    stop = threading.Event()
    threads: list[threading.Thread] = []
    try:
        agents = zenoh.open(make_config(mode="client", connect=[endpoint(port)]))
        wait_for_service(agents, prefix, timeout=30)
        world = sample_world(OFFICE, random.Random(11))
        for i in range(3):
            t = threading.Thread(
                target=_agent, args=(agents, f"k{i}", prefix, world, i, stop, received, lock)
            )
            t.start()
            threads.append(t)
        end = time.monotonic() + 90  # (ends at 60 answers: seconds when the machine is idle)
        while len(received) < 60 and time.monotonic() < end:
            time.sleep(0.01)
        proc.kill()  # SIGKILL, mid-run: agents are asking right now
        proc.wait(10)
        with lock:
            answered = list(received)
        stop.set()
        for t in threads:
            t.join(20)
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        if agents is not None:
            close_session(agents)
        close_session(router)
    assert len(answered) >= 60, f"only {len(answered)} answers before the deadline"
    (path,) = sorted(rec_dir.glob("*.mcap"))
    seg = Segment.open(path)
    assert sum(1 for _ in seg.entries()) > 60 and not seg.finished  # killed: no summary

    def cli(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "planner_replay", *args],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )

    p = cli("recover", str(rec_dir))
    assert p.returncode == 0 and "recovered" in p.stdout, p.stdout + p.stderr
    (rec,) = open_recordings([rec_dir])
    assert rec.segments[0].path == path
    recorded = []
    for e in rec.entries():
        for data in e.outputs:
            doc = msgspec.json.decode(data)
            if doc["type"] == "reply":
                recorded.append(ANSWER_DECODER.decode(msgspec.json.encode(doc["answer"])))
    assert rec.segments[0].finished and rec.segments[0].recovered is not None
    missing = [a for a in answered if a not in recorded]
    assert not missing, f"{len(missing)} answered decisions are not in the recovered file: {missing[:3]}"
    p = cli("check", str(rec_dir))
    assert p.returncode == 0 and "OK:" in p.stdout, p.stdout + p.stderr

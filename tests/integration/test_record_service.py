"""Recording a live service on real zenoh sessions: concurrent agents, planning on worker
threads; every answer an agent received is in the recording, and it replays with zero
mismatches in this process and in another one with another hash seed."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import threading
from pathlib import Path

import msgspec
import zenoh
from planner_replay.check import check

from planner_svc.bus.config import close_session, make_config
from planner_svc.bus.service import PlannerService
from planner_svc.client import PlannerClient
from planner_svc.fleet.engine import Engine
from planner_svc.fleet.sim import sample_world, walk
from planner_svc.messages import ANSWER_DECODER, Action, Answer, Event, Output, TaskAssigned
from planner_svc.record import Recorder, open_recordings

from .conftest import OFFICE, endpoint, free_port, wait_for_service

ROOT = Path(__file__).resolve().parents[2]
TASKS = [
    ("a1", "lobby", "lab"),
    ("a2", "storage", "workshop"),
    ("a3", "hall_e", "yard"),
    ("a4", "workshop", "lobby"),
]


def test_a_recorded_multi_agent_run_replays_exactly(prefix: str, tmp_path: Path) -> None:
    engine = Engine()
    rec = Recorder(tmp_path, engine.config, seeds={"world": 5}, service_id="svc-test")
    port = free_port()
    ss = zenoh.open(make_config(mode="peer", listen=[endpoint(port)]))
    agents = None
    received: list[Answer] = []
    lock = threading.Lock()
    errors: list[BaseException] = []
    world = sample_world(OFFICE, random.Random(5))
    try:
        svc = PlannerService(ss, engine, prefix=prefix, workers=2, recorder=rec).start()
        try:
            svc.load_map("office", OFFICE.spec)
            agents = zenoh.open(make_config(mode="client", connect=[endpoint(port)]))
            wait_for_service(agents, prefix)

            def run(name: str, start: str, goal: str) -> None:
                try:
                    with PlannerClient(agents, name, prefix=prefix, timeout=20) as c:
                        a = c.assign("office", start, goal)
                        with lock:
                            received.append(a)

                        def ask(at: str, obs: tuple[object, ...]) -> Action:
                            r = c.next_action(at, obs)  # type: ignore[arg-type]
                            with lock:
                                received.append(r)
                            return r

                        walk(ask, world, start)
                        c.report(
                            "yard-gate", bool(world.on >> OFFICE.switch_index("yard-gate") & 1), at="yard"
                        )
                except BaseException as exc:  # reported below
                    errors.append(exc)

            threads = [threading.Thread(target=run, args=t) for t in TASKS]
            for t in threads:
                t.start()
            for t in threads:
                t.join(60)
        finally:
            svc.close()
            rec.close()
    finally:
        if agents is not None:
            close_session(agents)
        close_session(ss)
    assert not errors, errors
    assert rec.failed is None and rec.events > 20
    (recording,) = open_recordings([tmp_path])
    assert recording.run.raw["service_id"] == "svc-test" and recording.run.seeds == {"world": 5}
    # every answer an agent received is a recorded reply
    replies = []
    for e in recording.entries():
        for data in e.outputs:
            doc = msgspec.json.decode(data)
            if doc["type"] == "reply":
                replies.append(ANSWER_DECODER.decode(msgspec.json.encode(doc["answer"])))
    decisions = [a for a in received if isinstance(a, Action | TaskAssigned)]
    assert len(decisions) == len(received) >= len(TASKS) * 3
    assert all(a in replies for a in received)
    report = check(recording)
    assert report.ok and report.events == rec.events, "\n".join(report.lines())
    p = subprocess.run(
        [sys.executable, "-m", "planner_replay", "check", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=dict(os.environ, PYTHONHASHSEED="977"),
        timeout=120,
        check=False,
    )
    assert p.returncode == 0 and "OK:" in p.stdout, p.stdout + p.stderr


def test_any_two_argument_recorder_still_works(prefix: str) -> None:
    """The service passes the replies' JSON only to recorders that say they take it
    (``takes_answers``); a plain ``recorder(event, outputs)`` sees every event, as before."""
    seen: list[tuple[str, int]] = []

    def recorder(event: Event, outputs: list[Output]) -> None:
        seen.append((type(event).__name__, len(outputs)))

    port = free_port()
    ss = zenoh.open(make_config(mode="peer", listen=[endpoint(port)]))
    agents = None
    try:
        svc = PlannerService(ss, prefix=prefix, workers=1, recorder=recorder).start()
        try:
            svc.load_map("office", OFFICE.spec)
            agents = zenoh.open(make_config(mode="client", connect=[endpoint(port)]))
            wait_for_service(agents, prefix)
            world = sample_world(OFFICE, random.Random(5))
            with PlannerClient(agents, "plain", prefix=prefix, timeout=20) as c:
                assert isinstance(c.assign("office", "lobby", "lab"), TaskAssigned)
                a = c.next_action("lobby", world.observe("lobby"))
                assert a.kind in ("move", "arrived", "unreachable")
        finally:
            svc.close()
    finally:
        if agents is not None:
            close_session(agents)
        close_session(ss)
    kinds = [k for k, _ in seen]
    assert kinds[0] == "MapLoaded" and kinds.count("Inbound") == 2, seen

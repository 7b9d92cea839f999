"""Determinism: the recorded events of a run, fed to a fresh engine, give the same output bytes."""

from __future__ import annotations

import os
import subprocess
import sys

import msgspec
import pytest

from planner_svc.fleet.driver import SyncDriver, output_bytes, replay
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.fleet.sim import sample_world, walk, worlds
from planner_svc.messages import (
    EVENT_DECODER,
    Action,
    AssignTask,
    NextAction,
    SendReply,
    StartPlan,
    SwitchObs,
    SwitchReport,
    TaskAssigned,
    encode,
)
from planner_svc.model import load_map
from tests.paths import EXAMPLES, ROOT

OFFICE = load_map(EXAMPLES / "office.json")


def scenario() -> SyncDriver:
    """Three agents on the office map, planning jobs finished out of order, a discovery by a
    scout while plans are computed, and requests that wait for plans."""
    import random

    d = SyncDriver(auto_plan=False)
    d.load("office", OFFICE.spec)
    w = sample_world(OFFICE, random.Random(3))
    d.request("a", AssignTask("office", "lobby", "lab"))
    d.request("b", AssignTask("office", "storage", "workshop"))
    d.request("a", NextAction("lobby", w.observe("lobby")))
    d.finish(d.jobs[-1])  # b's plan first
    d.publish("scout", SwitchReport("lab-door", bool(w.on & 1), map="office", at="hall_e"))
    while d.jobs:
        d.finish(d.jobs[-1])
    d.request("c", AssignTask("office", "hall_e", "yard"))
    d.request("b", NextAction("storage", w.observe("storage")))
    while d.jobs:
        d.finish()
    d.auto_plan = True
    for agent, start in (("a", "lobby"), ("b", "storage"), ("c", "hall_e")):
        last = [o.answer for outs in d.outputs for o in outs if isinstance(o, SendReply) and o.agent == agent]
        at = start
        acts = [x for x in last if isinstance(x, Action)]
        if acts:
            at = acts[-1].path[-1]

        def ask(v: str, o: tuple[SwitchObs, ...], agent: str = agent) -> Action:
            r = d.request(agent, NextAction(v, o))
            assert isinstance(r, Action), r
            return r

        walk(ask, w, at)
    return d


def test_replay_reproduces_every_output_byte() -> None:
    d = scenario()
    assert sum(isinstance(o, StartPlan) for outs in d.outputs for o in outs) >= 4
    recorded = output_bytes(d.outputs)
    events = [EVENT_DECODER.decode(encode(e)) for e in d.events]  # through the wire format
    assert output_bytes(replay(events)) == recorded
    # and an altered event changes the outputs (the comparison can fail)
    i = next(i for i, e in enumerate(events) if isinstance(getattr(e, "request", None), SwitchReport))
    flipped = msgspec.structs.replace(events[i].request, open=not events[i].request.open)  # type: ignore[union-attr]
    events[i] = msgspec.structs.replace(events[i], request=flipped)  # type: ignore[arg-type]
    assert output_bytes(replay(events)) != recorded


SCRIPT = """
import sys, hashlib
sys.path.insert(0, {root!r})
from tests.unit.fleet.test_fleet_replay import scenario
from planner_svc.fleet.driver import output_bytes
print(hashlib.sha256(b"".join(output_bytes(scenario().outputs))).hexdigest())
"""


def test_same_bytes_under_other_hash_seeds() -> None:
    root = str(ROOT)
    here = scenario()
    import hashlib

    want = hashlib.sha256(b"".join(output_bytes(here.outputs))).hexdigest()
    for seed in ("1", "4242"):
        env = dict(os.environ, PYTHONHASHSEED=seed)
        got = subprocess.run(
            [sys.executable, "-c", SCRIPT.format(root=root)],
            capture_output=True,
            text=True,
            env=env,
            cwd=root,
            timeout=120,
            check=True,
        ).stdout.strip()
        assert got == want, f"PYTHONHASHSEED={seed}"


@pytest.mark.parametrize("planner", ["exact", "optimistic"])
def test_decisions_as_jobs_give_the_same_walks(planner: str) -> None:
    """With no inline policies every decision is a job; the walks (and for the exact planner,
    the mean realised cost, 44.95) are unchanged."""
    total = 0.0
    for p, w in worlds(OFFICE):
        costs = []
        for inline in (("exact",), ()):
            d = SyncDriver(config=EngineConfig(inline_decisions=inline))
            d.load("office", OFFICE.spec)
            a = d.request("r", AssignTask("office", "lobby", "lab", planner=planner))
            assert isinstance(a, TaskAssigned), a

            def ask(v: str, o: tuple[SwitchObs, ...], d: SyncDriver = d) -> Action:
                r = d.request("r", NextAction(v, o))
                assert isinstance(r, Action), r
                return r

            costs.append(walk(ask, w, "lobby").cost)
            kinds = [o.kind for outs in d.outputs for o in outs if isinstance(o, StartPlan)]
            assert ("decide" in kinds) == (inline == () or planner != "exact")
        assert costs[0] == costs[1]
        total += p * costs[0]
    if planner == "exact":
        assert total == pytest.approx(44.95, abs=1e-9)


def test_waiting_requests_behind_a_decide_job_keep_their_order() -> None:
    d = SyncDriver(auto_plan=False, config=EngineConfig(inline_decisions=()))
    d.load("office", OFFICE.spec)
    d.request("r", AssignTask("office", "lobby", "lab"))
    d.finish()
    assert d.request("r", NextAction("lobby", (SwitchObs("yard-gate", True),))) is None
    first = d.last_rid
    assert d.request("r", NextAction("lobby")) is None  # a retry while the decision is computed
    second = d.last_rid
    (job,) = d.jobs
    outs = d.finish(job)
    replies = [o for o in outs if hasattr(o, "rid")]
    assert [o.rid for o in replies] == [first, second]  # type: ignore[attr-defined]
    assert all(o.answer.path == ("lobby", "yard") for o in replies)  # type: ignore[attr-defined]

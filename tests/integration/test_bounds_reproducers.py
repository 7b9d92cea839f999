"""Reproducers of issue 15 that had no test over the bus: each runs the issue's case against a
real service on loopback zenoh (bounded in count and time) and checks the typed refusal, that
the service keeps serving, and that the recording replays with zero mismatches.

- one agent's ``next`` while its plan job runs, over ``max_jobs_per_agent`` (before: no
  per-agent limit; the refusal was not recorded either);
- a planner option worth more than ``max_budget`` (before: clamped, 13 s per decision for
  ``auto:rollouts=20000000``);
- flooders that cancel and leave: the next fresh assign waits for at most the running job,
  not for their backlog (before: 37.9 s after they had left);
- an agent id over the one id length limit (before: served live, then records and
  replication failed on it).
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from planner_replay.check import check

from planner_svc.bus.service import ServiceLimits
from planner_svc.client import status
from planner_svc.errors import PlannerError, ServiceError
from planner_svc.messages import (
    OUTPUT_DECODER,
    Action,
    AssignTask,
    CancelTask,
    ErrorReply,
    NextAction,
    Refused,
    SendReply,
    SwitchObs,
    TaskAssigned,
    TaskCancelled,
    encode,
)
from planner_svc.names import MAX_ID
from planner_svc.record import open_recordings

from .test_scheduling import _answer, _assign_async, _close, _Polling, _serve
from .test_scheduling import polling as polling  # (the fixture)


def _next_async(agents: object, prefix: str, agent: str, req: NextAction) -> object:
    return agents.get(f"{prefix}/agents/{agent}/next", payload=encode(req), timeout=30)  # type: ignore[attr-defined]


def _wait_running(agents: object, prefix: str, n: int = 1, seconds: float = 10.0) -> None:
    until = time.monotonic() + seconds
    while status(agents, prefix=prefix).running_jobs < n and time.monotonic() < until:  # type: ignore[arg-type]
        time.sleep(0.01)


def test_a_next_over_max_jobs_per_agent_is_refused_recorded_and_replayed(
    prefix: str, tmp_path: Path, polling: type[_Polling]
) -> None:
    polling.SECONDS = 1.5
    svc, ss, agents, rec = _serve(prefix, tmp_path, 1, ServiceLimits(max_jobs_per_agent=1))
    try:
        pending = _assign_async(agents, prefix, "r", AssignTask("office", "lobby", "lab", planner="polling"))
        _wait_running(agents, prefix)
        refused = _answer(_next_async(agents, prefix, "r", NextAction("lobby")))
        assigned = _answer(pending)
        seen = NextAction("lobby", (SwitchObs("yard-gate", True),))
        after = _answer(_next_async(agents, prefix, "r", seen))  # its job has returned: answered
        st = status(agents, prefix=prefix)
    finally:
        _close(svc, ss, agents, rec)
    assert isinstance(refused, ServiceError) and refused.code == "limit_exceeded"
    assert refused.message == "max_jobs_per_agent exceeded (planning jobs of agent 'r'): 2 > 1"
    assert isinstance(assigned, TaskAssigned) and isinstance(after, Action), after
    assert st.refused == 1
    (recording,) = open_recordings([tmp_path])
    entries = [e for e in recording.entries() if isinstance(e.event, Refused)]
    assert len(entries) == 1
    ev = entries[0].event
    assert isinstance(ev, Refused) and (ev.agent, ev.limit, ev.value, ev.bound) == (
        "r",
        "max_jobs_per_agent",
        2,
        1,
    )
    assert ev.request == NextAction("lobby")
    (out,) = (OUTPUT_DECODER.decode(o) for o in entries[0].outputs)
    assert isinstance(out, SendReply) and isinstance(out.answer, ErrorReply)
    assert out.answer.message == refused.message
    report = check(recording)
    assert report.ok, "\n".join(report.lines())


def test_a_planner_option_over_max_budget_is_refused_by_the_service(prefix: str, tmp_path: Path) -> None:
    svc, ss, agents, rec = _serve(prefix, tmp_path, 1, ServiceLimits())
    try:
        t0 = time.perf_counter()
        big = _answer(
            _assign_async(
                agents, prefix, "a", AssignTask("office", "lobby", "lab", planner="auto:rollouts=20000000")
            )
        )
        seconds = time.perf_counter() - t0
        budget = _answer(
            _assign_async(agents, prefix, "b", AssignTask("office", "lobby", "lab", budget=5_000_001))
        )
        fine = _answer(
            _assign_async(
                agents, prefix, "c", AssignTask("office", "lobby", "lab", planner="auto:rollouts=200")
            )
        )
    finally:
        _close(svc, ss, agents, rec)
    assert isinstance(big, ServiceError) and big.code == "limit_exceeded", big
    assert (
        big.message == "max_budget exceeded (planner option rollouts=20000000 of 'auto'): 20000000 > 5000000"
    )
    assert seconds < 5, seconds  # refused, not planned
    assert isinstance(budget, ServiceError) and budget.code == "limit_exceeded", budget
    assert budget.message == "max_budget exceeded (the task's budget in work units): 5000001 > 5000000"
    assert isinstance(fine, TaskAssigned)
    (recording,) = open_recordings([tmp_path])
    report = check(recording)
    assert report.ok, "\n".join(report.lines())


def test_after_flooders_cancel_and_leave_a_fresh_assign_waits_for_one_plan_at_most(
    prefix: str, polling: type[_Polling]
) -> None:
    """Six flooders queue 1.5 s plans on the map (one worker: a 9 s backlog), then cancel
    with release and leave; a fresh assign on the same map (its agent sorts after them)
    waits for its own plan and at most what the running one takes to stop."""
    polling.SECONDS = 1.5
    svc, ss, agents, rec = _serve(prefix, None, 1, ServiceLimits())
    try:
        flood = [
            _assign_async(agents, prefix, f"f{i}", AssignTask("office", "lobby", "lab", planner="polling"))
            for i in range(6)
        ]
        _wait_running(agents, prefix)
        cancels = [
            _answer(
                agents.get(f"{prefix}/agents/f{i}/task", payload=encode(CancelTask(release=True)), timeout=30)
            )
            for i in range(6)
        ]
        flood_answers = [_answer(p) for p in flood]
        t0 = time.perf_counter()
        good = _answer(
            _assign_async(agents, prefix, "zz-good", AssignTask("office", "lobby", "lab", planner="polling"))
        )
        waited = time.perf_counter() - t0
        st = status(agents, prefix=prefix)
    finally:
        _close(svc, ss, agents, rec)
    assert all(isinstance(c, TaskCancelled) for c in cancels), cancels
    assert all(isinstance(a, PlannerError) for a in flood_answers), flood_answers
    assert isinstance(good, TaskAssigned)
    assert waited < 1.5 + 1.5, waited  # its own plan; the flooders' backlog was 9 s
    assert len(polling.started) - len(polling.cancelled) <= 2  # (the good one, at most one more)
    assert st.queued_jobs == 0


@pytest.mark.parametrize("length", [MAX_ID + 1, 257])
def test_an_agent_id_over_the_limit_is_refused_live_and_the_recording_replays(
    prefix: str, tmp_path: Path, length: int
) -> None:
    long_id = "r" * length
    svc, ss, agents, rec = _serve(prefix, tmp_path, 1, ServiceLimits())
    try:
        refused = _answer(_assign_async(agents, prefix, long_id, AssignTask("office", "lobby", "lab")))
        ok = _answer(_assign_async(agents, prefix, "r" * MAX_ID, AssignTask("office", "lobby", "lab")))
    finally:
        _close(svc, ss, agents, rec)
    assert isinstance(refused, ServiceError) and refused.code == "invalid_request", refused
    assert isinstance(ok, TaskAssigned)
    (recording,) = open_recordings([tmp_path])
    assert all(getattr(e.event, "agent", "") != long_id for e in recording.entries())
    report = check(recording)
    assert report.ok, "\n".join(report.lines())

"""Preemption over real zenoh on loopback (issue 15, item 3): with the one worker running a
long plan on a hard CTP map, another agent's fresh assign on a small map is answered within
:data:`BOUND`, before the long plan ends; the long plan's answer is the one it has when it runs
alone.

The expected answers are the jobs computed in this process (``PlanJob.run``, what replay does),
with no service or scheduling.  The control (``max_preempted=0``, what main did) shows the same
assign waits for the long plan: the test measures preemption, not a fast long plan.  With
``--workers-kind process`` the long plan's process is stopped (``SIGSTOP``: state ``T``, no
CPU) while the express job runs, and continued after; a paused job is still cancelled, a job
that waits while the express lane is taken expires as a queued job (``--max-queue-wait``) while
neither the paused nor the express job does, and the service still stops within its
``stop_timeout`` with a job paused.  Every recording replays exactly."""

from __future__ import annotations

import functools
import os
import threading
import time
from pathlib import Path
from typing import Any

import msgspec
import pytest
import zenoh
from planner_replay.check import check

from planner_svc.bus.config import close_session, make_config
from planner_svc.bus.service import PlannerService, ServiceLimits
from planner_svc.client import status
from planner_svc.errors import ServiceError
from planner_svc.fleet.engine import Engine
from planner_svc.fleet.jobs import PlanJob, summarize
from planner_svc.messages import (
    ANSWER_DECODER,
    AssignTask,
    CancelTask,
    PlanFinished,
    PlanSummary,
    TaskAssigned,
    TaskCancelled,
    encode,
)
from planner_svc.model.mapfile import load_map
from planner_svc.planning.base import Task
from planner_svc.record import Recorder, open_recordings
from tests.paths import EXAMPLES

from .conftest import OFFICE, endpoint, free_port, wait_for_service
from .test_stop import hard_ctp_map

BOUND = 1.0
"""Seconds a fresh assign on the small map may take while the long plan runs (unloaded: a few
ms; the long plan: about 10 s on a loaded 2-core machine, the exact plan minutes)."""
HARD_BUDGET = 5_000_000
"""The exact planner's budget on the hard map: it runs for minutes (until cancelled)."""
LONG = AssignTask("hard", "1", "12", planner="ucto", objective="safe", budget=600_000, seed=3)
"""A plan that ends: UCT rollouts on the hard map (1.6 s per 100,000 on a loaded 2-core
machine), long enough to be preempted, short enough to wait for its answer."""
OFFICE_PATH = EXAMPLES / "office.json"
GOOD = AssignTask("office", "lobby", "lab", planner="exact", objective="safe", budget=100_000)
"""The fresh assign that must not wait (a few milliseconds of planning)."""


def _hard_graph(tmp: Path) -> Path:
    hard = tmp / "hard.graph"
    if not hard.exists():
        hard_ctp_map(hard)
    return hard


@functools.cache
def _expected(req: AssignTask, path: str) -> tuple[object, ...]:
    """The summary fields of ``req``'s plan computed here, alone (no service, no scheduling)."""
    assert req.planner is not None and req.budget is not None and req.objective is not None
    task = Task.by_ids(load_map(Path(path)), req.start, req.goal)
    job = PlanJob(1, "x", 1, task, req.planner, req.seed, req.budget, "assign", 0, objective=req.objective)
    s = summarize(job.run(), plan_id=1, planner=req.planner, origin=req.start, knowledge_version=0, budget=1)
    return _fields(s)


def _fields(s: PlanSummary) -> tuple[object, ...]:
    return (s.status, s.optimal, s.expected_cost, s.p_success, s.objective, s.states_expanded)


def _serve(prefix: str, tmp: Path, limits: ServiceLimits, kind: str = "thread") -> Any:
    engine = Engine()
    rec = Recorder(tmp / "rec", engine.config, service_id="svc-preempt")
    port = free_port()
    ss = zenoh.open(make_config(mode="peer", listen=[endpoint(port)]))
    svc = PlannerService(ss, engine, prefix=prefix, workers=1, recorder=rec, limits=limits, workers_kind=kind)
    spec = load_map(_hard_graph(tmp)).spec
    svc.load_map("hard", spec)
    svc.load_map("hard2", spec)
    svc.load_map("hard3", spec)
    svc.load_map("office", OFFICE.spec)
    svc.load_map("office0", OFFICE.spec)
    svc.start()
    agents = zenoh.open(make_config(mode="client", connect=[endpoint(port)]))
    wait_for_service(agents, prefix)
    # a first plan, so that a planning process has loaded its kernels (seconds under load) and
    # the long plan computes from its start (a paused warm-up would only delay what is tested);
    # on a map of its own (the fair queue charges that warm-up to its map: on the good agent's
    # map it would put the good assign behind the long plan for as long) and another task than
    # the good agent's (which the plan cache would then answer with no job at all)
    warm = _answer(_ask(agents, prefix, "warm", AssignTask("office0", "hall_w", "storage"), timeout=300))
    assert isinstance(warm, TaskAssigned), warm
    return svc, ss, agents, rec


def _close(svc: PlannerService, ss: zenoh.Session, agents: zenoh.Session, rec: Recorder) -> None:
    svc.close()
    rec.close()
    close_session(agents)
    close_session(ss)


def _replays(tmp: Path) -> Any:
    (recording,) = open_recordings([tmp / "rec"])
    report = check(recording)
    assert report.ok, "\n".join(report.lines())
    return recording


def _ask(agents: zenoh.Session, prefix: str, agent: str, req: Any, timeout: float = 600) -> Any:
    return agents.get(f"{prefix}/agents/{agent}/task", payload=encode(req), timeout=timeout)


def _answer(replies: Any) -> Any:
    for r in replies:
        if r.ok is not None:
            return ANSWER_DECODER.decode(r.ok.payload.to_bytes())
        try:
            doc = msgspec.json.decode(r.err.payload.to_bytes())
        except msgspec.DecodeError:
            return None  # (zenoh's own error: the get timed out)
        return ServiceError(doc.get("code", "?"), doc.get("message", ""))
    return None


def _running(svc: PlannerService, agents: zenoh.Session, prefix: str, req: AssignTask) -> Any:
    """Assign ``req`` to agent ``hard`` and wait until its job has run two slices; returns its
    pending reply."""
    pending = _ask(agents, prefix, "hard", req)
    end = time.monotonic() + 60
    while status(agents, prefix=prefix).running_jobs == 0:
        assert time.monotonic() < end, "the long plan never started"
        time.sleep(0.02)
    time.sleep(2 * svc.limits.preempt_after + 0.2)
    return pending


def _later(replies: Any) -> tuple[threading.Thread, list[tuple[Any, float]]]:
    """Wait for ``replies`` on a thread: the answer and when it came (``perf_counter``)."""
    out: list[tuple[Any, float]] = []
    t = threading.Thread(target=lambda: out.append((_answer(replies), time.perf_counter())), daemon=True)
    t.start()
    return t, out


def _state(pid: int) -> str:
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0]


def _cpu(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _good_assign(agents: zenoh.Session, prefix: str, timeout: float = 600) -> tuple[Any, float, float]:
    """The good agent's fresh assign: its answer, the seconds it took, when it came."""
    t0 = time.perf_counter()
    ans = _answer(_ask(agents, prefix, "good", GOOD, timeout))
    t1 = time.perf_counter()
    return ans, t1 - t0, t1


@pytest.mark.parametrize("kind", ["thread", "process"])
def test_a_fresh_assign_does_not_wait_behind_a_running_plan(prefix: str, tmp_path: Path, kind: str) -> None:
    """The good assign is answered within the bound while the long plan still runs; with
    process workers the long plan's process was stopped meanwhile and is running again after;
    the long plan's answer is the one computed alone, and the recording replays."""
    svc, ss, agents, rec = _serve(prefix, tmp_path, ServiceLimits(stop_timeout=5.0), kind)
    try:
        waiter, long_answer = _later(_running(svc, agents, prefix, LONG))
        good, waited, good_at = _good_assign(agents, prefix)
        st = status(agents, prefix=prefix)
        preempted = svc._sched.preempted
        state = None
        if kind == "process":
            assert svc._pool is not None
            (pid,) = svc._pool.pids()
            state = _state(pid)
        waiter.join(600)
    finally:
        _close(svc, ss, agents, rec)
    ((victim, victim_at),) = long_answer
    print(f"[{kind}] fresh assign {waited:.3f} s; the long plan answered {victim_at - good_at:.1f} s after")
    assert isinstance(good, TaskAssigned), good
    assert _fields(good.summary) == _expected(GOOD, str(OFFICE_PATH))
    assert waited < BOUND, f"the fresh assign waited {waited:.2f} s behind the long plan"
    assert preempted == 1
    assert st.running_jobs == 1  # the long plan still ran when the good one was answered ...
    assert victim_at > good_at  # ... and was answered after it
    assert state in (None, "R", "S")  # a stopped process was continued
    assert isinstance(victim, TaskAssigned), victim
    assert _fields(victim.summary) == _expected(LONG, str(_hard_graph(tmp_path)))
    _replays(tmp_path)


def test_without_preemption_the_assign_waits_for_the_long_plan(prefix: str, tmp_path: Path) -> None:
    """The control: the same scenario with preemption off (main's behaviour; no queue-wait
    bound, which would expire the assign instead) is answered only once the long plan has been
    (it waits for the one worker), so the test above measures preemption."""
    limits = ServiceLimits(max_preempted=0, max_queue_wait=0, stop_timeout=5.0)
    svc, ss, agents, rec = _serve(prefix, tmp_path, limits)
    try:
        waiter, long_answer = _later(_running(svc, agents, prefix, LONG))
        good, waited, good_at = _good_assign(agents, prefix)
        waiter.join(600)
        preempted = svc._sched.preempted
    finally:
        _close(svc, ss, agents, rec)
    ((victim, victim_at),) = long_answer
    print(f"[no preemption] fresh assign {waited:.1f} s, {good_at - victim_at:.3f} s after the long plan")
    assert isinstance(good, TaskAssigned) and isinstance(victim, TaskAssigned), (good, victim)
    assert victim_at < good_at and preempted == 0
    assert waited >= BOUND, waited
    assert _fields(victim.summary) == _expected(LONG, str(_hard_graph(tmp_path)))
    assert _fields(good.summary) == _expected(GOOD, str(OFFICE_PATH))
    _replays(tmp_path)


def test_a_paused_plan_is_cancelled_and_the_service_stops_with_one_paused(
    prefix: str, tmp_path: Path
) -> None:
    """Process workers: the hard plan is stopped (state ``T``) while another hard map's plan runs
    in its place; a third map's assign, due while the one express lane is taken, waits and
    expires after ``max_queue_wait`` (a queued job: neither the paused nor the express job
    expires); cancelling the paused task continues its process, which stops at its flag; a
    second paused plan does not keep ``close()`` past its ``stop_timeout``, and no planning
    process is left.  The recording replays."""
    limits = ServiceLimits(stop_timeout=3.0, max_queue_wait=1.0)
    svc, ss, agents, rec = _serve(prefix, tmp_path, limits, "process")
    exact = AssignTask("hard", "1", "12", budget=HARD_BUDGET)
    try:
        assert svc._pool is not None
        (pid,) = svc._pool.pids()
        _paused_by_other(svc, agents, prefix, pid, exact, "hard2")
        cpu0 = _cpu(pid)
        time.sleep(1.0)
        assert _cpu(pid) - cpu0 <= 0.02, "a stopped process took CPU"
        assert _state(pid) == "T"
        running = svc._sched.running
        t0 = time.perf_counter()
        late = _answer(_ask(agents, prefix, "late", GOOD, timeout=30))
        late_waited = time.perf_counter() - t0
        # the paused job and the express job run on, and were never expired
        after = (svc._sched.running, svc._sched.express, svc._sched.queued, _state(pid))
        cancelled = _answer(_ask(agents, prefix, "hard", CancelTask(), timeout=30))
        _gone(svc, "hard")  # its process was continued and stopped at its flag
        assert _state(pid) != "T"
        assert isinstance(_answer(_ask(agents, prefix, "other", CancelTask(), timeout=30)), TaskCancelled)
        _gone(svc, "other")  # (the express job, in this process, stops at its flag)
        # once more, then stop with it paused: a third map (hard2 has used more work than hard
        # by now, so by the fair order it may not preempt hard's new plan for a while)
        _paused_by_other(svc, agents, prefix, pid, exact, "hard3")
        t0 = time.perf_counter()
        svc.close()
        closing = time.perf_counter() - t0
        pids = [pid, *svc._pool.pids()]
    finally:
        _close(svc, ss, agents, rec)
    assert isinstance(late, ServiceError) and late.code == "limit_exceeded", late
    assert "max_queue_wait" in late.message, late.message
    assert 1.0 < late_waited < 1.0 + 4.0, late_waited  # the bound plus an expiry tick (loaded)
    assert after == (running, 1, 0, "T"), (after, running)
    assert len(running) == 2
    assert isinstance(cancelled, TaskCancelled)
    assert closing < 3.0 + 3.0, closing
    for p in pids:
        assert not Path(f"/proc/{p}").exists() or _state(p) == "Z"
    recording = _replays(tmp_path)
    expired = [
        e.event for e in recording.entries() if isinstance(e.event, PlanFinished) and e.event.waited_ms
    ]
    assert len(expired) == 1 and expired[0].job not in running, (expired, running)


def _paused_by_other(
    svc: PlannerService, agents: zenoh.Session, prefix: str, pid: int, req: AssignTask, map_id: str
) -> None:
    """``req``'s plan runs in process ``pid``; another map's hard plan takes its place (in the
    express lane, for minutes) and the process is stopped."""
    _running(svc, agents, prefix, req)
    _ask(agents, prefix, "other", AssignTask(map_id, "1", "12", budget=HARD_BUDGET))
    end = time.monotonic() + 20
    while _state(pid) != "T":
        assert time.monotonic() < end, "the running plan's process was never stopped"
        time.sleep(0.02)


def _gone(svc: PlannerService, agent: str) -> None:
    end = time.monotonic() + 60
    while svc._sched.jobs_of(agent):
        assert time.monotonic() < end, f"the cancelled plan of {agent} never returned"
        time.sleep(0.05)

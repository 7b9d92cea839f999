"""The service's scheduling on real zenoh (issue 15): superseded jobs stop and are recorded as
cancelled (the recording replays exactly), queues stay bounded, over-bound requests get a typed
refusal, another map's fresh assign does not wait for a busy map's backlog.

The planner here is a stub registered for the test: it computes for ``SECONDS`` (pure Python)
and polls its cancel flag, as the contract asks of every planner."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any, ClassVar

import msgspec
import pytest
import zenoh
from planner_replay.check import check

from planner_svc.bus.config import close_session, make_config
from planner_svc.bus.service import PlannerService, ServiceLimits
from planner_svc.client import status
from planner_svc.errors import Cancelled, PlannerError, ServiceError
from planner_svc.fleet.engine import Engine
from planner_svc.messages import (
    ANSWER_DECODER,
    OUTPUT_DECODER,
    AssignTask,
    ErrorReply,
    PlanFinished,
    Refused,
    SendReply,
    TaskAssigned,
    encode,
)
from planner_svc.planning import registry
from planner_svc.planning.base import CancelFlag, Task
from planner_svc.record import Recorder, open_recordings

from .conftest import OFFICE, endpoint, free_port, wait_for_service


class _Polling:
    """Computes for ``SECONDS`` polling ``stop``; then plans exactly.  Counts its runs."""

    SECONDS = 1.0
    started: ClassVar[list[int]] = []
    cancelled: ClassVar[list[int]] = []

    def __init__(self, seed: int = 0, **_: Any) -> None:
        self.name = "polling"

    def plan(self, task: Task, budget: int | None = None, *, stop: CancelFlag | None = None) -> Any:
        _Polling.started.append(1)
        end = time.perf_counter() + self.SECONDS
        while time.perf_counter() < end:
            if stop is not None and stop.is_set():
                _Polling.cancelled.append(1)
                raise Cancelled("stopped")
            time.sleep(0.002)
        return registry.get_planner("exact").plan(task, budget)


@pytest.fixture
def polling(monkeypatch: pytest.MonkeyPatch) -> type[_Polling]:
    monkeypatch.setitem(registry.PLANNERS, "polling", _Polling)
    monkeypatch.setattr(_Polling, "started", [])
    monkeypatch.setattr(_Polling, "cancelled", [])
    return _Polling


def _serve(prefix: str, tmp_path: Path | None, workers: int, limits: ServiceLimits) -> Any:
    engine = Engine()
    rec = None if tmp_path is None else Recorder(tmp_path, engine.config, service_id="svc-sched")
    port = free_port()
    ss = zenoh.open(make_config(mode="peer", listen=[endpoint(port)]))
    svc = PlannerService(ss, engine, prefix=prefix, workers=workers, recorder=rec, limits=limits).start()
    svc.load_map("office", OFFICE.spec)
    svc.load_map("office2", OFFICE.spec)
    agents = zenoh.open(make_config(mode="client", connect=[endpoint(port)]))
    wait_for_service(agents, prefix)
    return svc, ss, agents, rec


def _close(svc: PlannerService, ss: zenoh.Session, agents: zenoh.Session, rec: Recorder | None) -> None:
    svc.close()
    if rec is not None:
        rec.close()
    close_session(agents)
    close_session(ss)


def _assign_async(agents: zenoh.Session, prefix: str, agent: str, req: AssignTask) -> Any:
    return agents.get(f"{prefix}/agents/{agent}/task", payload=encode(req), timeout=30)


def _answer(replies: Any) -> Any:
    for r in replies:
        if r.ok is not None:
            return ANSWER_DECODER.decode(r.ok.payload.to_bytes())
        doc = msgspec.json.decode(r.err.payload.to_bytes())
        return ServiceError(doc.get("code", "?"), doc.get("message", ""))
    return None


def test_thirty_reassigns_run_one_plan_and_the_cancels_replay(
    prefix: str, tmp_path: Path, polling: type[_Polling]
) -> None:
    """One agent re-assigning 30 times (issue 15: 26 jobs queued): superseded queued jobs never
    start, the running one stops, each is a recorded ``PlanFinished(cancelled)``, the last
    assign is answered after about one plan, and the recording replays with zero mismatches."""
    polling.SECONDS = 1.0
    svc, ss, agents, rec = _serve(prefix, tmp_path, 1, ServiceLimits(max_jobs_per_agent=4))
    try:
        t0 = time.perf_counter()
        pending = [
            _assign_async(
                agents, prefix, "r", AssignTask("office", "lobby", "lab", planner="polling", seed=i)
            )
            for i in range(30)
        ]
        answers = [_answer(p) for p in pending]
        elapsed = time.perf_counter() - t0
        st = status(agents, prefix=prefix)
    finally:
        _close(svc, ss, agents, rec)
    last = answers[-1]
    assert isinstance(last, TaskAssigned) and last.summary.expected_cost == pytest.approx(44.95)
    others = {a.code for a in answers[:-1] if isinstance(a, PlannerError)}
    assert others <= {"superseded", "no_active_task", "limit_exceeded"}, others
    assert all(isinstance(a, PlannerError) for a in answers[:-1])
    # 30 plans of 1 s would take 30 s: a superseded plan that started stopped within a poll,
    # and only the last one ran to its end
    assert len(polling.started) - len(polling.cancelled) == 1
    assert elapsed < 12, elapsed
    assert st.queued_jobs == 0 and st.running_jobs == 0
    (recording,) = open_recordings([tmp_path])
    events = [e.event for e in recording.entries()]
    cancels = [e for e in events if isinstance(e, PlanFinished) and e.cancelled]
    finished = [e for e in events if isinstance(e, PlanFinished) and not e.cancelled]
    assert len(cancels) >= 1 and len(finished) == 1
    report = check(recording)
    assert report.ok, "\n".join(report.lines())


def test_queue_bounds_refuse_fresh_assigns_with_a_typed_error(
    prefix: str, tmp_path: Path, polling: type[_Polling]
) -> None:
    """Over ``max_queued_jobs`` a fresh assign is refused ``limit_exceeded``; each refusal is a
    recorded :class:`Refused` event whose recorded reply is the one the agent got, and the
    recording replays with zero mismatches (``planner-replay check``)."""
    polling.SECONDS = 1.5
    svc, ss, agents, rec = _serve(prefix, tmp_path, 1, ServiceLimits(max_queued_jobs=2))
    try:
        pending = [
            _assign_async(agents, prefix, f"a{i}", AssignTask("office", "lobby", "lab", planner="polling"))
            for i in range(6)
        ]
        answers = [_answer(p) for p in pending]
        st = status(agents, prefix=prefix)
    finally:
        _close(svc, ss, agents, rec)
    refused = [a for a in answers if isinstance(a, PlannerError)]
    served = [a for a in answers if isinstance(a, TaskAssigned)]
    # two wait (one of them may already run: the worker takes it whenever it gets a core, so a
    # third request can find two waiting or one running and two waiting); the rest are refused
    assert len(served) + len(refused) == 6 and 2 <= len(served) <= 3 and len(refused) >= 3
    assert {a.code for a in refused} == {"limit_exceeded"}
    assert all("max_queued_jobs" in a.message for a in refused)
    assert st.refused == len(refused)
    (recording,) = open_recordings([tmp_path])
    entries = list(recording.entries())
    recorded = [e for e in entries if isinstance(e.event, Refused)]
    events = [e.event for e in recorded if isinstance(e.event, Refused)]
    assert len(recorded) == len(refused)
    assert {(ev.limit, ev.bound) for ev in events} == {("max_queued_jobs", 2)}
    sent = sorted(a.message for a in refused)
    outs = [OUTPUT_DECODER.decode(o) for e in recorded for o in e.outputs]
    assert all(isinstance(o, SendReply) and isinstance(o.answer, ErrorReply) for o in outs), outs
    assert sorted(o.answer.message for o in outs) == sent
    assert {o.answer.code for o in outs} == {"limit_exceeded"}
    report = check(recording)
    assert report.ok, "\n".join(report.lines())


def test_a_fresh_assign_on_another_map_does_not_wait_for_the_backlog(
    prefix: str, polling: type[_Polling]
) -> None:
    """Six agents hold 1.5 s plans on one map with one worker (a 9 s backlog); an agent's
    fresh assign on another map waits for the running plan at most, not for the backlog."""
    polling.SECONDS = 1.5
    svc, ss, agents, rec = _serve(prefix, None, 1, ServiceLimits())
    try:
        heavy = [
            _assign_async(agents, prefix, f"h{i}", AssignTask("office", "lobby", "lab", planner="polling"))
            for i in range(6)
        ]
        until = time.monotonic() + 5
        while status(agents, prefix=prefix).running_jobs == 0 and time.monotonic() < until:
            time.sleep(0.01)
        t0 = time.perf_counter()
        good = _answer(
            _assign_async(agents, prefix, "good", AssignTask("office2", "lobby", "lab", planner="polling"))
        )
        waited = time.perf_counter() - t0
        heavy_answers = [_answer(p) for p in heavy]
    finally:
        _close(svc, ss, agents, rec)
    assert isinstance(good, TaskAssigned)
    assert all(isinstance(a, TaskAssigned) for a in heavy_answers)
    # its own plan (1.5 s) plus at most the running one (1.5 s), not 9 s of backlog
    assert waited < 3 * 1.5 + 1.0, waited


def test_payload_over_the_bound_is_refused_before_decoding(prefix: str) -> None:
    svc, ss, agents, rec = _serve(prefix, None, 1, ServiceLimits(max_payload_bytes=512))
    try:
        big = b'{"type":"assign","map":"office","start":"lobby","goal":"lab","pad":"' + b"x" * 1000 + b'"}'
        ans = _answer(agents.get(f"{prefix}/agents/big/task", payload=big, timeout=10))
        deep = b"[" * 400 + b"]" * 400
        ans2 = _answer(agents.get(f"{prefix}/agents/deep/task", payload=deep, timeout=10))
        st = status(agents, prefix=prefix)
    finally:
        _close(svc, ss, agents, rec)
    assert (
        isinstance(ans, ServiceError) and ans.code == "limit_exceeded" and "max_payload_bytes" in ans.message
    )
    assert f"{len(big)} > 512" in ans.message
    assert isinstance(ans2, ServiceError) and ans2.code == "limit_exceeded"
    assert st.refused == 2 and st.malformed == 0


def test_close_stops_a_running_job_that_polls_its_flag(prefix: str, polling: type[_Polling]) -> None:
    polling.SECONDS = 60.0
    svc, ss, agents, rec = _serve(prefix, None, 1, ServiceLimits(stop_timeout=5.0))
    got: list[Any] = []
    req = AssignTask("office", "lobby", "lab", planner="polling")
    t = threading.Thread(target=lambda: got.append(_answer(_assign_async(agents, prefix, "x", req))))
    try:
        t.start()
        until = time.monotonic() + 5
        while not polling.started and time.monotonic() < until:
            time.sleep(0.01)
        t0 = time.perf_counter()
        svc.close()
        closing = time.perf_counter() - t0
        t.join(10)
    finally:
        _close(svc, ss, agents, rec)
    assert closing < 2.0, closing
    assert polling.cancelled == [1]
    (ans,) = got
    assert isinstance(ans, ServiceError) and ans.code == "unavailable"


def test_liveliness_tokens_over_the_bound_are_counted_not_tracked(prefix: str) -> None:
    svc, ss, agents, rec = _serve(prefix, None, 1, ServiceLimits(max_live_agents=2))
    tokens = []
    try:
        for i in range(5):
            tokens.append(agents.liveliness().declare_token(f"{prefix}/live/agents/t{i}"))
        end = time.monotonic() + 10
        st = status(agents, prefix=prefix)
        while len(st.live_agents) + st.live_ignored < 5 and time.monotonic() < end:
            time.sleep(0.05)
            st = status(agents, prefix=prefix)
        for t in tokens:
            t.undeclare()
    finally:
        _close(svc, ss, agents, rec)
    assert len(st.live_agents) == 2 and st.live_ignored == 3, st


def test_a_job_that_waits_past_max_queue_wait_is_refused_before_a_client_times_out(
    prefix: str, tmp_path: Path, polling: type[_Polling]
) -> None:
    """With one worker busy on a 4 s plan, another agent's fresh assign cannot start; after
    ``max_queue_wait`` (1 s) it expires: the agent gets ``limit_exceeded`` naming the bound at
    once (without the bound it would wait for the running plan), the expiry is a recorded
    ``PlanFinished(waited_ms=...)``, the job never runs, and the recording replays exactly.
    Preemption is off: with it, this assign of another map would run at once on an express lane
    (``tests/integration/test_preempt.py`` has a job expire while the express lane is taken)."""
    polling.SECONDS = 4.0
    svc, ss, agents, rec = _serve(prefix, tmp_path, 1, ServiceLimits(max_queue_wait=1.0, max_preempted=0))
    try:
        heavy = _assign_async(agents, prefix, "h", AssignTask("office", "lobby", "lab", planner="polling"))
        until = time.monotonic() + 5
        while status(agents, prefix=prefix).running_jobs == 0 and time.monotonic() < until:
            time.sleep(0.01)
        t0 = time.perf_counter()
        late = _answer(
            _assign_async(agents, prefix, "w", AssignTask("office2", "lobby", "lab", planner="polling"))
        )
        waited = time.perf_counter() - t0
        st = status(agents, prefix=prefix)
        first = _answer(heavy)
        # the agent assigns again once the worker is free, and is planned
        again = _answer(
            _assign_async(agents, prefix, "w", AssignTask("office2", "lobby", "lab", planner="polling"))
        )
    finally:
        _close(svc, ss, agents, rec)
    assert isinstance(late, PlannerError) and late.code == "limit_exceeded", late
    assert "max_queue_wait" in late.message and "> 1000" in late.message, late.message
    assert 1.0 < waited < 3.0, waited  # the bound plus at most one expiry tick, not the 4 s plan
    assert st.running_jobs == 1 and st.queued_jobs == 0
    assert isinstance(first, TaskAssigned) and isinstance(again, TaskAssigned)
    # the expired job never ran; the re-assign is the plan h's job cached (office2 is office)
    assert len(polling.started) == 1
    (recording,) = open_recordings([tmp_path])
    expired = [
        e.event for e in recording.entries() if isinstance(e.event, PlanFinished) and e.event.waited_ms
    ]
    assert len(expired) == 1 and expired[0].max_wait_ms == 1000 and expired[0].waited_ms > 1000
    report = check(recording)
    assert report.ok, "\n".join(report.lines())

"""Bounds the engine enforces and refusals it answers (issue 15).

- A planner option worth more work units than ``EngineConfig.max_budget`` (``rollouts``,
  ``samples``, ``enumerate_up_to=k`` as 2^k worlds, ...) and a task budget over it are refused
  ``limit_exceeded`` naming ``max_budget`` and both values; before, options were clamped to the
  task's budget and a budget over the maximum was an ``invalid_request`` (still so for
  recordings made before ``work_limits`` existed, so they replay byte for byte).
- A request the service refused at a scheduling bound is a :class:`Refused` event: the engine
  answers it with exactly the refusal's ``limit_exceeded`` and changes nothing else, so a
  recording holds the refusal and replays it.

Expected messages are written out by hand from the README's format
(``{bound} exceeded ({what}): {value} > {limit}``), not computed by the code under test.
"""

from __future__ import annotations

import pytest

from planner_svc.bus.scheduler import Scheduler, refusal
from planner_svc.errors import LimitExceeded
from planner_svc.fleet.driver import SyncDriver
from planner_svc.fleet.engine import Engine
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.messages import (
    EVENT_DECODER,
    REPLICA_DECODER,
    AssignTask,
    CancelTask,
    ErrorReply,
    Inbound,
    MapLoaded,
    NextAction,
    Notice,
    Refused,
    ReplicaEntry,
    Request,
    SendReply,
    SendUpdate,
    StartPlan,
    TaskAssigned,
    encode,
    error_reply,
)
from planner_svc.model import load_map
from planner_svc.record.format import canonical_config, config_from_json
from tests.paths import EXAMPLES

OFFICE = load_map(EXAMPLES / "office.json")
SMALL = EngineConfig(default_budget=100, max_budget=1000)


def _driver(config: EngineConfig = SMALL) -> SyncDriver:
    d = SyncDriver(config=config, auto_plan=False)  # (jobs are announced, never run here)
    d.load("office", OFFICE.spec)
    return d


def _assign(d: SyncDriver, planner: str | None = None, budget: int | None = None, agent: str = "r") -> object:
    return d.request(agent, AssignTask("office", "lobby", "lab", planner=planner, budget=budget))


def _refusal(answer: object) -> ErrorReply:
    assert isinstance(answer, ErrorReply), answer
    return answer


# --------------------------------------------------------------------------- work options


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        (
            "ucto:rollouts=1001",
            "max_budget exceeded (planner option rollouts=1001 of 'ucto'): 1001 > 1000",
        ),
        (
            "auto:rollouts=20000000",
            "max_budget exceeded (planner option rollouts=20000000 of 'auto'): 20000000 > 1000",
        ),
        (
            "optimistic:samples=20000000",
            "max_budget exceeded (planner option samples=20000000 of 'optimistic'): 20000000 > 1000",
        ),
        (  # the literal spelling: a float
            "optimistic:samples=2e7",
            "max_budget exceeded (planner option samples=20000000.0 of 'optimistic'): 20000000.0 > 1000",
        ),
        (
            "optimistic:plan_samples=5000",
            "max_budget exceeded (planner option plan_samples=5000 of 'optimistic'): 5000 > 1000",
        ),
        (
            "hop:enumerate_up_to=10",
            "max_budget exceeded (planner option enumerate_up_to=10 of 'hop': 2^10 worlds per decision):"
            " 1024 > 1000",
        ),
        (
            "oro:announce=1000000000",
            "max_budget exceeded (planner option announce=1000000000 of 'oro'): 1000000000 > 1000",
        ),
        (
            "auto:exact_budget=1001",
            "max_budget exceeded (planner option exact_budget=1001 of 'auto'): 1001 > 1000",
        ),
    ],
)
def test_an_option_over_max_budget_is_refused_naming_the_bound(spec: str, message: str) -> None:
    d = _driver()
    a = _refusal(_assign(d, spec))
    assert (a.code, a.message) == ("limit_exceeded", message)
    assert d.engine.tasks == {} and d.jobs == []  # refused before anything changed


@pytest.mark.parametrize(
    "spec", ["ucto:rollouts=1000", "hop:enumerate_up_to=9", "optimistic:samples=1000", "auto:rollouts=1"]
)
def test_an_option_at_max_budget_is_accepted(spec: str) -> None:
    d = _driver()
    assert _assign(d, spec) is None  # waits for its plan job
    assert len(d.jobs) == 1


def test_an_absurd_enumeration_is_refused_without_building_its_power() -> None:
    d = _driver()
    spec = "hop:enumerate_up_to=" + "9" * 5000
    a = _refusal(_assign(d, spec))
    assert a.code == "limit_exceeded" and a.message.endswith(": inf > 1000")


def test_a_budget_over_max_budget_is_limit_exceeded() -> None:
    d = _driver()
    a = _refusal(_assign(d, budget=1001))
    assert (a.code, a.message) == (
        "limit_exceeded",
        "max_budget exceeded (the task's budget in work units): 1001 > 1000",
    )
    assert _assign(d, budget=1000) is None


def test_recordings_without_work_limits_keep_their_rules() -> None:
    """A configuration recorded before ``work_limits`` existed (no such field) replays with the
    rules of then: options clamped (accepted), a budget over the maximum ``invalid_request``."""
    text = canonical_config(SMALL).decode()
    assert '"work_limits":true' in text
    old_text = text.replace(',"work_limits":true', "")
    old = config_from_json(old_text, None, "old")
    assert old.work_limits is False
    assert config_from_json(text, None, "new").work_limits is True
    d = _driver(old)
    assert _assign(d, "ucto:rollouts=20000000") is None
    a = _refusal(_assign(d, budget=1001, agent="s"))
    assert (a.code, a.message) == ("invalid_request", "budget 1001 exceeds this service's maximum 1000")


# --------------------------------------------------------------------------- scheduling refusals


def _admit_refusal(sched: Scheduler, agent: str, fresh: bool) -> LimitExceeded:
    with pytest.raises(LimitExceeded) as e:
        sched.admit(agent, fresh=fresh)
    return e.value


def test_a_scheduler_refusal_is_answered_exactly_as_the_service_answered_it() -> None:
    """The reply the engine makes of a :class:`Refused` event is the one the service sent by
    itself before refusals were events (``error_reply``), byte for byte."""
    sched = Scheduler(max_queued_jobs=1, max_jobs_per_agent=1)
    sched.push(1, "a", "office", "assign")
    per_agent = _admit_refusal(sched, "a", fresh=False)
    queued = _admit_refusal(sched, "b", fresh=True)
    e = Engine(SMALL)
    e.apply(MapLoaded(1_000, "office", OFFICE.spec))
    for exc, agent, req, rid in (
        (per_agent, "a", NextAction("lobby"), 7),
        (queued, "b", AssignTask("office", "lobby", "lab"), 8),
    ):
        ev = refusal(Inbound(10_000, agent, req, rid), exc)
        assert (ev.limit, ev.bound, ev.value) == (exc.limit, exc.bound, exc.value)
        (out,) = e.apply(ev)
        assert isinstance(out, SendReply) and out.rid == rid
        assert encode(out.answer) == encode(error_reply(exc, agent))
    assert queued.message == "max_queued_jobs exceeded (jobs waiting): 2 > 1"
    assert per_agent.message == "max_jobs_per_agent exceeded (planning jobs of agent 'a'): 2 > 1"


def test_a_refusal_changes_nothing_but_its_answer() -> None:
    """The same requests with refusals interleaved give every other output byte for byte, and
    the refusals' replies are exactly theirs."""
    base = _driver()
    with_refusals = _driver()
    script: list[tuple[str, Request]] = [
        ("r", AssignTask("office", "lobby", "lab")),
        ("s", AssignTask("office", "lobby", "lab", planner="ucto:rollouts=50")),
        ("r", CancelTask(release=True)),
    ]
    rid = 100
    for agent, req in script:
        base_out = base.apply_request(agent, req)
        rid += 1
        refused = Refused(with_refusals.now(), "x", NextAction("lobby"), "max_jobs_per_agent", 5, 4, "w", rid)
        (r_out,) = with_refusals.apply(refused)
        assert r_out == SendReply(
            rid, "x", ErrorReply("limit_exceeded", "max_jobs_per_agent exceeded (w): 5 > 4", "x")
        )
        got = with_refusals.apply_request(agent, req)
        assert [encode(o) for o in got if not isinstance(o, SendReply)] == [
            encode(o) for o in base_out if not isinstance(o, SendReply)
        ]
        assert [encode(o.answer) for o in got if isinstance(o, SendReply)] == [
            encode(o.answer) for o in base_out if isinstance(o, SendReply)
        ]
    assert sorted(base.engine.tasks) == sorted(with_refusals.engine.tasks) == ["s"]
    assert base.engine.jobs_started == with_refusals.engine.jobs_started
    assert "x" not in with_refusals.engine.tasks


def test_a_refused_publication_gets_a_notice_and_a_bad_refusal_is_internal() -> None:
    d = _driver()
    (n,) = d.apply(Refused(d.now(), "x", NextAction("lobby"), "max_queued_jobs", 3, 2))
    assert n == SendUpdate("x", Notice("limit_exceeded", "max_queued_jobs exceeded: 3 > 2", "x"))
    for limit, value, bound in (("max_budget", 3, 2), ("max_queued_jobs", 2, 2), ("max_queued_jobs", 1, 0)):
        (o,) = d.apply(Refused(d.now(), "x", NextAction("lobby"), limit, value, bound, "", 9))
        assert isinstance(o, SendReply) and isinstance(o.answer, ErrorReply)
        assert o.answer.code == "internal", o.answer
    assert d.engine.tasks == {}


def test_refused_events_round_trip_through_the_event_codec() -> None:
    ev = Refused(5, "a", AssignTask("office", "lobby", "lab"), "max_queued_jobs", 257, 256, "jobs waiting", 3)
    data = encode(ev)
    assert b'"type":"refused"' in data
    assert EVENT_DECODER.decode(data) == ev
    entry = ReplicaEntry(4, 1, "svc-a", ev)  # followers apply it from the replicated log
    assert REPLICA_DECODER.decode(encode(entry)) == entry


def test_a_refused_request_after_a_plan_keeps_the_task_waiting() -> None:
    """A next refused while the agent's plan job runs does not disturb the assign waiting for it."""
    d = _driver()
    assert _assign(d) is None
    (job,) = d.jobs
    d.apply(Refused(d.now(), "r", NextAction("lobby"), "max_jobs_per_agent", 2, 1, "", 50))
    outs = d.finish(job)
    answers = [o.answer for o in outs if isinstance(o, SendReply)]
    assert len(answers) == 1 and isinstance(answers[0], TaskAssigned)
    assert not any(isinstance(o, StartPlan) for o in outs)

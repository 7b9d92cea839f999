"""The service's job scheduler (planner_svc.bus.scheduler): bounds, fair order, cancellation.
Pure logic: no zenoh, no threads."""

from __future__ import annotations

import pytest

from planner_svc.bus.scheduler import IDLE_TAGS, Scheduler
from planner_svc.errors import InternalError, LimitExceeded


def drain_order(s: Scheduler, cost: float = 1.0) -> list[int]:
    """Run every queued job one at a time (each costing ``cost``), in the scheduler's order."""
    out = []
    while (t := s.pop()) is not None:
        out.append(t.job)
        s.finish(t.job, cost)
    return out


def test_fresh_assign_is_not_behind_another_agents_backlog() -> None:
    s = Scheduler(max_queued_jobs=100, max_jobs_per_agent=100)
    for j in range(1, 31):  # a flooder queues 30 jobs on map m
        s.push(j, "flood", "m", "assign")
    first = s.pop()
    assert first is not None and first.job == 1
    s.finish(1, 10.0)  # heavy
    s.push(100, "good", "m", "assign")  # a well-behaved agent's fresh assign
    nxt = s.pop()
    assert nxt is not None and nxt.job == 100


def test_round_robin_over_agents_and_maps() -> None:
    s = Scheduler(max_queued_jobs=100, max_jobs_per_agent=100)
    # agent a has 3 jobs, b has 3, on one map: served alternately (equal costs)
    for j in (1, 2, 3):
        s.push(j, "a", "m", "assign")
    for j in (11, 12, 13):
        s.push(j, "b", "m", "assign")
    assert drain_order(s) == [1, 11, 2, 12, 3, 13]
    # two maps: map x with two agents, map y with one; maps alternate first
    s.push(21, "a", "x", "next")
    s.push(22, "b", "x", "next")
    s.push(23, "c", "y", "next")
    order = drain_order(s)
    assert order.index(23) < order.index(22)  # y's agent does not wait for all of x


def test_another_maps_fresh_assign_goes_before_a_busy_maps_queue() -> None:
    """40 agents with one hard plan each on map "hard", one worker busy: a fresh assign on
    another map is next, although it came last and nothing has been charged yet."""
    s = Scheduler(max_queued_jobs=100, max_jobs_per_agent=100)
    for i in range(40):
        s.push(i, f"f{i:02d}", "hard", "assign")
    t = s.pop()
    assert t is not None and t.job == 0
    s.push(99, "good", "office", "assign")
    t2 = s.pop()
    assert t2 is not None and t2.job == 99


def test_urgent_before_background() -> None:
    s = Scheduler()
    s.push(1, "a", "m", "update")
    s.push(2, "b", "m", "refresh")
    s.push(3, "c", "m", "answer")
    s.push(4, "d", "m", "assign")
    assert drain_order(s) == [3, 4, 1, 2]


def test_heavy_agent_yields_to_light_ones() -> None:
    s = Scheduler(max_queued_jobs=100, max_jobs_per_agent=100)
    s.push(1, "heavy", "m", "assign")
    t = s.pop()
    assert t is not None
    s.push(2, "heavy", "m", "next")
    s.push(3, "light", "m", "next")
    s.finish(1, 50.0)  # heavy used 50 s; light has used nothing
    t2 = s.pop()
    assert t2 is not None and t2.job == 3


def test_idle_newcomer_does_not_get_the_pool_to_itself() -> None:
    """A key idle for long is raised to the virtual time: it alternates with the others
    instead of running all of its backlog first."""
    s = Scheduler(max_queued_jobs=100, max_jobs_per_agent=100)
    for j in range(1, 11):
        s.push(j, "old", "m", "assign")
    for _ in range(5):
        t = s.pop()
        assert t is not None and t.agent == "old"
        s.finish(t.job, 1.0)
    for j in (21, 22, 23):
        s.push(j, "new", "m", "assign")
    order = drain_order(s)
    # the newcomer starts at the virtual time (old's last start, 4 s): it is at most one job
    # ahead of old, so old runs again before the newcomer's third job, never after all three
    assert order[:4] == [21, 22, 6, 23]  # (ties at 5 s break on the name: "new" < "old")
    assert order.index(23) < order.index(10)


def test_queue_bounds_refuse_with_the_named_limit() -> None:
    s = Scheduler(max_queued_jobs=2, max_jobs_per_agent=2)
    s.push(1, "a", "m", "assign")
    s.push(2, "b", "m", "assign")
    with pytest.raises(LimitExceeded) as e:
        s.admit("c", fresh=True)
    assert e.value.limit == "max_queued_jobs" and e.value.bound == 2 and e.value.value == 3
    assert e.value.code == "limit_exceeded"
    s.admit("c", fresh=False)  # a non-fresh request of an agent with no jobs passes
    s.push(3, "a", "m", "next")
    with pytest.raises(LimitExceeded) as e2:
        s.admit("a", fresh=False)
    assert e2.value.limit == "max_jobs_per_agent" and e2.value.bound == 2
    assert s.refused == 2


def test_running_jobs_count_against_the_agent_until_they_return() -> None:
    s = Scheduler(max_queued_jobs=10, max_jobs_per_agent=2)
    s.push(1, "a", "m", "assign")
    s.push(2, "a", "m", "assign")
    assert s.pop() is not None and s.pop() is not None
    removed, running = s.reap(lambda j: False)  # both superseded: asked to stop
    assert removed == [] and running == [1, 2]
    with pytest.raises(LimitExceeded):
        s.admit("a", fresh=True)  # the cancelled ones still run
    s.finish(1, 0.1)
    s.admit("a", fresh=True)
    assert s.jobs_of("a") == 1


def test_reap_removes_superseded_queued_jobs() -> None:
    s = Scheduler(max_queued_jobs=100, max_jobs_per_agent=100)
    for j in range(1, 31):  # one agent re-assigning 30 times: only the latest is wanted
        s.push(j, "r", "m", "assign")
    removed, running = s.reap(lambda j: j == 30)
    assert removed == list(range(1, 30)) and running == []
    assert s.queued == 1 and s.jobs_of("r") == 1
    assert drain_order(s) == [30]
    assert s.jobs_of("r") == 0 and s.queued == 0


def test_drain_and_errors() -> None:
    s = Scheduler()
    s.push(1, "a", "m", "assign")
    s.push(2, "b", "n", "update")
    assert s.drain() == [1, 2]
    assert s.pop() is None
    with pytest.raises(InternalError):
        s.finish(7, 1.0)
    s.push(3, "a", "m", "assign")
    with pytest.raises(InternalError):
        s.push(3, "a", "m", "assign")
    with pytest.raises(InternalError):
        Scheduler(0, 1)


def test_tags_stay_bounded_with_many_agents() -> None:
    s = Scheduler(max_queued_jobs=10, max_jobs_per_agent=1)
    for i in range(IDLE_TAGS * 3):
        s.push(i, f"agent-{i:06d}", "m", "assign")
        t = s.pop()
        assert t is not None
        s.finish(t.job, 1.0 + (i % 7))
    assert s.tags() <= IDLE_TAGS + 2
    assert s.queued == 0 and s.running == []

"""Plan memory by bytes (issue 15): the plan cache keeps at most ``plan_cache_bytes`` of plans
that no task uses, and a flood of distinct plans, all cancelled, leaves the engine's held bytes
under the bound."""

from __future__ import annotations

from planner_svc.fleet.driver import SyncDriver
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.fleet.plancache import ENTRY_BYTES, MEMO_ENTRY_BYTES, PLAN_STATE_BYTES, PlanCache
from planner_svc.fleet.records import MEMO_LIMIT
from planner_svc.messages import AssignTask, CancelTask, PlanDone, StartPlan, TaskAssigned, TaskCancelled
from planner_svc.model import load_map
from tests.paths import EXAMPLES

OFFICE = load_map(EXAMPLES / "office.json")


def driver(**config: int) -> SyncDriver:
    d = SyncDriver(config=EngineConfig(**config))  # type: ignore[arg-type]
    d.load("office", OFFICE.spec)
    return d


def plan_bytes(states_expanded: int) -> int:
    """The documented size of a cached plan (module doc of plancache)."""
    return ENTRY_BYTES + PLAN_STATE_BYTES * states_expanded + MEMO_LIMIT * MEMO_ENTRY_BYTES


def test_a_flood_of_distinct_plans_all_cancelled_returns_under_the_bound() -> None:
    probe = driver()
    a = probe.request("p", AssignTask("office", "lobby", "lab"))
    assert isinstance(a, TaskAssigned)
    one = plan_bytes(a.summary.states_expanded)  # every seed gives the same plan size here
    bound = 5 * one + one // 2  # room for five unused plans
    d = driver(plan_cache_bytes=bound)
    for i in range(30):  # thirty seeds: thirty distinct cache keys, each followed by a task
        r = d.request(f"f{i}", AssignTask("office", "lobby", "lab", seed=i))
        assert isinstance(r, TaskAssigned) and r.summary.states_expanded == a.summary.states_expanded
    # plans in use are kept whatever the bound (evicting them would free nothing)
    assert len(d.engine.cache) == 30 and d.engine.cache.held == 30 * one > bound
    for i in range(30):
        assert isinstance(d.request(f"f{i}", CancelTask()), TaskCancelled)
    assert d.engine.cache.held <= bound and d.engine.cache.bytes == d.engine.cache.held == 5 * one
    assert all(t.plan is not None and t.plan.held is None for t in d.engine.tasks.values())
    # the five kept are the most recently used: seed 29 is a hit, seed 0 a new job
    outs = d.apply_request("g", AssignTask("office", "lobby", "lab", seed=29))
    assert [o.cached for o in outs if isinstance(o, PlanDone)] == [True]
    outs = d.apply_request("h", AssignTask("office", "lobby", "lab", seed=0))
    assert any(isinstance(o, StartPlan) for o in outs)


def test_without_a_byte_bound_the_count_bound_alone_applies() -> None:
    d = driver(plan_cache_bytes=0, plan_cache=8)
    for i in range(12):
        d.request(f"f{i}", AssignTask("office", "lobby", "lab", seed=i))
        d.request(f"f{i}", CancelTask())
    assert len(d.engine.cache) == 8


def test_an_entry_evicted_by_count_while_in_use_is_still_held_until_released() -> None:
    c = PlanCache(1, 0)
    from planner_svc.errors import InvalidRequest

    r1, r2 = InvalidRequest("x"), InvalidRequest("y")
    c.put(("k1",), r1)
    c.use(("k1",), r1)
    c.put(("k2",), r2)  # evicts k1 by count; its task still holds it
    assert len(c) == 1 and c.held == 2 * ENTRY_BYTES and c.bytes == ENTRY_BYTES
    c.unuse(("k1",))
    assert c.held == ENTRY_BYTES

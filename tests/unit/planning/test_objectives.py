"""Exact planners for worst-case cost and for arriving within a cost limit (objectives.py)."""

from __future__ import annotations

import math

import pytest

from planner_svc.model import Config, Knowledge, loads_map
from planner_svc.planning.base import BudgetExceeded, Plan, Task
from planner_svc.planning.objectives import ObjectivePlan, WithinPolicy
from planner_svc.planning.registry import get_planner
from tests.randmaps import Case, random_case
from tests.reference import Net, evaluate_policy, worlds


def fig2(d1: float, d2: float, d3: float, d4: float, p: float) -> Task:
    """The paper's Figure 2: A->B edge d1, A->C edge d2, C-D switch (p, d4), D->B edge d3."""
    doc = (
        '{"vertices": [{"id": "A"}, {"id": "B"}, {"id": "C"}, {"id": "D"}],'
        f' "edges": [{{"from": "A", "to": "B", "weight": {d1}}}, {{"from": "A", "to": "C", "weight": {d2}}},'
        f' {{"from": "D", "to": "B", "weight": {d3}}}],'
        f' "switches": [{{"id": "s", "from": "C", "to": "D", "p_open": {p}, "weight": {d4}}}]}}'
    )
    g = loads_map(doc.encode(), "json")
    return Task(g, g.index["A"], g.index["B"])


def _plan(task: Task, **options: object) -> ObjectivePlan:
    out = get_planner("exact", **options).plan(task)  # type: ignore[arg-type]
    assert isinstance(out, ObjectivePlan)
    return out


def test_figure2_worst_case_commits_while_the_expected_optimum_explores() -> None:
    task = fig2(10, 1, 1, 1, 0.9)
    a = get_planner("exact", objective="A").plan(task)
    assert isinstance(a, Plan)
    assert math.isclose(a.expected_cost, min(10, 1 + 0.9 * 2 + 0.1 * 11))  # explores: 3.0
    w = _plan(task, objective="worst")
    assert w.value == 10.0 and w.objective == "worst" and w.optimal
    assert w.expected_cost == 10.0  # its objective-A value: it commits
    start = task.graph.index["A"]
    d = w.policy.decide(Config(start, 0, 0))
    assert d.kind == "goal" and d.cost == 10.0


@pytest.mark.parametrize(("limit", "p_within"), [(2.0, 0.0), (5.0, 0.5), (10.0, 1.0), (12.0, 1.0)])
def test_figure2_within(limit: float, p_within: float) -> None:
    task = fig2(10, 1, 1, 1, 0.5)
    plan = _plan(task, objective="within", limit=limit)
    assert plan.value == p_within and plan.limit == limit


def _costs(case: Case, policy: object, *, spent_aware: bool = False) -> list[tuple[int, float, float, bool]]:
    """``(world, probability, cost, reached)`` by simulating ``policy`` in every world."""
    net = Net(case.graph)
    g = case.graph
    out = []
    for w, q in worlds(g):
        kn = Knowledge().observe(g, case.start, w)
        pos, cost = case.start, 0.0
        for _ in range(g.n_switches + 2):
            cfg = Config(pos, kn.known, kn.on)
            d = policy.decide(cfg, cost) if spent_aware else policy.decide(cfg)  # type: ignore[attr-defined]
            for a, b in zip(d.path, d.path[1:], strict=False):
                arc = net.cheapest_arc(a, b, kn.on)
                assert arc is not None
                cost += arc.weight
            pos = d.path[-1]
            if d.kind != "explore":
                break
            kn = kn.observe(g, pos, w)
        else:
            raise AssertionError("policy loops")
        out.append((w, q, cost, d.kind in ("goal", "arrived")))
    return out


def _worst(runs: list[tuple[int, float, float, bool]], case: Case, solvable_only: bool) -> float:
    net = Net(case.graph)
    vals = [c for w, _, c, _ in runs if not solvable_only or net.dist_to(case.goal, w)[case.start] < math.inf]
    return max(vals) if vals else max(c for _, _, c, _ in runs)


CASES = [s for s in range(120) if random_case(s).graph.n_switches >= 2][:40]


@pytest.mark.parametrize("seed", CASES)
@pytest.mark.parametrize("objective", ["worst", "worst-solvable"])
def test_minimax_is_exact_and_no_other_policy_does_better(seed: int, objective: str) -> None:
    case = random_case(seed)
    task = Task(case.graph, case.start, case.goal)
    plan = _plan(task, objective=objective)
    solvable_only = objective == "worst-solvable"
    # the reported objective-A figures of every decision are exact (reference, world enumeration)
    ev = evaluate_policy(plan, check_decision_values=True)
    assert math.isclose(ev.expected_cost, plan.expected_cost, rel_tol=1e-9, abs_tol=1e-12), case.dump()
    mine = _worst(_costs(case, plan.policy), case, solvable_only)
    assert math.isclose(mine, plan.value, rel_tol=1e-9, abs_tol=1e-12), case.dump()
    for other in ("exact", "optimistic", "ucto"):
        p = get_planner(other).plan(task)
        assert isinstance(p, Plan)
        theirs = _worst(_costs(case, p.policy), case, solvable_only)
        assert plan.value <= theirs + 1e-9 * max(1.0, theirs), f"{other} beats minimax: {case.dump()}"


@pytest.mark.parametrize("seed", CASES)
def test_within_is_exact_and_no_other_policy_does_better(seed: int) -> None:
    case = random_case(seed)
    task = Task(case.graph, case.start, case.goal)
    a = get_planner("exact", objective="A").plan(task)
    assert isinstance(a, Plan)
    others = {name: get_planner(name).plan(task) for name in ("exact", "optimistic")}
    others["worst"] = _plan(task, objective="worst")
    runs_a = _costs(case, a.policy)
    reached = sorted({c for _, _, c, r in runs_a if r})
    for limit in [*reached[:3], a.expected_cost, 1.5 * a.expected_cost]:
        plan = _plan(task, objective="within", limit=limit)
        assert isinstance(plan.policy, WithinPolicy)
        runs = _costs(case, plan.policy, spent_aware=True)
        slack = 1e-9 * max(1.0, limit)
        p = math.fsum(q for _, q, c, r in runs if r and c <= limit + slack)
        assert math.isclose(p, plan.value, rel_tol=1e-9, abs_tol=1e-12), f"limit {limit}: {case.dump()}"
        # objective-A figures of the plan are those of its policy
        ea = math.fsum(q * c for _, q, c, _ in runs)
        assert math.isclose(ea, plan.expected_cost, rel_tol=1e-9, abs_tol=1e-9), case.dump()
        for name, o in others.items():
            assert isinstance(o, Plan)
            po = math.fsum(q for _, q, c, r in _costs(case, o.policy) if r and c <= limit + slack)
            assert plan.value >= po - 1e-12, f"{name} beats within {limit}: {case.dump()}"


def test_budget_is_honoured() -> None:
    task = fig2(10, 1, 1, 1, 0.5)
    for opts in ({"objective": "worst"}, {"objective": "within", "limit": 5.0}):
        out = get_planner("exact", **opts).plan(task, budget=1)  # type: ignore[arg-type]
        assert isinstance(out, BudgetExceeded) and out.states_expanded == 1


def test_the_harness_runs_history_dependent_policies() -> None:
    """The evaluation harness passes the cost spent to a ``within`` policy."""
    from planner_svc.evaluate import DecisionCache, Instance, run_episode

    task = fig2(10, 1, 1, 1, 0.5)
    inst = Instance("fig2", task.graph, task.start, task.goal)
    plan = _plan(task, objective="within", limit=5.0)
    cache = DecisionCache(plan.policy)
    costs = {w: run_episode(inst, w, cache).cost for w in (0, 1)}
    assert costs == {1: 3.0, 0: 12.0}  # explores: on -> C-D-B (3), off -> back and A-B (12)
    assert all(isinstance(k, tuple) and isinstance(k[1], float) for k in cache.decisions)

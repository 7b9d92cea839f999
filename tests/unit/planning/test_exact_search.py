"""The exact planner's search machinery: budgets, the compiled and Python solvers, the full-DP
baseline, irrelevant switches, one-way traps and the paper's generic transitions.

Expected values come from other implementations: the full memoised DP of Algorithm A1
(:mod:`planner_svc.planning.exact_dp`, no bounds or pruning) and the brute-force reference in
``tests/reference.py``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from planner_svc.model import Config, Knowledge, UGraph, loads_map
from planner_svc.model.generate import delaunay_map, grid_task, grid_with_doors
from planner_svc.planning.base import BudgetExceeded, Plan, Task, start_outcomes
from planner_svc.planning.exact import ExactPlanner, PySolver, relevant_switches, trap_free
from planner_svc.planning.exact_dp import DPPlanner
from planner_svc.planning.keygraph import KeyGraph
from tests.paths import CTP_DIR
from tests.randmaps import random_case
from tests.reference import brute_force_value

CTP = CTP_DIR
needs_ctp = pytest.mark.skipif(not CTP.is_dir(), reason=f"public CTP instances not found at {CTP}")


def _plan(task: Task, budget: int | None = None) -> Plan:
    out = ExactPlanner("A").plan(task, budget)
    assert isinstance(out, Plan)
    return out


@needs_ctp
def test_tiny_budget_gives_the_same_typed_outcome_every_time() -> None:
    """test00_11 needs about three million expansions; a budget of 500 must stop, reproducibly."""
    from planner_svc.model import load_map

    g = load_map(CTP / "test00_11.graph")
    task = Task(g, 0, g.n_vertices - 1)
    outs = [ExactPlanner("A").plan(task, budget=500) for _ in range(3)]
    assert all(isinstance(o, BudgetExceeded) for o in outs)
    assert {o.states_expanded for o in outs} == {500}
    assert all(o.budget == 500 and o.planner == "exact" for o in outs if isinstance(o, BudgetExceeded))


@needs_ctp
def test_budget_exceeded_in_the_cli_is_a_typed_answer_not_a_crash() -> None:
    env = {**os.environ, "PYTHONHASHSEED": "7"}
    cmd = [
        sys.executable,
        "-m",
        "planner_svc.cli",
        "plan",
        str(CTP / "test00_11.graph"),
        "--budget",
        "200",
        "--json",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 3, res.stderr
    report = json.loads(res.stdout)
    assert report["status"] == "budget_exceeded"
    assert report["optimal"] is False and report["expected_cost"] is None
    assert report["states_expanded"] == 200


def test_a_budget_large_enough_changes_nothing() -> None:
    case = random_case(11)
    task = Task(case.graph, case.start, case.goal)
    full = _plan(task)
    assert _plan(task, budget=full.states_expanded).expected_cost == full.expected_cost


@pytest.mark.parametrize("seed", range(150))
def test_search_equals_full_dp_and_python_solver(seed: int) -> None:
    """Branch and bound (compiled), the same search in Python, and the full DP agree to 1e-9."""
    case = random_case(seed)
    task = Task(case.graph, case.start, case.goal)
    jit = _plan(task)
    dp = DPPlanner().plan(task)
    assert isinstance(dp, Plan)
    assert jit.expected_cost == pytest.approx(dp.expected_cost, abs=1e-9), case.dump()
    assert jit.p_success == pytest.approx(dp.p_success, abs=1e-9), case.dump()
    safe = trap_free(case.graph)
    used = relevant_switches(case.graph, case.start, case.goal) if safe else None
    kg = KeyGraph(case.graph, case.start, case.goal, switches=used)
    py = PySolver(kg, None, safe)
    ev = 0.0
    for q, k in start_outcomes(case.graph, case.start, Knowledge()):
        v, exact, _, _ = py.solve(kg.start, kg.to_local(k.known), kg.to_local(k.on), float("inf"))
        assert exact
        ev += q * v
    assert ev == pytest.approx(jit.expected_cost, abs=1e-9), case.dump()
    assert py.expanded == jit.states_expanded, "the two solvers run the same search"


@needs_ctp
@pytest.mark.parametrize("name", ["test00_8.graph", "test03_8.graph"])
def test_public_8_vertex_instances_equal_the_full_dp(name: str) -> None:
    from planner_svc.model import load_map

    g = load_map(CTP / name)
    task = Task(g, 0, g.n_vertices - 1)
    dp = DPPlanner().plan(task)
    assert isinstance(dp, Plan)
    exact = _plan(task)
    assert exact.expected_cost == pytest.approx(dp.expected_cost, abs=1e-9)
    assert exact.states_expanded * 5 < dp.states_expanded, "the bounds must prune most of the DP"


DEAD_END = {
    "vertices": [{"id": v} for v in ("S", "A", "G", "X", "Y")],
    "edges": [
        {"from": "S", "to": "A", "weight": 4},
        {"from": "A", "to": "G", "weight": 4},
        {"from": "A", "to": "X", "weight": 1},
    ],
    "switches": [
        {"id": "S-G", "from": "S", "to": "G", "p_open": 0.5, "weight": 2},
        {"id": "X-Y", "from": "X", "to": "Y", "p_open": 0.5, "weight": 1},
        {"id": "Y-A", "from": "Y", "to": "A", "p_open": 0.5, "weight": 1},
    ],
}


def test_switches_in_a_dead_end_block_are_dropped_and_change_nothing() -> None:
    """X-Y and Y-A form a loop hanging off A: on no simple S-G path, so irrelevant.

    Optimum by hand: at S observe S-G; open (p=.5): go G, cost 2; closed: S, A, G, cost 8.
    Value 0.5 * 2 + 0.5 * 8 = 5 (the loop is never worth visiting).
    """
    g = loads_map(json.dumps(DEAD_END))
    task = Task.by_ids(g, "S", "G")
    assert relevant_switches(g, task.start, task.goal) == [g.switch_index("S-G")]
    plan = _plan(task)
    assert plan.expected_cost == pytest.approx(5.0)
    assert brute_force_value(g, task.start, task.goal) == pytest.approx((5.0, 1.0))


def test_trap_free_detection() -> None:
    base = {"vertices": [{"id": "a"}, {"id": "b"}], "edges": [{"from": "a", "to": "b", "weight": 1}]}
    assert trap_free(loads_map(json.dumps(base)))
    one_way = {**base, "edges": [{"from": "a", "to": "b", "weight": 1, "directed": True}]}
    assert not trap_free(loads_map(json.dumps(one_way)))
    with_return = {
        **base,
        "edges": [
            {"from": "a", "to": "b", "weight": 1, "directed": True},
            {"from": "b", "to": "a", "weight": 5, "directed": True},
        ],
    }
    assert trap_free(loads_map(json.dumps(with_return)))
    sw = {**base, "edges": [], "switches": [{"id": "s", "from": "a", "to": "b", "directed": True}]}
    assert not trap_free(loads_map(json.dumps(sw)))


@pytest.mark.parametrize("seed", range(120))
def test_decision_paths_never_pass_a_vertex_with_unknown_switches(seed: int) -> None:
    """The paper's generic transitions: an agent passing such a vertex would learn its switches,
    so exploring walks stop at the first one."""
    case = random_case(seed)
    g = case.graph
    plan = _plan(Task(g, case.start, case.goal))
    seen: set[Config] = set()
    stack = [Config(case.start, k.known, k.on) for _, k in start_outcomes(g, case.start, Knowledge())]
    while stack:
        c = stack.pop()
        if c in seen:
            continue
        seen.add(c)
        d = plan.policy.decide(c)
        if d.kind == "explore":  # (a walk to the goal from a good terminal may pass: nothing helps)
            for v in d.path[1:-1]:
                assert not g.incident[v] & ~c.known, case.dump()
            k = Knowledge(c.known, c.on)
            mask = g.incident[d.target] & ~k.known
            for world_on in (0, mask):  # both extremes of what may be seen there
                k2 = Knowledge(k.known | mask, k.on | (world_on & mask))
                for i in range(g.n_switches):  # keep only outcomes of positive probability
                    p = g.switches[i].p_open
                    if mask >> i & 1 and ((p == 0.0 and k2.on >> i & 1) or (p == 1.0 and not k2.on >> i & 1)):
                        break
                else:
                    stack.append(Config(d.target, k2.known, k2.on))


def test_building_generator_plans_equal_the_full_dp() -> None:
    """A 900-vertex building with 6 doors: search and full DP agree (benchmark maps are sound)."""
    small = UGraph(grid_with_doors(30, 30, 6, seed=2))
    s, t = grid_task(30, 30)
    a = _plan(Task.by_ids(small, s, t))
    dp = DPPlanner().plan(Task.by_ids(small, s, t))
    assert isinstance(dp, Plan)
    assert a.expected_cost == pytest.approx(dp.expected_cost, abs=1e-9)


def test_delaunay_generator_is_seeded_and_plans() -> None:
    spec1, s1, t1 = delaunay_map(60, seed=4, switches=8)
    spec2, s2, t2 = delaunay_map(60, seed=4, switches=8)
    assert spec1 == spec2 and (s1, t1) == (s2, t2)
    g = UGraph(spec1)
    plan = _plan(Task.by_ids(g, s1, t1))
    dp = DPPlanner().plan(Task.by_ids(g, s1, t1))
    assert isinstance(dp, Plan)
    assert plan.expected_cost == pytest.approx(dp.expected_cost, abs=1e-9)

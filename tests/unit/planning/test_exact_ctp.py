"""The exact planner on the public CTP instances against published exact values.

``exact_5_to_7.csv`` (in ``<repo>/../shared/benchmarks/ctp/``) holds A_opt (objective A) and
P(bad) for the 30 instances with 5-7 vertices, from two independent exact solvers that agree to
0.01 (see ``shared/notes/ctp-benchmarks.md``); test00_8 has A_opt = 115.17.  The instances are
undirected, so every one is trap-free: the brute force and the world-by-world evaluation of the
planner's policy (on the 5- and 6-vertex ones, to keep the run short) must agree with the
planner to 1e-9 as well.
"""

from __future__ import annotations

import csv

import pytest

from planner_svc.model import load_map
from planner_svc.planning.base import Plan, Task
from planner_svc.planning.exact import ExactPlanner
from tests.paths import CTP_DIR
from tests.reference import brute_force_value, evaluate_policy, p_goal_reachable

CTP = CTP_DIR
TABLE = CTP / "exact_5_to_7.csv"
needs_ctp = pytest.mark.skipif(not TABLE.is_file(), reason=f"CTP benchmarks not found at {CTP}")


def _rows() -> list[dict[str, str]]:
    if not TABLE.is_file():
        return []
    with TABLE.open(newline="") as f:
        return list(csv.DictReader(f))


ROWS = {row["file"]: row for row in _rows()}
SMALL = sorted(name for name, row in ROWS.items() if row["vertices"] in ("5", "6"))  # <= 2^11 worlds


def _plan(name: str) -> Plan:
    g = load_map(CTP / name)
    out = ExactPlanner().plan(Task.by_ids(g, "1", str(g.n_vertices)))
    assert isinstance(out, Plan), out
    return out


@needs_ctp
def test_table_is_complete() -> None:
    """30 instances, ten each with 5, 6 and 7 vertices; the notes' sums of A_opt per size."""
    sizes = [int(r["vertices"]) for r in ROWS.values()]
    assert sorted(sizes) == [5] * 10 + [6] * 10 + [7] * 10
    for n, total in ((5, 386.0), (6, 472.4), (7, 604.5)):
        assert sum(float(r["A_opt"]) for r in ROWS.values() if int(r["vertices"]) == n) == pytest.approx(
            total, abs=0.06
        )


@needs_ctp
@pytest.mark.parametrize("name", sorted(ROWS) or ["(no table)"])
def test_reproduces_published_value(name: str) -> None:
    row = ROWS[name]
    plan = _plan(name)
    g = plan.task.graph
    assert g.n_vertices == int(row["vertices"]) and len(g.spec.edges) + g.n_switches == int(row["edges"])
    assert plan.expected_cost == pytest.approx(float(row["A_opt"]), abs=0.01)
    assert 1.0 - plan.p_success == pytest.approx(float(row["p_bad"]), abs=0.01)
    assert plan.p_success == pytest.approx(p_goal_reachable(g, plan.task.start, plan.task.goal), abs=1e-9)
    value, p = brute_force_value(g, plan.task.start, plan.task.goal)
    assert plan.expected_cost == pytest.approx(value, rel=1e-9)
    assert plan.p_success == pytest.approx(p, abs=1e-9)


@needs_ctp
@pytest.mark.parametrize("name", SMALL or ["(no table)"])
def test_policy_evaluates_to_its_claim(name: str) -> None:
    plan = _plan(name)
    ev = evaluate_policy(plan, check_decision_values=True)
    assert ev.expected_cost == pytest.approx(plan.expected_cost, rel=1e-9)
    assert ev.p_success == pytest.approx(plan.p_success, abs=1e-9)
    assert len(ev.worlds) == 2**plan.task.graph.n_switches  # no zero-probability edges here


@needs_ctp
def test_test00_8() -> None:
    plan = _plan("test00_8.graph")
    assert plan.expected_cost == pytest.approx(115.17, abs=0.01)

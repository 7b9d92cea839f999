"""Planners on the public 5-vertex CTP instances, against the exact values of two other solvers.

``exact_5_to_7.csv`` (shared benchmarks) holds objective-A optima and the optimistic policy's
value from two independent exact solvers.  Every policy here is evaluated exactly by world
enumeration (:func:`tests.reference.evaluate_policy`, 256 worlds per instance).
"""

from __future__ import annotations

import csv

import pytest

from planner_svc.model import load_map
from planner_svc.planning.base import Plan, Task
from planner_svc.planning.registry import planner_from_spec
from tests.paths import CTP_DIR as CTP
from tests.reference import evaluate_policy

pytestmark = pytest.mark.skipif(
    not (CTP / "exact_5_to_7.csv").exists(), reason="shared CTP benchmarks absent"
)


def _rows() -> dict[str, dict[str, str]]:
    if not (CTP / "exact_5_to_7.csv").exists():
        return {}
    with (CTP / "exact_5_to_7.csv").open() as f:
        return {r["file"]: r for r in csv.DictReader(f) if r["vertices"] == "5"}


ROWS = _rows()


def _value(spec: str, name: str) -> float:
    g = load_map(CTP / name)
    plan = planner_from_spec(spec, seed=1).plan(Task(g, 0, g.n_vertices - 1))
    assert isinstance(plan, Plan)
    return evaluate_policy(plan).expected_cost


@pytest.mark.parametrize("name", sorted(ROWS))
def test_optimistic_policy_matches_the_published_value(name: str) -> None:
    assert abs(_value("optimistic", name) - float(ROWS[name]["A_optimistic"])) < 0.01


def test_sums_over_the_5_vertex_set() -> None:
    """Sum of A: optimum 386.0 (CSV); ORO with exact expectations improves on the optimistic
    policy (a theorem); UCTO with 2000 rollouts is within 0.5% of the optimum."""
    opt = sum(float(r["A_opt"]) for r in ROWS.values())
    omt = sum(float(r["A_optimistic"]) for r in ROWS.values())
    assert abs(opt - 386.0) < 0.06
    values = {
        s: sum(_value(s, n) for n in ROWS) for s in ("oro:enumerate_up_to=12", "ucto:rollouts=2000", "hop")
    }
    for s, v in values.items():
        assert v >= opt - 0.05, s  # the CSV rounds each value to 0.01
    assert values["oro:enumerate_up_to=12"] <= omt + 0.05
    assert values["ucto:rollouts=2000"] <= 1.005 * opt

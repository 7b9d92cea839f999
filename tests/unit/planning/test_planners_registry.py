"""The registry: names, options, specs, and automatic selection."""

from __future__ import annotations

import pytest

from planner_svc.errors import InvalidRequest
from planner_svc.model import load_map
from planner_svc.planning.auto import AutoPlanner
from planner_svc.planning.base import Plan, Task
from planner_svc.planning.exact import ExactPlanner
from planner_svc.planning.registry import PLANNERS, get_planner, parse_spec, planner_from_spec
from planner_svc.planning.uct import UCTPlanner
from tests.randmaps import random_case


def test_exact_is_still_the_default_name() -> None:
    assert isinstance(get_planner("exact"), ExactPlanner)
    assert {"exact", "optimistic", "hop", "oro", "ucto", "auto"} <= set(PLANNERS)


def test_spec_parsing_and_options() -> None:
    assert parse_spec("ucto:rollouts=500,c-explore=0.5,condition=solvable") == (
        "ucto",
        {"rollouts": 500, "c_explore": 0.5, "condition": "solvable"},
    )
    p = planner_from_spec("ucto:rollouts=500,condition=solvable", seed=4)
    assert isinstance(p, UCTPlanner) and (p.rollouts, p.condition, p.seed) == (500, "solvable", 4)
    assert parse_spec("exact:objective=within,limit=12")[1] == {"objective": "within", "limit": 12}


@pytest.mark.parametrize(
    ("name", "options"),
    [
        ("nope", {}),
        ("ucto", {"rolls": 5}),
        ("ucto", {"rollouts": 0}),
        ("ucto", {"rollouts": 2.5}),
        ("ucto", {"condition": "maybe"}),
        ("ucto", {"c_explore": -1}),
        ("hop", {"samples": True}),
        ("oro", {"enumerate_up_to": 99}),
        ("optimistic", {"samples": -3}),
        ("exact", {"objective": "fastest"}),
        ("exact", {"objective": "within"}),
        ("exact", {"limit": 3}),
        ("auto", {"fallback": "exact"}),
        ("auto", {"exact_budget": 0}),
    ],
)
def test_bad_names_and_options_are_invalid_requests(name: str, options: dict[str, object]) -> None:
    with pytest.raises(InvalidRequest):
        get_planner(name, **options)


def test_bad_spec_syntax() -> None:
    with pytest.raises(InvalidRequest):
        parse_spec("ucto:rollouts")


def test_auto_is_exact_when_the_budget_allows_and_says_so_otherwise() -> None:
    case = random_case(3)
    task = Task(case.graph, case.start, case.goal)
    exact = ExactPlanner().plan(task)
    assert isinstance(exact, Plan)
    out = AutoPlanner().plan(task)
    assert isinstance(out, Plan) and out.planner == "exact" and out.optimal
    assert out.expected_cost == exact.expected_cost


def test_auto_falls_back_to_ucto_beyond_its_budget() -> None:
    from tests.unit.planning.test_planners_determinism import _map_path

    g = load_map(_map_path())
    task = Task(g, 0, g.n_vertices - 1)
    out = get_planner("auto", exact_budget=5, rollouts=200).plan(task)
    assert isinstance(out, Plan)
    assert out.planner == "ucto" and not out.optimal and out.states_expanded >= 5 + 200
    assert out.objective == "safe"
    full = AutoPlanner(exact_budget=10**7).plan(task)
    assert isinstance(full, Plan) and full.planner == "exact" and full.optimal
    # the fallback's estimate is an estimate, but not below the optimum by more than noise
    assert out.expected_cost > 0.8 * full.expected_cost

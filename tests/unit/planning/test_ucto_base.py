"""Contract: UCTO is never worse than the optimistic policy it rolls out (issue 19 item 3).

Both policies are evaluated exactly, world by world (:func:`tests.reference.evaluate_policy`),
on the same small random maps (``tests.randmaps``), so the comparison is paired and free of
sampling noise in the evaluation; what is random is only UCTO's own sample of worlds per
decision.  At a handful of rollouts per decision the tree's choice is mostly noise; the guard
(``guard``, on by default) must then keep the base policy's action unless a paired test on the
search's worlds shows another is better.  Without it (``guard=0``, the code before the fix)
map 0 gets worse than the optimistic policy at 4 rollouts (the last test pins that this test
can fail; measured: 1 of these 100 maps at 4 rollouts, none at 16).
"""

from __future__ import annotations

import functools

import pytest

from planner_svc.errors import InvalidRequest
from planner_svc.model.mapfile import load_map
from planner_svc.planning.base import Plan, Task
from planner_svc.planning.registry import get_planner
from tests.paths import EXAMPLES
from tests.randmaps import random_case
from tests.reference import evaluate_policy

SEEDS = range(100)
TOL = 1e-9


@functools.cache
def _base(seed: int) -> float:
    return _value("optimistic", seed, samples=16, plan_samples=16)


def _value(name: str, seed: int, **options: object) -> float:
    case = random_case(seed)
    plan = get_planner(name, seed=0, objective="A", **options).plan(Task(case.graph, case.start, case.goal))
    assert isinstance(plan, Plan)
    return evaluate_policy(plan).expected_cost


def _worse_maps(rollouts: int, seeds: range = SEEDS, **options: object) -> list[tuple[int, float, float]]:
    out = []
    for seed in seeds:
        base = _base(seed)
        ucto = _value("ucto", seed, rollouts=rollouts, **options)
        if ucto > base + TOL * max(1.0, base):
            out.append((seed, ucto, base))
    return out


@pytest.mark.parametrize("rollouts", [4, 16])
def test_ucto_is_never_worse_than_its_base_policy(rollouts: int) -> None:
    worse = _worse_maps(rollouts)
    assert not worse, f"(seed, ucto, optimistic) where UCTO at {rollouts} rollouts is worse: {worse}"


def test_without_the_guard_this_contract_fails() -> None:
    """The unguarded search (the default before the fix) breaks the contract above."""
    assert [s for s, _, _ in _worse_maps(4, range(1), guard=0)] == [0]


def test_auto_says_which_planner_and_budget_answered() -> None:
    case = random_case(3)
    exact = get_planner("auto", objective="A").plan(Task(case.graph, case.start, case.goal))
    assert isinstance(exact, Plan) and exact.planner == "exact" and exact.answered_by == "exact:budget=200000"
    graph = load_map(EXAMPLES / "test00_8.graph")  # more than one expansion: the fallback answers
    task = Task(graph, graph.index["1"], graph.index["8"])
    out = get_planner("auto", objective="A", exact_budget=1, rollouts=300).plan(task)
    assert isinstance(out, Plan) and out.planner == "ucto" and out.answered_by == "ucto:rollouts=300"
    out = get_planner("auto", objective="A", exact_budget=1, fallback="hop", rollouts=50).plan(task, 40)
    assert isinstance(out, Plan) and out.planner == "hop" and out.answered_by == "hop:samples=40"


def test_the_guard_keeps_its_full_margin_at_small_budgets_and_decays_beyond() -> None:
    """``guard`` standard errors up to ``guard_full`` rollouts, then ``guard * sqrt(guard_full / R)``
    (2 s.e. at 250 -> 1 at 1000 -> 0.5 at 4000); ``guard_full=0`` never decays."""
    ucto = get_planner("ucto", guard=2, guard_full=250)
    assert [ucto.guard_at(r) for r in (4, 16, 250, 1000, 4000)] == [2.0, 2.0, 2.0, 1.0, 0.5]  # type: ignore[attr-defined]
    flat = get_planner("ucto", guard=2, guard_full=0)
    assert flat.guard_at(4000) == 2.0  # type: ignore[attr-defined]
    graph = load_map(EXAMPLES / "test00_8.graph")
    task = Task(graph, graph.index["1"], graph.index["8"])
    policy = get_planner("ucto", guard_full=250).policy(task, 1000)  # type: ignore[attr-defined]
    assert policy.guard == 1.0  # the margin the decisions at 1000 rollouts use


@pytest.mark.parametrize("bad", [-1, 2.5, True, "250"])
def test_a_bad_guard_full_is_refused(bad: object) -> None:
    with pytest.raises(InvalidRequest, match="guard_full"):
        get_planner("ucto", guard_full=bad)


@pytest.mark.parametrize("rollouts", [4, 16])
def test_biased_ucto_with_guard_biased_is_never_worse_than_the_optimistic_policy(rollouts: int) -> None:
    """Biased rollouts (``rollout_bias``) make the tree roll out another policy; ``guard_biased``
    puts the paired test against the optimistic policy back, so the contract above holds again."""
    worse = _worse_maps(rollouts, rollout_bias=1, guard_biased=True)
    assert not worse, f"(seed, ucto, optimistic) where biased guarded UCTO is worse: {worse}"


def test_the_guard_is_off_with_biased_rollouts_unless_guard_biased() -> None:
    graph = load_map(EXAMPLES / "test00_8.graph")
    task = Task(graph, graph.index["1"], graph.index["8"])
    assert get_planner("ucto", rollout_bias=1).policy(task, 1000).guard == 0.0  # type: ignore[attr-defined]
    on = get_planner("ucto", rollout_bias=1, guard_biased=True).policy(task, 1000)  # type: ignore[attr-defined]
    assert on.guard == 1.0
    with pytest.raises(InvalidRequest, match="guard_biased"):
        get_planner("ucto", guard_biased=1)


def test_auto_falls_back_to_guarded_ucto_at_the_measured_budget() -> None:
    """The fallback's default budget (README, "Approximate planners": 1000 rollouts, chosen from
    the paired measurements on the public sets) is what the plan says answered."""
    graph = load_map(EXAMPLES / "test00_8.graph")
    task = Task(graph, graph.index["1"], graph.index["8"])
    out = get_planner("auto", objective="A", exact_budget=1).plan(task)
    assert isinstance(out, Plan) and out.planner == "ucto" and out.answered_by == "ucto:rollouts=1000"

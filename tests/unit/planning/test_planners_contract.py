"""Contract test: every registered planner, on small random U-graphs, evaluated independently.

For each random task (``tests.randmaps``; the failure message prints ``seed=N`` and the map) the
policy of every planner in :data:`planner_svc.planning.registry.PLANNERS` is evaluated exactly by
:func:`tests.reference.evaluate_policy` (simulation in every world, every step checked against
the map).  Its objective-A value must be

- at least the brute-force optimum of :func:`tests.reference.brute_force_value` (minus 1e-9), and
- at most the bound stated for that planner in :data:`BOUNDS`.

Bounds: ``exact`` and ``auto`` (whose exact budget suffices here) equal the optimum; ``oro``
with exact expectations (``enumerate_up_to``) is a policy-improvement step over the optimistic
policy, so it is at most the optimistic policy's value; ``ucto`` (each backup) after 3000
rollouts per decision is at most 2% above the optimistic policy's value (UCT has no
finite-rollout guarantee: in these 400 cases it exceeds the optimistic value once, with the
classic mean backup, seed 300, by 0.9%); biased rollouts (``rollout_bias``) improve on another
base policy, so for them only the generic bound is stated; every other policy takes at most
``k + 1`` decisions, each along a simple path, so it costs at most ``(k + 1) * total weight``
in every world.

This is objective A's contract (the paper's), so every planner is asked for ``objective="A"``;
the safe objective's contract, on the maps where the two differ, is
``test_planner_contract_oneway.py``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import pytest

from planner_svc.planning.base import Plan, Task
from planner_svc.planning.exact import trap_free as exact_trap_free
from planner_svc.planning.registry import PLANNERS, get_planner
from tests.contract_checks import Recorder, check_announcement, walked_past_unseen
from tests.randmaps import Case, random_case
from tests.reference import Net, brute_force_value, evaluate_policy, p_goal_reachable, trap_free

SEEDS = range(400)
TOL = 1e-9

A = {"objective": "A"}

# label -> (registry name, options used in this test)
CONFIGS: dict[str, tuple[str, dict[str, Any]]] = {
    "exact": ("exact", A),
    "optimistic": ("optimistic", {"samples": 16, "plan_samples": 64, **A}),
    "hop": ("hop", {"samples": 64, "enumerate_up_to": 12, "announce": 64, **A}),
    "oro": ("oro", {"samples": 64, "enumerate_up_to": 12, "announce": 64, **A}),
    "ucto": ("ucto", {"rollouts": 3000, "announce": 64, **A}),
    "ucto-mean": (
        "ucto",
        {"rollouts": 3000, "backup": "mean", "widen": 0.0, "c_explore": 1.0, "announce": 64, **A},
    ),
    "ucto-biased": ("ucto", {"rollouts": 3000, "rollout_bias": 1.0, "announce": 64, **A}),
    "oro-biased": ("oro", {"samples": 64, "enumerate_up_to": 12, "rollout_bias": 1.0, "announce": 64, **A}),
    "auto": ("auto", A),
}
RUN = list(CONFIGS)


def _total_weight(case: Case) -> float:
    spec = case.spec
    return math.fsum(e.weight for e in spec.edges) + math.fsum(s.weight for s in spec.switches)


def _plan(label: str, case: Case, seed: int = 0) -> Plan:
    name, options = CONFIGS[label]
    out = get_planner(name, seed=seed, **options).plan(Task(case.graph, case.start, case.goal))
    assert isinstance(out, Plan), f"{label} gave {out} on {case.dump()}"
    return out


def test_every_registered_planner_is_covered() -> None:
    assert sorted({name for name, _ in CONFIGS.values()}) == sorted(PLANNERS)


@pytest.mark.parametrize("seed", SEEDS)
def test_contract(seed: int) -> None:
    case = random_case(seed)
    opt, _ = brute_force_value(case.graph, case.start, case.goal)
    generic = (case.graph.n_switches + 1) * _total_weight(case)
    values: dict[str, float] = {}
    net = Net(case.graph)
    for name in RUN:
        plan = _plan(name, case)
        recorder = Recorder(plan.policy)
        ev = evaluate_policy(dataclasses.replace(plan, policy=recorder))
        values[name] = ev.expected_cost
        where = f"{name} on {case.dump()}: value {ev.expected_cost}, optimum {opt}"
        for cfg, d in recorder.seen:
            past = walked_past_unseen(case.goal, cfg, d, net)
            assert past is None, f"{where}: {d.kind} path {d.path} at {cfg} walks past {past}, unseen"
        check_announcement(plan, ev.expected_cost, ev.p_success, where)
        assert ev.expected_cost >= opt - TOL * max(1.0, abs(opt)), where
        assert ev.expected_cost <= generic + TOL, where
        if name in ("exact", "auto"):
            # objective A is claimed optimal only where no agent can strand itself: elsewhere a
            # policy of single-edge moves may give up more cheaply (test_safe_objective.py)
            assert plan.optimal == exact_trap_free(case.graph) and plan.planner == "exact", where
            assert math.isclose(ev.expected_cost, opt, rel_tol=TOL, abs_tol=TOL), where
            assert math.isclose(plan.expected_cost, opt, rel_tol=TOL, abs_tol=TOL), where
        else:
            assert not plan.optimal and plan.planner == CONFIGS[name][0], where
        if trap_free(case.graph, case.start, case.goal):
            # a correct policy stops only on a proof: it succeeds exactly when the world allows
            p = p_goal_reachable(case.graph, case.start, case.goal)
            assert math.isclose(ev.p_success, p, rel_tol=1e-9, abs_tol=1e-12), where
    bound = values["optimistic"] + TOL * max(1.0, values["optimistic"])
    assert values["oro"] <= bound, f"oro {values['oro']} > optimistic {values['optimistic']}: {case.dump()}"
    for ucto in ("ucto", "ucto-mean", "ucto-biased"):
        assert values[ucto] <= 1.02 * bound, (
            f"{ucto} {values[ucto]} >> optimistic {values['optimistic']}: {case.dump()}"
        )


@pytest.mark.parametrize("seed", range(8))
def test_policies_stay_valid_when_the_agent_learns_en_route(seed: int) -> None:
    """A real robot sees switches it passes; the policies must still answer every such configuration."""
    case = random_case(100 + seed)
    opt, _ = brute_force_value(case.graph, case.start, case.goal)
    for name in ("optimistic", "hop", "oro", "ucto", "ucto-mean", "oro-biased"):
        ev = evaluate_policy(_plan(name, case), observe_en_route=True)
        assert ev.expected_cost >= opt - TOL * max(1.0, abs(opt)), f"{name} on {case.dump()}"


@pytest.mark.parametrize("name", ["hop", "oro", "ucto"])
def test_sampled_announcements_are_within_their_standard_errors(name: str) -> None:
    """With ``announce=32`` the plan's value comes from 32 sampled episodes of the policy itself
    wherever more than 5 switches are uncertain: within ``ANNOUNCE_SIGMAS`` standard errors plus
    ``ANNOUNCE_SLACK`` of the exact evaluation (tests/contract_checks.py)."""
    options: dict[str, Any] = {"announce": 32, **A}
    options |= {"rollouts": 500} if name == "ucto" else {"samples": 64}
    sampled = 0
    for seed in SEEDS:
        case = random_case(seed)
        plan = get_planner(name, **options).plan(Task(case.graph, case.start, case.goal))
        assert isinstance(plan, Plan)
        ev = evaluate_policy(plan)
        sampled += plan.estimator == "own-policy 32 episodes"
        check_announcement(plan, ev.expected_cost, ev.p_success, f"{name} on {case.dump()}")
    assert sampled >= 5  # the sampled estimator ran, not only the exact one

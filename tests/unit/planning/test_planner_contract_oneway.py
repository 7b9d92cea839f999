"""Contract test for the safe objective: every registered planner on random maps with traps.

The maps are those of ``tests.randmaps`` (seeds 0-399) on which an agent can strand itself:
:func:`tests.reference.trap_free` is False (71 of the 400).  Every planner plans with its
default objective (``safe``), and its policy is evaluated world by world by
:func:`tests.reference.evaluate_policy` (independent of the planners).  P(success) is checked
first, then cost, against references computed here from the map alone:

- :func:`tests.reference.brute_force_safe`: a brute-force DP over (vertex, switch statuses) with
  single-edge moves, where the agent may stop anywhere: the highest achievable P(success) and
  the least objective-A cost among the policies that achieve it.
- the realised P(success) and cost of the optimistic policy under objective A (the plain
  free-space baseline, which can walk into a dead end).

Checks, for every planner: its realised P(success) is at most the brute-force best (a bound on
every policy; a failure here means an evaluation bug), at least the optimistic policy's (the
baseline every planner must not fall below), and its cost is at most ``(k + 1) * total weight``.
Per planner:

- ``exact`` and ``auto`` attain the best P(success) (tolerance 1e-9: both sides are exact sums of
  at most 2^6 products of probabilities, rounding is ~1e-15) and cost no less than the
  brute-force optimum; they run only with an exact planner that offers the safe objective.
- ``oro`` with exact expectations (``enumerate_up_to``) is a policy-improvement step over its
  rollout policy (the safe optimistic one) for the lexicographic order, so its (P(success),
  cost) is at least as good as that policy's (P higher by more than 1e-9, or equal within 1e-9
  and cost not higher).
- Announcements are the planner's own: ORO's announced P(success) is that of "its first action,
  then the optimistic policy", which its own policy improves on (announced <= realised); HOP's
  assumes nothing is lost after the first action (realised <= announced); the optimistic
  planner's is the rate of its 4000 rollouts, within 0.05 of the realised (> 6 standard errors).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import pytest

from planner_svc.model import UGraph
from planner_svc.planning.base import Plan, Task
from planner_svc.planning.registry import PLANNERS, get_planner
from tests.contract_checks import Recorder, check_announcement, walked_past_unseen
from tests.randmaps import Case, random_case
from tests.reference import Net, brute_force_safe, evaluate_policy, trap_free

P_TOL = 1e-9
SEEDS = [
    s for s in range(400) if not trap_free(random_case(s).graph, random_case(s).start, random_case(s).goal)
]

CONFIGS: dict[str, tuple[str, dict[str, Any]]] = {
    "exact": ("exact", {}),
    "optimistic": ("optimistic", {"samples": 16, "plan_samples": 4000}),
    "hop": ("hop", {"samples": 64, "enumerate_up_to": 12, "announce": 64}),
    "oro": ("oro", {"samples": 64, "enumerate_up_to": 12, "announce": 64}),
    "ucto": ("ucto", {"rollouts": 3000, "announce": 64}),
    "ucto-mean": (
        "ucto",
        {"rollouts": 3000, "backup": "mean", "widen": 0.0, "c_explore": 1.0, "announce": 64},
    ),
    "auto": ("auto", {}),
}
NEED_EXACT = ("exact", "auto")


def _total_weight(case: Case) -> float:
    spec = case.spec
    return math.fsum(e.weight for e in spec.edges) + math.fsum(s.weight for s in spec.switches)


def _plan(label: str, case: Case) -> Plan:
    name, options = CONFIGS[label]
    out = get_planner(name, **options).plan(Task(case.graph, case.start, case.goal))
    assert isinstance(out, Plan), f"{label} gave {out} on {case.dump()}"
    return out


def test_every_registered_planner_is_covered() -> None:
    assert sorted({name for name, _ in CONFIGS.values()}) == sorted(PLANNERS)
    assert len(SEEDS) >= 60


def test_the_brute_force_knows_the_paper_figure_and_a_trap() -> None:
    """The reference on two maps whose answer is known by hand."""
    from planner_svc.model import MapSpec, validate

    def graph(raw: dict[str, Any]) -> UGraph:
        spec: MapSpec = validate(raw, source="test")
        return UGraph(spec)

    # a -> b one-way, cost 1, then a switch b-g (p = 0.5, cost 1); or a-g certain at cost 10.
    # Safe: the certain edge (P 1, cost 10).  Objective A would try b first (cost 1.5).
    raw = {
        "name": "trap",
        "vertices": [{"id": "a"}, {"id": "b"}, {"id": "g"}],
        "edges": [
            {"from": "a", "to": "b", "weight": 1.0, "directed": True},
            {"from": "a", "to": "g", "weight": 10.0},
        ],
        "switches": [{"id": "s", "from": "b", "to": "g", "p_open": 0.5, "weight": 1.0}],
    }
    assert brute_force_safe(graph(raw), 0, 2) == (1.0, 10.0)
    # with a way back b -> a (cost 1) the gamble is safe: 0.5 * 2 + 0.5 * (1 + 1 + 10)
    raw["edges"].append({"from": "b", "to": "a", "weight": 1.0, "directed": True})
    assert brute_force_safe(graph(raw), 0, 2) == (1.0, 7.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_safe_contract(seed: int) -> None:
    _check(seed, [label for label in CONFIGS if label not in NEED_EXACT])


@pytest.mark.parametrize("seed", SEEDS)
def test_safe_contract_exact(seed: int) -> None:
    _check(seed, list(NEED_EXACT))


def _check(seed: int, labels: list[str]) -> None:
    case = random_case(seed)
    p_best, c_best = brute_force_safe(case.graph, case.start, case.goal)
    generic = (case.graph.n_switches + 1) * _total_weight(case)
    task = Task(case.graph, case.start, case.goal)
    base_plan = get_planner("optimistic", samples=16, plan_samples=64, objective="A").plan(task)
    base = evaluate_policy(base_plan)
    net = Net(case.graph)
    for label in labels:
        plan = _plan(label, case)
        recorder = Recorder(plan.policy)
        # a switch with p_open 0 proves nothing open
        ev = evaluate_policy(dataclasses.replace(plan, policy=recorder), zero_closed=True)
        where = (
            f"{label} on {case.dump()}: realised P {ev.p_success} cost {ev.expected_cost};"
            f" announced P {plan.p_success} cost {plan.expected_cost}; best P {p_best} cost {c_best};"
            f" optimistic P {base.p_success} cost {base.expected_cost}"
        )
        assert plan.objective == "safe", where
        for cfg, d in recorder.seen:
            past = walked_past_unseen(case.goal, cfg, d, net)
            assert past is None, f"{where}: {d.kind} path {d.path} at {cfg} walks past {past}, unseen"
        assert ev.p_success <= p_best + P_TOL, where
        assert ev.p_success >= base.p_success - P_TOL, where
        assert ev.expected_cost <= generic + 1e-9, where
        if label in NEED_EXACT:
            assert math.isclose(ev.p_success, p_best, rel_tol=0, abs_tol=P_TOL), where
            assert ev.expected_cost >= c_best - 1e-9 * max(1.0, c_best), where
            continue
        assert not plan.optimal, where
        check_announcement(plan, ev.expected_cost, ev.p_success, where)
        if label == "oro":
            ref = evaluate_policy(_plan("optimistic", case))  # its rollout policy
            assert ev.p_success >= ref.p_success - P_TOL, where
            if abs(ev.p_success - ref.p_success) <= P_TOL:
                assert ev.expected_cost <= ref.expected_cost + 1e-9 * max(1.0, ref.expected_cost), where
            assert plan.p_success <= ev.p_success + P_TOL, where
        if label == "hop":
            assert ev.p_success <= plan.p_success + P_TOL, where
        if label == "optimistic":
            assert abs(plan.p_success - ev.p_success) <= 0.05, where


@pytest.mark.parametrize("seed", SEEDS[:12])
def test_objective_a_is_still_the_papers(seed: int) -> None:
    """``objective="A"`` keeps the cost-only choice: ORO's value is still at most the optimistic one."""
    case = random_case(seed)
    task = Task(case.graph, case.start, case.goal)
    oro = get_planner("oro", samples=64, enumerate_up_to=12, objective="A").plan(task)
    opt = get_planner("optimistic", samples=16, plan_samples=64, objective="A").plan(task)
    assert isinstance(oro, Plan) and isinstance(opt, Plan) and oro.objective == "A"
    v_oro = evaluate_policy(oro).expected_cost
    v_opt = evaluate_policy(opt).expected_cost
    assert v_oro <= v_opt + 1e-9 * max(1.0, v_opt), case.dump()


@pytest.mark.parametrize("name", ["optimistic", "hop", "oro", "ucto", "auto"])
def test_unknown_objectives_are_refused(name: str) -> None:
    from planner_svc.errors import InvalidRequest

    with pytest.raises(InvalidRequest, match="objective"):
        get_planner(name, objective="B")

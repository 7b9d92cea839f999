"""The exact planner's objective A against the independent references, on hundreds of seeded
random maps (the safe objective, the default, has its own: ``test_safe_objective.py``).

Each random case (``tests/randmaps.py``; the test id and every message carry its seed) is solved
by the planner and checked against:

- the brute-force DP (``brute_force_value``, semantics.md's reading): value and P(success) to 1e-9;
- the world-by-world evaluation of the planner's own policy: the claimed value and P(success),
  and every visited decision's claimed ``expected_cost`` / ``p_success``, to 1e-9;
- on trap-free maps (no one-way dead ends; see ``reference.trap_free``) also: both readings of
  the semantics agree, P(success) = P(goal reachable), the hindsight bound holds, and an agent
  that also observes en route (as a real robot does) does exactly as well.

Hand-made policies written here (optimistic, nearest-frontier) are evaluated too: never below
the brute-force optimum.  The evaluator itself is shown to catch each kind of bad policy.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import pytest

from planner_svc.model import Config, UGraph, validate
from planner_svc.planning.base import Decision, DecisionKind, Plan, Task
from planner_svc.planning.exact import ExactPlanner
from tests.randmaps import random_case
from tests.reference import (
    INF,
    Evaluation,
    Net,
    PolicyViolation,
    brute_force_value,
    evaluate_policy,
    hindsight_bound,
    p_goal_reachable,
    trap_free,
)

N_CASES = 400
TOL = 1e-9


def close(a: float, b: float) -> bool:
    return abs(a - b) <= TOL * max(1.0, abs(a), abs(b))


def _plan(task: Task) -> Plan:
    out = ExactPlanner("A").plan(task)
    assert isinstance(out, Plan)
    return out


def _evaluate(plan: Any, why: str, **options: bool) -> Evaluation:
    """:func:`evaluate_policy`, with the case (seed and map) added to any violation."""
    try:
        return evaluate_policy(plan, **options)
    except PolicyViolation as exc:
        raise PolicyViolation(f"{exc}\n{why}") from None


@pytest.mark.parametrize("seed", range(N_CASES), ids=lambda s: f"seed={s}")
def test_random_map(seed: int) -> None:
    case = random_case(seed)
    why = case.dump()
    g, s, t = case.graph, case.start, case.goal
    plan = _plan(Task(g, s, t))
    ev = _evaluate(plan, why, check_decision_values=True)
    assert close(ev.expected_cost, plan.expected_cost), f"policy evaluates to {ev.expected_cost}: {why}"
    assert close(ev.p_success, plan.p_success), f"policy P(success) is {ev.p_success}: {why}"
    value, p = brute_force_value(g, s, t)
    assert close(plan.expected_cost, value), f"planner {plan.expected_cost} != brute force {value}: {why}"
    assert close(plan.p_success, p), f"planner P(success) {plan.p_success} != brute force {p}: {why}"
    reach = p_goal_reachable(g, s, t)
    assert plan.p_success <= reach + TOL, why
    if trap_free(g, s, t):
        assert close(brute_force_value(g, s, t, trap_moves=True)[0], value), why
        assert close(plan.p_success, reach), f"P(success) {plan.p_success} != P(reachable) {reach}: {why}"
        assert hindsight_bound(g, s, t) <= plan.expected_cost + TOL, why
        seen_more = _evaluate(plan, why, observe_en_route=True)
        assert close(seen_more.expected_cost, value), (
            f"en-route observation: {seen_more.expected_cost}: {why}"
        )


def test_random_maps_cover_what_they_promise() -> None:
    """The cases above include every feature the generator promises, and enough trap-free ones."""
    counts = dict.fromkeys(
        (
            "start is goal",
            "unreachable",
            "uncertain",
            "certain success",
            "directed switch",
            "directed edge",
            "p_open 0",
            "p_open 1",
            "no switch",
            "6 switches",
            "trap-free",
            "trap-free with one-way",
            "not trap-free",
        ),
        0,
    )
    for seed in range(N_CASES):
        case = random_case(seed)
        g, spec = case.graph, case.spec
        p = p_goal_reachable(g, case.start, case.goal)
        one_way = any(e.directed for e in spec.edges) or any(sw.directed for sw in spec.switches)
        tf = trap_free(g, case.start, case.goal)
        flags = {
            "start is goal": case.start == case.goal,
            "unreachable": p == 0.0,
            "uncertain": 0.0 < p < 1.0,
            "certain success": p == 1.0,
            "directed switch": any(sw.directed for sw in spec.switches),
            "directed edge": any(e.directed for e in spec.edges),
            "p_open 0": any(sw.p_open == 0.0 for sw in spec.switches),
            "p_open 1": any(sw.p_open == 1.0 for sw in spec.switches),
            "no switch": not spec.switches,
            "6 switches": len(spec.switches) == 6,
            "trap-free": tf,
            "trap-free with one-way": tf and one_way,
            "not trap-free": not tf,
        }
        for k, v in flags.items():
            counts[k] += v
    assert counts["trap-free"] >= 300, counts
    assert min(counts.values()) >= 10, counts


def test_random_case_is_reproducible() -> None:
    a, b = random_case(1234), random_case(1234)
    assert a.raw == b.raw and (a.start, a.goal) == (b.start, b.goal)
    assert random_case(1235).raw != a.raw
    assert "seed=1234" in a.dump() and str(a) == "seed=1234"


# ---- hand-made policies -----------------------------------------------------------------------


@dataclass(frozen=True)
class HandPlan:
    """What the evaluator needs of a plan: a task and a policy."""

    task: Task
    policy: Any


class _HandPolicy:
    """Shared machinery: shortest paths over what is known, from the map spec (not the planner)."""

    def __init__(self, task: Task) -> None:
        self.net = Net(task.graph)
        self.goal = task.goal

    def path(self, src: int, dst_mask: list[bool], open_mask: int) -> tuple[tuple[int, ...], float] | None:
        """Cheapest path from ``src`` to the nearest vertex with ``dst_mask`` set (ties: lower index)."""
        net = self.net
        dist = [INF] * net.n
        pred = [-1] * net.n
        dist[src] = 0.0
        done = [False] * net.n
        while True:
            u = min(
                (v for v in range(net.n) if not done[v] and dist[v] < INF), key=lambda v: dist[v], default=-1
            )
            if u < 0:
                return None
            if dst_mask[u] and u != src:
                break
            done[u] = True
            for arc in net.out[u]:
                if net.usable(arc, open_mask) and dist[u] + arc.weight < dist[arc.dst]:
                    dist[arc.dst] = dist[u] + arc.weight
                    pred[arc.dst] = u
        cost = dist[u]
        out = [u]
        while out[-1] != src:
            out.append(pred[out[-1]])
        return tuple(reversed(out)), cost

    def decision(self, kind: DecisionKind, path: tuple[int, ...], cost: float) -> Decision:
        return Decision(kind, path, cost, 0.0, 0.0)

    def common(self, c: Config) -> Decision | None:
        """Terminals: arrived, proven unreachable, or SD_pess == SD_opt (walk the known path)."""
        net = self.net
        if c.pos == self.goal:
            return self.decision("arrived", (c.pos,), 0.0)
        d_opt = net.dist_to(self.goal, net.optimistic(c.known, c.on))[c.pos]
        if d_opt == INF:
            return self.decision("unreachable", (c.pos,), 0.0)
        d_pess = net.dist_to(self.goal, c.on)[c.pos]
        if d_pess <= d_opt * (1 + 1e-12):
            return self.goal_path(c)
        return None

    def goal_path(self, c: Config) -> Decision:
        found = self.path(c.pos, [v == self.goal for v in range(self.net.n)], c.on)
        assert found is not None
        return self.decision("goal", *found)


class OptimisticPolicy(_HandPolicy):
    """Assume every unknown switch is open; walk the optimistic shortest path up to the first
    vertex with unknown switches (observe there), or to the goal if there is none."""

    def decide(self, c: Config) -> Decision:
        done = self.common(c)
        if done is not None:
            return done
        net = self.net
        found = self.path(c.pos, [v == self.goal for v in range(net.n)], net.optimistic(c.known, c.on))
        assert found is not None
        path = found[0]
        for i, v in enumerate(path[1:], start=1):
            if net.observe[v] & ~c.known:
                prefix = path[: i + 1]
                cost = sum(self._hop(a, b, c.on) for a, b in itertools.pairwise(prefix))
                return self.decision("explore", prefix, cost)
        raise AssertionError("a non-terminal optimistic path must meet an unknown switch")

    def _hop(self, a: int, b: int, on: int) -> float:
        arc = self.net.cheapest_arc(a, b, on)
        assert arc is not None
        return arc.weight


class NearestFrontierPolicy(_HandPolicy):
    """Walk the known path to the goal if there is one; else go and look at the nearest vertex
    with unknown switches from which the goal is still optimistically reachable."""

    def decide(self, c: Config) -> Decision:
        done = self.common(c)
        if done is not None:
            return done
        net = self.net
        if net.dist_to(self.goal, c.on)[c.pos] < INF:
            return self.goal_path(c)
        to_goal = net.dist_to(self.goal, net.optimistic(c.known, c.on))
        frontier = [bool(net.observe[v] & ~c.known) and to_goal[v] < INF for v in range(net.n)]
        found = self.path(c.pos, frontier, c.on)
        assert found is not None, "a non-terminal configuration reaches some unknown switch"
        return self.decision("explore", *found)


@pytest.mark.parametrize("seed", range(0, N_CASES, 2), ids=lambda s: f"seed={s}")
@pytest.mark.parametrize("make", [OptimisticPolicy, NearestFrontierPolicy], ids=lambda m: m.__name__)
def test_hand_made_policy_never_beats_the_optimum(make: Callable[[Task], Any], seed: int) -> None:
    case = random_case(seed)
    why = case.dump()
    g, s, t = case.graph, case.start, case.goal
    task = Task(g, s, t)
    ev = _evaluate(HandPlan(task, make(task)), why)
    value, p = brute_force_value(g, s, t)
    if trap_free(g, s, t):
        assert ev.expected_cost >= value - TOL * max(1.0, value), (
            f"{ev.expected_cost} < optimum {value}: {why}"
        )
        assert close(ev.p_success, p), why
    assert ev.p_success <= p_goal_reachable(g, s, t) + TOL, why


# ---- the evaluator catches bad policies -------------------------------------------------------


def _fig2(p_open: float = 0.5) -> Task:
    """Figure 2: A-B 9, A-C 2, D-B 1, switch C-D (weight 3)."""
    raw = {
        "vertices": [{"id": v} for v in "ABCD"],
        "edges": [
            {"from": "A", "to": "B", "weight": 9},
            {"from": "A", "to": "C", "weight": 2},
            {"from": "D", "to": "B", "weight": 1},
        ],
        "switches": [{"id": "C-D", "from": "C", "to": "D", "p_open": p_open, "weight": 3}],
    }
    return Task(UGraph(validate(raw)), 0, 1)


Table = dict[tuple[int, int, int], tuple[Any, tuple[int, ...], float]]


class _Scripted:
    """A policy from a table: (pos, known, on) -> (kind, path, cost)."""

    def __init__(self, table: Table) -> None:
        self.table = table

    def decide(self, c: Config) -> Decision:
        kind, path, cost = self.table[(c.pos, c.known, c.on)]
        return Decision(kind, path, cost, 0.0, 0.0)


A, B, C, D = range(4)
GOOD: Table = {
    (A, 0, 0): ("explore", (A, C), 2.0),
    (C, 1, 1): ("goal", (C, D, B), 4.0),
    (C, 1, 0): ("goal", (C, A, B), 11.0),
}


def test_scripted_good_policy_evaluates_by_hand() -> None:
    """The table GOOD is the paper's explore plan: 2 + 0.5 * 4 + 0.5 * 11 = 9.5."""
    ev = evaluate_policy(HandPlan(_fig2(), _Scripted(GOOD)))
    assert ev.expected_cost == pytest.approx(9.5) and ev.p_success == 1.0
    assert sorted((w.on, w.probability, w.cost, w.reached, w.decisions) for w in ev.worlds) == [
        (0, 0.5, 13.0, True, 2),
        (1, 0.5, 6.0, True, 2),
    ]


BAD: dict[str, tuple[Table, str]] = {
    "walks a known-closed switch": (
        {**GOOD, (C, 1, 0): ("goal", (C, D, B), 4.0)},
        "not traversable with what",
    ),
    "uses an unknown switch": (
        {(A, 0, 0): ("goal", (A, C, D, B), 6.0)},
        "not traversable with what is known",
    ),
    "understates a cost": ({**GOOD, (C, 1, 1): ("goal", (C, D, B), 3.0)}, "claims cost"),
    "gives up too early": ({(A, 0, 0): ("unreachable", (A,), 0.0)}, "the goal is reachable"),
    "goal path misses the goal": ({**GOOD, (C, 1, 1): ("goal", (C, D), 3.0)}, "not the goal"),
    "arrives elsewhere": ({**GOOD, (C, 1, 1): ("arrived", (C,), 0.0)}, "not the goal"),
    "path starts elsewhere": ({**GOOD, (C, 1, 1): ("goal", (D, B), 1.0)}, "not starting at"),
    "loops": ({**GOOD, (C, 1, 0): ("explore", (C, A, C), 4.0)}, "loops"),
    "unknown kind": ({**GOOD, (C, 1, 1): ("teleport", (C,), 0.0)}, "unknown decision kind"),
}


@pytest.mark.parametrize("name", list(BAD))
def test_evaluator_rejects(name: str) -> None:
    table, message = BAD[name]
    with pytest.raises(PolicyViolation, match=message):
        evaluate_policy(HandPlan(_fig2(), _Scripted(table)))


def test_evaluator_checks_the_world_when_not_strict() -> None:
    """Without ``strict`` a hop through an unknown switch is allowed where it is open, and
    caught where it is closed."""
    table: Table = {(A, 0, 0): ("goal", (A, C, D, B), 6.0)}
    with pytest.raises(PolicyViolation, match="not traversable"):
        evaluate_policy(HandPlan(_fig2(), _Scripted(table)), strict=False)
    ev = evaluate_policy(HandPlan(_fig2(p_open=1.0), _Scripted(table)), strict=False)
    assert (ev.expected_cost, ev.p_success) == (6.0, 1.0)


def test_evaluator_rejects_an_unproven_give_up() -> None:
    """With p_open = 0 the only world has C-D closed, so stopping at A is never caught by the
    world; it is still unproven (C-D is unknown at A), which strict mode rejects."""
    table: Table = {(A, 0, 0): ("unreachable", (A,), 0.0)}
    raw = {
        "vertices": [{"id": v} for v in "ABC"],
        "edges": [{"from": "A", "to": "C", "weight": 1}],
        "switches": [{"id": "C-B", "from": "C", "to": "B", "p_open": 0.0, "weight": 1}],
    }
    task = Task(UGraph(validate(raw)), 0, 1)
    with pytest.raises(PolicyViolation, match="before it is proven"):
        evaluate_policy(HandPlan(task, _Scripted(table)))
    assert evaluate_policy(HandPlan(task, _Scripted(table)), strict=False).expected_cost == 0.0


def test_evaluator_rejects_wrong_decision_values() -> None:
    class Lying(_Scripted):
        def decide(self, c: Config) -> Decision:
            d = super().decide(c)
            return Decision(d.kind, d.path, d.cost, 1.0, 1.0)

    with pytest.raises(PolicyViolation, match="claims expected cost"):
        evaluate_policy(HandPlan(_fig2(), Lying(GOOD)), check_decision_values=True)


# ---- one-way dead ends: where the paper and semantics.md part ---------------------------------


def _one_way_dead_end() -> Task:
    """S-A (1), switch A-G (p 0.5, weight 1), S-G (10), and a one-way street S->T into a dead end.

    semantics.md's actions (go to a vertex with unknown switches, or to the goal): explore A
    (1), open: go G (1), closed: go S, G (11): 1 + 0.5 * 1 + 0.5 * 11 = 7, P(success) 1.
    The paper's MDP also lets the agent walk into the dead end T (a bad terminal, cost 0 from
    there): 1, P(success) 0, although the goal is reachable in every world.
    """
    raw = {
        "vertices": [{"id": v} for v in "SAGT"],
        "edges": [
            {"from": "S", "to": "A", "weight": 1},
            {"from": "S", "to": "G", "weight": 10},
            {"from": "S", "to": "T", "weight": 1, "directed": True},
        ],
        "switches": [{"id": "A-G", "from": "A", "to": "G", "p_open": 0.5, "weight": 1}],
    }
    return Task.by_ids(UGraph(validate(raw)), "S", "G")


def test_one_way_dead_end_readings() -> None:
    task = _one_way_dead_end()
    g, s, t = task.graph, task.start, task.goal
    assert not trap_free(g, s, t)
    assert brute_force_value(g, s, t) == pytest.approx((7.0, 1.0))
    assert brute_force_value(g, s, t, trap_moves=True) == pytest.approx((1.0, 0.0))
    plan = _plan(task)
    assert (plan.expected_cost, plan.p_success) == pytest.approx((7.0, 1.0))


def _skip_look_into_dead_end() -> Task:
    """S-K (0.5), switch K-G (p 0.5, weight 1.5), one-way K->X (1), switch X-G (p 0.1, weight 3).

    In the semantics (both readings) walking through K reveals K-G.  Go K (0.5); K-G open: a good
    terminal, go G (1.5); closed: go X (1), X-G open (0.1): go G (3), else stranded (0).  Value
    0.5 + 0.5 * 1.5 + 0.5 * (1 + 0.1 * 3) = 1.9, P(success) 0.5 + 0.5 * 0.1 = 0.55.
    A policy that walks S, K, X *without looking at K* pays 1.5 + 0.1 * 3 = 1.8 with P(success)
    0.1: cheaper only because being stranded costs nothing, and not allowed (semantics.md: moving
    through a vertex reveals its switches; ignoring that must not change the optimum).
    """
    raw = {
        "vertices": [{"id": v} for v in "SKGX"],
        "edges": [
            {"from": "S", "to": "K", "weight": 0.5},
            {"from": "K", "to": "X", "weight": 1, "directed": True},
        ],
        "switches": [
            {"id": "K-G", "from": "K", "to": "G", "p_open": 0.5, "weight": 1.5},
            {"id": "X-G", "from": "X", "to": "G", "p_open": 0.1, "weight": 3},
        ],
    }
    return Task.by_ids(UGraph(validate(raw)), "S", "G")


def test_skip_look_into_dead_end() -> None:
    """Passing K reveals K-G; a planner that walks through K without looking would claim 1.8."""
    task = _skip_look_into_dead_end()
    g, s, t = task.graph, task.start, task.goal
    assert brute_force_value(g, s, t) == pytest.approx((1.9, 0.55))
    assert brute_force_value(g, s, t, trap_moves=True) == pytest.approx((1.9, 0.55))
    plan = _plan(task)
    assert (plan.expected_cost, plan.p_success) == pytest.approx((1.9, 0.55))

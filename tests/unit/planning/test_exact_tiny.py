"""The exact planner on tiny named maps whose optimum is derived by hand in each docstring.

Every map is checked three ways against its hand-derived value and P(success): the planner's
claim, the brute-force DP of ``tests/reference.py``, and the world-by-world evaluation of the
planner's policy.  Where the derivation fixes the plan, its decisions are checked too.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from planner_svc.errors import InvalidRequest
from planner_svc.model import Config, UGraph, load_map, validate
from planner_svc.planning.base import Plan, Task
from planner_svc.planning.exact import ExactPlanner
from planner_svc.planning.plantree import plan_tree, render_text
from tests.paths import EXAMPLES
from tests.reference import brute_force_value, evaluate_policy

FIGURE2 = EXAMPLES / "figure2.json"
TOL = 1e-9


@dataclass(frozen=True)
class Tiny:
    raw: dict[str, Any]
    start: str
    goal: str
    value: float
    p_success: float

    @property
    def graph(self) -> UGraph:
        return UGraph(validate(self.raw))

    def task(self) -> Task:
        return Task.by_ids(self.graph, self.start, self.goal)


def _map(
    vertices: str, edges: Sequence[tuple[Any, ...]], switches: Sequence[tuple[Any, ...]] = ()
) -> dict[str, Any]:
    """``edges``: ``(u, v, weight[, directed])``; ``switches``: ``(u, v, p_open, weight[, directed])``."""
    return {
        "vertices": [{"id": v} for v in vertices],
        "edges": [{"from": e[0], "to": e[1], "weight": e[2], "directed": len(e) > 3 and e[3]} for e in edges],
        "switches": [
            {
                "id": f"{s[0]}-{s[1]}",
                "from": s[0],
                "to": s[1],
                "p_open": s[2],
                "weight": s[3],
                "directed": len(s) > 4 and s[4],
            }
            for s in switches
        ],
    }


def _plan(tiny: Tiny) -> Plan:
    """Objective A: the values written in the fixtures' docstrings are objective A's (the safe
    objective differs only where a switch can never be open: ``test_safe_objective.py``)."""
    out = ExactPlanner("A").plan(tiny.task())
    assert isinstance(out, Plan)
    return out


# ---- the named maps ---------------------------------------------------------------------------


def start_is_goal() -> Tiny:
    """Start A is the goal.  The start's switch A-C is observed, then the agent has arrived:
    value 0, P(success) 1, decision ``arrived`` in both outcomes."""
    return Tiny(_map("ABC", [("A", "B", 3)], [("A", "C", 0.5, 1)]), "A", "A", 0.0, 1.0)


def goal_isolated() -> Tiny:
    """Goal C has no connection at all: a bad terminal at the start, value 0, P(success) 0."""
    return Tiny(_map("ABC", [("A", "B", 1)]), "A", "C", 0.0, 0.0)


def unreachable_needs_exploration() -> Tiny:
    """The only way to C is switch B-C with ``p_open`` 0.  It is unknown until the agent stands at
    B, and the optimistic graph contains it, so the start is not a terminal: the agent walks A-B
    (2), sees B-C closed and stops.  The exploration counts: value 2, P(success) 0."""
    return Tiny(_map("ABC", [("A", "B", 2)], [("B", "C", 0.0, 1)]), "A", "C", 2.0, 0.0)


def explore_then_stop() -> Tiny:
    """A-B certain (2), switch B-C (p 0.25, weight 1), goal C.  Walk to B (2); open (0.25): go C
    (1); closed: proven unreachable, stop.  Value 2 + 0.25 * 1 = 2.25, P(success) 0.25."""
    return Tiny(_map("ABC", [("A", "B", 2)], [("B", "C", 0.25, 1)]), "A", "C", 2.25, 0.25)


def all_certain() -> Tiny:
    """Only certain edges: A-B 4, A-C 1, C-B 2, B-D 1, C-D 5; E is unconnected.  The optimum is
    the shortest path A, C, B, D = 1 + 2 + 1 = 4 (A-B-D costs 5, A-C-D 6).  P(success) 1."""
    edges = [("A", "B", 4), ("A", "C", 1), ("C", "B", 2), ("B", "D", 1), ("C", "D", 5)]
    return Tiny(_map("ABCDE", edges), "A", "D", 4.0, 1.0)


def single_switch_at_start() -> Tiny:
    """Switch A-B (p 0.7, weight 1) and the certain detour A-C-B (2 + 2).  The start observes the
    switch: open, go B (1); closed, go C, B (4).  Value 0.7 * 1 + 0.3 * 4 = 1.9, P(success) 1."""
    return Tiny(_map("ABC", [("A", "C", 2), ("C", "B", 2)], [("A", "B", 0.7, 1)]), "A", "B", 1.9, 1.0)


def directed_switch_seen_from_head() -> Tiny:
    """Directed switch T->H (p 0.9, weight 1); certain H-X (2) and X-T (3); go from H to T.  Standing
    at H, the switch's head, the agent sees it (so the start observes it), but it only leads
    *into* H: the optimum is the certain route H, X, T = 5 whatever its status.  (Using it
    backwards would claim 0.9 * 1 + 0.1 * 5 = 1.4.)  P(success) 1."""
    return Tiny(_map("HXT", [("H", "X", 2), ("X", "T", 3)], [("T", "H", 0.9, 1, True)]), "H", "T", 5.0, 1.0)


def directed_switch_from_tail() -> Tiny:
    """The same map, from T to H: the start T is the switch's tail, it sees it and can use it.
    Open (0.9): go H (1); closed: go X, H (5).  Value 0.9 + 0.5 = 1.4, P(success) 1."""
    return Tiny(_map("HXT", [("H", "X", 2), ("X", "T", 3)], [("T", "H", 0.9, 1, True)]), "T", "H", 1.4, 1.0)


def pess_inf_opt_finite() -> Tiny:
    """A-B certain (1), switches B-C and C-D (p 0.5, weight 1 each), goal D.  At A, SD_pess = inf
    but SD_opt = 3: *not* a terminal.  Walk to B (1); B-C closed: stop; open: go C (1); C-D
    closed: stop; open: go D (1).  Value 1 + 0.5 * (1 + 0.5 * 1) = 1.75, P(success) 0.25."""
    return Tiny(_map("ABCD", [("A", "B", 1)], [("B", "C", 0.5, 1), ("C", "D", 0.5, 1)]), "A", "D", 1.75, 0.25)


def two_uncertain_routes() -> Tiny:
    """Switch A-B (p 0.5, weight 1), certain A-C (1), switch C-B (p 0.5, weight 1), goal B.  The
    start sees A-B: open, go B (1).  Closed: go C (1) and look at C-B: open, go B (1); closed,
    stop at C (the walk to C counts).  Value 0.5 * 1 + 0.5 * (1 + 0.5 * 1) = 1.25,
    P(success) 1 - 0.25 = 0.75."""
    return Tiny(_map("ABC", [("A", "C", 1)], [("A", "B", 0.5, 1), ("C", "B", 0.5, 1)]), "A", "B", 1.25, 0.75)


def figure2(d1: float, d2: float, d3: float, d4: float, p: float) -> Tiny:
    """The paper's Figure 2: A-B edge d1, A-C edge d2, C-D switch (p, weight d4), D-B edge d3; go
    from A to B.  Either take A-B (d1), or go to C and look: open, go D, B (d4 + d3); closed,
    go back A, B (d2 + d1).  With d4 + d3 <= d2 + d1 (true for every case below) the optimum is
    ``min(d1, d2 + p * (d4 + d3) + (1 - p) * (d2 + d1))``, P(success) 1."""
    raw = _map("ABCD", [("A", "B", d1), ("A", "C", d2), ("D", "B", d3)], [("C", "D", p, d4)])
    return Tiny(raw, "A", "B", min(d1, d2 + p * (d4 + d3) + (1 - p) * (d2 + d1)), 1.0)


TINY = {
    f.__name__: f
    for f in (
        start_is_goal,
        goal_isolated,
        unreachable_needs_exploration,
        explore_then_stop,
        all_certain,
        single_switch_at_start,
        directed_switch_seen_from_head,
        directed_switch_from_tail,
        pess_inf_opt_finite,
        two_uncertain_routes,
    )
}

# (d1, d2, d3, d4, p) -> which branch of the min wins, and the hand value.
FIGURE2_CASES = {
    "bundled": ((9, 2, 1, 3, 0.8), "explore", 2 + 0.8 * 4 + 0.2 * 11),  # 7.4 < 9
    "commit-wins": ((5, 2, 1, 3, 0.8), "commit", 5.0),  # explore would cost 6.6
    "p=0": ((9, 2, 1, 3, 0.0), "commit", 9.0),  # explore would cost 13
    "p=1": ((9, 2, 1, 3, 1.0), "explore", 6.0),  # 2 + 4
    "even-odds": ((20, 3, 2, 5, 0.5), "explore", 18.0),  # 3 + 3.5 + 11.5
    "long-detour": ((20, 3, 2, 5, 0.25), "commit", 20.0),  # explore would cost 22
    "non-dyadic": ((10, 1, 2, 3, 0.4), "explore", 1 + 0.4 * 5 + 0.6 * 11),  # 9.6
    "tie": ((5, 1, 1, 1, 0.5), "commit", 5.0),  # explore costs exactly 5 too: commit by contract
}


def _check(tiny: Tiny) -> Plan:
    plan = _plan(tiny)
    g, s, t = plan.task.graph, plan.task.start, plan.task.goal
    assert plan.expected_cost == pytest.approx(tiny.value, abs=TOL), "planner value"
    assert plan.p_success == pytest.approx(tiny.p_success, abs=TOL), "planner P(success)"
    assert plan.optimal is True and plan.planner == "exact"
    bf_value, bf_p = brute_force_value(g, s, t)
    assert bf_value == pytest.approx(tiny.value, abs=TOL), "brute force value"
    assert bf_p == pytest.approx(tiny.p_success, abs=TOL), "brute force P(success)"
    ev = evaluate_policy(plan, check_decision_values=True)
    assert ev.expected_cost == pytest.approx(tiny.value, abs=TOL), "evaluated policy value"
    assert ev.p_success == pytest.approx(tiny.p_success, abs=TOL), "evaluated policy P(success)"
    return plan


@pytest.mark.parametrize("name", list(TINY))
def test_tiny_optimum(name: str) -> None:
    _check(TINY[name]())


@pytest.mark.parametrize("case", list(FIGURE2_CASES))
def test_figure2(case: str) -> None:
    (d1, d2, d3, d4, p), branch, value = FIGURE2_CASES[case]
    tiny = figure2(d1, d2, d3, d4, p)
    assert tiny.value == pytest.approx(value, abs=TOL)  # the table agrees with the paper's formula
    plan = _check(tiny)
    g = plan.task.graph
    a, b, c, d = (g.index[v] for v in "ABCD")
    first = plan.policy.decide(Config(a, 0, 0))
    if branch == "commit":
        assert (first.kind, first.path, first.cost) == ("goal", (a, b), d1)
    else:
        assert (first.kind, first.path, first.cost) == ("explore", (a, c), d2)
        if p > 0:
            opened = plan.policy.decide(Config(c, 1, 1))
            assert (opened.kind, opened.path) == ("goal", (c, d, b))
            assert opened.cost == pytest.approx(d4 + d3)
        if p < 1:
            closed = plan.policy.decide(Config(c, 1, 0))
            assert (closed.kind, closed.path) == ("goal", (c, a, b))
            assert closed.cost == pytest.approx(d2 + d1)


def test_start_is_goal_decisions() -> None:
    plan = _plan(start_is_goal())
    a = plan.task.start
    for on in (0, 1):
        d = plan.policy.decide(Config(a, 1, on))
        assert (d.kind, d.path, d.cost, d.expected_cost) == ("arrived", (a,), 0.0, 0.0)


def test_goal_isolated_decision() -> None:
    plan = _plan(goal_isolated())
    d = plan.policy.decide(Config(plan.task.start, 0, 0))
    assert (d.kind, d.path, d.expected_cost, d.p_success) == ("unreachable", (plan.task.start,), 0.0, 0.0)


def test_unreachable_needs_exploration_decisions() -> None:
    """The agent must walk to B before it may declare the goal unreachable."""
    plan = _plan(unreachable_needs_exploration())
    g = plan.task.graph
    a, b = g.index["A"], g.index["B"]
    first = plan.policy.decide(Config(a, 0, 0))
    assert (first.kind, first.path, first.cost) == ("explore", (a, b), 2.0)
    assert plan.policy.decide(Config(b, 1, 0)).kind == "unreachable"


def test_all_certain_decision() -> None:
    plan = _plan(all_certain())
    g = plan.task.graph
    d = plan.policy.decide(Config(g.index["A"], 0, 0))
    assert d.kind == "goal"
    assert [g.vertex_ids[v] for v in d.path] == ["A", "C", "B", "D"]
    assert d.cost == 4.0


def test_single_switch_at_start_decisions() -> None:
    plan = _plan(single_switch_at_start())
    g = plan.task.graph
    a, b, c = (g.index[v] for v in "ABC")
    assert plan.policy.decide(Config(a, 1, 1)).path == (a, b)
    assert plan.policy.decide(Config(a, 1, 0)).path == (a, c, b)


def test_directed_switch_seen_from_head() -> None:
    """Its head H observes the switch: a decision at H needs it known, and never uses it."""
    plan = _plan(directed_switch_seen_from_head())
    g = plan.task.graph
    h, x, t = (g.index[v] for v in "HXT")
    assert g.incident[h] == 1 and g.incident[t] == 1
    with pytest.raises(InvalidRequest):
        plan.policy.decide(Config(h, 0, 0))
    for on in (0, 1):
        d = plan.policy.decide(Config(h, 1, on))
        assert (d.kind, d.path, d.cost) == ("goal", (h, x, t), 5.0)


def test_pess_inf_opt_finite_decisions() -> None:
    plan = _plan(pess_inf_opt_finite())
    g = plan.task.graph
    a, b, c, d = (g.index[v] for v in "ABCD")
    assert plan.policy.decide(Config(a, 0, 0)).path == (a, b)
    assert plan.policy.decide(Config(b, 1, 0)).kind == "unreachable"
    assert plan.policy.decide(Config(b, 1, 1)).path == (b, c)
    assert plan.policy.decide(Config(c, 3, 1)).kind == "unreachable"
    last = plan.policy.decide(Config(c, 3, 3))
    assert (last.kind, last.path) == ("goal", (c, d))


# ---- plans people read -----------------------------------------------------------------------


def _figure2_plan() -> Plan:
    out = ExactPlanner().plan(Task.by_ids(load_map(FIGURE2), "A", "B"))
    assert isinstance(out, Plan)
    return out


def test_figure2_bundled_map_value() -> None:
    """The bundled map is Figure 2 with d1 = 9, d2 = 2, d4 = 3, d3 = 1, p = 0.8: 7.4."""
    plan = _figure2_plan()
    assert plan.expected_cost == pytest.approx(2 + 0.8 * 4 + 0.2 * 11, abs=TOL)
    assert evaluate_policy(plan).expected_cost == pytest.approx(7.4, abs=TOL)


def test_figure2_plan_text() -> None:
    assert render_text(plan_tree(_figure2_plan())) == (
        "go C (cost 2); observe C-D:\n"
        "  if C-D open (p=0.8): go D, B (cost 4): arrive\n"
        "  else (p=0.2): go A, B (cost 11): arrive"
    )


def test_figure2_plan_json() -> None:
    tree = plan_tree(_figure2_plan())
    assert {k: tree[k] for k in ("at", "kind", "path", "cost", "p_success")} == {
        "at": "A",
        "kind": "explore",
        "path": ["A", "C"],
        "cost": 2.0,
        "p_success": 1.0,
    }
    assert tree["expected_cost"] == pytest.approx(7.4, abs=TOL)
    obs = tree["then"]
    assert (obs["at"], obs["observe"]) == ("C", ["C-D"])
    branches = [
        (b["open"], b["closed"], b["probability"], b["then"]["kind"], b["then"]["path"], b["then"]["cost"])
        for b in obs["branches"]
    ]
    assert branches == [
        (["C-D"], [], 0.8, "goal", ["C", "D", "B"], 4.0),
        ([], ["C-D"], pytest.approx(0.2), "goal", ["C", "A", "B"], 11.0),
    ]
    json.dumps(tree)  # JSON-ready


def test_plan_text_with_start_observation() -> None:
    plan = _plan(single_switch_at_start())
    assert render_text(plan_tree(plan)) == (
        "at A, observe A-B:\n"
        "  if A-B open (p=0.7): go B (cost 1): arrive\n"
        "  else (p=0.3): go C, B (cost 4): arrive"
    )


# ---- determinism across hash seeds -----------------------------------------------------------


def _grid_map() -> dict[str, Any]:
    """A 3x3 grid of unit edges with four doors: many equal-cost ties, ids not in sorted order."""
    ids = ["n21", "n00", "n12", "n02", "n20", "n11", "n01", "n22", "n10"]
    doors = {("n00", "n01"), ("n11", "n12"), ("n11", "n21"), ("n12", "n22")}
    edges: list[tuple[Any, ...]] = []
    switches: list[tuple[Any, ...]] = []
    for r in range(3):
        for c in range(3):
            for r2, c2 in ((r + 1, c), (r, c + 1)):
                if r2 < 3 and c2 < 3:
                    u, v = f"n{r}{c}", f"n{r2}{c2}"
                    if (u, v) in doors:
                        switches.append((u, v, 0.5, 1))
                    else:
                        edges.append((u, v, 1))
    raw = _map("", edges, switches)
    raw["vertices"] = [{"id": i} for i in ids]
    return raw


def _plan_json(path: Path, start: str, goal: str, hashseed: str) -> dict[str, Any]:
    env = dict(os.environ, PYTHONHASHSEED=hashseed)
    cmd = [
        sys.executable,
        "-m",
        "planner_svc.cli",
        "plan",
        str(path),
        "--from",
        start,
        "--to",
        goal,
        "--json",
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    report: dict[str, Any] = json.loads(proc.stdout)
    report.pop("seconds")
    return report


@pytest.mark.parametrize("which", ["figure2", "grid"])
def test_same_plan_for_any_hash_seed(which: str, tmp_path: Path) -> None:
    if which == "figure2":
        path, start, goal = FIGURE2, "A", "B"
    else:
        path, start, goal = tmp_path / "grid.json", "n00", "n22"
        path.write_text(json.dumps(_grid_map()))
    a = _plan_json(path, start, goal, "0")
    b = _plan_json(path, start, goal, "12345")
    assert a == b
    assert a["status"] == "solved" and a["optimal"] is True

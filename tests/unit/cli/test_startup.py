"""A plan of a small map starts without numba, numpy or networkx, and answers exactly as the
compiled kernels do (issue 13: start-up CPU).

``planner-svc plan`` first runs the exact planner's Python twin
(:func:`planner_svc.planning.exact.python_twin`), whose map-wide Dijkstra
(:func:`planner_svc.planning.keygraph.map_dijkstra_py`) and graph helpers (trap-freedom, relevant
switches) are plain Python.  Each is compared here with an independent implementation: the
compiled kernels (``jit=True``) and networkx, on seeded random maps (``tests/randmaps.py``),
bit for bit (``==`` on floats, not ``approx``).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from planner_svc.model import UGraph
from planner_svc.model.generate import delaunay_map, grid_with_doors
from planner_svc.planning import kernels
from planner_svc.planning.base import BudgetExceeded, Plan, Task
from planner_svc.planning.exact import (
    COMMIT,
    REL_TOL,
    STOP,
    ExactPlanner,
    python_twin,
    relevant_switches,
    trap_free,
)
from planner_svc.planning.keygraph import map_dijkstra_py
from planner_svc.planning.plantree import plan_tree
from planner_svc.planning.registry import get_planner
from tests.paths import EXAMPLES
from tests.randmaps import random_case

KINDS = ({}, {"one_way": 0.5}, {"one_way": 0.6, "sinks": 1})


def _cases(n: int) -> list[tuple[int, dict[str, float]]]:
    return [(seed, kw) for seed in range(n) for kw in KINDS]


def test_the_exact_planner_shares_the_kernels_constants() -> None:
    assert (COMMIT, STOP, REL_TOL) == (kernels.COMMIT, kernels.STOP, kernels.REL_TOL)


# --- the map-wide Dijkstra ------------------------------------------------------------------


def _dijkstra_both(graph: UGraph, src: int, blocked: list[bool]) -> None:
    ptr, to, wt = graph.certain_csr()
    dist = np.empty(graph.n_vertices)
    pred = np.empty(graph.n_vertices, dtype=np.int64)
    kernels.map_dijkstra(
        np.asarray(ptr, dtype=np.int64),
        np.asarray(to, dtype=np.int64),
        np.asarray(wt, dtype=np.float64),
        src,
        dist,
        pred,
        np.asarray(blocked, dtype=np.bool_),
    )
    d, p = map_dijkstra_py(ptr, to, wt, src, blocked)
    assert d == dist.tolist() and p == pred.tolist()


@pytest.mark.parametrize("seed", range(60))
def test_the_python_dijkstra_is_the_compiled_one_bit_for_bit(seed: int) -> None:
    case = random_case(seed, one_way=0.4)
    g = case.graph
    blocked = [(v * 7 + seed) % 3 == 0 for v in range(g.n_vertices)]
    for src in range(g.n_vertices):
        _dijkstra_both(g, src, blocked)
        _dijkstra_both(g, src, [False] * g.n_vertices)


@pytest.mark.parametrize("seed", range(4))
def test_the_python_dijkstra_on_larger_maps(seed: int) -> None:
    """Delaunay maps with irrational weights (Euclidean lengths) and many equal-length ties on grids."""
    for g in (UGraph(delaunay_map(120, seed=seed)[0]), UGraph(grid_with_doors(9, 9, 4, seed=seed))):
        blocked = [v % 5 == 0 for v in range(g.n_vertices)]
        for src in range(0, g.n_vertices, 7):
            _dijkstra_both(g, src, blocked)


def test_a_key_graph_is_the_same_built_either_way(monkeypatch: pytest.MonkeyPatch) -> None:
    from planner_svc.planning import keygraph

    for seed in range(40):
        case = random_case(seed, one_way=0.3)
        py = keygraph.KeyGraph(case.graph, case.start, case.goal)
        with monkeypatch.context() as m:
            m.setattr(keygraph, "PY_DIJKSTRA_MAX_WORK", -1)
            jit = keygraph.KeyGraph(case.graph, case.start, case.goal)
        assert isinstance(jit._preds[0], np.ndarray) and isinstance(py._preds[0], list)
        assert py.certain == jit.certain and py.certain_rev == jit.certain_rev, case.dump()
        assert [list(p) for p in py._preds] == [p.tolist() for p in jit._preds]  # type: ignore[union-attr]
        assert np.array_equal(py.certain_matrix, jit.certain_matrix)
        assert py.certain_matrix.dtype == jit.certain_matrix.dtype == np.float64


# --- trap-freedom and relevant switches, against networkx ----------------------------------


def _nx_trap_free(graph: UGraph) -> bool:
    idx = graph.index
    one_way = [(idx[e.source], idx[e.target]) for e in graph.spec.edges if e.directed]
    one_way += [(s.u, s.v) for s in graph.switches if s.directed]
    g = nx.DiGraph()
    g.add_nodes_from(range(graph.n_vertices))
    for v, out in enumerate(graph.certain_out):
        for w, _ in out:
            g.add_edge(v, w)
    comp = {v: i for i, members in enumerate(nx.strongly_connected_components(g)) for v in members}
    return all(comp[u] == comp[v] for u, v in one_way)


def _nx_relevant(graph: UGraph, start: int, goal: int) -> list[int]:
    if start == goal:
        return []
    g = nx.Graph()
    g.add_nodes_from(range(graph.n_vertices))
    for v, out in enumerate(graph.certain_out):
        for w, _ in out:
            g.add_edge(v, w)
    for s in graph.switches:
        g.add_edge(s.u, s.v)
    if not nx.has_path(g, start, goal):
        return []
    g.add_edge(start, goal)
    for comp in nx.biconnected_component_edges(g):
        edges = {(min(a, b), max(a, b)) for a, b in comp}
        if (min(start, goal), max(start, goal)) in edges:
            return [s.index for s in graph.switches if (min(s.u, s.v), max(s.u, s.v)) in edges]
    return []


def test_graph_helpers_equal_networkx_on_random_maps() -> None:
    kinds = {True: 0, False: 0}
    dropped = 0
    for seed, kw in _cases(400):
        case = random_case(seed, **kw)
        g = case.graph
        tf = trap_free(g)
        assert tf == _nx_trap_free(g), case.dump()
        kinds[tf] += 1
        for start, goal in ((case.start, case.goal), (0, g.n_vertices - 1), (g.n_vertices - 1, 0)):
            mine = relevant_switches(g, start, goal)
            assert mine == _nx_relevant(g, start, goal), case.dump()
            dropped += g.n_switches - len(mine)
    assert min(kinds.values()) > 100 and dropped > 100, "the maps must exercise both answers"


def test_relevant_switches_on_larger_maps_equal_networkx() -> None:
    for seed in range(3):
        g = UGraph(delaunay_map(150, seed=seed, switches=40)[0])
        for start, goal in ((0, g.n_vertices - 1), (3, 77), (10, 11)):
            assert relevant_switches(g, start, goal) == _nx_relevant(g, start, goal)


# --- the exact planner's Python twin ---------------------------------------------------------


def _answer(out: object) -> tuple[object, ...]:
    if isinstance(out, BudgetExceeded):
        return ("budget", out.states_expanded, out.budget)
    assert isinstance(out, Plan)
    tree = plan_tree(out, 10**6)
    return (
        out.expected_cost,
        out.p_success,
        out.cost_if_success,
        out.optimal,
        out.states_expanded,
        out.objective,
        json.dumps(tree, sort_keys=True),
    )


def test_the_twin_answers_as_the_compiled_search_bit_for_bit() -> None:
    """Values, P(success), the whole printed plan tree and the expansion count, on 1800 random
    tasks for each objective; and budget outcomes at budgets the search actually reaches."""
    twins = 0
    budgets = 0
    for seed, kw in _cases(600):
        case = random_case(seed, **kw)
        task = Task(case.graph, case.start, case.goal)
        for objective in ("safe", "A"):
            compiled = ExactPlanner(objective, jit=True)
            twin = python_twin(compiled, task)
            if twin is None:
                continue
            twins += 1
            assert twin.jit is False
            full = compiled.plan(task)
            assert _answer(twin.plan(task)) == _answer(full), case.dump()
            if full.states_expanded >= 2:  # (most random tasks now need one or two expansions)
                budget = full.states_expanded // 2
                a, b = twin.plan(task, budget), compiled.plan(task, budget)
                assert isinstance(b, BudgetExceeded)
                assert _answer(a) == _answer(b), case.dump()
                budgets += 1
    assert twins > 2000 and budgets > 100, (twins, budgets)


def test_no_twin_where_the_safe_search_runs() -> None:
    """One-way traps: the safe objective's own search (SafeSolver in Python: other expansion
    counts), so no twin; objective A has one everywhere; other planners never do."""
    none = 0
    for seed in range(200):
        case = random_case(seed, one_way=0.6, sinks=1)
        task = Task(case.graph, case.start, case.goal)
        if not trap_free(case.graph):
            assert python_twin(ExactPlanner("safe"), task) is None
            none += 1
        assert python_twin(ExactPlanner("A"), task) is not None
        assert python_twin(get_planner("optimistic"), task) is None
    assert none > 50


# --- the command line -------------------------------------------------------------------------


def _plan_cli(args: list[str]) -> tuple[dict[str, object], dict[str, object]]:
    """``planner-svc plan ARGS --json`` in a fresh process: (its exit code and which heavy
    modules it imported, its report without ``seconds``)."""
    code = (
        "import json, sys\n"
        "from planner_svc import cli\n"
        "rc = cli.main(sys.argv[1:])\n"
        "heavy = ('numba', 'numpy', 'networkx', 'yaml', 'zenoh', 'mcap')\n"
        "heavy = sorted(m for m in heavy if m in sys.modules)\n"
        "print(json.dumps({'rc': rc, 'heavy': heavy}), file=sys.stderr)\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code, "plan", *args, "--json"], capture_output=True, text=True, timeout=600
    )
    meta = json.loads(res.stderr.strip().splitlines()[-1])
    report = json.loads(res.stdout)
    report.pop("seconds")
    return meta, report


def _compiled_report(path: Path, start: str, goal: str, budget: int | None, **kw: str) -> dict[str, object]:
    """The same report from the planner as the registry builds it, without the Python attempt
    (compiled kernels unless the suite runs with ``PLANNER_SVC_NO_JIT=1``)."""
    from planner_svc.cli.plan import DEFAULT_PLAN_BUDGET, plan_report
    from planner_svc.model.mapfile import load_map

    report = plan_report(
        load_map(path), start, goal, "exact", budget or DEFAULT_PLAN_BUDGET, 40, quick=False, **kw
    )
    report.pop("seconds")
    return json.loads(json.dumps(report))  # type: ignore[no-any-return]


@pytest.mark.parametrize(
    ("name", "start", "goal", "objective"),
    [
        ("figure2.json", "A", "B", "safe"),
        ("office.json", "lobby", "lab", "safe"),
        ("test00_5.graph", "1", "5", "safe"),
        ("figure2.json", "A", "B", "A"),
    ],
)
def test_plan_of_a_small_map_imports_no_numba_and_prints_the_compiled_answer(
    name: str, start: str, goal: str, objective: str
) -> None:
    path = EXAMPLES / name
    meta, report = _plan_cli([str(path), "--from", start, "--to", goal, "--objective", objective])
    assert meta == {"rc": 0, "heavy": []}
    assert report == _compiled_report(path, start, goal, None, objective=objective)


def test_plan_beyond_the_quick_attempt_uses_the_kernels_and_the_same_answer() -> None:
    """test00_8 needs 1712 expansions (3729 before the disjoint-paths bound of issue 19, 3508
    before item 6's closed form and first-move bound), more than the Python attempt's 500:
    compiled, and the
    expansions reported are the compiled search's alone (as without the attempt)."""
    path = EXAMPLES / "test00_8.graph"
    meta, report = _plan_cli([str(path)])
    assert meta["rc"] == 0 and "numba" in meta["heavy"]  # type: ignore[operator]
    assert report == _compiled_report(path, "1", "8", None)
    assert report["states_expanded"] == 1712 > 500


def test_a_budget_below_the_quick_attempt_is_the_compiled_budget_outcome() -> None:
    path = EXAMPLES / "test00_8.graph"
    meta, report = _plan_cli([str(path), "--budget", "100"])
    assert meta == {"rc": 3, "heavy": []}
    assert report == _compiled_report(path, "1", "8", 100)
    assert report["status"] == "budget_exceeded" and report["states_expanded"] == 100

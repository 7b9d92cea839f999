"""The exact search's lower bound without a known-open path (issue 19 item 6).

``SD_opt * (1 - prod(1 - P(path i open)))`` over switch-disjoint paths is admissible only if
that product term is a lower bound on P(solvable).  Checked against P(solvable) counted world
by world (every status vector of the unknown switches, its probability, and plain
reachability over the open ones: nothing of the search involved), and the whole bound against
the configuration's exact value.  On CTP instances (every connection a switch) it is the bound
that matters: more than one path usually exists, so it is larger than the single most
reliable path's probability, which the test also checks on a public instance.
"""

from __future__ import annotations

import math
import random

from planner_svc.model.mapfile import load_map
from planner_svc.planning.exact import PySolver, relevant_switches, trap_free
from planner_svc.planning.keygraph import INF, KeyGraph
from tests.paths import EXAMPLES
from tests.randmaps import random_case


def _p_solvable(kg: KeyGraph, pos: int, known: int, on: int) -> float:
    """P(goal reachable from ``pos``) summed over the worlds consistent with ``(known, on)``."""
    unknown = [s for s in range(kg.n_switches) if not known >> s & 1]
    total = 0.0
    for sub in range(1 << len(unknown)):
        q = 1.0
        open_ = on
        for b, s in enumerate(unknown):
            if sub >> b & 1:
                q *= kg.p_open[s]
                open_ |= 1 << s
            else:
                q *= 1.0 - kg.p_open[s]
        if q > 0.0 and _reaches(kg, pos, open_):
            total += q
    return total


def _reaches(kg: KeyGraph, src: int, open_: int) -> bool:
    seen = {src}
    todo = [src]
    while todo:
        u = todo.pop()
        if u == kg.goal:
            return True
        nxt = [j for j in range(kg.n) if kg.certain[u][j] < INF]
        nxt += [j for j, _w, s in kg.switch_adj[u] if open_ >> s & 1]
        for j in nxt:
            if j not in seen:
                seen.add(j)
                todo.append(j)
    return False


def _configs(kg: KeyGraph, rng: random.Random, count: int) -> list[tuple[int, int, int]]:
    out = [(kg.start, 0, 0)]
    for _ in range(count):
        known = rng.getrandbits(kg.n_switches) if kg.n_switches else 0
        on = known & (rng.getrandbits(kg.n_switches) if kg.n_switches else 0)
        out.append((rng.randrange(kg.n), known, on))
    return out


def test_the_disjoint_paths_bound_never_exceeds_p_solvable_on_random_maps() -> None:
    checked = 0
    strict = 0
    for seed in range(300):
        case = random_case(seed)
        g = case.graph
        if case.start == case.goal or not trap_free(g):
            continue
        kg = KeyGraph(g, case.start, case.goal)
        solver = PySolver(kg, None, True)
        full = (1 << kg.n_switches) - 1
        for pos, known, on in _configs(kg, random.Random(seed), 6):
            lb = solver._disjoint_reliability(pos, full & ~(known & ~on), on)
            truth = _p_solvable(kg, pos, known, on)
            assert lb <= truth + 1e-12, (seed, pos, known, on, lb, truth)
            assert (lb > 0.0) == (truth > 0.0), (seed, pos, known, on, lb, truth)
            checked += 1
            strict += lb < truth - 1e-9
    assert checked > 500 and strict > 0, (checked, strict)  # not everywhere equal (small maps: few)


def test_the_bound_is_admissible_against_the_exact_value() -> None:
    checked = 0
    for seed in range(300):
        case = random_case(seed)
        g = case.graph
        if case.start == case.goal or not trap_free(g):
            continue
        kg = KeyGraph(g, case.start, case.goal)
        for pos, known, on in _configs(kg, random.Random(1000 + seed), 4):
            h = PySolver(kg, None, True).heuristic(pos, known, on)
            v = PySolver(kg, None, True).solve(pos, known, on, INF)
            assert v[1]
            assert h[0] <= v[0] * (1 + 1e-12) + 1e-12, (seed, pos, known, on, h, v)
            checked += 1
    assert checked > 300, checked


def test_on_a_ctp_instance_more_than_one_path_counts() -> None:
    g = load_map(EXAMPLES / "test00_8.graph")
    start, goal = 0, g.n_vertices - 1
    kg = KeyGraph(g, start, goal, switches=relevant_switches(g, start, goal))
    solver = PySolver(kg, None, True)
    full = (1 << kg.n_switches) - 1
    lb = solver._disjoint_reliability(kg.start, full, 0)
    # the most reliable single path, by brute force over simple paths of the key graph
    best = 0.0
    stack: list[tuple[int, int, float]] = [(kg.start, 1 << kg.start, 1.0)]
    while stack:
        u, seen, p = stack.pop()
        if u == kg.goal:
            best = max(best, p)
            continue
        for j, _w, s in kg.switch_adj[u]:
            if not seen >> j & 1:
                stack.append((j, seen | 1 << j, p * kg.p_open[s]))
    assert best > 0.0
    assert lb > best * 1.05  # strictly better than the bound before issue 19
    assert lb <= _p_solvable(kg, kg.start, 0, 0) + 1e-12
    assert math.isfinite(lb)

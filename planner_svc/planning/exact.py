"""The exact planner: Qi & Poole's optimal policy, found by bounded best-first search.

Theory of operation
-------------------
A *controlled configuration* is a position whose incident switches are all known, plus the
knowledge ``(known, on)``.  Its value ``V`` (objective A, Algorithm A1's equation (4)) is:

- ``0`` if the goal is unreachable in the optimistic graph (a *bad terminal*: stop, proven);
- ``SD_pess(pos, goal)`` if that equals ``SD_opt(pos, goal)`` (a *good terminal*);
- otherwise the minimum over the actions of ``cost + E[V(next)]``: *commit* (walk the
  pessimistic shortest path to the goal, if there is one) or *explore u* for a key vertex
  ``u`` with unknown incident switches that the pessimistic graph reaches (walk there at cost
  ``SD_pess(pos, u)``, observe, continue from each outcome with its probability).

As in the paper's generic transitions, an action's path never passes through a vertex with
unknown switches (an agent passing it would learn them, which can change what it must do):
such a vertex is a target, not a waypoint.  Every explore action reveals at least one switch,
so the configurations form a DAG of depth <= #switches.

Instead of evaluating that whole DAG (Algorithm A1), :func:`solve` (compiled, in
:mod:`~planner_svc.planning.kernels`; :class:`PySolver` is the same algorithm in Python) is a
depth-first branch and bound over it, in the style of AO* with caching:

1. **Lower bounds** ``h``: 0 at bad terminals, the value at good terminals, ``SD_opt`` when a
   pessimistic path exists (every world is then solvable and costs at least ``SD_opt``), else
   ``d_first + P_lb * (SD_opt - d_first)``: ``P_lb = 1 - prod(1 - P(path i open))`` over
   switch-disjoint paths found greedily, most reliable first (independent events, so a lower
   bound on ``P(solvable)``; every solvable world costs at least ``SD_opt``), and ``d_first``
   the distance to the nearest key with unknown switches (every world, the unsolvable ones
   too, pays at least that first move; 0 where the position itself is unobserved).
   Admissible (``h <= V``) on trap-free maps (:func:`trap_free`); elsewhere ``h = 0``.
   (Before issue 19 only the most reliable path counted and ``d_first`` was 0: test07_11
   needed 4.5 M expansions, 1.36 M since.)  A non-terminal configuration with **one unknown
   switch** is solved in closed form (:func:`kernels.last_switch`: both outcomes of every
   explore action are terminals), without an expansion unless it is asked for itself.
2. **Upper bounds**: the commit value ``SD_pess``, then the best action found so far.
3. **Pruning**: actions are tried in order of their lower bound ``cost + sum q*h(child)``; one
   whose bound is not below the best value so far (or the caller's bound) is never expanded.
   A child is searched with the bound that would still let its action win; a child that
   cannot beat it returns a lower bound, which is cached and re-used.
4. **Caching**: each configuration's exact value or best known lower bound is memoised.
5. **Irrelevant switches** are dropped before the search (on trap-free maps): a switch that lies on no simple
   start-goal path of the optimistic graph (it is in another biconnected block than the
   start-goal connection) can never shorten or enable a route, and observing it is free.

The result is exactly the optimum of Algorithm A1 (proven: every pruned action's lower bound
is at least the chosen value); tests check it against a brute-force DP and a world-by-world
evaluation of the policy.

Tie-breaking (documented contract): *commit* wins unless an explore action is better by more
than ``1e-12`` relative; among explore actions the first found wins, in the order of (lower
bound, map order of the vertex).  Everything is enumerated in fixed orders, so values and
decisions are reproducible bit for bit, for any ``PYTHONHASHSEED``.

Budget: ``states_expanded`` counts expansions (re-expansions included); a search that reaches
the budget stops and returns :class:`~planner_svc.planning.base.BudgetExceeded`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from planner_svc.errors import Cancelled, InvalidRequest
from planner_svc.model.knowledge import Config, Knowledge
from planner_svc.model.ugraph import UGraph
from planner_svc.planning.base import (
    BudgetExceeded,
    CancelFlag,
    Decision,
    Plan,
    PlanOutcome,
    Task,
    check_stop,
    no_stop,
    outcome_list,
    require_observed,
    start_outcomes,
    stop_array,
)
from planner_svc.planning.keygraph import INF, KeyGraph
from planner_svc.planning.safe import Budget as SafeBudget
from planner_svc.planning.safe import SafeSolver, if_success

if TYPE_CHECKING:
    import numpy as np

# numpy, numba and the kernels (planning.kernels) are imported only by the compiled solver (and
# networkx never): a plan of a small map on the Python search (planner_svc.cli) starts without
# them.  These constants equal the kernels' (tests/unit/cli/test_startup.py checks).
COMMIT = -1
STOP = -2
REL_TOL = 1e-12
MAX_JIT_SWITCHES = 62
Entry = tuple[float, bool, float, int]


def trap_free(graph: UGraph) -> bool:
    """True if no agent can strand itself: every one-way connection ``u -> v`` (certain or not)
    has a certain way back from ``v`` to ``u``, so reachability is symmetric in every world.

    Undirected maps are always trap-free.  Only on trap-free maps are the lower bounds of the
    search admissible (objective A charges nothing once the goal is proven unreachable, so an
    agent that can trap itself may "give up" cheaply) and may irrelevant switches be dropped.
    """
    idx = graph.index
    one_way = [(idx[e.source], idx[e.target]) for e in graph.spec.edges if e.directed]
    one_way += [(u, v) for s in graph.switches for u, v, _, directed in s.lanes if directed]
    if not one_way:
        return True
    comp = _strong_components(graph.n_vertices, [[w for w, _ in out] for out in graph.certain_out])
    return all(comp[u] == comp[v] for u, v in one_way)


def _strong_components(n: int, succ: list[list[int]]) -> list[int]:
    """A component number per vertex: equal exactly for mutually reachable vertices (Kosaraju's
    two depth-first passes, iterative; plain Python, checked against networkx's
    ``strongly_connected_components`` in tests/unit/cli/test_startup.py)."""
    order: list[int] = []
    seen = [False] * n
    for root in range(n):
        if seen[root]:
            continue
        seen[root] = True
        stack = [(root, 0)]
        while stack:
            v, i = stack[-1]
            if i < len(succ[v]):
                stack[-1] = (v, i + 1)
                w = succ[v][i]
                if not seen[w]:
                    seen[w] = True
                    stack.append((w, 0))
            else:
                stack.pop()
                order.append(v)
    pred: list[list[int]] = [[] for _ in range(n)]
    for v in range(n):
        for w in succ[v]:
            pred[w].append(v)
    comp = [-1] * n
    label = 0
    for root in reversed(order):
        if comp[root] >= 0:
            continue
        comp[root] = label
        todo = [root]
        while todo:
            v = todo.pop()
            for w in pred[v]:
                if comp[w] < 0:
                    comp[w] = label
                    todo.append(w)
        label += 1
    return comp


def relevant_switches(graph: UGraph, start: int, goal: int) -> list[int]:
    """The switches that lie on some simple start-goal path of the optimistic graph.

    In the undirected optimistic graph plus a virtual start-goal edge, the edges on simple
    start-goal paths are exactly those in the virtual edge's biconnected component.  Directed
    connections are treated as undirected here, which can only keep more switches.  (Plain
    Python, no networkx: tests/unit/cli/test_startup.py checks it against networkx's
    ``biconnected_component_edges`` on random maps.)
    """
    if start == goal:
        return []
    n = graph.n_vertices
    nbrs: list[set[int]] = [set() for _ in range(n)]
    for v, out in enumerate(graph.certain_out):
        for w, _ in out:
            if v != w:
                nbrs[v].add(w)
                nbrs[w].add(v)
    for s in graph.switches:
        for u, v, _, _ in s.lanes:
            if u != v:
                nbrs[u].add(v)
                nbrs[v].add(u)
    if not _connected(nbrs, start, goal):
        return []
    nbrs[start].add(goal)
    nbrs[goal].add(start)
    block = _block_of(nbrs, start, goal)
    return [s.index for s in graph.switches if any((min(u, v), max(u, v)) in block for u, v, _, _ in s.lanes)]


def _connected(nbrs: list[set[int]], a: int, b: int) -> bool:
    seen = {a}
    todo = [a]
    while todo:
        v = todo.pop()
        if v == b:
            return True
        for w in nbrs[v]:
            if w not in seen:
                seen.add(w)
                todo.append(w)
    return False


def _block_of(nbrs: list[set[int]], root: int, other: int) -> set[tuple[int, int]]:
    """The edges ``(min, max)`` of the biconnected component that holds the edge root-other:
    Hopcroft and Tarjan's depth-first search with an edge stack, iterative, from ``root``."""
    adj = [sorted(x) for x in nbrs]
    disc = [-1] * len(adj)
    low = [0] * len(adj)
    disc[root] = low[root] = 0
    clock = 1
    edges: list[tuple[int, int]] = []
    stack: list[tuple[int, int, int]] = [(root, -1, 0)]  # (vertex, parent, next neighbour index)
    want = (min(root, other), max(root, other))
    while stack:
        v, parent, i = stack[-1]
        if i < len(adj[v]):
            stack[-1] = (v, parent, i + 1)
            w = adj[v][i]
            if w == parent:
                continue
            if disc[w] < 0:
                disc[w] = low[w] = clock
                clock += 1
                edges.append((v, w))
                stack.append((w, v, 0))
            elif disc[w] < disc[v]:  # a back edge
                low[v] = min(low[v], disc[w])
                edges.append((v, w))
            continue
        stack.pop()
        if not stack:
            break
        u = stack[-1][0]
        low[u] = min(low[u], low[v])
        if low[v] >= disc[u]:  # u separates v's subtree: its edges so far form one block
            block: set[tuple[int, int]] = set()
            while True:
                a, b = edges.pop()
                block.add((min(a, b), max(a, b)))
                if (a, b) == (u, v):
                    break
            if want in block:
                return block
    return set()  # pragma: no cover - the edge root-other is in some block


class _Budget(Exception):
    pass


@dataclass(slots=True)
class _Cand:
    """An explore action of :meth:`PySolver.solve`: its bound, target, children once refined."""

    bound: float
    u: int
    children: list[tuple[float, int, int, float]] | None = None
    finished: bool = False


class PySolver:
    """The search of :func:`kernels.solve` in plain Python (reference, and maps with > 62 switches)."""

    def __init__(self, kg: KeyGraph, budget: int | None, safe: bool = True) -> None:
        self.kg = kg
        self.safe = safe
        self.budget = budget
        self.stop: CancelFlag | None = None
        self.expanded = 0
        self.all_mask = (1 << kg.n_switches) - 1
        self.possible = self.all_mask  # objective A: every unknown switch may be open
        self.memo: dict[tuple[int, int, int], Entry] = {}
        self.logp = [(-math.log(p) if p > 0 else INF) for p in kg.p_open]
        self.closed: set[tuple[int, int, int]] = set()  # entries found by _last_switch
        self.counted: set[tuple[int, int, int]] = set()  # those counted as an expansion

    def set_stop(self, stop: CancelFlag | None) -> None:
        """The cancel flag the following searches poll at every expansion (``None``: none)."""
        self.stop = stop

    def _disjoint_reliability(self, src: int, usable: int, on: int) -> float:
        """:func:`kernels.key_disjoint_reliability`: ``1 - prod(1 - P(path open))`` over
        switch-disjoint paths, each the most reliable one left (the same float operations)."""
        kg = self.kg
        n = kg.n
        closed = 1.0
        while True:
            dist = [INF] * n
            done = [False] * n
            via = [-1] * n
            hop = [-1] * n
            dist[src] = 0.0
            for _ in range(n):
                u, du = -1, INF
                for j in range(n):
                    if not done[j] and dist[j] < du:
                        du, u = dist[j], j
                if u < 0 or u == kg.goal:
                    break
                done[u] = True
                row = kg.certain[u]
                for j in range(n):
                    if row[j] < INF and du < dist[j]:
                        dist[j] = du
                        via[j] = u
                        hop[j] = -1
                for j, _w, s in kg.switch_adj[u]:
                    if usable >> s & 1:
                        nd = du + (0.0 if on >> s & 1 else self.logp[s])
                        if nd < dist[j]:
                            dist[j] = nd
                            via[j] = u
                            hop[j] = s
            d = dist[kg.goal]
            if d == INF:
                break
            closed *= 1.0 - math.exp(-d)
            v = kg.goal
            cut = 0
            while v != src:
                s = hop[v]
                if s >= 0 and not on >> s & 1:
                    cut |= 1 << s
                v = via[v]
            if closed == 0.0 or cut == 0:
                break
            usable &= ~cut
        return 1.0 - closed

    def _frontier(self, pos: int, known: int, on: int) -> float:
        """:func:`kernels.key_frontier`: the distance to the nearest key with unknown switches."""
        kg = self.kg
        dist = kg.shortest(pos, on, known)[0]
        d = INF
        for u in range(kg.n):
            if kg.incident[u] & ~known and dist[u] < d:
                d = dist[u]
        return 0.0 if d == INF else d

    def _last_switch(self, pos: int, known: int, on: int, s_bit: int) -> Entry:
        """:func:`kernels.last_switch`: the exact entry of a configuration with one unknown switch."""
        kg = self.kg
        q_open = kg.p_open[s_bit.bit_length() - 1]
        q_closed = 1.0 - q_open
        # commit walks the shortest known-open path that passes no other key observing the
        # switch (as :meth:`solve` and :meth:`ExactPolicy.decide` do), not the unrestricted
        # pessimistic one, which may pass such a key (where the agent stops to observe)
        to_u = kg.shortest(pos, on, known)[0]
        dg = to_u[kg.goal]
        best, best_ps, best_act = (dg, 1.0, COMMIT) if dg < INF else (INF, 0.0, STOP)
        for u in range(kg.n):
            du = to_u[u]
            if du == INF or not kg.incident[u] & s_bit:
                continue
            total = 0.0
            ps = 0.0
            if q_closed > 0.0:
                v = kg.shortest(u, on)[0][kg.goal]
                if v < INF:
                    total += q_closed * v
                    ps += q_closed
            if q_open > 0.0:
                v = kg.shortest(u, on | s_bit)[0][kg.goal]
                if v < INF:
                    total += q_open * v
                    ps += q_open
            val = du + total
            if best == INF or val < best - REL_TOL * max(1.0, abs(best)):
                best, best_ps, best_act = val, ps, u
        return (best, True, best_ps, best_act)

    def heuristic(self, pos: int, known: int, on: int) -> Entry:
        key = (pos, known, on)
        e = self.memo.get(key)
        if e is not None:
            return e
        kg = self.kg
        opt_usable = self.all_mask & ~(known & ~on)
        d_opt = kg.shortest(pos, opt_usable)[0][kg.goal]
        if d_opt == INF:
            e = (0.0, True, 0.0, STOP)
        else:
            d_pess = kg.shortest(pos, on)[0][kg.goal]
            unknown = self.all_mask & ~known
            if d_pess <= d_opt * (1.0 + REL_TOL):
                e = (d_pess, True, 1.0, COMMIT)
            elif unknown != 0 and (unknown & (unknown - 1)) == 0:
                e = self._last_switch(pos, known, on, unknown)
                self.closed.add(key)
            elif not self.safe:
                e = (0.0, False, 0.0, 0)
            elif d_pess < INF:
                e = (d_opt, False, 0.0, 0)
            else:
                p_solvable = self._disjoint_reliability(pos, opt_usable, on)
                d_first = self._frontier(pos, known, on)
                e = (d_first + p_solvable * (d_opt - d_first), False, 0.0, 0)
        self.memo[key] = e
        return e

    def _outcomes(self, unk: int, known: int, on: int) -> list[tuple[float, int, int]]:
        bits = [s for s in range(self.kg.n_switches) if unk >> s & 1]
        out: list[tuple[float, int, int]] = []
        for sub in range(1 << len(bits)):
            q = 1.0
            add = 0
            for b, s in enumerate(bits):
                if sub >> b & 1:
                    q *= self.kg.p_open[s]
                    add |= 1 << s
                else:
                    q *= 1.0 - self.kg.p_open[s]
            if q > 0.0:
                out.append((q, known | unk, on | add))
        return out

    def solve(self, pos: int, known: int, on: int, bound: float, top: bool = True) -> Entry:
        e = self.heuristic(pos, known, on)
        key = (pos, known, on)
        if top and key in self.closed and key not in self.counted:
            # a configuration asked for itself (not a child) and solved in closed form counts
            # one expansion, once: as :func:`kernels.solve` does when it memoises it
            if self.budget is not None and self.expanded >= self.budget:
                raise _Budget
            check_stop(self.stop, "exact search")
            self.expanded += 1
            self.counted.add(key)
            return e
        if e[1] or e[0] >= bound:
            return e
        if self.budget is not None and self.expanded >= self.budget:
            raise _Budget
        check_stop(self.stop, "exact search")
        self.expanded += 1
        kg = self.kg
        dist = kg.shortest(pos, on, known)[0]
        dg = dist[kg.goal]
        best, best_ps, best_act = (dg, 1.0, COMMIT) if dg < INF else (INF, 0.0, STOP)
        to_goal = [0.0] * kg.n
        if self.safe and dg < INF:
            to_goal = kg.shortest_to(kg.goal, self.all_mask & ~(known & ~on))
        cands = [
            _Cand(dist[u] + to_goal[u], u) for u in range(kg.n) if dist[u] < INF and kg.incident[u] & ~known
        ]
        pending = INF
        while True:
            open_ = [c for c in cands if not c.finished]
            if not open_:
                break
            cand = min(open_, key=lambda c: c.bound)  # first minimum: map order on ties
            u = cand.u
            du = dist[u]
            limit = min(best, bound)
            if cand.bound >= limit:
                pending = min(pending, cand.bound)
                break
            if cand.children is None:  # replace the cheap bound by the children's bounds
                outs = self._outcomes(kg.incident[u] & ~known, known, on)
                cand.children = [(q, k, o, self.heuristic(u, k, o)[0]) for q, k, o in outs]
                cand.bound = max(cand.bound, du + sum(q * lb for q, _, _, lb in cand.children))
                continue
            cand.finished = True
            children = cand.children
            lbs = [c[3] for c in children]
            total = sum(c[0] * lb for c, lb in zip(children, lbs, strict=True))
            ok = True
            ps = 0.0
            for i in sorted(range(len(children)), key=lambda i: -children[i][0]):
                q, k, o, _ = children[i]
                rest = total - q * lbs[i]
                r = self.solve(u, k, o, (limit - du - rest) / q, False)
                total = rest + q * r[0]
                lbs[i] = r[0]
                if not r[1]:
                    ok = False
                    break
                ps += q * r[2]
            val = du + total
            if ok and val < limit:
                if best == INF or val < best - REL_TOL * max(1.0, abs(best)):
                    best, best_ps, best_act = val, ps, u
            else:
                pending = min(pending, val)
        if best < bound:
            e = (best, True, best_ps, best_act)
        else:
            e = (max(min(best, pending), e[0]), False, 0.0, 0)
        self.memo[(pos, known, on)] = e
        return e


class JitSolver:
    """The compiled search (:func:`kernels.solve`) behind the same interface as :class:`PySolver`
    (``safe_objective``: as :class:`~planner_svc.planning.safe.SafeSolver`)."""

    def __init__(
        self, kg: KeyGraph, budget: int | None, safe: bool = True, *, safe_objective: bool = False
    ) -> None:
        import numpy as np
        from numba import types
        from numba.typed import Dict

        from planner_svc.planning import kernels

        self.kg = kg
        k = kg.n_switches
        if safe_objective:
            mode = kernels.MODE_SAFE
            self.possible = sum(1 << s for s, p in enumerate(kg.p_open) if p > 0.0)
        else:
            mode = kernels.MODE_TRAP_FREE if safe else kernels.MODE_A
            self.possible = (1 << k) - 1
        p = np.asarray(kg.p_open, dtype=np.float64).reshape(k)
        with np.errstate(divide="ignore"):
            lp = -np.log(p) if k else np.empty(0)
        self.g = (
            np.ascontiguousarray(kg.certain_matrix),
            *self._arcs(kg.certain, kg.switch_adj),
            p,
            lp,
            np.asarray(kg.incident, dtype=np.int64),
            kg.goal,
            (1 << k) - 1,
            np.empty(kg.n),
            np.empty(kg.n, dtype=np.bool_),
            mode,
            *self._reverse(kg),
            self.possible,
            no_stop(),  # g[19]: the cancel flag the kernel polls (set_stop)
        )
        self.memo = Dict.empty(kernels.KEY_TYPE, kernels.VALUE_TYPE)
        self.pmemo = Dict.empty(kernels.KEY_TYPE, types.float64)
        self.stats = np.array([0, -1 if budget is None else budget, 0], dtype=np.int64)

    @staticmethod
    def _arcs(
        certain: list[list[float]], switch_adj: tuple[tuple[tuple[int, float, int], ...], ...]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The key graph's arcs in CSR form (``ptr``, ``to``, ``weight``, ``switch``): per key,
        first its direct certain segments (switch ``-1``) in key order, then its switch arcs.
        The kernels relax them in this order, which is the order of the dense matrix row
        followed by the switches that they replace (a row of a CTP key graph is all ``inf``):
        the same float operations on every reachable entry, so the same distances and paths."""
        import numpy as np

        ap = [0]
        aj: list[int] = []
        aw: list[float] = []
        asw: list[int] = []
        for i, row in enumerate(switch_adj):
            for j, w in enumerate(certain[i]):
                if j != i and w < INF:  # (a key's segment to itself never shortens anything)
                    aj.append(j)
                    aw.append(w)
                    asw.append(-1)
            for j, w, s in row:
                aj.append(j)
                aw.append(w)
                asw.append(s)
            ap.append(len(aj))
        return (
            np.asarray(ap, dtype=np.int64),
            np.asarray(aj, dtype=np.int64),
            np.asarray(aw, dtype=np.float64),
            np.asarray(asw, dtype=np.int64),
        )

    @classmethod
    def _reverse(cls, kg: KeyGraph) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The key graph with every connection reversed (distances *to* a key)."""
        import numpy as np

        return (np.ascontiguousarray(kg.certain_matrix.T), *cls._arcs(kg.certain_rev, kg.switch_radj))

    @property
    def expanded(self) -> int:
        return int(self.stats[0])

    @property
    def budget(self) -> int | None:
        return None if self.stats[1] < 0 else int(self.stats[1])

    @budget.setter
    def budget(self, value: int | None) -> None:
        self.stats[1] = -1 if value is None else value

    def set_stop(self, stop: CancelFlag | None) -> None:
        """The cancel flag the following searches poll (``None``: none)."""
        self.g = (*self.g[:19], stop_array(stop))

    def solve(self, pos: int, known: int, on: int, bound: float) -> Entry:
        from planner_svc.planning import kernels

        r = kernels.solve(pos, known, on, bound, self.g, self.memo, self.stats, -1.0, self.pmemo)
        if self.stats[2]:
            why = self.stats[2]
            self.stats[2] = 0
            if why == kernels.STOPPED:
                raise Cancelled("planning stopped by a cancel (exact search)")
            raise _Budget
        return (float(r[0]), bool(r[1]), float(r[2]), int(r[3]))


Solver = PySolver | JitSolver | SafeSolver


_JIT_DEFAULT = [True]


def set_default_jit(enabled: bool) -> None:
    """Whether planners that are not told (``jit=None``) use the compiled solver.  Called by an
    adapter, never read from the environment here: the test suite's root ``conftest.py`` turns
    it off for ``PLANNER_SVC_NO_JIT=1``, to run every test on the pure-Python solver."""
    _JIT_DEFAULT[0] = bool(enabled)


def make_solver(
    kg: KeyGraph,
    budget: int | None,
    safe: bool = True,
    *,
    safe_objective: bool = False,
    jit: bool | None = None,
) -> Solver:
    """The compiled solver when the switches fit in 62-bit masks, else the Python one
    (:class:`PySolver`, or :class:`~planner_svc.planning.safe.SafeSolver` for ``safe_objective``).

    ``jit=False`` forces the Python solver (tests compare the two); ``None`` follows
    :func:`set_default_jit` (default: compiled).  The answers are the same either way.
    """
    use_jit = _JIT_DEFAULT[0] if jit is None else jit
    if kg.n_switches <= MAX_JIT_SWITCHES and use_jit:
        return JitSolver(kg, budget, safe, safe_objective=safe_objective)
    if safe_objective:
        return SafeSolver(kg, budget)
    return PySolver(kg, budget, safe)


class ExactPolicy:
    """The optimal policy of a solved task; answers any configuration (solving on demand).

    ``possible``: the local switches that can be open in some world (the safe objective leaves
    out those with ``p_open`` 0); by default all.
    """

    def __init__(self, kg: KeyGraph, solver: Solver, possible: int | None = None) -> None:
        self.kg = kg
        self.solver = solver
        self.possible = (1 << kg.n_switches) - 1 if possible is None else possible

    cancellable = True

    def decide(self, config: Config, *, stop: CancelFlag | None = None) -> Decision:
        """The decision at ``config`` (solved on demand if the plan did not reach it; ``stop``
        cancels that search: ``Cancelled``, and the memo keeps only what was proven)."""
        kg = self.kg
        require_observed(kg.graph, config)
        pos = kg.key_of.get(config.pos)
        if pos is None:
            raise InvalidRequest(f"{kg.graph.vertex_ids[config.pos]!r} is not a decision point of this plan")
        known, on = kg.to_local(config.known), kg.to_local(config.on)
        if stop is None:
            v, exact, p, act = self.solver.solve(pos, known, on, INF)
        else:
            self.solver.set_stop(stop)
            try:
                v, exact, p, act = self.solver.solve(pos, known, on, INF)
            finally:
                self.solver.set_stop(None)
        if not exact:
            raise AssertionError("an unbounded search is always exact")
        here = kg.keys[pos]
        if act == STOP:
            return Decision("unreachable", (here,), 0.0, v, p)
        if act == COMMIT and pos == kg.goal:
            return Decision("arrived", (here,), 0.0, 0.0, 1.0)
        restrict: int | None = known
        if act == COMMIT:
            d_opt = kg.shortest(pos, on | (self.possible & ~known))[0][kg.goal]
            if kg.shortest(pos, on)[0][kg.goal] <= d_opt * (1.0 + REL_TOL):
                restrict = None  # a good terminal: any pessimistic shortest path will do
        dist, pred = kg.shortest(pos, on, restrict)
        target = kg.goal if act == COMMIT else act
        path, _ = kg.expand(pred, pos, target)
        return Decision("goal" if act == COMMIT else "explore", tuple(path), dist[target], v, p)


def _runs_safe_search(objective: str, trap_free_map: bool, p_open: tuple[float, ...]) -> bool:
    """Whether the safe objective's own search runs (else objective A's, whose optimum it equals)."""
    return objective == "safe" and not (trap_free_map and all(p > 0.0 for p in p_open))


def python_twin(planner: object, task: Task) -> ExactPlanner | None:
    """An exact planner that plans ``task`` in plain Python exactly as ``planner`` would with
    the compiled kernels, or None if there is no such twin.

    The twin exists when ``planner`` is an :class:`ExactPlanner` and runs objective A's search
    on ``task`` (objective A, or the safe objective where the map is trap-free and every
    relevant door can be open): :class:`PySolver` is that search step for step, so the same
    values, decisions and expansion counts, bit for bit (tests/unit/cli/test_startup.py checks on
    random maps).  Elsewhere the safe objective's Python search (:class:`SafeSolver`) reaches the
    same values by a different route (other expansion counts, so other budget outcomes): no
    twin.  A command line that plans one small map uses the twin to start without numba."""
    if not isinstance(planner, ExactPlanner) or planner.jit is False:
        return None
    g = task.graph
    safe = trap_free(g)
    used = relevant_switches(g, task.start, task.goal) if safe else range(g.n_switches)
    if _runs_safe_search(planner.objective, safe, tuple(g.switches[i].p_open for i in used)):
        return None
    return ExactPlanner(planner.objective, jit=False)


OBJECTIVES = ("safe", "A")
"""The exact planner's objectives: ``safe`` (the default: the highest P(success), then the
lowest expected cost; :mod:`.safe`) and ``A`` (the paper's: the lowest expected cost until the
goal is reached or proven unreachable)."""


class ExactPlanner:
    """Optimal plans for the safe objective (default) or objective A.

    Where no agent can strand itself (:func:`trap_free`) and every relevant switch can be open,
    the two objectives have the same optimum (the safe objective's module doc): both run the
    compiled search of objective A, and give the same values and decisions bit for bit.
    Elsewhere ``safe`` runs :class:`~planner_svc.planning.safe.SafeSolver`, and ``A`` runs the
    compiled search without bounds; its plan is then optimal only among the paper's generic
    transitions (a policy of single-edge moves may strand the agent more cheaply), so
    ``optimal`` is false.
    """

    name = "exact"

    def __init__(self, objective: str = "safe", *, jit: bool | None = None) -> None:
        if objective not in OBJECTIVES:
            raise InvalidRequest(f"unknown objective {objective!r}; choose one of {OBJECTIVES}")
        self.objective = objective
        self.jit = jit  # None: the process default (make_solver)

    def plan(
        self,
        task: Task,
        budget: int | None = None,
        progress: Callable[[Callable[[], int]], None] | None = None,
        *,
        stop: CancelFlag | None = None,
    ) -> PlanOutcome:
        """Plan within ``budget`` configurations expanded (the work unit; re-expansions count).

        ``progress``, if given, is called once with a probe of the expansions so far, which the
        caller may read from another thread while the search runs (the compiled search holds no
        GIL).  ``stop``: polled at every expansion; once set, raises ``Cancelled``."""
        check_stop(stop, "exact")
        g = task.graph
        safe = trap_free(g)
        used = relevant_switches(g, task.start, task.goal) if safe else None
        kg = KeyGraph(g, task.start, task.goal, switches=used)
        if _runs_safe_search(self.objective, safe, kg.p_open):
            return self._plan_safe(task, kg, budget, stop)
        solver = make_solver(kg, budget, safe, jit=self.jit)
        solver.set_stop(stop)
        if progress is not None:
            progress(lambda: solver.expanded)
        ev = 0.0
        ps = 0.0
        try:
            for q, k in start_outcomes(g, task.start, task.knowledge):
                v, exact, p, _ = solver.solve(kg.start, kg.to_local(k.known), kg.to_local(k.on), INF)
                if not exact:
                    raise AssertionError("an unbounded search is always exact")
                ev += q * v
                ps += q * p
        except _Budget:
            return BudgetExceeded(task, self.name, budget or 0, solver.expanded)
        solver.budget = None  # the plan is proven; on-demand answers later are not budgeted
        solver.set_stop(None)  # nor do they belong to this job
        optimal = safe or self.objective == "safe"
        policy = ExactPolicy(kg, solver)
        return Plan(task, policy, ev, ps, self.name, optimal, solver.expanded, self.objective)

    def _plan_safe(
        self, task: Task, kg: KeyGraph, budget: int | None, stop: CancelFlag | None
    ) -> PlanOutcome:
        solver = make_solver(kg, budget, safe_objective=True, jit=self.jit)
        solver.set_stop(stop)
        ev = 0.0
        ps = 0.0
        succ = 0.0
        memo: dict[tuple[int, int, int], float] = {}
        try:
            for q, k in start_outcomes(task.graph, task.start, task.knowledge):
                known, on = kg.to_local(k.known), kg.to_local(k.on)
                v, exact, p, _ = solver.solve(kg.start, known, on, INF)
                if not exact:
                    raise AssertionError("an unbounded search is always exact")
                ev += q * v
                ps += q * p
                succ += q * if_success(solver, kg, kg.start, known, on, memo)
        except (_Budget, SafeBudget):
            return BudgetExceeded(task, self.name, budget or 0, solver.expanded)
        solver.budget = None
        solver.set_stop(None)
        policy = ExactPolicy(kg, solver, solver.possible)
        return Plan(
            task, policy, ev, ps, self.name, True, solver.expanded, "safe", succ / ps if ps > 0 else None
        )


__all__ = ["ExactPlanner", "ExactPolicy", "Knowledge", "outcome_list", "python_twin", "relevant_switches"]

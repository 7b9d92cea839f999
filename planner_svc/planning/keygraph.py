"""The key-vertex graph: the few vertices that matter, and exact distances among them.

Only the start, the goal and the switch endpoints ("key vertices") can be decision points.  A
path between two key vertices is a sequence of *certain segments* (shortest paths over certain
edges only, possibly through other vertices) and switch traversals, so the map reduces to a
dense graph on the key vertices: ``certain[i][j]`` is the length of the shortest *direct*
certain segment from key ``i`` to key ``j`` (certain edges only, no other key vertex inside;
one Dijkstra per key vertex over the full map, once per task, compiled), plus the switches.
Chaining segments through key vertices gives every certain distance; a search that must not
pass a key vertex (an agent passing it would observe its switches) simply does not chain
through it.  Every belief-space computation then touches only this small graph, whatever
the map's size.

A key graph may use only a subset of the map's switches (``switches=``): the exact planner
leaves out switches that cannot lie on any start-goal path.  Knowledge masks inside the key
graph are then *local* (bit ``i`` = ``switches[i]``); :meth:`to_local` and :meth:`to_global`
convert.  By default every switch is used and local and global masks coincide.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

from planner_svc.model.ugraph import UGraph

if TYPE_CHECKING:
    import numpy as np

INF = math.inf

PY_DIJKSTRA_MAX_WORK = 4000
"""Up to this many map vertices times key vertices (a few milliseconds) the map-wide Dijkstras
run in Python (:func:`map_dijkstra_py`), beyond it the compiled
:func:`~planner_svc.planning.kernels.map_dijkstra`: the same algorithm with the same float
operations in the same order, so the same distances and predecessors bit for bit
(tests/unit/cli/test_startup.py), and a small map's plan needs neither numpy nor numba."""


def map_dijkstra_py(
    ptr: Sequence[int], to: Sequence[int], w: Sequence[float], src: int, blocked: Sequence[bool]
) -> tuple[list[float], list[int]]:
    """:func:`planner_svc.planning.kernels.map_dijkstra` in Python: ``(dist, pred)`` from ``src``
    over the CSR graph; vertices with ``blocked[v]`` (other than ``src``) are reached, not passed."""
    n = len(ptr) - 1
    dist = [INF] * n
    pred = [-1] * n
    dist[src] = 0.0
    heap = [(0.0, src)]
    while heap:
        d, v = heapq.heappop(heap)
        if d > dist[v]:
            continue
        if blocked[v] and v != src:
            continue
        for e in range(ptr[v], ptr[v + 1]):
            x = to[e]
            nd = d + w[e]
            if nd < dist[x]:
                dist[x] = nd
                pred[x] = v
                heapq.heappush(heap, (nd, x))
    return dist, pred


class KeyGraph:
    """The map reduced to its key vertices for one task.

    Attributes (``n`` key vertices, numbered in map order; ``k`` switches, local numbering):

    - ``keys[i]``: the map vertex index of key ``i``; ``start``, ``goal``: key indices.
    - ``switches[i]``: the map's index of local switch ``i``.
    - ``certain[i][j]``: shortest direct certain segment (``inf`` if none).
    - ``switch_adj[i]``: ``(j, weight, local switch)`` for every switch usable from key ``i``.
    - ``incident[i]``: local bit mask of the switches observed at key ``i``.
    """

    def __init__(
        self,
        graph: UGraph,
        start: int,
        goal: int,
        extra: Iterable[int] = (),
        switches: Sequence[int] | None = None,
    ) -> None:
        self.graph = graph
        self.switches: tuple[int, ...] = tuple(range(graph.n_switches) if switches is None else switches)
        infos = [graph.switches[i] for i in self.switches]
        wanted = {start, goal, *extra}
        for s in infos:
            wanted.update(s.ends)
        self.keys: tuple[int, ...] = tuple(sorted(wanted))
        self.key_of: dict[int, int] = {v: i for i, v in enumerate(self.keys)}
        self.start = self.key_of[start]
        self.goal = self.key_of[goal]
        n = len(self.keys)
        self.n = n
        ptr, to, wt = graph.certain_csr()
        self._preds: list[Sequence[int] | np.ndarray] = []
        self._matrix: np.ndarray | None = None
        if graph.n_vertices * n <= PY_DIJKSTRA_MAX_WORK:
            blocked_py = [False] * graph.n_vertices
            for v in self.keys:
                blocked_py[v] = True
            rows: list[list[float]] = []
            for v in self.keys:
                d, p = map_dijkstra_py(ptr, to, wt, v, blocked_py)
                rows.append([d[k] for k in self.keys])
                self._preds.append(p)
            self.certain: list[list[float]] = rows
        else:
            self.certain = self._compiled_rows(ptr, to, wt)
        adj: list[list[tuple[int, float, int]]] = [[] for _ in range(n)]
        for local, s in enumerate(infos):
            for u, v, w, directed in s.lanes:  # (a switch of several lanes: one arc per lane)
                a, b = self.key_of[u], self.key_of[v]
                adj[a].append((b, w, local))
                if not directed:
                    adj[b].append((a, w, local))
        self.switch_adj = tuple(tuple(x) for x in adj)
        radj: list[list[tuple[int, float, int]]] = [[] for _ in range(n)]
        for i in range(n):
            for j, w, s_ in adj[i]:
                radj[j].append((i, w, s_))
        self.switch_radj = tuple(tuple(x) for x in radj)
        self.certain_rev = [list(col) for col in zip(*self.certain, strict=True)] if n else []
        self.incident = tuple(self.to_local(graph.incident[v]) for v in self.keys)
        self.p_open = tuple(s.p_open for s in infos)

    def _compiled_rows(self, ptr: list[int], to: list[int], wt: list[float]) -> list[list[float]]:
        import numpy as np

        from planner_svc.planning.kernels import map_dijkstra

        graph = self.graph
        a_ptr = np.asarray(ptr, dtype=np.int64)
        a_to = np.asarray(to, dtype=np.int64)
        a_w = np.asarray(wt, dtype=np.float64)
        dist = np.empty(graph.n_vertices)
        pred = np.empty(graph.n_vertices, dtype=np.int64)
        keys = np.asarray(self.keys, dtype=np.int64)
        blocked = np.zeros(graph.n_vertices, dtype=np.bool_)
        blocked[keys] = True
        certain = np.empty((self.n, self.n))
        for i, v in enumerate(self.keys):
            map_dijkstra(a_ptr, a_to, a_w, v, dist, pred, blocked)
            certain[i] = dist[keys]
            self._preds.append(pred.copy())
        self._matrix = certain
        rows: list[list[float]] = certain.tolist()
        return rows

    @property
    def certain_matrix(self) -> np.ndarray:
        """``certain`` as an ``n x n`` float64 array (for the compiled solvers)."""
        if self._matrix is None:
            import numpy as np

            self._matrix = np.asarray(self.certain, dtype=np.float64).reshape(self.n, self.n)
        return self._matrix

    @property
    def n_switches(self) -> int:
        return len(self.switches)

    def to_local(self, mask: int) -> int:
        """A map-wide switch mask restricted to this key graph's switches, in local bits."""
        out = 0
        for i, s in enumerate(self.switches):
            if mask >> s & 1:
                out |= 1 << i
        return out

    def to_global(self, mask: int) -> int:
        out = 0
        for i, s in enumerate(self.switches):
            if mask >> i & 1:
                out |= 1 << s
        return out

    def shortest(
        self, src: int, usable: int, known: int | None = None
    ) -> tuple[list[float], list[tuple[int, int]]]:
        """Distances from key ``src`` using certain segments and the (local) switches in ``usable``.

        Returns ``(dist, pred)`` where ``pred[j] = (i, s)``: the last hop into ``j`` comes from
        key ``i`` through local switch ``s``, or a certain segment when ``s == -1``.  Dense
        Dijkstra, O(n^2); ties go to the lowest key index, so results are deterministic.  With
        ``known`` given, paths never pass through a key with switches outside ``known``.
        """
        return self._dijkstra(src, usable, known, self.certain, self.switch_adj)

    def shortest_to(self, dst: int, usable: int) -> list[float]:
        """Distances *to* key ``dst`` from every key, using certain segments and ``usable`` switches."""
        return self._dijkstra(dst, usable, None, self.certain_rev, self.switch_radj)[0]

    def _dijkstra(
        self,
        src: int,
        usable: int,
        known: int | None,
        certain: Sequence[Sequence[float]],
        switch_adj: Sequence[Sequence[tuple[int, float, int]]],
    ) -> tuple[list[float], list[tuple[int, int]]]:
        n = self.n
        dist = [INF] * n
        pred: list[tuple[int, int]] = [(-1, -1)] * n
        done = [False] * n
        dist[src] = 0.0
        for _ in range(n):
            u = -1
            du = INF
            for j in range(n):
                if not done[j] and dist[j] < du:
                    du, u = dist[j], j
            if u < 0:
                break
            done[u] = True
            if known is not None and u != src and self.incident[u] & ~known:
                continue
            row = certain[u]
            for j in range(n):
                nd = du + row[j]
                if nd < dist[j]:
                    dist[j] = nd
                    pred[j] = (u, -1)
            for j, w, s in switch_adj[u]:
                if usable >> s & 1:
                    nd = du + w
                    if nd < dist[j]:
                        dist[j] = nd
                        pred[j] = (u, s)
        return dist, pred

    def expand(self, pred: Sequence[tuple[int, int]], src: int, dst: int) -> tuple[list[int], list[int]]:
        """The map path (vertex indices, ``src`` to ``dst`` inclusive) and the local switches used."""
        hops: list[tuple[int, int, int]] = []
        j = dst
        while j != src:
            i, s = pred[j]
            if i < 0:
                raise ValueError("dst is not reachable from src")
            hops.append((i, j, s))
            j = i
        path = [self.keys[src]]
        used: list[int] = []
        for i, j, s in reversed(hops):
            if s >= 0:
                path.append(self.keys[j])
                used.append(s)
            else:
                seg: list[int] = []
                pred_map = self._preds[i]
                v = self.keys[j]
                while v != self.keys[i]:
                    seg.append(v)
                    v = int(pred_map[v])
                path.extend(reversed(seg))
        return path, used

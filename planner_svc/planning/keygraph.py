"""The key-vertex graph: the few vertices that matter, and exact distances among them.

Only the start, the goal and the switch endpoints ("key vertices") can be decision points.  A
path between two key vertices is a sequence of *certain segments* (shortest paths over certain
edges only, possibly through other vertices) and switch traversals, so the map reduces to a
dense graph on the key vertices: ``certain[i][j]`` is the certain-only distance from key ``i``
to key ``j`` (a Dijkstra per key vertex over the full map, once per task), plus the switches.
Every belief-space computation then touches only this small graph, whatever the map's size.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Sequence

from planner_svc.model.ugraph import UGraph

INF = math.inf


def _dijkstra_certain(graph: UGraph, src: int) -> tuple[list[float], list[int]]:
    """Distances and predecessors from ``src`` over certain edges only (ties: first found)."""
    n = graph.n_vertices
    dist = [INF] * n
    pred = [-1] * n
    dist[src] = 0.0
    heap: list[tuple[float, int]] = [(0.0, src)]
    out = graph.certain_out
    while heap:
        d, v = heapq.heappop(heap)
        if d > dist[v]:
            continue
        for w, c in out[v]:
            nd = d + c
            if nd < dist[w]:
                dist[w] = nd
                pred[w] = v
                heapq.heappush(heap, (nd, w))
    return dist, pred


class KeyGraph:
    """The map reduced to its key vertices for one task.

    Attributes (``n`` key vertices, numbered in map order):

    - ``keys[i]``: the map vertex index of key ``i``; ``start``, ``goal``: key indices.
    - ``certain[i][j]``: certain-only shortest distance (``inf`` if none).
    - ``switch_adj[i]``: ``(j, weight, switch)`` for every switch usable from key ``i``.
    - ``incident[i]``: bit mask of the switches observed at key ``i``.
    """

    def __init__(self, graph: UGraph, start: int, goal: int, extra: Iterable[int] = ()) -> None:
        self.graph = graph
        wanted = {start, goal, *extra}
        for s in graph.switches:
            wanted.add(s.u)
            wanted.add(s.v)
        self.keys: tuple[int, ...] = tuple(sorted(wanted))
        self.key_of: dict[int, int] = {v: i for i, v in enumerate(self.keys)}
        self.start = self.key_of[start]
        self.goal = self.key_of[goal]
        n = len(self.keys)
        self.n = n
        self._preds: list[list[int]] = []
        certain: list[list[float]] = []
        for v in self.keys:
            dist, pred = _dijkstra_certain(graph, v)
            certain.append([dist[w] for w in self.keys])
            self._preds.append(pred)
        self.certain = certain
        adj: list[list[tuple[int, float, int]]] = [[] for _ in range(n)]
        for s in graph.switches:
            a, b = self.key_of[s.u], self.key_of[s.v]
            adj[a].append((b, s.weight, s.index))
            if not s.directed:
                adj[b].append((a, s.weight, s.index))
        self.switch_adj = tuple(tuple(x) for x in adj)
        self.incident = tuple(graph.incident[v] for v in self.keys)

    def shortest(self, src: int, usable: int) -> tuple[list[float], list[tuple[int, int]]]:
        """Distances from key ``src`` using certain segments and the switches in ``usable``.

        Returns ``(dist, pred)`` where ``pred[j] = (i, s)``: the last hop into ``j`` comes from
        key ``i`` through switch ``s``, or a certain segment when ``s == -1``.  Dense Dijkstra,
        O(n^2); ties go to the lowest key index, so results are deterministic.
        """
        n = self.n
        dist = [INF] * n
        pred: list[tuple[int, int]] = [(-1, -1)] * n
        done = [False] * n
        dist[src] = 0.0
        certain = self.certain
        for _ in range(n):
            u = -1
            du = INF
            for j in range(n):
                if not done[j] and dist[j] < du:
                    du, u = dist[j], j
            if u < 0:
                break
            done[u] = True
            row = certain[u]
            for j in range(n):
                nd = du + row[j]
                if nd < dist[j]:
                    dist[j] = nd
                    pred[j] = (u, -1)
            for j, w, s in self.switch_adj[u]:
                if usable >> s & 1:
                    nd = du + w
                    if nd < dist[j]:
                        dist[j] = nd
                        pred[j] = (u, s)
        return dist, pred

    def expand(self, pred: Sequence[tuple[int, int]], src: int, dst: int) -> tuple[list[int], list[int]]:
        """The map path (vertex indices, from ``src`` to ``dst`` inclusive) and the switches used."""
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
                    v = pred_map[v]
                path.extend(reversed(seg))
        return path, used

"""The compiled U-graph: integer-indexed vertices, adjacency lists and switch bit masks.

A :class:`UGraph` is built once from a validated :class:`~planner_svc.model.spec.MapSpec` and
never changes.  Vertices keep the order of the map file (so every answer is independent of
``PYTHONHASHSEED``); switch ``i`` is bit ``1 << i`` of every knowledge mask.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

from planner_svc.errors import UnknownVertex
from planner_svc.model.spec import MAP_ENCODER, MapSpec


@dataclass(frozen=True, slots=True)
class SwitchInfo:
    """Switch number ``index`` between vertex indices ``u`` and ``v`` (``u -> v`` if directed).

    ``lanes`` lists every connection the switch governs as ``(u, v, weight, directed)``, its own
    first (``lanes[0]`` is ``(u, v, weight, directed)``); a switch of one connection has one.
    """

    index: int
    id: str
    u: int
    v: int
    weight: float
    p_open: float
    directed: bool
    lanes: tuple[tuple[int, int, float, bool], ...] = ()

    @property
    def ends(self) -> tuple[int, ...]:
        """The vertices where the switch is observed: every end of every lane, in lane order."""
        return tuple(dict.fromkeys(x for u, v, _, _ in self.lanes for x in (u, v)))


class UGraph:
    """An immutable, integer-indexed U-graph.

    ``certain_out[v]`` lists ``(w, weight)`` for every certain connection usable from ``v``;
    ``switch_out[v]`` lists ``(w, weight, switch_index)`` for every switch connection usable from
    ``v`` when open (a switch of several lanes appears once per lane); ``incident[v]`` is the bit
    mask of the switches observed by standing at ``v`` (both ends of every lane, for directed
    switches too).
    """

    __slots__ = (
        "_csr",
        "certain_out",
        "digest",
        "incident",
        "index",
        "spec",
        "switch_out",
        "switches",
        "vertex_ids",
    )

    def __init__(self, spec: MapSpec) -> None:
        self.spec = spec
        self.vertex_ids: tuple[str, ...] = tuple(v.id for v in spec.vertices)
        self.index: dict[str, int] = {vid: i for i, vid in enumerate(self.vertex_ids)}
        n = len(self.vertex_ids)
        certain: list[list[tuple[int, float]]] = [[] for _ in range(n)]
        for e in spec.edges:
            a, b = self.index[e.source], self.index[e.target]
            certain[a].append((b, e.weight))
            if not e.directed:
                certain[b].append((a, e.weight))
        sw_out: list[list[tuple[int, float, int]]] = [[] for _ in range(n)]
        incident = [0] * n
        infos: list[SwitchInfo] = []
        for i, s in enumerate(spec.switches):
            a, b = self.index[s.source], self.index[s.target]
            lanes: tuple[tuple[int, int, float, bool], ...] = ((a, b, s.weight, s.directed),)
            if s.lanes:
                idx = self.index
                lanes += tuple((idx[c.source], idx[c.target], c.weight, c.directed) for c in s.lanes)
            infos.append(SwitchInfo(i, s.id, a, b, s.weight, s.p_open, s.directed, lanes))
            for la, lb, w, directed in lanes:
                sw_out[la].append((lb, w, i))
                if not directed:
                    sw_out[lb].append((la, w, i))
                incident[la] |= 1 << i
                incident[lb] |= 1 << i
        self.certain_out = tuple(tuple(x) for x in certain)
        self.switch_out = tuple(tuple(x) for x in sw_out)
        self.switches = tuple(infos)
        self.incident = tuple(incident)
        self.digest = hashlib.sha256(MAP_ENCODER.encode(spec)).hexdigest()
        self._csr: tuple[list[int], list[int], list[float]] | None = None

    def certain_csr(self) -> tuple[list[int], list[int], list[float]]:
        """The certain connections in compressed sparse row form: ``(ptr, to, weight)``."""
        if self._csr is None:
            ptr = [0]
            to: list[int] = []
            wt: list[float] = []
            for out in self.certain_out:
                for w, c in out:
                    to.append(w)
                    wt.append(c)
                ptr.append(len(to))
            self._csr = (ptr, to, wt)
        return self._csr

    @property
    def n_vertices(self) -> int:
        return len(self.vertex_ids)

    @property
    def n_switches(self) -> int:
        return len(self.switches)

    def vertex(self, vertex_id: str, role: str = "vertex") -> int:
        """The index of ``vertex_id``; raises :class:`UnknownVertex` if the map lacks it."""
        try:
            return self.index[vertex_id]
        except KeyError:
            raise UnknownVertex(vertex_id, role) from None

    def switch_index(self, switch_id: str) -> int:
        """The index of the switch called ``switch_id``; raises ``KeyError`` if there is none."""
        for s in self.switches:
            if s.id == switch_id:
                return s.index
        raise KeyError(switch_id)

    def switch_label(self, i: int) -> str:
        """A human label for switch ``i``: its id, or ``A-B`` when the id just names the ends."""
        return self.switches[i].id

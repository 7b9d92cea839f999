"""The fleet's shared knowledge of one map's switches: bit masks, a version, provenance.

Rules (the paper's assumption that a switch never changes once observed):

- a report of a status that is already known is a *duplicate*: idempotent, nothing changes;
- a report of an unknown switch is applied: the version goes up by one per merge that learns
  something (not per switch), and the switch's provenance (source agent, vertex, time, version)
  is kept;
- a report that *contradicts* the known status is a *conflict*: under the default policy
  ``first`` (the first observation stands) it is not applied, it is counted and returned to the
  caller, who reports it (never silently dropped).  Other policies (latest wins, TTLs) are
  later work; they must go through :meth:`SharedKnowledge.merge` so that they stay versioned.

Pure and deterministic: no clock (times come with the reports), switches in index order.
"""

from __future__ import annotations

from dataclasses import dataclass

from planner_svc.messages import SwitchState
from planner_svc.model.knowledge import Knowledge
from planner_svc.model.ugraph import UGraph

CONFLICT_POLICIES = ("first",)


@dataclass(frozen=True, slots=True)
class Provenance:
    """Who first reported a switch status, from which vertex (index or -1), when, at which version."""

    source: str
    at: int
    time_ns: int
    version: int


@dataclass(frozen=True, slots=True)
class Conflict:
    """A report of ``switch`` as ``reported`` while the fleet knows the opposite (``known_by``)."""

    switch: int
    reported: bool
    source: str
    known_by: Provenance


@dataclass(frozen=True, slots=True)
class Merge:
    """What a merge did: switches learnt (index order), conflicts, duplicates."""

    learnt: tuple[int, ...]
    conflicts: tuple[Conflict, ...]
    duplicates: int


def conflicts_with(k: Knowledge, statuses: list[tuple[int, bool]]) -> list[int]:
    """The switches in ``statuses`` whose status contradicts ``k`` (in the given order)."""
    return [s for s, is_open in statuses if k.known >> s & 1 and bool(k.on >> s & 1) != is_open]


class SharedKnowledge:
    """What the fleet knows about one map's switches.  Not thread-safe (the engine owns it)."""

    def __init__(self, graph: UGraph, policy: str = "first", version: int = 0) -> None:
        if policy not in CONFLICT_POLICIES:
            raise ValueError(f"unknown conflict policy {policy!r}")
        self.graph = graph
        self.policy = policy
        self.known = 0
        self.on = 0
        self.version = version
        self.conflicts = 0
        self.provenance: dict[int, Provenance] = {}
        self.knowledge = Knowledge()
        """``(known, on)`` as a :class:`Knowledge` (kept up to date by :meth:`merge`)."""

    def merge(self, statuses: list[tuple[int, bool]], source: str, at: int, time_ns: int) -> Merge:
        """Apply reports ``(switch index, open)`` seen by ``source`` from vertex ``at`` (or -1)."""
        learnt: list[int] = []
        conflicts: list[Conflict] = []
        dups = 0
        new_version = self.version + 1
        for s, is_open in statuses:
            bit = 1 << s
            if self.known & bit:
                if bool(self.on & bit) == is_open:
                    dups += 1
                else:
                    conflicts.append(Conflict(s, is_open, source, self.provenance[s]))
                continue
            self.known |= bit
            if is_open:
                self.on |= bit
            self.provenance[s] = Provenance(source, at, time_ns, new_version)
            learnt.append(s)
        if learnt:
            self.version = new_version
            self.knowledge = Knowledge(self.known, self.on)
        self.conflicts += len(conflicts)
        return Merge(tuple(sorted(learnt)), tuple(conflicts), dups)

    def state(self, s: int) -> SwitchState:
        """The wire form of the known switch ``s`` (raises ``KeyError`` if unknown)."""
        p = self.provenance[s]
        g = self.graph
        return SwitchState(
            switch=g.switches[s].id,
            open=bool(self.on >> s & 1),
            source=p.source,
            version=p.version,
            time_ns=p.time_ns,
            at=g.vertex_ids[p.at] if p.at >= 0 else None,
        )

    def states(self, switches: tuple[int, ...] | None = None) -> tuple[SwitchState, ...]:
        """Wire forms of ``switches`` (default: every known switch), in index order."""
        if switches is None:
            switches = tuple(i for i in range(self.graph.n_switches) if self.known >> i & 1)
        return tuple(self.state(s) for s in switches)

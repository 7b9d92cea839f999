"""The fleet's shared knowledge of one map's switches: bit masks, a version, provenance.

Every status the fleet knows carries its **provenance**: the source agent, the vertex it was
seen from (or -1), the observation time and the knowledge version that set it, and an
optional expiry.  The rules, applied by :meth:`SharedKnowledge.merge` in the order the reports
are given (the engine gives them in event order, switches in index order):

- **learn**: a report of an unknown switch is applied; the version goes up by one per merge
  that changes something (not per switch);
- **duplicate**: a report of the status already known is idempotent: status, provenance and
  version stay (the first reporter keeps the credit); only a report with a lifetime can move
  the expiry later (a re-observation of a changeable door keeps it known);
- **conflict**: a report that contradicts the known status is never silently dropped or
  silently applied.  It is recorded (:attr:`SharedKnowledge.log`, the last
  :data:`CONFLICT_LOG`, and counted) with what the policy did:

  - ``first`` (default, the paper's assumption that statuses never change): the known status
    stands (``kept``);
  - ``latest`` (for doors that change): the report replaces the known status (``applied``,
    a new version, the reporter becomes the provenance), unless it comes from the *same*
    source as the known status with an *older* observation time (``stale``: a late delivery
    of that source's own earlier observation).  "Latest" means latest in the engine's order of
    events, which is deterministic and recorded; agents' clocks only order one source's own
    reports;

- **expiry** (TTL): a status reported with ``ttl_ns`` is forgotten once an event's time reaches
  ``event time of the report + ttl_ns`` (:meth:`SharedKnowledge.expire`, one version step for
  everything forgotten at once).  Statuses without a lifetime never expire.

The engine decides who must replan (every agent whose plan rested on a status that changed or
was forgotten, or that did not account for a status learnt); this module only keeps the
record.  Pure and deterministic: no clock (times come with the reports), switches in index
order, nothing depends on string hashing.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, replace

from planner_svc.messages import SwitchConflict, SwitchState
from planner_svc.model.knowledge import Knowledge
from planner_svc.model.ugraph import UGraph

CONFLICT_POLICIES = ("first", "latest")
"""The conflict policies (module doc); ``first`` is the default."""
CONFLICT_LOG = 64
"""How many of the most recent conflicts :attr:`SharedKnowledge.log` keeps (all are counted)."""


@dataclass(frozen=True, slots=True)
class Provenance:
    """Who reported a switch's current status, from which vertex (index or -1), when (the
    observation's time), at which knowledge version; ``expires_ns``: the event time at which it
    is forgotten (``None``: never)."""

    source: str
    at: int
    time_ns: int
    version: int
    expires_ns: int | None = None


@dataclass(frozen=True, slots=True)
class Conflict:
    """A report of ``switch`` as ``reported`` by ``source`` while the fleet knew the opposite
    (``known_by``); ``outcome`` is ``kept``, ``applied`` or ``stale`` (module doc); ``version``
    is the knowledge version after the merge that handled it."""

    switch: int
    reported: bool
    source: str
    known_by: Provenance
    outcome: str = "kept"
    at: int = -1
    time_ns: int = 0
    version: int = 0


@dataclass(frozen=True, slots=True)
class Merge:
    """What a merge did: switches learnt and switches whose status changed (index order),
    conflicts (in report order), duplicates, and expiries moved later by a re-observation."""

    learnt: tuple[int, ...]
    conflicts: tuple[Conflict, ...]
    duplicates: int
    changed: tuple[int, ...] = ()
    refreshed: int = 0

    @property
    def updated(self) -> tuple[int, ...]:
        """Learnt and changed switches together, in index order (what is published)."""
        return tuple(sorted((*self.learnt, *self.changed)))


def conflicts_with(k: Knowledge, statuses: list[tuple[int, bool]]) -> list[int]:
    """The switches in ``statuses`` whose status contradicts ``k`` (in the given order)."""
    return [s for s, is_open in statuses if k.known >> s & 1 and bool(k.on >> s & 1) != is_open]


def consistent(k: Knowledge, basis: Knowledge) -> bool:
    """True if ``k`` still knows every status of ``basis``, unchanged."""
    return k.known & basis.known == basis.known and k.on & basis.known == basis.on


class SharedKnowledge:
    """What the fleet knows about one map's switches.  Not thread-safe (the engine owns it).

    Raises ``ValueError`` for an unknown ``policy`` (the engine checks its configuration
    first, so that a bad one is an ``invalid_request``).
    """

    def __init__(self, graph: UGraph, policy: str = "first", version: int = 0) -> None:
        if policy not in CONFLICT_POLICIES:
            raise ValueError(f"unknown conflict policy {policy!r}; expected one of {CONFLICT_POLICIES}")
        self.graph = graph
        self.policy = policy
        self.known = 0
        self.on = 0
        self.version = version
        self.conflicts = 0
        """Every conflict so far (kept, applied or stale), including those the engine refused
        in a request (:meth:`reject`)."""
        self.log: deque[Conflict] = deque(maxlen=CONFLICT_LOG)
        self.provenance: dict[int, Provenance] = {}
        self.knowledge = Knowledge()
        """``(known, on)`` as a :class:`Knowledge` (kept up to date by :meth:`merge`)."""
        self._expiring: dict[int, int] = {}

    # ------------------------------------------------------------------ changes

    def merge(
        self,
        statuses: list[tuple[int, bool]],
        source: str,
        at: int,
        time_ns: int,
        *,
        now_ns: int | None = None,
        ttl_ns: Mapping[int, int] | None = None,
    ) -> Merge:
        """Apply reports ``(switch index, open)`` seen by ``source`` from vertex ``at`` (or -1)
        at observation time ``time_ns``, received in an event at ``now_ns`` (default
        ``time_ns``); ``ttl_ns[s]`` is switch ``s``'s lifetime in this report, if it has one."""
        now = time_ns if now_ns is None else now_ns
        ttl = ttl_ns or {}
        learnt: list[int] = []
        changed: list[int] = []
        conflicts: list[Conflict] = []
        dups = refreshed = 0
        new_version = self.version + 1
        for s, is_open in statuses:
            bit = 1 << s
            life = ttl.get(s)
            expires = None if life is None else now + life
            if self.known & bit:
                p = self.provenance[s]
                if bool(self.on & bit) == is_open:
                    dups += 1
                    if expires is not None and p.expires_ns is not None and expires > p.expires_ns:
                        self._set(s, replace(p, expires_ns=expires))
                        refreshed += 1
                    continue
                if self.policy == "first":
                    outcome = "kept"
                elif p.source == source and time_ns < p.time_ns:
                    outcome = "stale"
                else:
                    outcome = "applied"
                conflicts.append(Conflict(s, is_open, source, p, outcome, at, time_ns, new_version))
                if outcome != "applied":
                    continue
                changed.append(s)
            else:
                learnt.append(s)
            self.known |= bit
            self.on = self.on | bit if is_open else self.on & ~bit
            self._set(s, Provenance(source, at, time_ns, new_version, expires))
        if learnt or changed:
            self.version = new_version
            self.knowledge = Knowledge(self.known, self.on)
        else:  # nothing changed: the conflicts name the version that stands
            conflicts = [replace(c, version=self.version) for c in conflicts]
        self._record(conflicts)
        return Merge(tuple(sorted(learnt)), tuple(conflicts), dups, tuple(sorted(changed)), refreshed)

    def reject(self, statuses: list[tuple[int, bool]], source: str, at: int, time_ns: int) -> list[Conflict]:
        """Record reports that the engine refuses because they contradict what the reporter
        plans with (policy ``first``): outcome ``kept``, nothing applied.  Returns them."""
        out = []
        for s, is_open in statuses:
            p = self.provenance.get(s) or Provenance(source, -1, 0, self.version)
            out.append(Conflict(s, is_open, source, p, "kept", at, time_ns, self.version))
        self._record(out)
        return out

    def expire(self, now_ns: int) -> tuple[int, ...]:
        """Forget every status whose lifetime ended at or before ``now_ns`` (one version step
        if any); returns the forgotten switches in index order."""
        if not self._expiring or min(self._expiring.values()) > now_ns:
            return ()
        gone = tuple(sorted(s for s, t in self._expiring.items() if t <= now_ns))
        for s in gone:
            del self._expiring[s]
            del self.provenance[s]
            self.known &= ~(1 << s)
            self.on &= ~(1 << s)
        self.version += 1
        self.knowledge = Knowledge(self.known, self.on)
        return gone

    def next_expiry(self) -> int | None:
        """The earliest event time at which something will be forgotten (``None``: never)."""
        return min(self._expiring.values()) if self._expiring else None

    def _set(self, s: int, p: Provenance) -> None:
        self.provenance[s] = p
        if p.expires_ns is None:
            self._expiring.pop(s, None)
        else:
            self._expiring[s] = p.expires_ns

    def _record(self, conflicts: list[Conflict]) -> None:
        self.conflicts += len(conflicts)
        self.log.extend(conflicts)

    # ------------------------------------------------------------------ wire forms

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
            expires_ns=p.expires_ns,
        )

    def states(self, switches: tuple[int, ...] | None = None) -> tuple[SwitchState, ...]:
        """Wire forms of ``switches`` (default: every known switch), in index order."""
        if switches is None:
            switches = tuple(i for i in range(self.graph.n_switches) if self.known >> i & 1)
        return tuple(self.state(s) for s in switches)

    def conflict_state(self, c: Conflict) -> SwitchConflict:
        """The wire form of a recorded conflict."""
        g = self.graph
        return SwitchConflict(
            switch=g.switches[c.switch].id,
            reported=c.reported,
            source=c.source,
            time_ns=c.time_ns,
            outcome="kept" if c.outcome == "kept" else ("applied" if c.outcome == "applied" else "stale"),
            known_source=c.known_by.source,
            known_version=c.known_by.version,
            version=c.version,
            at=g.vertex_ids[c.at] if c.at >= 0 else None,
        )

    def recent_conflicts(self) -> tuple[SwitchConflict, ...]:
        """The recorded conflicts (at most :data:`CONFLICT_LOG`), oldest first."""
        return tuple(self.conflict_state(c) for c in self.log)

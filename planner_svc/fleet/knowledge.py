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

  - ``first`` (the paper's assumption that statuses never change; the default of engine
    configurations recorded before ``witness`` existed): the known status stands (``kept``);
  - ``latest`` (for doors that change): the report replaces the known status (``applied``,
    a new version, the reporter becomes the provenance), unless it comes from the *same*
    source as the known status with an *older* observation time (``stale``: a late delivery
    of that source's own earlier observation).  "Latest" means latest in the engine's order of
    events, which is deterministic and recorded; agents' clocks only order one source's own
    reports;
  - ``witness`` (the default): robust to a lying or broken source (next section);

- **expiry** (TTL): a status reported with ``ttl_ns`` is forgotten once an event's time reaches
  ``event time of the report + ttl_ns`` (:meth:`SharedKnowledge.expire`, one version step for
  everything forgotten at once).  Statuses without a lifetime never expire.

Policy ``witness``: a witness outranks hearsay, and liars lose their voice
-----------------------------------------------------------------------
Every report carries a **weight**, compared as the pair ``(trusted, direct)``:

- **direct**: the engine says the reporter stands at the switch: an observation sent with an
  agent's own next-action request (at a position the engine checked against the route it gave
  the agent) or with its task assignment (at its start).  A ``SwitchReport`` is **remote**
  (hearsay: its vertex is the reporter's word only).
- **trusted**: the source has fewer than :data:`DISTRUST_AFTER` *strikes*.

The known status has the weight of the report that set it (its source's trust judged *now*;
direct only if a then-trusted source saw it directly, or confirmed it directly since).  A
contradicting report is then ``applied`` if it weighs more; ``kept`` if it weighs less; on a
tie, ``applied`` if it is direct (the agent standing at the door sees it now: doors may change,
and it must plan with what it sees), ``contested`` if remote: the status is *forgotten* (one
remote word against another is worth nothing; planners treat the switch as uncertain again,
with its prior, until somebody stands there).  A late report of a source's own older
observation is ``stale``, as under ``latest``.  So a contradiction is never a refusal, and who
spoke first decides nothing but a tie of two direct observations (where the later stands).

**Strikes** (attribution).  Every report without a lifetime is remembered as a *claim*
``(source, status, witness)`` on its switch (the latest per source, at most
:data:`CLAIMS_KEPT` sources per switch; ``witness``: direct and trusted then).  A claim
contradicted by a trusted direct observation costs its source a strike (the claim is then
dropped), except a witness's claim, which needs *two* trusted witnesses of the other status
(one witness against another may be a door that changed).  A remote or untrusted report that
contradicts a trusted witness is struck at once.  Reports with a lifetime (``ttl_ns``: the
reporter says the door changes) are never struck.  At :data:`DISTRUST_AFTER` strikes a source
is **distrusted** (said once, :attr:`Merge.flagged`): its remote reports of unknown switches
are no longer learnt (:attr:`Merge.distrusted`), and any trusted report outweighs it.  Trust is
per map (a new map version starts afresh).

**Forgiveness** (trust recovers).  A struck source earns a *credit* when a trusted witness --
another source, standing at the door -- confirms a status that this source told the fleet
first (it is the known status's provenance: its report was news, not an echo of what
everybody knew), once per such claim; :data:`FORGIVE_AFTER` credits remit one strike (said
once when a distrusted source is trusted again, :attr:`Merge.forgiven`), and a new strike
cancels the credits earned towards the next remission.  So trust is lost faster than it is
regained (one contradiction costs what two confirmations win back), a liar cannot farm
credits by repeating what is known, and an honest agent struck by a door that changed
regains its voice by being right where others can see.  The table of strikes is bounded
(:data:`MAX_SOURCES`): beyond it the source with the fewest strikes (the longest-unstruck
first) is forgotten, with its credits.  Strikes, credits, claims and weights depend only on
the order of events: deterministic, and replayed exactly.

What it cannot tell: an agent's position is what the engine accepted from the agent itself (a
declared start, then the routes it was given), not a physical fact.  An authenticated agent
that lies *at the door* is a witness: its status stands until the next witness contradicts
it, and it loses trust only when two witnesses contradict it; meanwhile it can strike honest
remote reporters.  The agents standing at the door always plan with what they themselves see.

The engine decides who must replan (every agent whose plan rested on a status that changed or
was forgotten, or that did not account for a status learnt); this module only keeps the
record.  Pure and deterministic: no clock (times come with the reports), switches in index
order, nothing depends on string hashing.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Literal

from planner_svc.messages import SwitchConflict, SwitchState
from planner_svc.model.knowledge import Knowledge
from planner_svc.model.ugraph import UGraph

CONFLICT_POLICIES = ("first", "latest", "witness")
"""The conflict policies (module doc); ``witness`` is the default of new configurations."""
DISTRUST_AFTER = 2
"""Strikes after which a source is distrusted (policy ``witness``): one contradicted claim may
be a sensor's slip, two are a pattern."""
FORGIVE_AFTER = 2
"""Credits (a struck source's news confirmed by a trusted witness) that remit one strike."""
MAX_SOURCES = 1024
"""Sources whose strikes and credits are remembered (policy ``witness``; module doc)."""
CLAIMS_KEPT = 32
"""Sources whose latest claim on one switch is remembered (policy ``witness``; oldest out)."""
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
    (``known_by``); ``outcome`` is ``kept``, ``applied``, ``stale`` or ``contested`` (module
    doc); ``version`` is the knowledge version after the merge that handled it."""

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
    conflicts (in report order), duplicates, and expiries moved later by a re-observation.
    Policy ``witness`` only: switches forgotten because contested, reports of unknown switches
    not learnt because their source is distrusted, the sources distrusted by this merge
    (``flagged``) and those trusted again (``forgiven``) (module doc)."""

    learnt: tuple[int, ...]
    conflicts: tuple[Conflict, ...]
    duplicates: int
    changed: tuple[int, ...] = ()
    refreshed: int = 0
    forgotten: tuple[int, ...] = ()
    distrusted: tuple[int, ...] = ()
    flagged: tuple[str, ...] = ()
    forgiven: tuple[str, ...] = ()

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


_OUTCOMES: dict[str, Literal["kept", "applied", "stale", "contested"]] = {
    "kept": "kept",
    "applied": "applied",
    "stale": "stale",
    "contested": "contested",
}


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
        """Every conflict so far (kept, applied, stale or contested), including those the engine refused
        in a request (:meth:`reject`)."""
        self.log: deque[Conflict] = deque(maxlen=CONFLICT_LOG)
        self.provenance: dict[int, Provenance] = {}
        self.knowledge = Knowledge()
        """``(known, on)`` as a :class:`Knowledge` (kept up to date by :meth:`merge`)."""
        self._expiring: dict[int, int] = {}
        self.witness_of: dict[int, str] = {}
        """Policy ``witness``: per switch, the trusted source that saw (or confirmed) its known
        status directly."""
        self.strikes: dict[str, int] = {}
        """Policy ``witness``: strikes per source, the most recently struck last (module doc)."""
        self.credits: dict[str, int] = {}
        """Policy ``witness``: credits towards the next remission, per struck source."""
        self.claims: dict[int, dict[str, tuple[bool, bool, bool]]] = {}
        """Policy ``witness``: per switch, each source's latest claim ``(open, witness,
        credited)``."""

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
        direct: bool = False,
    ) -> Merge:
        """Apply reports ``(switch index, open)`` seen by ``source`` from vertex ``at`` (or -1)
        at observation time ``time_ns``, received in an event at ``now_ns`` (default
        ``time_ns``); ``ttl_ns[s]`` is switch ``s``'s lifetime in this report, if it has one.
        ``direct``: the engine vouches that ``source`` stands at ``at`` (policy ``witness``;
        ignored by the others)."""
        now = time_ns if now_ns is None else now_ns
        ttl = ttl_ns or {}
        witness_policy = self.policy == "witness"
        trusted = self.trusted(source)
        witness = direct and trusted  # (meaningful under ``witness`` only)
        learnt: list[int] = []
        changed: list[int] = []
        forgotten: list[int] = []
        distrusted: list[int] = []
        conflicts: list[Conflict] = []
        struck: list[str] = []
        forgiven: list[str] = []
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
                    if witness_policy:
                        if witness:
                            self.witness_of[s] = source  # a confirmation by a witness
                        self._claim(s, source, is_open, witness, life, struck, forgiven)
                    continue
                if p.source == source and time_ns < p.time_ns and self.policy != "first":
                    outcome = "stale"
                elif self.policy == "first":
                    outcome = "kept"
                elif self.policy == "latest":
                    outcome = "applied"
                else:
                    outcome = self._weigh(s, trusted, direct)
                conflicts.append(Conflict(s, is_open, source, p, outcome, at, time_ns, new_version))
                if witness_policy and outcome != "stale":
                    if outcome == "kept" and life is None and self._witnessed(s):
                        self._strike(source, struck)  # contradicts a trusted witness: struck at once
                    else:
                        self._claim(s, source, is_open, witness, life, struck, forgiven)
                if outcome == "contested":
                    forgotten.append(s)
                    self._forget(s)
                    continue
                if outcome != "applied":
                    continue
                changed.append(s)
            elif witness_policy and not trusted and not direct:
                distrusted.append(s)  # hearsay from a distrusted source teaches nothing
                continue
            else:
                learnt.append(s)
                if witness_policy:
                    self._claim(s, source, is_open, witness, life, struck, forgiven)
            self.known |= bit
            self.on = self.on | bit if is_open else self.on & ~bit
            self._set(s, Provenance(source, at, time_ns, new_version, expires))
            if witness:
                self.witness_of[s] = source
            else:
                self.witness_of.pop(s, None)
        if learnt or changed or forgotten:
            self.version = new_version
            self.knowledge = Knowledge(self.known, self.on)
        else:  # nothing changed: the conflicts name the version that stands
            conflicts = [replace(c, version=self.version) for c in conflicts]
        self._record(conflicts)
        return Merge(
            tuple(sorted(learnt)),
            tuple(conflicts),
            dups,
            tuple(sorted(changed)),
            refreshed,
            tuple(sorted(forgotten)),
            tuple(sorted(distrusted)),
            tuple(struck),
            tuple(forgiven),
        )

    # ------------------------------------------------------------------ policy witness

    def trusted(self, source: str) -> bool:
        """Whether ``source`` has fewer than :data:`DISTRUST_AFTER` strikes."""
        return self.strikes.get(source, 0) < DISTRUST_AFTER

    def distrusted_sources(self) -> tuple[str, ...]:
        """The distrusted sources, sorted."""
        return tuple(sorted(src for src, n in self.strikes.items() if n >= DISTRUST_AFTER))

    def _witnessed(self, s: int) -> bool:
        """Whether the known status of ``s`` was seen (or confirmed) by a still trusted witness."""
        w = self.witness_of.get(s)
        return w is not None and self.trusted(w)

    def _weigh(self, s: int, trusted: bool, direct: bool) -> str:
        """The outcome of a report of weight ``(trusted, direct)`` that contradicts the known
        status of ``s`` (module doc)."""
        mine = (trusted, direct)
        known = (self.trusted(self.provenance[s].source) or self._witnessed(s), self._witnessed(s))
        if mine > known:
            return "applied"
        if mine < known:
            return "kept"
        return "applied" if direct else "contested"

    def _claim(
        self,
        s: int,
        source: str,
        is_open: bool,
        witness: bool,
        life: int | None,
        struck: list[str],
        forgiven: list[str],
    ) -> None:
        """Remember ``source``'s claim on ``s`` and, for a trusted witness, strike the claims it
        contradicts (module doc).  A report with a lifetime is neither a claim nor struck."""
        claims = self.claims.setdefault(s, {})
        if life is None:
            old = claims.pop(source, None)
            credited = old is not None and old[0] == is_open and old[2]  # (repeating earns nothing)
            claims[source] = (is_open, witness, credited)
            while len(claims) > CLAIMS_KEPT:
                del claims[next(iter(claims))]  # (insertion order: the oldest claim)
        if not witness or life is not None:
            return
        witnesses = sum(1 for o, w, _ in claims.values() if w and o == is_open)
        p = self.provenance.get(s)
        for other in sorted(claims):
            o, w, c = claims[other]
            if other == source:
                continue
            if o != is_open and (not w or witnesses >= 2):
                del claims[other]
                self._strike(other, struck)
            elif o == is_open and not c and p is not None and p.source == other and other in self.strikes:
                claims[other] = (o, w, True)  # its news, confirmed by a witness: once
                self._credit(other, forgiven)

    def _strike(self, source: str, struck: list[str]) -> None:
        n = self.strikes.pop(source, 0) + 1
        self.strikes[source] = n  # (re-inserted: the most recently struck last)
        self.credits.pop(source, None)  # a new strike cancels the credits towards a remission
        if n == DISTRUST_AFTER:
            struck.append(source)
        while len(self.strikes) > MAX_SOURCES:
            fewest = min(self.strikes.values())
            gone = next(src for src, k in self.strikes.items() if k == fewest)
            del self.strikes[gone]
            self.credits.pop(gone, None)

    def _credit(self, source: str, forgiven: list[str]) -> None:
        n = self.credits.get(source, 0) + 1
        if n < FORGIVE_AFTER:
            self.credits[source] = n
            return
        self.credits.pop(source, None)
        left = self.strikes[source] - 1
        if left == DISTRUST_AFTER - 1:
            forgiven.append(source)
        if left:
            self.strikes[source] = left
        else:
            del self.strikes[source]

    def _forget(self, s: int) -> None:
        bit = 1 << s
        self._expiring.pop(s, None)
        del self.provenance[s]
        self.known &= ~bit
        self.on &= ~bit
        self.witness_of.pop(s, None)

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
            self._forget(s)
            self.claims.pop(s, None)  # (claims of a changeable door say nothing about its future)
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
            outcome=_OUTCOMES[c.outcome],
            known_source=c.known_by.source,
            known_version=c.known_by.version,
            version=c.version,
            at=g.vertex_ids[c.at] if c.at >= 0 else None,
        )

    def recent_conflicts(self) -> tuple[SwitchConflict, ...]:
        """The recorded conflicts (at most :data:`CONFLICT_LOG`), oldest first."""
        return tuple(self.conflict_state(c) for c in self.log)

"""Knowledge changes: observations checked and learnt, statuses expired, plans re-examined.

Theory of operation
-------------------
**Learning.**  Observations come with requests (a next-action or an assignment, seen where the
agent stands) and with switch reports.  They are checked before anything changes
(:func:`observations`: the switch exists and ends where the agent stands, one status per switch;
:func:`check_conflicts`: under conflict policy ``first`` a contradiction of what the reporter
plans with is refused as ``knowledge_conflict``), then merged into the map's
:class:`~.knowledge.SharedKnowledge` (:meth:`Learning.learn`), which applies the conflict
policy.  What the merge says is published: conflicts (a notice to the reporter, or a log line
for the policies that replace or contest), distrusted sources, and the statuses that changed
(a :class:`~planner_svc.messages.KnowledgeUpdate`).

**Expiry.**  A status may come with a lifetime.  Before every event the engine forgets the
statuses whose lifetime ended at or before the event's time (:meth:`Learning.expire`; times
come from events, so replay is exact).  Each map's next expiry is kept in a heap keyed on time,
ties by map id: an event with nothing due costs one comparison, whatever the number of maps.

**When is a plan still good?**  A plan made from vertex ``o`` with knowledge ``K0`` accounts
for ``K0``, for the switches at ``o``, and for those at each decision point the agent has
reached by following it (the policy contract: observations happen at the start and at the end
of each route).  It *rests on* the statuses it was given or used at a decision point (its
*basis*).  While every known switch is accounted for and every status of the basis is still
known, unchanged, the plan *holds* (:func:`holds`) and its policy answers from its cache.
Anything else invalidates it: a switch learnt that it did not account for (a discovery by
another agent, or something the agent saw on the way), a status of its basis replaced
(conflict policy ``latest``) or forgotten (a lifetime ended).  After every change of a map's
knowledge, each active agent on the map that plans with the fleet's knowledge, and whose plan
no longer holds, is replanned from its vertex (:meth:`Learning.replan_affected`; the requester
is left out: its own request decides what it does next).  Agents whose plans still hold are not
disturbed.  Agents are visited in id order, switches in index order.
"""

from __future__ import annotations

import heapq

from planner_svc.fleet.context import Context, Replan
from planner_svc.fleet.errors import InvalidObservation, KnowledgeConflict, UnknownSwitch
from planner_svc.fleet.knowledge import conflicts_with, consistent
from planner_svc.fleet.records import MapEntry, PlanRec, obs_masks
from planner_svc.fleet.roster import Roster
from planner_svc.fleet.states import TaskState, Trigger
from planner_svc.messages import KnowledgeUpdate, SwitchObs, SwitchReport
from planner_svc.model.knowledge import Knowledge


class Learning:
    """Merges observations into the maps' knowledge, expires statuses and replans the agents
    whose plans a change invalidates (module doc).  ``replan``: :data:`~.context.Replan`."""

    __slots__ = ("_ctx", "_expiry", "_expiry_at", "_replan", "_roster")

    def __init__(self, ctx: Context, roster: Roster, *, replan: Replan) -> None:
        self._ctx = ctx
        self._roster = roster
        self._replan = replan
        self._expiry: list[tuple[int, str]] = []  # heap of (a map's next expiry, map id)
        self._expiry_at: dict[str, int] = {}  # map id -> its one valid entry of _expiry

    def learn(
        self,
        m: MapEntry,
        obs: list[tuple[int, bool]],
        *,
        source: str,
        at: int,
        t: int,
        exclude: str | None,
        ttl: dict[int, int] | None = None,
        now: int | None = None,
        direct: bool = False,
    ) -> None:
        """Merge ``obs`` seen by ``source`` at vertex ``at`` (observation time ``t``; event time
        ``now``, default ``t``) into the map's knowledge; publish what changed, report
        conflicts, and replan every other agent whose plan no longer holds (``exclude``: the
        requester, whose own request decides what it does next).  ``ttl``: lifetimes by switch.
        ``direct``: ``source`` stands at ``at``, a position the engine accepted (conflict policy
        ``witness``)."""
        if not obs:
            return
        out = self._ctx.out
        kn = m.knowledge
        if not ttl and kn.policy != "witness":  # (under witness a duplicate can confirm, and strike)
            mask, on = obs_masks(obs)
            if kn.known & mask == mask and kn.on & mask == on:
                return  # duplicates only
        merge = kn.merge(obs, source, at, t, now_ns=now, ttl_ns=ttl, direct=direct)
        self.schedule_expiry(m)
        g = m.graph
        for c in merge.conflicts:
            sw = g.switches[c.switch].id
            seen = "open" if c.reported else "closed"
            if c.outcome in ("applied", "contested"):  # policies latest, witness: said in the log
                what = "replacing" if c.outcome == "applied" else "contesting (now unknown)"
                out.log(
                    "knowledge_conflict",
                    f"map {m.map_id!r}: {source!r} saw switch {sw!r} {seen}, {what} the record of"
                    f" {c.known_by.source!r} (version {c.known_by.version}): version {c.version}",
                )
                continue
            why = (
                f"the fleet's record ({c.known_by.source!r}, version {c.known_by.version}) stands"
                if c.outcome == "kept"
                else f"an observation of {source!r} made later (version {c.known_by.version}) stands"
            )
            out.notice(source, "knowledge_conflict", f"{source!r} saw switch {sw!r} {seen}; {why}")
        for name in merge.flagged:  # policy witness: a source lost the fleet's trust
            out.log(
                "source_distrusted",
                f"map {m.map_id!r}: {name!r} was contradicted by direct observations"
                f" {kn.strikes[name]} times: its reports no longer outweigh anyone's",
            )
        for name in merge.forgiven:  # policy witness: witnesses confirmed what it told first
            out.log(
                "source_trusted",
                f"map {m.map_id!r}: {name!r} is trusted again: witnesses confirmed news it told first"
                f" ({kn.strikes.get(name, 0)} strikes left)",
            )
        if merge.distrusted:
            ids = [g.switches[s].id for s in merge.distrusted]
            out.notice(
                source, "knowledge_conflict", f"{source!r} is distrusted: its report of {ids} was not learnt"
            )
        updated = merge.updated
        if not updated and not merge.forgotten:
            return
        gone = tuple(g.switches[s].id for s in merge.forgotten)
        out.knowledge(KnowledgeUpdate(m.map_id, kn.version, kn.states(updated), gone))
        self.replan_affected(m, exclude)

    def schedule_expiry(self, m: MapEntry) -> None:
        """Keep ``m``'s next expiry in the heap (after anything that may change it)."""
        t = m.knowledge.next_expiry()
        if t is None:
            self._expiry_at.pop(m.map_id, None)
        elif self._expiry_at.get(m.map_id) != t:
            self._expiry_at[m.map_id] = t
            heapq.heappush(self._expiry, (t, m.map_id))

    def expire(self, now: int) -> None:
        """Forget the statuses whose lifetime ended by ``now`` (module doc); due maps are
        handled in map id order."""
        heap = self._expiry
        if not heap or heap[0][0] > now:  # (every event passes here)
            return
        due = []
        while heap and heap[0][0] <= now:
            t, map_id = heapq.heappop(heap)
            if self._expiry_at.get(map_id) == t:  # (else replaced by a later entry)
                del self._expiry_at[map_id]
                due.append(map_id)
        for map_id in sorted(due):
            m = self._ctx.maps.get(map_id)
            if m is None:
                continue
            nxt = m.knowledge.next_expiry()
            if nxt is None or nxt > now:  # (cannot happen: every change reschedules; kept exact)
                self.schedule_expiry(m)
                continue
            gone = m.knowledge.expire(now)
            self.schedule_expiry(m)
            ids = tuple(m.graph.switches[s].id for s in gone)
            self._ctx.out.knowledge(KnowledgeUpdate(map_id, m.knowledge.version, (), ids))
            self.replan_affected(m, None)

    def replan_affected(self, m: MapEntry, exclude: str | None) -> None:
        """Replan every active agent on ``m`` that plans with the fleet's knowledge and whose
        plan no longer holds; the others are not disturbed."""
        ctx = self._ctx
        k = m.knowledge.knowledge
        for name in self._roster.on(m.map_id):  # (the agents on m, sorted)
            t2 = ctx.tasks[name]
            if name == exclude or not t2.share or t2.state is not TaskState.ACTIVE:
                continue
            plan = t2.plan
            assert plan is not None
            if not holds(plan, ctx.basis.get(name), k):
                ctx.step(t2, Trigger.INVALIDATE)
                t2.replans += 1
                self._replan(t2, t2.pos, "update")


def holds(plan: PlanRec, basis: Knowledge | None, k: Knowledge, extra: int = 0) -> bool:
    """True if ``plan`` still holds under knowledge ``k`` (module doc): every known switch is
    accounted for (``extra``: switches it accounts for in the decision about to be made) and
    ``basis``, the statuses it rests on (None: none recorded), is consistent with ``k``."""
    if k.known & ~(plan.accounted | extra):
        return False
    return basis is None or consistent(k, basis)


def check_conflicts(
    m: MapEntry, k: Knowledge, obs: list[tuple[int, bool]], *, source: str, at: int, t: int
) -> None:
    """Refuse (policy ``first``) observations that contradict ``k``, what the reporter plans
    with: the conflicts are recorded and :class:`~.errors.KnowledgeConflict` is raised (the
    request is answered ``knowledge_conflict``).  Under the other policies nothing is refused
    here: :meth:`Learning.learn` applies the policy."""
    if m.knowledge.policy != "first":
        return
    bad = conflicts_with(k, obs)
    if bad:
        prov = m.knowledge.provenance
        parts = []
        for s in bad:
            sw = m.graph.switches[s]
            src = f" (reported by {prov[s].source!r} at version {prov[s].version})" if s in prov else ""
            parts.append(f"{sw.id!r} is known {'open' if k.on >> s & 1 else 'closed'}{src}")
        m.knowledge.reject([(s, not bool(k.on >> s & 1)) for s in bad], source, at, t)
        raise KnowledgeConflict("observation contradicts the known status: " + "; ".join(parts))


def observations(m: MapEntry, obs: tuple[SwitchObs, ...], at: int) -> list[tuple[int, bool]]:
    """``obs`` seen at vertex ``at`` as ``(switch index, open)``, sorted by index.  Raises
    :class:`~.errors.UnknownSwitch` for a switch the map does not have, and
    :class:`~.errors.InvalidObservation` for one that does not end at ``at`` or is reported
    both open and closed."""
    g = m.graph
    seen: dict[int, bool] = {}
    for o in obs:
        s = m.switch_of.get(o.switch)
        if s is None:
            raise UnknownSwitch(o.switch, m.map_id)
        if not g.incident[at] >> s & 1:
            raise InvalidObservation(
                f"switch {o.switch!r} cannot be observed from {g.vertex_ids[at]!r}: it does not end there"
            )
        if seen.get(s, o.open) != o.open:
            raise InvalidObservation(f"switch {o.switch!r} is reported both open and closed")
        seen[s] = o.open
    return sorted(seen.items())


def reported(m: MapEntry, req: SwitchReport) -> tuple[int, int]:
    """The switch index of report ``req`` and the vertex it was seen from (-1: not said).
    Raises :class:`~.errors.UnknownSwitch` for a switch the map does not have, and
    :class:`~.errors.InvalidObservation` for one that does not end at the vertex named."""
    g = m.graph
    s = m.switch_of.get(req.switch)
    if s is None:
        raise UnknownSwitch(req.switch, m.map_id)
    at = -1
    if req.at is not None:
        at = g.vertex(req.at, "observation vertex")
        if not g.incident[at] >> s & 1:
            raise InvalidObservation(f"switch {req.switch!r} cannot be observed from {req.at!r}")
    return s, at


def ttls(m: MapEntry, obs: tuple[SwitchObs, ...]) -> dict[int, int]:
    """The lifetimes given with observations, by switch index (``obs`` checked by
    :func:`observations`)."""
    return {m.switch_of[o.switch]: o.ttl_ns for o in obs if o.ttl_ns is not None}

"""Read-only views of the engine's state: the fleet status page, map infos, knowledge snapshots.

Theory of operation
-------------------
These are what an operator or an agent asks to *see* (``planner-svc status``, the map and
knowledge queryables); they change nothing, so they cannot make replay diverge.  Each costs
what it shows, not the size of the fleet: a status page reads one page of the roster's sorted
agent ids and the counts by state that :meth:`~.context.Context.step` keeps up to date; the
maps listed are the first ``max_status_agents`` in id order (a heap selection when there are
more).
"""

from __future__ import annotations

import heapq

from planner_svc.errors import InvalidRequest, LimitExceeded
from planner_svc.fleet.context import Context
from planner_svc.fleet.records import MapEntry
from planner_svc.fleet.roster import Roster
from planner_svc.messages import AgentStatus, FleetStatus, KnowledgeSnapshot, MapInfo

STATUS_PAGE = 100
"""Agents in a status page when the request names no limit."""


def fleet_status(ctx: Context, roster: Roster, *, events: int, offset: int, limit: int | None) -> FleetStatus:
    """The fleet's counters (``events``: applied so far), the maps, the number of agents by
    state, and one page of agents: ``limit`` of them (default :data:`STATUS_PAGE`, at most
    ``max_status_agents``: else :class:`~planner_svc.errors.LimitExceeded`) from the
    ``offset``-th in id order (a negative one: :class:`~planner_svc.errors.InvalidRequest`)."""
    bound = ctx.config.max_status_agents
    if limit is None:
        limit = min(STATUS_PAGE, bound)
    if offset < 0 or limit < 0:
        raise InvalidRequest(f"status page offset {offset} and limit {limit} must not be negative")
    if limit > bound:
        raise LimitExceeded("max_status_agents", limit, bound, "agents in one status page")
    all_maps = ctx.maps
    first = heapq.nsmallest(bound, all_maps) if len(all_maps) > bound else sorted(all_maps)
    maps = tuple(map_info(all_maps[m]) for m in first)
    agents = []
    for name in roster.names(offset, limit):
        t = ctx.tasks[name]
        g = all_maps[t.map_id].graph
        agents.append(
            AgentStatus(
                agent=name,
                task=t.task_id,
                state=t.state.value,
                map=t.map_id,
                at=g.vertex_ids[t.pos],
                goal=g.vertex_ids[t.goal],
                pending=len(t.pending),
                plan=None if t.plan is None else t.plan.plan_id,
                decisions=t.decisions,
                replans=t.replans,
            )
        )
    return FleetStatus(
        events=events,
        decisions=ctx.next_decision - 1,
        jobs_started=ctx.jobs_started,
        jobs_running=len(ctx.jobs),
        conflicts=sum(m.knowledge.conflicts for m in all_maps.values()),
        maps=maps,
        agents=tuple(agents),
        maps_total=len(all_maps),
        agents_total=len(ctx.tasks),
        agents_offset=offset,
        by_state={st.value: n for st, n in ctx.counts.items() if n},
    )


def map_info(m: MapEntry) -> MapInfo:
    """What the status says of a loaded map."""
    g = m.graph
    return MapInfo(
        map=m.map_id,
        digest=g.digest,
        vertices=g.n_vertices,
        switches=g.n_switches,
        knowledge_version=m.knowledge.version,
        name=g.spec.name,
        version=g.spec.version,
    )


def knowledge_snapshot(m: MapEntry) -> KnowledgeSnapshot:
    """The fleet's knowledge of map ``m``: every known status with its provenance, the conflict
    policy, recent conflicts and distrusted sources."""
    k = m.knowledge
    return KnowledgeSnapshot(
        m.map_id,
        m.graph.digest,
        k.version,
        k.states(),
        k.conflicts,
        k.policy,
        k.recent_conflicts(),
        k.distrusted_sources(),
    )

"""The state the engine's pieces share: maps, tasks, running jobs, the plan cache, ids, outputs.

Theory of operation
-------------------
The engine is a handful of pieces, each in its own module and each owning its own bookkeeping
(:mod:`.roster`: agents' slots; :mod:`.learning`: knowledge changes and expiry;
:mod:`.decisions`: routes and answers; :mod:`.pending`: who waits for what; :mod:`.plans`:
planning jobs and their results).  What they all read and write is here, in one
:class:`Context` made by the :class:`~planner_svc.fleet.engine.Engine` and handed to each:

- ``maps`` (map id -> :class:`~.records.MapEntry`), ``tasks`` (agent -> its one
  :class:`~.records.AgentTask`), ``jobs`` (job id -> the running :class:`~.jobs.PlanJob`), the
  plan ``cache`` and each agent's plan *basis* (the statuses its plan rests on, :mod:`.learning`);
- the counters that make ids (tasks, jobs, plans, decisions): ids only grow, so that replaying
  the same events makes the same ids;
- the current event's time ``now``, the tasks it ended (their plans are released when the event
  is settled) and the :class:`~.outbox.Outbox` its outputs go to;
- the one way to move a task between states, :meth:`Context.step`, which keeps the counts by
  state that the fleet status shows.

Nothing here decides anything: the rules are in the pieces.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable

from planner_svc.errors import InvalidRequest
from planner_svc.fleet.errors import UnknownAgent, UnknownMap
from planner_svc.fleet.jobs import EngineConfig, JobReason, PlanJob
from planner_svc.fleet.knowledge import CONFLICT_POLICIES
from planner_svc.fleet.outbox import Outbox
from planner_svc.fleet.plancache import PlanCache
from planner_svc.fleet.records import AgentTask, MapEntry
from planner_svc.fleet.states import TaskState, Trigger, step
from planner_svc.messages import StartPlan
from planner_svc.model.knowledge import Knowledge
from planner_svc.planning.base import check_search_bytes
from planner_svc.planning.registry import planner_from_spec

Replan = Callable[[AgentTask, int, JobReason], None]
"""``replan(task, origin, reason)``: plan ``task`` afresh from vertex ``origin`` (a cached plan
or a new job; :meth:`planner_svc.fleet.plans.Plans.start`).  The pieces below :mod:`.plans`
are given this hook, so that no module imports one that imports it back."""


class Context:
    """The engine's shared state (module doc).  Not thread-safe, like the engine.  Raises
    :class:`~planner_svc.errors.InvalidRequest` for a configuration the engine cannot run with
    (:func:`check_config`)."""

    __slots__ = (
        "basis",
        "cache",
        "config",
        "counts",
        "ended",
        "jobs",
        "jobs_started",
        "maps",
        "next_decision",
        "next_job",
        "next_plan",
        "next_task",
        "now",
        "out",
        "tasks",
    )

    def __init__(self, config: EngineConfig) -> None:
        check_config(config)
        self.config = config
        self.maps: dict[str, MapEntry] = {}
        self.tasks: dict[str, AgentTask] = {}
        self.jobs: dict[int, PlanJob] = {}
        self.cache = PlanCache(config.plan_cache, config.plan_cache_bytes)
        self.basis: dict[str, Knowledge] = {}  # agent -> the statuses its current plan rests on
        self.out = Outbox()
        self.ended: list[AgentTask] = []  # tasks ended by the current event (plans to release)
        self.now = 0  # the current event's time
        self.counts = dict.fromkeys(TaskState, 0)  # tasks by state
        self.jobs_started = 0
        self.next_task = 1
        self.next_job = 1
        self.next_plan = 1
        self.next_decision = 1

    # -- look-ups

    def map(self, map_id: str) -> MapEntry:
        """The map ``map_id``; raises :class:`~.errors.UnknownMap`."""
        m = self.maps.get(map_id)
        if m is None:
            raise UnknownMap(map_id, heapq.nsmallest(UnknownMap.SHOWN, self.maps), len(self.maps))
        return m

    def task(self, agent: str) -> AgentTask:
        """``agent``'s task; raises :class:`~.errors.UnknownAgent`."""
        t = self.tasks.get(agent)
        if t is None:
            raise UnknownAgent(agent)
        return t

    def knowledge(self, task: AgentTask) -> Knowledge:
        """What ``task`` plans with: the fleet's knowledge of its map, or (``share`` false) its own."""
        return self.maps[task.map_id].knowledge.knowledge if task.share else task.own

    # -- task lifecycle

    def step(self, task: AgentTask, trigger: Trigger) -> None:
        """Move ``task`` by ``trigger`` (:func:`~.states.step`), keeping the counts by state."""
        new = step(task.state, trigger)
        self.counts[task.state] -= 1
        self.counts[new] += 1
        task.state = new

    def release(self, task: AgentTask) -> None:
        """``task`` no longer follows its plan: drop the plan's memory (idempotent)."""
        rec = task.plan
        if rec is not None and rec.held is not None:
            rec.held = None
            rec.memo = {}
            if rec.key is not None:
                self.cache.unuse(rec.key)

    # -- jobs

    def announce(self, task: AgentTask, job: PlanJob) -> None:
        """Register ``job`` as ``task``'s running job (superseding any other) and ask for it to
        be run (a :class:`~planner_svc.messages.StartPlan`)."""
        self.jobs[job.job] = job
        self.jobs_started += 1
        task.job = job.job
        g = job.task.graph
        k = job.task.knowledge if job.config is None else job.config.knowledge
        self.out.start(
            StartPlan(
                job=job.job,
                agent=task.agent,
                task=task.task_id,
                map=task.map_id,
                origin=g.vertex_ids[job.task.start if job.config is None else job.config.pos],
                goal=g.vertex_ids[task.goal],
                planner=task.planner,
                budget=task.budget,
                knowledge_version=job.knowledge_version,
                reason=job.reason,
                known_open=tuple(s.id for s in g.switches if k.on >> s.index & 1),
                known_closed=tuple(s.id for s in g.switches if k.off >> s.index & 1),
                kind="decide" if job.kind == "decide" else "plan",
                seed=task.seed,
            )
        )

    # -- ids (counters: replaying the same events makes the same ids)

    def new_task_id(self) -> int:
        self.next_task += 1
        return self.next_task - 1

    def new_job(self) -> int:
        self.next_job += 1
        return self.next_job - 1

    def new_plan_id(self) -> int:
        self.next_plan += 1
        return self.next_plan - 1

    def new_decision(self) -> int:
        self.next_decision += 1
        return self.next_decision - 1


def check_config(c: EngineConfig) -> None:
    """Raise :class:`~planner_svc.errors.InvalidRequest` unless the engine can run with ``c``:
    a default planner the registry knows, a known conflict policy, bounds that are not negative
    (and, for the agents, at least one)."""
    planner_from_spec(c.default_planner)  # raises InvalidRequest for a bad spec
    if c.conflict_policy not in CONFLICT_POLICIES:
        raise InvalidRequest(
            f"unknown conflict policy {c.conflict_policy!r}; expected one of {', '.join(CONFLICT_POLICIES)}"
        )
    for name, value, low in (
        ("plan_cache", c.plan_cache, 0),
        ("plan_cache_bytes", c.plan_cache_bytes, 0),
        ("agent_idle_ns", c.agent_idle_ns, 0),
        ("max_status_agents", c.max_status_agents, 1),
        ("max_agents", c.max_agents, 1),
    ):
        if value < low:
            raise InvalidRequest(f"engine configuration: {name} must be at least {low}, not {value}")
    check_search_bytes(c.max_search_bytes, "engine configuration: max_search_bytes")

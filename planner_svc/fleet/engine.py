"""The fleet engine: events in, outputs out.  Pure: no zenoh, no threads, no clock.

Theory of operation
-------------------
``engine.apply(event) -> list[Output]`` is the only way in.  Events (:data:`~planner_svc.messages.Event`)
are maps loaded, requests received from agents, planning jobs finished, and requests the
service refused at a scheduling bound (:class:`~planner_svc.messages.Refused`: answered
``limit_exceeded``, nothing else changes, so the refusal is recorded and replays); outputs are
replies, publications, and *planning jobs to run* (:class:`~planner_svc.messages.StartPlan`).
Planning is the one slow thing, so it is not done inside ``apply``: the caller runs
``engine.job(n).run()`` wherever it likes (a worker thread) and then applies
``PlanFinished(job=n)`` with the result.  Without a result, ``apply`` runs the job itself: that
is how a replay of recorded events reproduces every output byte for byte (planning is a pure
function of the job; ids and versions are counters).

Per agent the engine keeps one task: its state (:mod:`.states`), position, the plan it
follows, the *route* it was last given (the path to its next decision point), and requests
waiting for a plan (answered in arrival order).  Knowledge is per map
(:class:`~.knowledge.SharedKnowledge`); an agent plans with the fleet's knowledge unless its
task says ``share: false`` (then with its own observations only).

This module dispatches events, checks requests and runs the tasks' lifecycle; the work is
done by pieces that each own their bookkeeping: :mod:`.context` (the state they share: maps,
tasks, running jobs, the plan cache, ids), :mod:`.outbox` (the event's outputs, in order),
:mod:`.roster` (agents' slots), :mod:`.learning` (observations learnt, expiry, replanning; when a
plan holds), :mod:`.decisions` (routes and answers), :mod:`.pending` (requests waiting for a
job), :mod:`.plans` (planning jobs and their results) and :mod:`.views` (status, snapshots).

**An event** runs in this order: free the idle slots due by its time, forget the statuses whose
lifetime ended by then (times come from events, so replay is exact), handle the event, then
*settle*: release the plans of the tasks it ended and trim the plan cache.  Every answer and job
names the knowledge version it used.

Errors are raised as :class:`~planner_svc.errors.PlannerError` by the handlers *before* they
change anything, and become an error reply (or a :class:`Notice` for publications).
Determinism: agents are visited in sorted order, switches in index order, nothing depends on
hashing of strings.
"""

from __future__ import annotations

import msgspec

from planner_svc.errors import InternalError, InvalidRequest, LimitExceeded, PlannerError
from planner_svc.fleet import views
from planner_svc.fleet.answers import vertex_poses
from planner_svc.fleet.context import Context
from planner_svc.fleet.decisions import Decisions
from planner_svc.fleet.errors import (
    MapInUse,
    NoActiveTask,
    ObservationsMissing,
    PositionInconsistent,
    StaleTask,
    UnknownAgent,
)
from planner_svc.fleet.jobs import EngineConfig, JobReason, JobResult, PlanJob
from planner_svc.fleet.knowledge import SharedKnowledge
from planner_svc.fleet.learning import Learning, check_conflicts, observations, reported, ttls
from planner_svc.fleet.pending import PendingQueue
from planner_svc.fleet.plancache import PlanCache
from planner_svc.fleet.plans import Plans
from planner_svc.fleet.records import (
    AgentTask,
    MapEntry,
    Pending,
    check_name,
    obs_masks,
    with_masks,
    with_obs,
)
from planner_svc.fleet.roster import Roster
from planner_svc.fleet.states import TaskState, Trigger, step
from planner_svc.messages import (
    SCHEDULING_LIMITS,
    AssignTask,
    CancelTask,
    Event,
    FleetStatus,
    Inbound,
    KnowledgeSnapshot,
    MapDocument,
    MapLoaded,
    NextAction,
    Output,
    PlanFinished,
    Refused,
    SwitchReport,
    TaskCancelled,
)
from planner_svc.model.mapfile import validate
from planner_svc.model.ugraph import UGraph
from planner_svc.planning.exact import trap_free
from planner_svc.planning.registry import planner_from_spec

STATUS_PAGE = views.STATUS_PAGE


class Engine:
    """The fleet's state machine (module doc).  Not thread-safe: one caller at a time.

    ``raise_internal`` re-raises unexpected exceptions instead of answering ``internal`` (tests).
    """

    def __init__(self, config: EngineConfig | None = None, *, raise_internal: bool = False) -> None:
        self.config = config or EngineConfig()
        self._ctx = ctx = Context(self.config)  # (raises InvalidRequest for a bad configuration)
        self.raise_internal = raise_internal
        self.maps = ctx.maps  # (the same objects: read by the adapters, never replaced)
        self.tasks = ctx.tasks
        self.jobs = ctx.jobs
        self.cache: PlanCache = ctx.cache
        self.events = 0
        self._out = ctx.out
        self._roster = Roster(ctx)
        self._decisions = Decisions(ctx, replan=self._replan)
        self._queue = PendingQueue(ctx, self._decisions)
        self._plans = Plans(ctx, self._decisions, self._queue)
        self._learning = Learning(ctx, self._roster, replan=self._plans.start)
        self._valid_planners: set[tuple[str, int]] = set()

    # ------------------------------------------------------------------ public API

    def apply(self, event: Event, outcome: JobResult | None = None) -> list[Output]:
        """Act on ``event``; returns the outputs in order.  Never raises for bad input.

        ``outcome`` is the result of ``self.job(event.job).run()`` for a :class:`PlanFinished`
        event (computed here when omitted).
        """
        self.events += 1
        if isinstance(event, Refused):  # refused before the engine: nothing changes (not even time)
            self._refused(event)
            return self._out.take()
        self._ctx.now = event.time_ns
        try:
            self._roster.free_idle(event.time_ns)
            self._learning.expire(event.time_ns)
            if isinstance(event, Inbound):
                self._inbound(event)
            elif isinstance(event, PlanFinished):
                self._plans.finished(event, outcome)
            elif isinstance(event, MapLoaded):
                self._map_loaded(event)
            else:
                raise InternalError(f"not an engine event: {type(event).__name__}")
        except PlannerError as exc:
            self._failed(event, exc)
        except Exception as exc:
            if self.raise_internal:
                self._out.take()  # (the event's outputs so far go with the exception)
                raise
            self._failed(event, InternalError(f"{type(exc).__name__}: {exc}"))
        self._settle()
        return self._out.take()

    def job(self, job: int) -> PlanJob:
        """The runnable job announced by ``StartPlan(job=job)`` (raises ``KeyError`` once finished)."""
        return self.jobs[job]

    def wanted(self, job: int) -> bool:
        """Whether job ``job``'s result can still matter: it is running and it is still the job
        of its agent's current task.  False once its task ended, was replaced, or a newer job
        superseded it; then whatever it returns is ignored, so a runner may stop it and apply
        ``PlanFinished(job, cancelled=True)``.  Monotone: a job that is not wanted never is
        again (tasks and jobs get new ids, never old ones)."""
        return self._plans.wanted(job)

    @property
    def jobs_started(self) -> int:
        """Planning jobs announced so far (plan and decide jobs)."""
        return self._ctx.jobs_started

    def graph(self, map_id: str) -> UGraph:
        return self._ctx.map(map_id).graph

    def state_of(self, agent: str) -> TaskState | None:
        t = self.tasks.get(agent)
        return None if t is None else t.state

    def status(self, offset: int = 0, limit: int | None = None) -> FleetStatus:
        """The fleet's counters, the maps, the number of agents by state, and one page of
        agents (:func:`.views.fleet_status`: ``limit`` of them, default :data:`STATUS_PAGE`,
        from the ``offset``-th in id order).  Its cost is the page's, not the fleet's."""
        return views.fleet_status(self._ctx, self._roster, events=self.events, offset=offset, limit=limit)

    def knowledge_snapshot(self, map_id: str) -> KnowledgeSnapshot:
        return views.knowledge_snapshot(self._ctx.map(map_id))

    def fleet_tasks(self, map_id: str) -> list[tuple[str, int, int]]:
        """``(agent, vertex, goal)`` of every agent with a live task on ``map_id`` that plans
        with the fleet's knowledge, sorted by agent (the vertex is its last reported one).
        Raises :class:`~planner_svc.fleet.errors.UnknownMap`."""
        self._ctx.map(map_id)
        tasks = [self.tasks[a] for a in self._roster.on(map_id)]
        return [(t.agent, t.pos, t.goal) for t in tasks if t.share and not t.state.terminal]

    def map_document(self, map_id: str) -> MapDocument:
        m = self._ctx.map(map_id)
        return MapDocument(map_id, m.graph.digest, m.graph.spec)

    # ------------------------------------------------------------------ events

    def _settle(self) -> None:
        """After every event: release the plans of the tasks it ended, then evict unused plans
        over the cache's byte bound (:mod:`.plancache`)."""
        ctx = self._ctx
        ended, ctx.ended = ctx.ended, []
        for t in ended:
            if t.state.terminal:
                t.ended_ns = ctx.now
                ctx.release(t)
        self.cache.trim()

    def _replan(self, task: AgentTask, origin: int, reason: JobReason) -> None:
        """The :data:`~.context.Replan` hook of the pieces below :mod:`.plans`."""
        self._plans.start(task, origin, reason)

    def _refused(self, ev: Refused) -> None:
        """Answer a request the service refused at one of its scheduling bounds: the
        ``limit_exceeded`` of that refusal.  A refusal that no bound explains (an unknown
        bound, a value within it) is a bug of whoever made the event: ``internal``."""
        exc: PlannerError
        try:
            check_name(ev.agent, "agent id")
            if ev.limit not in SCHEDULING_LIMITS or not 1 <= ev.bound < ev.value:
                raise InternalError(
                    f"a refusal that no scheduling bound explains: {ev.limit} at {ev.value} of {ev.bound}"
                )
            exc = LimitExceeded(ev.limit, ev.value, ev.bound, ev.what)
        except PlannerError as bad:
            exc = bad
        if ev.rid is not None:
            self._out.error(ev.rid, ev.agent, exc)
        else:
            self._out.notice(ev.agent, exc.code, exc.message)

    def _failed(self, event: Event, exc: PlannerError) -> None:
        out = self._out
        if isinstance(event, Inbound):
            if event.rid is not None:
                out.error(event.rid, event.agent, exc)
            else:
                out.notice(event.agent, exc.code, exc.message)
        else:
            out.log(exc.code, exc.message)

    def _map_loaded(self, ev: MapLoaded) -> None:
        check_name(ev.map, "map id")
        spec = validate(msgspec.to_builtins(ev.spec), f"map {ev.map!r}")
        graph = UGraph(spec)
        old = self.maps.get(ev.map)
        if old is not None:
            if old.graph.digest == graph.digest:
                self._out.log("map_unchanged", f"map {ev.map!r} reloaded unchanged ({graph.digest[:12]})")
                return
            on = self._roster.on(ev.map)  # (sorted)
            users = [a for a in on if not self.tasks[a].state.terminal]
            if users:
                raise MapInUse(f"map {ev.map!r} cannot be replaced: agents {users} have tasks on it")
            for a in on:
                self._roster.forget(a)  # finished tasks on the old map are forgotten with it
        version = 0 if old is None else old.knowledge.version + 1
        knowledge = SharedKnowledge(graph, self.config.conflict_policy, version)
        self.maps[ev.map] = MapEntry(
            ev.map,
            graph,
            knowledge,
            {s.id: s.index for s in graph.switches},
            trap_free(graph),
            vertex_poses(graph) if self.config.action_poses else None,
        )
        self._learning.schedule_expiry(self.maps[ev.map])
        self._out.log(
            "map_loaded",
            f"map {ev.map!r}: {graph.n_vertices} vertices, {graph.n_switches} switches,"
            f" sha256 {graph.digest[:12]}",
        )

    def _inbound(self, ev: Inbound) -> None:
        known = self.tasks.get(ev.agent)
        if known is None:  # (names of known agents were checked already)
            check_name(ev.agent, "agent id")
        else:
            known.last_ns = ev.time_ns  # (not idle: agent_idle_ns counts from here)
        req = ev.request
        if isinstance(req, NextAction):
            self._next(ev, req)
        elif isinstance(req, SwitchReport):
            self._report(ev, req)
        elif isinstance(req, AssignTask):
            self._assign(ev, req)
        else:
            self._cancel(ev, req)

    def _assign(self, ev: Inbound, req: AssignTask) -> None:
        c = self.config
        m = self._ctx.map(req.map)
        g = m.graph
        start = g.vertex(req.start, "start")
        goal = g.vertex(req.goal, "goal")
        if req.objective not in (None, "safe", "A"):
            raise InvalidRequest(f"unknown objective {req.objective!r}: choose 'safe' (the default) or 'A'")
        planner = c.default_planner if req.planner is None else req.planner
        if (planner, req.seed) not in self._valid_planners:
            # raises InvalidRequest for a bad spec, LimitExceeded for an option over max_budget
            planner_from_spec(planner, seed=req.seed, max_work=c.max_budget if c.work_limits else None)
            if len(self._valid_planners) < 1024:
                self._valid_planners.add((planner, req.seed))
        budget = c.default_budget if req.budget is None else req.budget
        if budget > c.max_budget:
            if c.work_limits:
                raise LimitExceeded("max_budget", budget, c.max_budget, "the task's budget in work units")
            raise InvalidRequest(f"budget {budget} exceeds this service's maximum {c.max_budget}")
        prev = self.tasks.get(ev.agent)
        if prev is None and len(self.tasks) >= c.max_agents:
            raise LimitExceeded(
                "max_agents",
                len(self.tasks) + 1,
                c.max_agents,
                "agents with a task; an ended task's slot is freed after agent_idle_ns without a"
                " request, or at once by a cancel with release",
            )
        obs = observations(m, req.observations, start)
        if req.share:
            check_conflicts(m, m.knowledge.knowledge, obs, source=ev.agent, at=start, t=ev.time_ns)
        # -- validated: change state from here on
        if prev is not None and not prev.state.terminal:
            self._end(prev, f"task {prev.task_id} was superseded by a new assignment")
        task = AgentTask(
            agent=ev.agent,
            task_id=self._ctx.new_task_id(),
            map_id=req.map,
            start=start,
            goal=goal,
            planner=planner,
            seed=req.seed,
            budget=budget,
            share=req.share,
            state=step(None, Trigger.ASSIGN),
            pos=start,
            allowed={start},
            objective=c.objective if req.objective is None else req.objective,
            last_ns=ev.time_ns,
        )
        if prev is None:
            self._roster.add(task)
        else:
            self._roster.replace(prev, task)  # (prev ended above, or before)
        task.own = with_obs(task.own, obs)
        who, ttl = ev.agent, ttls(m, req.observations)
        self._learning.learn(m, obs, source=who, at=start, t=ev.time_ns, exclude=who, ttl=ttl, direct=True)
        task.pending.append(Pending(ev.rid, "assign", start))
        self._plans.start(task, start, "assign")

    def _cancel(self, ev: Inbound, req: CancelTask) -> None:
        task = self._ctx.task(ev.agent)
        if not task.state.terminal:
            self._end(task, f"task {task.task_id} was cancelled" + (f": {req.reason}" if req.reason else ""))
        self._out.reply(ev.rid, ev.agent, TaskCancelled(ev.agent, task.task_id, task.state.value))
        if req.release:  # the agent is done with the service: its slot is free at once
            self._roster.forget(ev.agent)

    def _end(self, task: AgentTask, why: str) -> None:
        """End ``task`` (cancelled or superseded); the requests it had waiting are refused."""
        self._ctx.step(task, Trigger.CANCEL)
        self._ctx.ended.append(task)
        task.job = None
        self._queue.refuse(task, NoActiveTask(why))

    def _next(self, ev: Inbound, req: NextAction) -> None:
        task = self._ctx.task(ev.agent)
        if req.task is not None and req.task != task.task_id:
            raise StaleTask(f"task {req.task} is not {ev.agent!r}'s current task ({task.task_id})")
        if task.state is TaskState.CANCELLED:
            raise NoActiveTask(f"{ev.agent!r} has no active task (task {task.task_id} was cancelled)")
        m = self.maps[task.map_id]
        g = m.graph
        at = g.vertex(req.at, "position")
        if at not in task.allowed:
            route = [g.vertex_ids[v] for v in task.route.path] if task.route else [g.vertex_ids[task.pos]]
            raise PositionInconsistent(
                f"{ev.agent!r} reports position {req.at!r}, which is not on the route it was given: {route}"
            )
        k = self._ctx.knowledge(task)
        obs: list[tuple[int, bool]] = []
        after = k
        if req.observations:
            obs = observations(m, req.observations, at)
            mask, on = obs_masks(obs)
            if k.known & mask & (k.on ^ on):  # (some contradict what the agent plans with)
                check_conflicts(m, k, obs, source=ev.agent, at=at, t=ev.time_ns)
            after = with_masks(k, mask, on)
        missing = g.incident[at] & ~after.known
        if missing and at != task.goal:
            names = [s.id for s in g.switches if missing >> s.index & 1]
            raise ObservationsMissing(
                f"the status of switches {names} at {req.at!r} must be observed (send them as observations)"
            )
        # -- validated
        if obs:  # (nothing to learn from a request without observations: a re-ask)
            task.own = after if task.own is k else with_masks(task.own, mask, on)
            ttl = ttls(m, req.observations) if any(o.ttl_ns is not None for o in req.observations) else None
            self._learning.learn(
                m, obs, source=ev.agent, at=at, t=ev.time_ns, exclude=ev.agent, ttl=ttl, direct=True
            )
        task.pos = at
        if task.state in (TaskState.PLANNING, TaskState.REPLANNING) or task.job is not None:
            task.pending.append(Pending(ev.rid, "next", at))
        elif task.state is TaskState.ACTIVE:
            self._decisions.answer(task, at, ev.rid)
        else:
            self._out.reply(ev.rid, ev.agent, self._decisions.terminal(task, at))

    def _report(self, ev: Inbound, req: SwitchReport) -> None:
        task = self.tasks.get(ev.agent)
        if req.map is not None:
            m = self._ctx.map(req.map)
        elif task is not None:
            m = self.maps[task.map_id]
        else:
            raise UnknownAgent(ev.agent)
        s, at = reported(m, req)
        obs = [(s, req.open)]
        seen = ev.time_ns if req.time_ns is None else req.time_ns
        check_conflicts(m, m.knowledge.knowledge, obs, source=ev.agent, at=at, t=seen)
        if task is not None and task.map_id == m.map_id and not task.state.terminal:
            check_conflicts(m, task.own, obs, source=ev.agent, at=at, t=seen)
            task.own = with_obs(task.own, obs)
        ttl = {} if req.ttl_ns is None else {s: req.ttl_ns}
        self._learning.learn(m, obs, source=ev.agent, at=at, t=seen, exclude=None, ttl=ttl, now=ev.time_ns)

"""The fleet engine: events in, outputs out.  Pure: no zenoh, no threads, no clock.

Theory of operation
-------------------
``engine.apply(event) -> list[Output]`` is the only way in.  Events (:data:`~planner_svc.messages.Event`)
are maps loaded, requests received from agents, and planning jobs finished; outputs are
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

**When is a plan still good?**  A plan made from vertex ``o`` with knowledge ``K0`` accounts for
``K0``, for the switches at ``o``, and for those at each decision point the agent has reached by
following it (the policy contract: observations happen at the start and at the end of each
route).  It *rests on* the statuses it was given or used at a decision point (its *basis*).
While every known switch is accounted for and every status of the basis is still known,
unchanged, the plan's policy answers from its cache.  Anything else *invalidates* the plan:
a switch learnt that it did not account for (a discovery by another agent, or something the
agent saw on the way), a status of its basis replaced (conflict policy ``latest``) or
forgotten (a lifetime ended, see :mod:`.knowledge`).  The engine then replans from the agent's
vertex, and, for changes made by others, compares the new decision with the route the agent
is walking and publishes a :class:`~planner_svc.messages.PlanUpdate` only if the route or its
expected cost changed.  Agents whose plans still hold are not disturbed.  The new decision is
made where the agent last asked, and the agent may have walked on: an update saying the goal
is unreachable ends the task only if no vertex the agent may be at can still reach it (with
doors that change, one it walked through may have closed behind it); a planning job still
running for the agent is superseded by the replan, and a decision computed on knowledge that
has changed since is not used (the waiting requests are answered afresh).

**Knowledge changes** come from observations in requests and reports (:meth:`_learn`) and from
expiry: before every event the engine forgets the statuses whose lifetime ended at or before
the event's time (times come from events, so replay is exact).  Every answer and job names
the knowledge version it used.

**Positions.**  An agent may ask at any vertex of a route it was given (a re-ask at the same
vertex, or mid-route); at the route's end it gets the plan's next decision, mid-route the rest
of the route (nothing new learnt) or a new plan (something new learnt, or the route was given
under a plan that has since been replaced).  Anywhere else is
``position_inconsistent``.  At the goal the answer is always ``arrived``.

Errors are raised as :class:`~planner_svc.errors.PlannerError` by the handlers *before* they
change anything, and become an error reply (or a :class:`Notice` for publications).
Determinism: agents are visited in sorted order, switches in index order, nothing depends on
hashing of strings.
"""

from __future__ import annotations

import bisect
import heapq
import math

import msgspec

from planner_svc.errors import Cancelled, InternalError, InvalidRequest, LimitExceeded, PlannerError
from planner_svc.fleet import answers
from planner_svc.fleet.errors import (
    InvalidObservation,
    KnowledgeConflict,
    MapInUse,
    NoActiveTask,
    ObservationsMissing,
    PositionInconsistent,
    StaleTask,
    Superseded,
    UnknownAgent,
    UnknownMap,
    UnknownSwitch,
)
from planner_svc.fleet.jobs import EngineConfig, JobReason, JobResult, PlanJob, summarize
from planner_svc.fleet.knowledge import CONFLICT_POLICIES, SharedKnowledge, conflicts_with, consistent
from planner_svc.fleet.plancache import CacheKey, PlanCache, cache_key
from planner_svc.fleet.records import (
    MEMO_LIMIT,
    REL_TOL,
    AgentTask,
    MapEntry,
    Memo,
    Pending,
    PlanRec,
    Route,
    check_name,
    obs_masks,
    path_costs,
    with_masks,
    with_obs,
)
from planner_svc.fleet.states import TaskState, Trigger, step
from planner_svc.fleet.validity import arrival, can_reach, outcome_fits
from planner_svc.messages import (
    Action,
    AgentStatus,
    AssignTask,
    CancelTask,
    ErrorReply,
    Event,
    FleetStatus,
    Inbound,
    KnowledgeSnapshot,
    KnowledgeUpdate,
    Logged,
    MapDocument,
    MapInfo,
    MapLoaded,
    NextAction,
    Notice,
    Output,
    PlanDone,
    PlanFinished,
    PlanSummary,
    PlanUpdate,
    SendKnowledge,
    SendReply,
    SendUpdate,
    StartPlan,
    SwitchObs,
    SwitchReport,
    TaskAssigned,
    TaskCancelled,
)
from planner_svc.model.knowledge import Config, Knowledge
from planner_svc.model.mapfile import validate
from planner_svc.model.ugraph import UGraph
from planner_svc.planning.base import Decision, Plan, Task
from planner_svc.planning.exact import trap_free
from planner_svc.planning.registry import planner_from_spec

STATUS_PAGE = 100
"""Agents in a status page when the request names no limit."""


class Engine:
    """The fleet's state machine (module doc).  Not thread-safe: one caller at a time.

    ``raise_internal`` re-raises unexpected exceptions instead of answering ``internal`` (tests).
    """

    def __init__(self, config: EngineConfig | None = None, *, raise_internal: bool = False) -> None:
        self.config = config or EngineConfig()
        planner_from_spec(self.config.default_planner)  # raises InvalidRequest for a bad spec
        if self.config.conflict_policy not in CONFLICT_POLICIES:
            raise InvalidRequest(
                f"unknown conflict policy {self.config.conflict_policy!r};"
                f" expected one of {', '.join(CONFLICT_POLICIES)}"
            )
        c = self.config
        for name, value, low in (
            ("plan_cache", c.plan_cache, 0),
            ("plan_cache_bytes", c.plan_cache_bytes, 0),
            ("agent_idle_ns", c.agent_idle_ns, 0),
            ("max_status_agents", c.max_status_agents, 1),
            ("max_agents", c.max_agents, 1),
        ):
            if value < low:
                raise InvalidRequest(f"engine configuration: {name} must be at least {low}, not {value}")
        self.raise_internal = raise_internal
        self.maps: dict[str, MapEntry] = {}
        self.tasks: dict[str, AgentTask] = {}
        self.jobs: dict[int, PlanJob] = {}
        self.cache = PlanCache(self.config.plan_cache, self.config.plan_cache_bytes)
        self._ended: list[AgentTask] = []  # tasks ended by the current event (plans to release)
        self._now = 0  # the current event's time
        self._names: list[str] = []  # the agents with a task, sorted (status pages)
        self._on_map: dict[str, list[str]] = {}  # map id -> the agents with a task on it, sorted
        self._idle: list[tuple[int, str]] = []  # heap of (when to look at the agent again, agent)
        self._idle_due: dict[str, int] = {}  # agent -> its one valid entry of _idle
        self._counts = dict.fromkeys(TaskState, 0)  # tasks by state
        self._expiry: list[tuple[int, str]] = []  # heap of (a map's next expiry, map id)
        self._expiry_at: dict[str, int] = {}  # map id -> its one valid entry of _expiry
        self._valid_planners: set[tuple[str, int]] = set()
        self.events = 0
        self.jobs_started = 0
        self._next_task = 1
        self._next_job = 1
        self._next_plan = 1
        self._next_decision = 1
        self._basis: dict[str, Knowledge] = {}  # agent -> the statuses its current plan rests on

    # ------------------------------------------------------------------ public API

    def apply(self, event: Event, outcome: JobResult | None = None) -> list[Output]:
        """Act on ``event``; returns the outputs in order.  Never raises for bad input.

        ``outcome`` is the result of ``self.job(event.job).run()`` for a :class:`PlanFinished`
        event (computed here when omitted).
        """
        self.events += 1
        out: list[Output] = []
        self._now = event.time_ns
        try:
            self._free_idle(event.time_ns, out)
            self._expire(event.time_ns, out)
            if isinstance(event, Inbound):
                self._inbound(event, out)
            elif isinstance(event, PlanFinished):
                self._plan_finished(event, outcome, out)
            elif isinstance(event, MapLoaded):
                self._map_loaded(event, out)
            else:
                raise InternalError(f"not an engine event: {type(event).__name__}")
        except PlannerError as exc:
            self._failed(event, exc, out)
        except Exception as exc:
            if self.raise_internal:
                raise
            self._failed(event, InternalError(f"{type(exc).__name__}: {exc}"), out)
        self._settle()
        return out

    def job(self, job: int) -> PlanJob:
        """The runnable job announced by ``StartPlan(job=job)`` (raises ``KeyError`` once finished)."""
        return self.jobs[job]

    def wanted(self, job: int) -> bool:
        """Whether job ``job``'s result can still matter: it is running and it is still the job
        of its agent's current task.  False once its task ended, was replaced, or a newer job
        superseded it; then whatever it returns is ignored, so a runner may stop it and apply
        ``PlanFinished(job, cancelled=True)``.  Monotone: a job that is not wanted never is
        again (tasks and jobs get new ids, never old ones)."""
        j = self.jobs.get(job)
        if j is None:
            return False
        t = self.tasks.get(j.agent)
        return t is not None and t.task_id == j.task_id and t.job == job

    def graph(self, map_id: str) -> UGraph:
        return self._map(map_id).graph

    def state_of(self, agent: str) -> TaskState | None:
        t = self.tasks.get(agent)
        return None if t is None else t.state

    def status(self, offset: int = 0, limit: int | None = None) -> FleetStatus:
        """The fleet's counters, the maps (the first ``max_status_agents`` in id order), the
        number of agents by state, and one page of agents: ``limit`` of them (default
        :data:`STATUS_PAGE`, at most ``max_status_agents``: else :class:`LimitExceeded`) from
        the ``offset``-th in id order.  Its cost is the page's, not the fleet's (the ids are
        kept sorted, the counts kept up to date)."""
        bound = self.config.max_status_agents
        if limit is None:
            limit = min(STATUS_PAGE, bound)
        if offset < 0 or limit < 0:
            raise InvalidRequest(f"status page offset {offset} and limit {limit} must not be negative")
        if limit > bound:
            raise LimitExceeded("max_status_agents", limit, bound, "agents in one status page")
        first = heapq.nsmallest(bound, self.maps) if len(self.maps) > bound else sorted(self.maps)
        maps = tuple(self._map_info(self.maps[m]) for m in first)
        agents = []
        for name in self._names[offset : offset + limit]:
            t = self.tasks[name]
            g = self.maps[t.map_id].graph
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
            events=self.events,
            decisions=self._next_decision - 1,
            jobs_started=self.jobs_started,
            jobs_running=len(self.jobs),
            conflicts=sum(m.knowledge.conflicts for m in self.maps.values()),
            maps=maps,
            agents=tuple(agents),
            maps_total=len(self.maps),
            agents_total=len(self.tasks),
            agents_offset=offset,
            by_state={st.value: n for st, n in self._counts.items() if n},
        )

    def knowledge_snapshot(self, map_id: str) -> KnowledgeSnapshot:
        m = self._map(map_id)
        k = m.knowledge
        return KnowledgeSnapshot(
            map_id,
            m.graph.digest,
            k.version,
            k.states(),
            k.conflicts,
            k.policy,
            k.recent_conflicts(),
            k.distrusted_sources(),
        )

    def fleet_tasks(self, map_id: str) -> list[tuple[str, int, int]]:
        """``(agent, vertex, goal)`` of every agent with a live task on ``map_id`` that plans
        with the fleet's knowledge, sorted by agent (the vertex is its last reported one).
        Raises :class:`~planner_svc.fleet.errors.UnknownMap`."""
        self._map(map_id)
        tasks = [self.tasks[a] for a in self._on_map.get(map_id, ())]
        return [(t.agent, t.pos, t.goal) for t in tasks if t.share and not t.state.terminal]

    def map_document(self, map_id: str) -> MapDocument:
        m = self._map(map_id)
        return MapDocument(map_id, m.graph.digest, m.graph.spec)

    def _settle(self) -> None:
        """After every event: release the plans of the tasks it ended, then evict unused plans
        over the cache's byte bound (:mod:`.plancache`)."""
        ended, self._ended = self._ended, []
        for t in ended:
            if t.state.terminal:
                t.ended_ns = self._now
                self._release(t)
        self.cache.trim()

    def _step(self, task: AgentTask, trigger: Trigger) -> None:
        """Move ``task`` by ``trigger`` (:func:`~.states.step`), keeping the counts by state."""
        new = step(task.state, trigger)
        self._counts[task.state] -= 1
        self._counts[new] += 1
        task.state = new

    # ------------------------------------------------------------------ identities

    def _add_agent(self, task: AgentTask) -> None:
        """``task`` is the first of an agent without one: it takes a slot."""
        self.tasks[task.agent] = task
        self._counts[task.state] += 1
        bisect.insort(self._names, task.agent)
        bisect.insort(self._on_map.setdefault(task.map_id, []), task.agent)
        if self.config.agent_idle_ns > 0:
            self._look_again(task.agent, task.last_ns + self.config.agent_idle_ns)

    def _forget_agent(self, agent: str) -> None:
        """Free ``agent``'s slot: its task (ended), plan and basis are forgotten."""
        task = self.tasks.pop(agent)
        self._counts[task.state] -= 1
        self._release(task)
        self._basis.pop(agent, None)
        self._idle_due.pop(agent, None)
        _remove(self._names, agent)
        self._unindex(agent, task.map_id)

    def _unindex(self, agent: str, map_id: str) -> None:
        on = self._on_map.get(map_id)
        if on is not None:
            _remove(on, agent)
            if not on:
                del self._on_map[map_id]

    def _look_again(self, agent: str, when: int) -> None:
        self._idle_due[agent] = when
        heapq.heappush(self._idle, (when, agent))

    def _free_idle(self, now: int, out: list[Output]) -> None:
        """Free the slots of agents whose task has ended and that have been silent for
        ``agent_idle_ns`` by ``now`` (event time).  Every agent with a task has one entry in a
        heap ordered by when to look at it again (ties by agent id), so an event costs a heap
        look-up, not a scan of the fleet."""
        idle = self.config.agent_idle_ns
        heap = self._idle
        while heap and heap[0][0] <= now:
            when, agent = heapq.heappop(heap)
            if self._idle_due.get(agent) != when:
                continue  # (an entry replaced by a later one)
            del self._idle_due[agent]
            t = self.tasks.get(agent)
            if t is None:
                continue
            if not t.state.terminal:
                self._look_again(agent, max(t.last_ns + idle, now + idle))
                continue
            free_at = max(t.last_ns, t.ended_ns) + idle
            if free_at > now:
                self._look_again(agent, free_at)
                continue
            self._forget_agent(agent)
            out.append(
                Logged(
                    "agent_freed",
                    f"{agent!r}: slot freed, task {t.task_id} {t.state.value} and no request for {idle} ns",
                )
            )

    def _release(self, task: AgentTask) -> None:
        """``task`` no longer follows its plan: drop the plan's memory (idempotent)."""
        rec = task.plan
        if rec is not None and rec.held is not None:
            rec.held = None
            rec.memo = {}
            if rec.key is not None:
                self.cache.unuse(rec.key)

    # ------------------------------------------------------------------ events

    def _failed(self, event: Event, exc: PlannerError, out: list[Output]) -> None:
        if isinstance(event, Inbound):
            if event.rid is not None:
                out.append(SendReply(event.rid, event.agent, ErrorReply(exc.code, exc.message, event.agent)))
            else:
                out.append(SendUpdate(event.agent, Notice(exc.code, exc.message, event.agent)))
        else:
            out.append(Logged(exc.code, exc.message))

    def _map_loaded(self, ev: MapLoaded, out: list[Output]) -> None:
        check_name(ev.map, "map id")
        spec = validate(msgspec.to_builtins(ev.spec), f"map {ev.map!r}")
        graph = UGraph(spec)
        old = self.maps.get(ev.map)
        if old is not None:
            if old.graph.digest == graph.digest:
                out.append(
                    Logged("map_unchanged", f"map {ev.map!r} reloaded unchanged ({graph.digest[:12]})")
                )
                return
            on = list(self._on_map.get(ev.map, ()))  # (sorted)
            users = [a for a in on if not self.tasks[a].state.terminal]
            if users:
                raise MapInUse(f"map {ev.map!r} cannot be replaced: agents {users} have tasks on it")
            for a in on:
                self._forget_agent(a)  # finished tasks on the old map are forgotten with it
        version = 0 if old is None else old.knowledge.version + 1
        knowledge = SharedKnowledge(graph, self.config.conflict_policy, version)
        self.maps[ev.map] = MapEntry(
            ev.map, graph, knowledge, {s.id: s.index for s in graph.switches}, trap_free(graph)
        )
        self._schedule_expiry(self.maps[ev.map])
        out.append(
            Logged(
                "map_loaded",
                f"map {ev.map!r}: {graph.n_vertices} vertices, {graph.n_switches} switches,"
                f" sha256 {graph.digest[:12]}",
            )
        )

    def _inbound(self, ev: Inbound, out: list[Output]) -> None:
        known = self.tasks.get(ev.agent)
        if known is None:  # (names of known agents were checked already)
            check_name(ev.agent, "agent id")
        else:
            known.last_ns = ev.time_ns  # (not idle: agent_idle_ns counts from here)
        req = ev.request
        if isinstance(req, NextAction):
            self._next(ev, req, out)
        elif isinstance(req, SwitchReport):
            self._report(ev, req, out)
        elif isinstance(req, AssignTask):
            self._assign(ev, req, out)
        else:
            self._cancel(ev, req, out)

    def _assign(self, ev: Inbound, req: AssignTask, out: list[Output]) -> None:
        m = self._map(req.map)
        g = m.graph
        start = g.vertex(req.start, "start")
        goal = g.vertex(req.goal, "goal")
        if req.objective not in (None, "safe", "A"):
            raise InvalidRequest(f"unknown objective {req.objective!r}: choose 'safe' (the default) or 'A'")
        planner = self.config.default_planner if req.planner is None else req.planner
        if (planner, req.seed) not in self._valid_planners:
            planner_from_spec(planner, seed=req.seed)  # raises InvalidRequest for a bad spec
            if len(self._valid_planners) < 1024:
                self._valid_planners.add((planner, req.seed))
        budget = self.config.default_budget if req.budget is None else req.budget
        if budget > self.config.max_budget:
            raise InvalidRequest(f"budget {budget} exceeds this service's maximum {self.config.max_budget}")
        prev = self.tasks.get(ev.agent)
        if prev is None and len(self.tasks) >= self.config.max_agents:
            raise LimitExceeded(
                "max_agents",
                len(self.tasks) + 1,
                self.config.max_agents,
                "agents with a task; an ended task's slot is freed after agent_idle_ns without a"
                " request, or at once by a cancel with release",
            )
        obs = self._observations(m, req.observations, start)
        if req.share:
            self._check_conflicts(m, m.knowledge.knowledge, obs, ev.agent, start, ev.time_ns)
        # -- validated: change state from here on
        if prev is not None and not prev.state.terminal:
            self._end(prev, f"task {prev.task_id} was superseded by a new assignment", out)
        task = AgentTask(
            agent=ev.agent,
            task_id=self._next_task,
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
            objective=self.config.objective if req.objective is None else req.objective,
            last_ns=ev.time_ns,
        )
        self._next_task += 1
        if prev is None:
            self._add_agent(task)
        else:
            self.tasks[ev.agent] = task
            if prev.map_id != task.map_id:
                self._unindex(ev.agent, prev.map_id)
                bisect.insort(self._on_map.setdefault(task.map_id, []), ev.agent)
            self._counts[prev.state] -= 1
            self._counts[task.state] += 1
            self._release(prev)  # (ended above, or before)
        task.own = with_obs(task.own, obs)
        self._learn(
            m, obs, ev.agent, start, ev.time_ns, ev.agent, out, _ttls(m, req.observations), direct=True
        )
        task.pending.append(Pending(ev.rid, "assign", start))
        self._start_job(task, start, "assign", out)

    def _cancel(self, ev: Inbound, req: CancelTask, out: list[Output]) -> None:
        task = self._task(ev.agent)
        if not task.state.terminal:
            self._end(
                task, f"task {task.task_id} was cancelled" + (f": {req.reason}" if req.reason else ""), out
            )
        if ev.rid is not None:
            out.append(SendReply(ev.rid, ev.agent, TaskCancelled(ev.agent, task.task_id, task.state.value)))
        if req.release:  # the agent is done with the service: its slot is free at once
            self._forget_agent(ev.agent)

    def _next(self, ev: Inbound, req: NextAction, out: list[Output]) -> None:
        task = self._task(ev.agent)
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
        k = self._knowledge(task)
        obs: list[tuple[int, bool]] = []
        after = k
        if req.observations:
            obs = self._observations(m, req.observations, at)
            mask, on = obs_masks(obs)
            if k.known & mask & (k.on ^ on):  # (some contradict what the agent plans with)
                self._check_conflicts(m, k, obs, ev.agent, at, ev.time_ns)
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
            ttl = _ttls(m, req.observations) if any(o.ttl_ns is not None for o in req.observations) else None
            self._learn(m, obs, ev.agent, at, ev.time_ns, ev.agent, out, ttl, direct=True)
        task.pos = at
        if task.state in (TaskState.PLANNING, TaskState.REPLANNING) or task.job is not None:
            task.pending.append(Pending(ev.rid, "next", at))
        elif task.state is TaskState.ACTIVE:
            self._answer(task, at, ev.rid, out)
        else:
            self._reply(
                task,
                ev.rid,
                self._terminal(task, at),
                out,
            )

    def _report(self, ev: Inbound, req: SwitchReport, out: list[Output]) -> None:
        task = self.tasks.get(ev.agent)
        if req.map is not None:
            m = self._map(req.map)
        elif task is not None:
            m = self.maps[task.map_id]
        else:
            raise UnknownAgent(ev.agent)
        g = m.graph
        s = m.switch_of.get(req.switch)
        if s is None:
            raise UnknownSwitch(req.switch, m.map_id)
        at = -1
        if req.at is not None:
            at = g.vertex(req.at, "observation vertex")
            if not g.incident[at] >> s & 1:
                raise InvalidObservation(f"switch {req.switch!r} cannot be observed from {req.at!r}")
        obs = [(s, req.open)]
        seen = ev.time_ns if req.time_ns is None else req.time_ns
        self._check_conflicts(m, m.knowledge.knowledge, obs, ev.agent, at, seen)
        if task is not None and task.map_id == m.map_id and not task.state.terminal:
            self._check_conflicts(m, task.own, obs, ev.agent, at, seen)
            task.own = with_obs(task.own, obs)
        ttl = {} if req.ttl_ns is None else {s: req.ttl_ns}
        self._learn(m, obs, ev.agent, at, seen, None, out, ttl, ev.time_ns)

    def _plan_finished(self, ev: PlanFinished, outcome: JobResult | None, out: list[Output]) -> None:
        if ev.job not in self.jobs:
            raise InternalError(f"plan_finished for job {ev.job}, which is not running")
        if ev.cancelled:
            if not self.wanted(ev.job):
                self._cancelled(self.jobs.pop(ev.job), out)
                return
            # A bug of the caller: only unwanted jobs may be stopped.  The job is run here
            # instead, so the task still gets its result (a Cancelled is never the outcome of a
            # task that wants it), and replay, which sees the same event, does the same.
            out.append(
                Logged("internal", f"job {ev.job} was reported cancelled but is still wanted: recomputed")
            )
            outcome = None
        job = self.jobs.pop(ev.job)
        if outcome is not None and not outcome_fits(job, outcome):  # a bug of the caller
            out.append(Logged("internal", f"the outcome given for job {ev.job} is not its own: recomputed"))
            outcome = None
        if outcome is None:
            outcome = job.run()
        task = self.tasks.get(job.agent)
        current = task is not None and task.task_id == job.task_id and task.job == job.job
        if job.kind == "decide":
            if task is not None and current:
                task.job = None
                self._decided(task, job, outcome, out)
            return
        if isinstance(outcome, Decision):
            raise InternalError(f"plan job {ev.job} produced a decision")
        key = cache_key(
            job.task, planner=job.planner, seed=job.seed, budget=job.budget, objective=job.objective
        )
        memo = self.cache.put(key, outcome)
        if task is None or not current:
            g = job.task.graph
            s = summarize(
                self._new_plan_id(),
                job.planner,
                outcome,
                g.vertex_ids[job.task.start],
                job.knowledge_version,
                job.budget,
            )
            out.append(PlanDone(job.agent, job.task_id, s, False, job.job, note="the task moved on"))
            return
        task.job = None
        self._finish(
            task,
            job=job.job,
            result=outcome,
            memo=memo,
            key=key,
            planned=job.task,
            version=job.knowledge_version,
            reason=job.reason,
            cached=False,
            out=out,
        )

    def _cancelled(self, job: PlanJob, out: list[Output]) -> None:
        """A job its runner stopped (not wanted any more): nothing run, nothing cached."""
        why = "cancelled: its result was no longer wanted (the task moved on)"
        g = job.task.graph
        origin = g.vertex_ids[job.task.start if job.config is None else job.config.pos]
        s = summarize(0, job.planner, Cancelled(why), origin, job.knowledge_version, job.budget)
        out.append(PlanDone(job.agent, job.task_id, s, False, job.job, note=why))

    # ------------------------------------------------------------------ planning

    def _start_job(self, task: AgentTask, origin: int, reason: JobReason, out: list[Output]) -> None:
        task.job = None  # a job still running for the task is superseded (its result is ignored)
        m = self.maps[task.map_id]
        k = self._knowledge(task)
        t = Task(m.graph, origin, task.goal, k)
        key = cache_key(t, planner=task.planner, seed=task.seed, budget=task.budget, objective=task.objective)
        hit = self.cache.get(key)
        if hit is not None:
            self._finish(
                task,
                job=None,
                result=hit[0],
                memo=hit[1],
                key=key,
                planned=t,
                version=m.knowledge.version,
                reason=reason,
                cached=True,
                out=out,
            )
            return
        job = PlanJob(
            self._new_job(),
            task.agent,
            task.task_id,
            t,
            task.planner,
            task.seed,
            task.budget,
            reason,
            m.knowledge.version,
            objective=task.objective,
        )
        self._announce(task, job, out)

    def _announce(self, task: AgentTask, job: PlanJob, out: list[Output]) -> None:
        self.jobs[job.job] = job
        self.jobs_started += 1
        task.job = job.job
        g = job.task.graph
        k = job.task.knowledge if job.config is None else job.config.knowledge
        out.append(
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

    def _finish(
        self,
        task: AgentTask,
        *,
        job: int | None,
        result: JobResult,
        memo: Memo,
        key: CacheKey,
        planned: Task,
        version: int,
        reason: JobReason,
        cached: bool,
        out: list[Output],
    ) -> None:
        """A plan job's result for the agent's current task (``job`` None: from the cache)."""
        m = self.maps[task.map_id]
        g = m.graph
        origin = planned.start
        if isinstance(result, Decision):
            raise InternalError("a decision is not a planning outcome")
        summary = summarize(
            self._new_plan_id(), task.planner, result, g.vertex_ids[origin], version, task.budget
        )
        accounted = planned.knowledge.known | g.incident[origin]
        now = self._knowledge(task)
        if now.known & ~accounted or not consistent(now, planned.knowledge):
            out.append(
                PlanDone(task.agent, task.task_id, summary, False, job, cached, "knowledge changed meanwhile")
            )
            nexts = [p.at for p in task.pending if p.kind == "next"]
            self._start_job(task, nexts[0] if nexts else origin, reason, out)
            return
        out.append(PlanDone(task.agent, task.task_id, summary, True, job, cached))
        pending, task.pending = task.pending, []
        if not isinstance(result, Plan):
            self._step(task, Trigger.PLAN_FAILED)
            self._ended.append(task)
            task.failure = summary
            if reason == "update" and task.route is not None and not pending:
                action = self._terminal(task, task.pos)
                update = PlanUpdate(task.agent, task.task_id, task.route.decision, "no_plan", action)
                out.append(SendUpdate(task.agent, update))
            for p in pending:
                if p.kind == "assign" and isinstance(result, PlannerError):
                    self._reply_error(task, p.rid, result, out)
                elif p.kind == "assign":
                    self._reply(
                        task,
                        p.rid,
                        self._assigned(task, summary),
                        out,
                    )
                else:
                    self._reply(
                        task,
                        p.rid,
                        self._terminal(task, p.at),
                        out,
                    )
            return
        self._release(task)  # (the plan it followed, if any, is replaced)
        task.plan = PlanRec(summary.plan, result, origin, accounted, summary, memo, key)
        self.cache.use(key, result)
        self._basis[task.agent] = planned.knowledge
        task.point = origin
        self._step(task, Trigger.PLAN_READY)
        if (
            reason == "update"
            and task.route is not None
            and not any(p.kind == "next" for p in pending)
            and not g.incident[task.pos] & ~now.known  # (else the agent must look again first)
        ):
            try:
                self._decision(task, task.pos, "refresh", None, out)
            except PlannerError as exc:  # (the waiting requests are still served)
                out.append(Logged(exc.code, f"{task.agent!r}: {exc.message}"))
        self._serve(task, pending, out)

    def _serve(self, task: AgentTask, pending: list[Pending], out: list[Output]) -> None:
        """Answer waiting requests in order, until one of them needs a job (the rest waits).
        A request that cannot be answered any more gets its error; the others are still served.
        A next-action followed by a later one of the same agent at another vertex is superseded:
        the agent has moved on, and only where it stands is answered with an action (a repeat at
        the same vertex, a retry, gets the same answer)."""
        moved = _moved_on(pending)
        for i, p in enumerate(pending):
            if task.job is not None:
                task.pending.extend(pending[i:])
                return
            try:
                if moved[i]:
                    raise Superseded(
                        f"a later request of {task.agent!r} from another vertex replaced this one"
                    )
                self._serve_one(task, p, out)
            except PlannerError as exc:
                self._reply_error(task, p.rid, exc, out)

    def _serve_one(self, task: AgentTask, p: Pending, out: list[Output]) -> None:
        if p.kind == "assign":
            summary = task.plan.summary if task.plan is not None else task.failure
            assert summary is not None
            self._reply(task, p.rid, self._assigned(task, summary), out)
        elif task.state is TaskState.ACTIVE:
            self._answer(task, p.at, p.rid, out)
        else:
            self._reply(task, p.rid, self._terminal(task, p.at), out)

    def _answer(self, task: AgentTask, at: int, rid: int | None, out: list[Output]) -> None:
        """Answer a next-action at ``at`` from the current plan, or replan from ``at``."""
        plan = task.plan
        assert plan is not None
        g = self.maps[task.map_id].graph
        if at == task.goal:
            route = self._issue(task, arrival(at), (0.0,))
            self._reply(task, rid, self._action(task, route, 0), out)
            return
        k = self._knowledge(task)
        forgotten = g.incident[at] & ~k.known
        if forgotten:  # a waiting request, and a lifetime ended meanwhile (checked on arrival)
            names = [s.id for s in g.switches if forgotten >> s.index & 1]
            raise ObservationsMissing(
                f"the status of switches {names} at {g.vertex_ids[at]!r} was forgotten before the answer"
                " (its lifetime ended): observe them again and ask again"
            )
        at_point = at == task.point
        if self._holds(task, k, g.incident[at] if at_point else 0):
            if at_point:
                self._decision(task, at, "answer", rid, out)
                return
            # Mid-route: the rest of the route, if the current plan issued (or endorsed) it.  A
            # route the plan never issued (the agent walked on while its replacement was being
            # planned from an earlier vertex) is not the plan's, and nor is its end: replan.
            r = task.route
            if r is not None and r.plan_id == plan.plan_id and at in r.path[:-1]:
                m = self.maps[task.map_id]
                if not m.trap_free and at not in can_reach(g, task.goal, k, task.objective == "safe"):
                    # The plan walked the agent past a one-way connection into a dead end (only
                    # objective A does that on purpose): the goal is unreachable from here.
                    d = Decision("unreachable", (at,), 0.0, 0.0, 0.0)
                    self._use_decision(task, at, "answer", rid, d, out, (0.0,))
                    return
                i = r.path.index(at)
                base = r.cum[i]
                tail = tuple(c - base for c in r.cum[i:])
                task.route = Route(
                    self._new_decision(),
                    r.kind,
                    r.path[i:],
                    tail,
                    r.expected - base,
                    r.p_success,
                    plan.plan_id,
                )
                task.decisions += 1
                self._reply(task, rid, self._action(task, task.route, 0), out)
                return
        self._step(task, Trigger.INVALIDATE)
        task.replans += 1
        task.pending.append(Pending(rid, "next", at))
        self._start_job(task, at, "next", out)

    def _decision(
        self, task: AgentTask, at: int, purpose: JobReason, rid: int | None, out: list[Output]
    ) -> None:
        """Get the plan's decision at ``at`` (a decision point): inline for cached policies,
        else as a decide job.  ``purpose`` ``answer`` replies to ``rid``; ``refresh`` compares
        it with the agent's route after a replan caused by others."""
        plan = task.plan
        assert plan is not None
        m = self.maps[task.map_id]
        k = self._knowledge(task)
        plan.accounted |= m.graph.incident[at]
        self._basis[task.agent] = Knowledge(k.known & plan.accounted, k.on & plan.accounted)
        config = Config(at, k.known, k.on)
        if task.planner in self.config.inline_decisions:
            hit = plan.memo.get(config)
            if hit is None:
                d = plan.plan.policy.decide(config)
                hit = (d, path_costs(m.graph, d, k))
                if len(plan.memo) < MEMO_LIMIT:
                    plan.memo[config] = hit
            self._use_decision(task, at, purpose, rid, hit[0], out, hit[1])
            return
        if purpose == "answer":
            task.pending.append(Pending(rid, "next", at))
        job = PlanJob(
            self._new_job(),
            task.agent,
            task.task_id,
            plan.plan.task,
            task.planner,
            task.seed,
            task.budget,
            purpose,
            m.knowledge.version,
            kind="decide",
            plan=plan.plan,
            config=config,
            objective=task.objective,
        )
        self._announce(task, job, out)

    def _decided(self, task: AgentTask, job: PlanJob, result: JobResult, out: list[Output]) -> None:
        assert job.config is not None
        pending, task.pending = task.pending, []
        k = self._knowledge(task)
        if (k.known, k.on) != (job.config.known, job.config.on):
            # Knowledge changed while the decision was computed, in a way that did not replan
            # the agent (its own observations or reports): the decision may be stale, so the
            # waiting requests are answered afresh (a refresh is simply dropped).
            self._serve(task, pending, out)
            return
        if job.reason == "answer" and _moved_on(pending)[0]:
            self._serve(task, pending, out)  # the agent moved on meanwhile: answered where it is
            return
        rid = None
        if job.reason == "answer":
            first = pending.pop(0)
            rid = first.rid
        try:
            if isinstance(result, PlannerError):
                raise result
            if not isinstance(result, Decision):
                raise InternalError(f"decide job {job.job} produced a {type(result).__name__}")
            self._use_decision(task, job.config.pos, job.reason, rid, result, out)
        except PlannerError as exc:  # the request it was for gets the error; the others are served
            if rid is None:
                out.append(Logged(exc.code, f"{task.agent!r}: {exc.message}"))
            self._reply_error(task, rid, exc, out)
        self._serve(task, pending, out)

    def _use_decision(
        self,
        task: AgentTask,
        at: int,
        purpose: JobReason,
        rid: int | None,
        d: Decision,
        out: list[Output],
        cum: tuple[float, ...] | None = None,
    ) -> None:
        if purpose == "answer":
            route = self._issue(task, d, cum)
            task.allowed = set(route.path)
            self._reply(task, rid, self._action(task, route, 0), out)
            return
        old = task.route
        assert old is not None and task.plan is not None
        same_route = d.kind == old.kind and d.path == old.path
        if same_route and math.isclose(d.expected_cost, old.expected, rel_tol=REL_TOL, abs_tol=REL_TOL):
            task.route = msgspec.structs.replace(old, plan_id=task.plan.plan_id)
            task.point = old.path[-1]
            return
        reason = "cost_changed" if same_route else "route_changed"
        g = self.maps[task.map_id].graph
        ending = d.kind not in ("explore", "goal")
        if ending and can_reach(g, task.goal, self._knowledge(task)) & task.allowed:
            # Unreachable from the vertex where the agent last asked, which it may have left for
            # one from which the goal can still be reached (statuses that change: lifetimes, the
            # latest policy): say so, but do not end the task.  Its next request decides,
            # wherever it stands (the route it walks is not this plan's: it replans from there).
            note = self._route(task, d, cum)
            update = PlanUpdate(task.agent, task.task_id, old.decision, reason, self._action(task, note, 0))
            out.append(SendUpdate(task.agent, update))
            return
        walking = task.allowed  # the agent may be anywhere on the route it is walking
        route = self._issue(task, d, cum)
        task.allowed = walking | set(route.path)  # (also when the new decision ends the task)
        action = self._action(task, route, 0)
        out.append(SendUpdate(task.agent, PlanUpdate(task.agent, task.task_id, old.decision, reason, action)))

    def _issue(self, task: AgentTask, d: Decision, cum: tuple[float, ...] | None = None) -> Route:
        """Make ``d`` the agent's route (a new decision id) and follow its state consequences.
        ``cum``: the path's cumulative costs, if known (else computed and checked here)."""
        route = self._route(task, d, cum)
        task.route = route
        task.point = d.path[-1]
        task.decisions += 1
        if d.kind in ("arrived", "unreachable"):
            self._ended.append(task)
        if d.kind == "arrived":
            self._step(task, Trigger.ARRIVE)
            task.allowed = {task.goal}
        elif d.kind == "unreachable":
            self._step(task, Trigger.PROVE_UNREACHABLE)
            task.allowed = {d.path[0]}
            if self.config.semantics >= 2:
                task.unreachable_reason = self._why_unreachable(task)
        return route

    def _why_unreachable(self, task: AgentTask) -> str:
        """``unreachable_from_start``: no world consistent with what is known has a way from
        the task's start to the goal (nothing the agent did lost it); else
        ``stranded_by_move``: a one-way move made while the goal was still reachable cut the
        agent off (a risk the plan took, or one objective A chose)."""
        m = self.maps[task.map_id]
        k = self._knowledge(task)
        if task.start in can_reach(m.graph, task.goal, k, task.objective == "safe"):
            return "stranded_by_move"
        return "unreachable_from_start"

    def _route(self, task: AgentTask, d: Decision, cum: tuple[float, ...] | None = None) -> Route:
        """``d`` as a route with a new decision id (``cum`` as in :meth:`_issue`)."""
        if cum is None:
            cum = path_costs(self.maps[task.map_id].graph, d, self._knowledge(task))
        plan_id = task.plan.plan_id if task.plan is not None else 0
        return Route(self._new_decision(), d.kind, d.path, cum, d.expected_cost, d.p_success, plan_id)

    # ------------------------------------------------------------------ answers

    def _action(self, task: AgentTask, r: Route, i: int) -> Action:
        return answers.action(task, self.maps[task.map_id], r, i, self.config.action_poses)

    def _terminal(self, task: AgentTask, at: int) -> Action:
        return answers.terminal_action(task, self.maps[task.map_id], at, self._new_decision())

    def _assigned(self, task: AgentTask, summary: PlanSummary) -> TaskAssigned:
        return answers.assigned(task, self.maps[task.map_id], summary, self._new_decision())

    def _reply(
        self, task: AgentTask, rid: int | None, answer: Action | TaskAssigned, out: list[Output]
    ) -> None:
        if rid is not None:
            out.append(SendReply(rid, task.agent, answer))

    def _reply_error(self, task: AgentTask, rid: int | None, exc: PlannerError, out: list[Output]) -> None:
        if rid is not None:
            out.append(SendReply(rid, task.agent, ErrorReply(exc.code, exc.message, task.agent)))

    def _end(self, task: AgentTask, why: str, out: list[Output]) -> None:
        self._step(task, Trigger.CANCEL)
        self._ended.append(task)
        task.job = None
        pending, task.pending = task.pending, []
        for p in pending:
            self._reply_error(task, p.rid, NoActiveTask(why), out)

    # ------------------------------------------------------------------ knowledge

    def _learn(
        self,
        m: MapEntry,
        obs: list[tuple[int, bool]],
        source: str,
        at: int,
        t: int,
        exclude: str | None,
        out: list[Output],
        ttl: dict[int, int] | None = None,
        now: int | None = None,
        *,
        direct: bool = False,
    ) -> None:
        """Merge ``obs`` seen by ``source`` at vertex ``at`` (observation time ``t``; event time
        ``now``, default ``t``) into the map's knowledge; publish what changed, report
        conflicts, and replan every other agent whose plan no longer holds (``exclude``: the
        requester, whose own request decides what it does next).  ``direct``: ``source``
        stands at ``at``, a position this engine accepted (conflict policy ``witness``)."""
        if not obs:
            return
        kn = m.knowledge
        if not ttl and kn.policy != "witness":  # (under witness a duplicate can confirm, and strike)
            mask, on = obs_masks(obs)
            if kn.known & mask == mask and kn.on & mask == on:
                return  # duplicates only
        merge = kn.merge(obs, source, at, t, now_ns=now, ttl_ns=ttl, direct=direct)
        self._schedule_expiry(m)
        g = m.graph
        for c in merge.conflicts:
            sw = g.switches[c.switch].id
            seen = "open" if c.reported else "closed"
            if c.outcome in ("applied", "contested"):  # policies latest, witness: said in the log
                what = "replacing" if c.outcome == "applied" else "contesting (now unknown)"
                out.append(
                    Logged(
                        "knowledge_conflict",
                        f"map {m.map_id!r}: {source!r} saw switch {sw!r} {seen}, {what} the record of"
                        f" {c.known_by.source!r} (version {c.known_by.version}): version {c.version}",
                    )
                )
                continue
            why = (
                f"the fleet's record ({c.known_by.source!r}, version {c.known_by.version}) stands"
                if c.outcome == "kept"
                else f"an observation of {source!r} made later (version {c.known_by.version}) stands"
            )
            out.append(
                SendUpdate(
                    source,
                    Notice("knowledge_conflict", f"{source!r} saw switch {sw!r} {seen}; {why}", source),
                )
            )
        for name in merge.flagged:  # policy witness: a source lost the fleet's trust
            out.append(
                Logged(
                    "source_distrusted",
                    f"map {m.map_id!r}: {name!r} was contradicted by direct observations"
                    f" {kn.strikes[name]} times: its reports no longer outweigh anyone's",
                )
            )
        if merge.distrusted:
            ids = [g.switches[s].id for s in merge.distrusted]
            out.append(
                SendUpdate(
                    source,
                    Notice(
                        "knowledge_conflict",
                        f"{source!r} is distrusted: its report of {ids} was not learnt",
                        source,
                    ),
                )
            )
        updated = merge.updated
        if not updated and not merge.forgotten:
            return
        gone = tuple(g.switches[s].id for s in merge.forgotten)
        out.append(SendKnowledge(KnowledgeUpdate(m.map_id, kn.version, kn.states(updated), gone)))
        self._replan_affected(m, exclude, out)

    def _schedule_expiry(self, m: MapEntry) -> None:
        """Keep ``m``'s next expiry in the heap (after anything that may change it)."""
        t = m.knowledge.next_expiry()
        if t is None:
            self._expiry_at.pop(m.map_id, None)
        elif self._expiry_at.get(m.map_id) != t:
            self._expiry_at[m.map_id] = t
            heapq.heappush(self._expiry, (t, m.map_id))

    def _expire(self, now: int, out: list[Output]) -> None:
        """Forget the statuses whose lifetime ended by ``now`` (module doc).  The maps' next
        expiries are in a heap keyed on time (ties by map id), so an event with nothing due
        costs one comparison, whatever the number of maps; due maps are handled in map id order."""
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
            m = self.maps.get(map_id)
            if m is None:
                continue
            nxt = m.knowledge.next_expiry()
            if nxt is None or nxt > now:  # (cannot happen: every change reschedules; kept exact)
                self._schedule_expiry(m)
                continue
            gone = m.knowledge.expire(now)
            self._schedule_expiry(m)
            ids = tuple(m.graph.switches[s].id for s in gone)
            out.append(SendKnowledge(KnowledgeUpdate(map_id, m.knowledge.version, (), ids)))
            self._replan_affected(m, None, out)

    def _replan_affected(self, m: MapEntry, exclude: str | None, out: list[Output]) -> None:
        """Replan every active agent on ``m`` that plans with the fleet's knowledge and whose
        plan no longer holds; the others are not disturbed."""
        k = m.knowledge.knowledge
        for name in self._on_map.get(m.map_id, []).copy():  # (the agents on m, sorted)
            t2 = self.tasks[name]
            if name == exclude or not t2.share or t2.state is not TaskState.ACTIVE:
                continue
            if not self._holds(t2, k):
                self._step(t2, Trigger.INVALIDATE)
                t2.replans += 1
                self._start_job(t2, t2.pos, "update", out)

    def _holds(self, task: AgentTask, k: Knowledge, extra: int = 0) -> bool:
        """True if ``task``'s plan still holds under knowledge ``k`` (module doc); ``extra``:
        switches it accounts for in the decision about to be made."""
        plan = task.plan
        assert plan is not None
        if k.known & ~(plan.accounted | extra):
            return False
        basis = self._basis.get(task.agent)
        return basis is None or consistent(k, basis)

    def _check_conflicts(
        self, m: MapEntry, k: Knowledge, obs: list[tuple[int, bool]], source: str, at: int, t: int
    ) -> None:
        """Refuse (policy ``first``) observations that contradict ``k``, what the reporter plans
        with: the conflicts are recorded and the request is answered ``knowledge_conflict``.
        Under ``latest`` nothing is refused here: :meth:`_learn` applies the policy."""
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

    def _observations(self, m: MapEntry, obs: tuple[SwitchObs, ...], at: int) -> list[tuple[int, bool]]:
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

    def _knowledge(self, task: AgentTask) -> Knowledge:
        return self.maps[task.map_id].knowledge.knowledge if task.share else task.own

    # ------------------------------------------------------------------ helpers

    def _map(self, map_id: str) -> MapEntry:
        m = self.maps.get(map_id)
        if m is None:
            raise UnknownMap(map_id, heapq.nsmallest(UnknownMap.SHOWN, self.maps), len(self.maps))
        return m

    def _task(self, agent: str) -> AgentTask:
        t = self.tasks.get(agent)
        if t is None:
            raise UnknownAgent(agent)
        return t

    def _map_info(self, m: MapEntry) -> MapInfo:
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

    def _new_plan_id(self) -> int:
        self._next_plan += 1
        return self._next_plan - 1

    def _new_job(self) -> int:
        self._next_job += 1
        return self._next_job - 1

    def _new_decision(self) -> int:
        self._next_decision += 1
        return self._next_decision - 1


def _remove(names: list[str], name: str) -> None:
    """Remove ``name`` from the sorted list ``names`` (if there)."""
    i = bisect.bisect_left(names, name)
    if i < len(names) and names[i] == name:
        del names[i]


def _moved_on(pending: list[Pending]) -> list[bool]:
    """For each waiting request: is it a next-action followed by one at another vertex?"""
    out = [False] * len(pending)
    later: set[int] = set()
    for i in range(len(pending) - 1, -1, -1):
        p = pending[i]
        if p.kind == "next":
            out[i] = bool(later - {p.at})
            later.add(p.at)
    return out


def _ttls(m: MapEntry, obs: tuple[SwitchObs, ...]) -> dict[int, int]:
    """The lifetimes given with observations, by switch index (checked by :meth:`Engine._observations`)."""
    return {m.switch_of[o.switch]: o.ttl_ns for o in obs if o.ttl_ns is not None}

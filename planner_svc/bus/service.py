"""The planning service: the fleet engine on a zenoh session (key expressions in :mod:`.keys`).

Threads and order
-----------------
Zenoh runs each declared entity's callbacks on its own thread.  A callback decodes the payload
(a bad one is answered at once with a ``malformed`` error), stamps an
:class:`~planner_svc.messages.Inbound` event with a request id and the time, and applies it to
the engine under one lock.  Engine steps are short (dictionary look-ups, a shortest path on
the key graph); planning is not done there: every :class:`~planner_svc.messages.StartPlan`
output goes to the scheduler's queue, a worker thread runs it and applies ``PlanFinished``
with the result.  So a slow plan delays only the requests of its own agent (the engine queues
them, in order), never anyone else's.  Outputs are dispatched while the lock is held (the
replies of an event first, then its publications, each in the engine's order), and a recorder
(``recorder=``) sees events and outputs in exactly the engine's order, before anything is
dispatched.

A query is held (not dropped) until the engine answers it; on :meth:`PlannerService.close` the
service stops taking requests, drops the queued jobs, sets every running job's cancel flag,
waits for the workers up to ``stop_timeout`` (a job that finished meanwhile is answered; one
still running is abandoned: workers are daemon threads), answers every request still waiting
with ``unavailable``.  Nothing is left hanging, and nothing that runs can delay the stop.

Scheduling and cancellation (issue 15)
--------------------------------------
Jobs wait in a :class:`~.scheduler.Scheduler` (bounded, fair: see its module doc) for
``workers`` threads, which run niced (:data:`WORKER_NICE`).  A request that would exceed a
scheduling bound (:class:`ServiceLimits`) is answered ``limit_exceeded`` by the service
*before* the engine sees it: it is no engine event, so it is not recorded and replay stays
exact (like a ``malformed`` payload); the status counts it (``refused``).  After every event
the service asks :meth:`Engine.wanted` about each queued and running job: an unwanted queued
job is removed, an unwanted running job has its :class:`~planner_svc.planning.base.CancelFlag`
set, and for each the service applies ``PlanFinished(job, cancelled=True)`` at once (an
event: recorded, replicated, never run by replay); whatever the stopped job returns later is
dropped.  Payloads over ``max_payload_bytes`` are refused before decoding; liveliness tokens
beyond ``max_live_agents`` are not tracked; the status is recomputed at most
``status_share`` of the time; value-of-information requests wait in a queue of
``max_queued_voi``.

Replicas: who answers whom
--------------------------
With ``replicate=True`` several services on one zenoh network (same prefix, distinct
``service_id``) form one logical service, **active/standby**:

- exactly one replica, the **leader**, declares the agent keys (``task``, ``next``) and
  applies reports: *every agent request is answered by the leader*.  Zenoh's default query
  target sends every query to one matching queryable; with only the leader declaring them
  there is no ambiguity.  Status, knowledge, map and value-of-information gets are read-only
  and are answered by whichever replica zenoh picks (every replica holds the same state);
- the leader numbers every event it applies and sends it to every follower as a get on
  ``P/@replica/append/*`` (target all); a follower acknowledges as soon as it holds the entry,
  and the leader dispatches the event's answers only after the acknowledgements (at most
  ``replica_timeout`` seconds per event for a follower that does not answer).  Followers
  apply the entries in order to their own engine (planning in place) and record them like the
  leader: every replica's recording replays on its own;
- a replica that starts late asks the live replicas for their state
  (``P/@replica/state/*``), fetches the leader's log page by page (``P/@replica/log/{id}``)
  and applies it: it then has the current knowledge, tasks, plans and counters, exactly;
- when the leader's liveliness token (``P/live/service/{id}``) disappears (closed, killed,
  cut off: milliseconds for a closed or killed process), the live replica with the smallest
  id is elected; it first fetches any entries another follower holds and it does not, then
  takes a new term, declares the agent keys, runs the planning jobs that were pending, and
  applies the reports the old leader never logged.  A request in flight at the moment of the
  failure gets no answer (``unavailable``) and is asked again by the agent; asking
  ``next`` again at the same vertex is idempotent.  A plan update the old leader had not sent
  yet may be lost; the agent's next request gets the current plan.
- the first replica to start, with no other live replica, becomes leader (term 1).  Replicas
  started at the same moment elect the smallest id among those that see each other.  There
  is no quorum: replicas that cannot reach each other (a network partition) would each elect
  a leader; run replicas on one network (one zenoh router or mesh).

The log is kept in memory whole (a late replica replays all of it; events are small, about
200 bytes, so a million events is ~200 MB); compaction by snapshot is future work.

Value of information: a get on ``P/voi/{map}`` answers a
:class:`~planner_svc.messages.VoiReport` for the current knowledge and the agents with live
tasks on the map (:mod:`planner_svc.fleet.voi`), computed off the engine lock.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, cast

import msgspec
import zenoh

from planner_svc import __version__
from planner_svc.errors import (
    Cancelled,
    InternalError,
    InvalidRequest,
    LimitExceeded,
    PlannerError,
    RefusedEntry,
    ServiceError,
    StaleTerm,
    Unavailable,
)
from planner_svc.fleet.engine import Engine
from planner_svc.fleet.jobs import JobResult, PlanJob
from planner_svc.fleet.voi import fleet_voi
from planner_svc.messages import (
    NEXT_DECODER,
    PROTOCOL,
    REPLICA_ANSWER_DECODER,
    REPLICA_DECODER,
    REPORT_DECODER,
    TASK_DECODER,
    AssignTask,
    ErrorReply,
    Event,
    Inbound,
    Logged,
    MapLoaded,
    NextAction,
    Notice,
    Output,
    PlanDone,
    PlanFinished,
    ReplicaEntry,
    ReplicaInfo,
    ReplicaLog,
    SendKnowledge,
    SendReply,
    SendUpdate,
    ServiceStatus,
    StartPlan,
    SwitchReport,
    decode,
    encode,
    error_reply,
    status_query,
)
from planner_svc.model.limits import DEFAULT_LIMITS
from planner_svc.model.spec import MapSpec
from planner_svc.names import escape
from planner_svc.planning.base import CancelFlag
from planner_svc.record.format import CANONICAL

from .agentauth import AgentAuthority
from .keys import DEFAULT_PREFIX, Keys
from .replica import LOG_PAGE, EventLog, Inbox, ReportBuffer, elect
from .scheduler import Scheduler
from .signing import ReplySigner

log = logging.getLogger("planner_svc.bus.service")
JSON = zenoh.Encoding.APPLICATION_JSON
WORKER_NICE = 10
"""Planning workers run at this nice value above the service's (Linux: per thread), so the
threads that answer agents get a core first when the pool saturates every core: a cached
next-action does not wait for a time slice behind two compiled plans."""
MAX_AHEAD = 100_000
"""How far past its last entry a follower accepts a log entry (a larger gap is a forgery)."""


def _implausible(entry: ReplicaEntry, last: int, replicas: set[str]) -> str | None:
    """Why a follower refuses ``entry`` whatever its term: sent for a leader that is no live
    replica, or numbered out of range.  ``None``: plausible."""
    if entry.leader not in replicas:
        return f"log entry {entry.seq} names leader {escape(entry.leader)!r}, which is no live replica"
    if entry.seq > last + MAX_AHEAD:
        return f"log entry {entry.seq} is more than {MAX_AHEAD} past the last one ({last})"
    return None


@dataclass(frozen=True, slots=True)
class ServiceLimits:
    """The service's own bounds (the README's table of limits; each a ``serve`` flag).

    - ``max_queued_jobs``: planning jobs waiting for a worker; a fresh assign beyond it is
      refused (:class:`~planner_svc.bus.scheduler.Scheduler`).
    - ``max_jobs_per_agent``: one agent's jobs queued or running (cancelled ones count until
      their worker returns); its assign or next beyond it is refused.
    - ``max_payload_bytes``: a request or report payload larger than this is refused before
      it is decoded.
    - ``max_live_agents``: agents' liveliness tokens tracked (more are ignored and counted).
    - ``max_queued_voi``: value-of-information requests waiting for their worker.
    - ``status_share``: the largest share of time that status requests may hold the engine
      lock: a status that took ``c`` seconds to compute is re-sent as it is to requests that
      come within ``c / status_share`` seconds of it (a 37 ms status of 10,000 agents at most
      every 0.37 s with 0.1; a 50 us one stays fresh to within 0.5 ms).
    - ``stop_timeout``: seconds :meth:`PlannerService.close` waits for running jobs after it
      asked them to stop; a job still running then is abandoned (it is a daemon thread).
    """

    max_queued_jobs: int = 256
    max_jobs_per_agent: int = 4
    max_payload_bytes: int = DEFAULT_LIMITS.max_payload_bytes
    max_live_agents: int = 10_000
    max_queued_voi: int = 8
    status_share: float = 0.1
    stop_timeout: float = 5.0

    def check(self) -> ServiceLimits:
        """Raise :class:`InvalidRequest` for a bound that cannot work; returns ``self``."""
        for name in (
            "max_queued_jobs",
            "max_jobs_per_agent",
            "max_payload_bytes",
            "max_live_agents",
            "max_queued_voi",
        ):
            if getattr(self, name) < 1:
                raise InvalidRequest(f"{name} must be at least 1")
        if not (0 < self.status_share <= 1 and 0 <= self.stop_timeout <= 3600):
            raise InvalidRequest("need 0 < status_share <= 1 and 0 <= stop_timeout <= 3600")
        return self


Recorder = Callable[[Event, list[Output]], None]
"""What records events: ``recorder(event, outputs)`` after every event.  A recorder whose
``takes_answers`` attribute is true (:class:`planner_svc.record.Recorder`) is called with a
third argument instead: beside each output, the JSON of a reply's answer, which the service
then sends as it is (each answer encoded once)."""
Role = Literal["single", "leader", "follower", "joining"]


class ReplicaKeys:
    """The key expressions of replication and value of information under ``keys.prefix``
    (``@`` chunks: never matched by agents' wildcards)."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        p = keys.prefix
        self.all_append = f"{p}/@replica/append/*"
        self.all_state = f"{p}/@replica/state/*"
        self.all_voi = f"{p}/voi/*"

    def append(self, replica: str) -> str:
        return f"{self.keys.prefix}/@replica/append/{replica}"

    def state(self, replica: str) -> str:
        return f"{self.keys.prefix}/@replica/state/{replica}"

    def log(self, replica: str) -> str:
        return f"{self.keys.prefix}/@replica/log/{replica}"

    def voi(self, map_id: str) -> str:
        self.keys.map(map_id)  # checks the name
        return f"{self.keys.prefix}/voi/{map_id}"


class PlannerService:
    """Serve ``engine`` on ``session`` under ``prefix`` (see the module doc).

    ``clock`` (ns) stamps events; ``recorder(event, outputs)`` is called under the engine lock
    after every event.  ``replicate``: run as one replica of a replicated service (module doc;
    ``service_id`` must then be unique and stable).  Call :meth:`start`, then :meth:`close`
    (also a context manager).  The session belongs to the caller, who closes it after
    :meth:`close`.
    """

    def __init__(
        self,
        session: zenoh.Session,
        engine: Engine | None = None,
        *,
        prefix: str = DEFAULT_PREFIX,
        workers: int = 2,
        service_id: str | None = None,
        clock: Callable[[], int] = time.time_ns,
        recorder: Recorder | None = None,
        replicate: bool = False,
        replica_timeout: float = 2.0,
        join_timeout: float = 10.0,
        limits: ServiceLimits | None = None,
    ) -> None:
        self.session = session
        self.engine = engine or Engine()
        self.keys = Keys(prefix)
        self.rkeys = ReplicaKeys(self.keys)
        self.service_id = service_id or f"svc-{session.zid()}"
        self.keys.live_service(self.service_id)  # checks the name
        self.workers = workers
        self.clock = clock
        self.recorder = recorder
        self.replicate = replicate
        self.replica_timeout = replica_timeout
        self.join_timeout = join_timeout
        self.limits = (limits or ServiceLimits()).check()
        self._decode_limits = DEFAULT_LIMITS.updated(max_payload_bytes=self.limits.max_payload_bytes)
        self.malformed = 0
        self.refused = 0  # requests refused by a service bound (LimitExceeded) before the engine
        self.live_ignored = 0  # liveliness tokens over max_live_agents
        self.role: Role = "single"
        self.term = 0
        self.leader: str | None = None
        self.failovers = 0
        self._lock = threading.Lock()
        self._deciding = threading.Lock()  # decide jobs, one at a time (PlanJob.needs_exclusive)
        self._queries: dict[int, tuple[zenoh.Query, str]] = {}
        self._rid = itertools.count(1)
        # planning jobs (module doc, "Scheduling and cancellation"): all under self._lock
        self._sched = Scheduler(self.limits.max_queued_jobs, self.limits.max_jobs_per_agent)
        self._work = threading.Condition(self._lock)
        self._queued_jobs: dict[int, PlanJob] = {}
        self._flags: dict[int, CancelFlag] = {}  # running jobs' cancels
        self._cancelled: set[int] = set()  # running jobs whose cancelled PlanFinished was applied
        self._working = False
        self._abandoned = False
        self._follower_flag: CancelFlag | None = None  # the job a follower plans in place
        self._workers: list[threading.Thread] = []
        self._voi: queue.Queue[Callable[[], None] | None] = queue.Queue(self.limits.max_queued_voi)
        self._voi_worker: threading.Thread | None = None
        self._status_cache: tuple[tuple[int, int | None], float, ServiceStatus, bytes] | None = None
        self._state = "new"
        self._entities: list[Any] = []
        self._agent_entities: list[Any] = []
        self._append_entity: Any = None
        self._token: zenoh.LivelinessToken | None = None
        self._live: set[str] = set()
        self._routes: dict[str, tuple[str, str]] = {}  # query key -> (agent, reply key)
        # replication
        self.log = EventLog()
        self._inbox = Inbox()
        self._reports = ReportBuffer()
        self._replicas: set[str] = set()
        self._max_rid = 0
        self._deferred_maps: list[tuple[str, MapSpec]] = []
        self._applier: threading.Thread | None = None
        self._stop = threading.Event()
        self._electing = threading.Lock()
        self._electing_state = threading.Lock()  # role and term changes vs. incoming entries
        self._declaring = threading.Lock()  # the agents' entities: declared by one, undeclared by close()
        self.signer: ReplySigner | None = None  # signs replies and publications (bus/signing.py)
        self.authority: AgentAuthority | None = None  # refuses unsigned agent requests (bus/agentauth.py)

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> PlannerService:
        if self._state != "new":
            raise InternalError(f"cannot start a service that is {self._state}")
        k = self.keys
        s = self.session
        try:
            self._entities = [
                s.declare_subscriber(k.all_agents("reports"), self._on_report),
                s.declare_queryable(k.status, self._on_status),
                s.declare_queryable(k.all_knowledge, self._on_knowledge),
                s.declare_queryable(k.all_maps, self._on_map),
                s.declare_queryable(self.rkeys.all_voi, self._on_voi),
                s.liveliness().declare_subscriber(k.live_agents, self._on_live, history=True),
            ]
            if self.replicate:
                self.role = "joining"
                self._entities += [
                    s.declare_queryable(self.rkeys.state(self.service_id), self._on_state),
                    s.declare_queryable(self.rkeys.log(self.service_id), self._on_log),
                    s.liveliness().declare_subscriber(k.live_services, self._on_replica, history=True),
                ]
                self._append_entity = s.declare_queryable(self.rkeys.append(self.service_id), self._on_append)
            self._token = s.liveliness().declare_token(k.live_service(self.service_id))
        except zenoh.ZError as exc:
            raise Unavailable(f"cannot declare the service's key expressions: {exc}") from None
        self._state = "serving"
        self._start_workers()
        if not self.replicate:
            self._serve_agents()
            return self
        self._applier = threading.Thread(target=self._apply_loop, name="planner-replica", daemon=True)
        self._applier.start()
        self._join()
        return self

    def _start_workers(self) -> None:
        """The planning workers and the value-of-information worker: daemon threads, so that
        a job that ignores its cancel cannot keep the process alive after :meth:`close`."""
        with self._lock:
            self._working = True
        for i in range(self.workers):
            w = threading.Thread(target=self._work_loop, name=f"planner-job-{i}", daemon=True)
            w.start()
            self._workers.append(w)
        self._voi_worker = threading.Thread(target=self._voi_loop, name="planner-voi", daemon=True)
        self._voi_worker.start()

    def _serve_agents(self) -> None:
        """Declare the agents' queryables, unless :meth:`close` has begun."""
        with self._declaring:
            if self._state == "serving":
                self._declare_agents()

    def _declare_agents(self) -> None:
        """(Holding ``_declaring``: close() undeclares under it, after it has set the state, so
        an election that ends after close() began declares nothing on a session that may stay
        open.)"""
        k = self.keys
        try:
            self._agent_entities = [
                self.session.declare_queryable(k.all_agents("task"), self._on_task),
                self.session.declare_queryable(k.all_agents("next"), self._on_next),
            ]
        except zenoh.ZError as exc:
            raise Unavailable(f"cannot declare the agent key expressions: {exc}") from None

    def __enter__(self) -> PlannerService:
        return self.start() if self._state == "new" else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop serving (module doc): idempotent, joins the workers, answers what is waiting."""
        if self._state in ("stopping", "stopped"):
            return
        self._state = "stopping"
        self._stop.set()
        with self._declaring:  # (after this, _serve_agents declares nothing)
            for e in (*self._agent_entities, *self._entities, self._append_entity):
                if e is not None:
                    _undeclare(e)
            self._agent_entities = []
            self._entities = []
            self._append_entity = None
        with self._inbox.cv:
            self._inbox.cv.notify_all()
        end = time.monotonic() + self.limits.stop_timeout
        following = self._follower_flag
        if following is not None:
            following.set()
        if self._applier is not None:
            self._applier.join(timeout=self.limits.stop_timeout)
        with self._lock:  # queued jobs never start; running ones are asked to stop
            self._working = False
            for j in self._sched.drain():
                self._queued_jobs.pop(j, None)
            for flag in self._flags.values():
                flag.set()
            self._work.notify_all()
        with contextlib.suppress(queue.Full):
            self._voi.put_nowait(None)
        for w in (*self._workers, self._voi_worker):
            if w is not None:
                w.join(max(0.0, end - time.monotonic()))
        with self._lock:
            self._abandoned = True  # a job that returns from now on is dropped
        alive = [w.name for w in (*self._workers, self._voi_worker) if w is not None and w.is_alive()]
        if alive:
            log.warning(
                "still running %s s after the stop: %s (abandoned)",
                self.limits.stop_timeout,
                ", ".join(alive),
            )
        with self._lock:
            stopping = error_reply(Unavailable("the planner service is stopping"))
            for rid in sorted(self._queries):
                q, key = self._queries[rid]
                self._send(q, key, stopping)
            self._queries.clear()
        if self._token is not None:
            _undeclare(self._token)
            self._token = None
        self._state = "stopped"

    @property
    def state(self) -> str:
        return self._state

    def load_map(self, map_id: str, spec: MapSpec) -> str:
        """Load ``spec`` as ``map_id`` (through the engine, so it is an event); returns the log
        message; raises :class:`PlannerError` if the engine refused it.  Call it before
        :meth:`start` to have the maps loaded before the first query is answered.  A follower keeps the
        map and loads it if it becomes leader (it has the leader's maps from the log)."""
        if self.role in ("follower", "joining"):
            with self._lock:
                if self.role in ("follower", "joining"):
                    self._deferred_maps.append((map_id, spec))
                    return f"map {map_id!r} deferred: this replica follows {self.leader!r}"
        outs = self.submit(MapLoaded(self.clock(), map_id, spec))
        for o in outs:
            if isinstance(o, Logged) and o.code not in ("map_loaded", "map_unchanged"):
                raise ServiceError(o.code, o.message)
        return "; ".join(o.message for o in outs if isinstance(o, Logged))

    # ------------------------------------------------------------------ engine access

    def submit(
        self, event: Event, outcome: JobResult | None = None, query: tuple[zenoh.Query, str] | None = None
    ) -> list[Output]:
        """Apply ``event`` under the engine lock, replicate it (leader), dispatch its outputs,
        queue its jobs and stop the jobs it made unwanted.  A follower refuses (its engine
        follows the leader's log).  A request (``query`` given) over a scheduling bound is
        answered ``limit_exceeded`` and never reaches the engine (module doc)."""
        with self._lock:
            if query is not None and self._state != "serving":  # close() has answered the others
                self._send(query[0], query[1], error_reply(Unavailable("the planner service is stopping")))
                return []
            if self.role not in ("single", "leader"):
                if query is not None:
                    self._send(query[0], query[1], error_reply(Unavailable("this replica is not the leader")))
                return []
            if query is not None and isinstance(event, Inbound):
                try:
                    self._admit(event)
                except LimitExceeded as exc:
                    self.refused += 1
                    log.warning("refused a request of %s: %s", escape(event.agent), exc.message)
                    self._send(query[0], query[1], error_reply(exc, event.agent))
                    return []
                if event.rid is not None:
                    self._queries[event.rid] = query
            outs = self._apply(event, outcome)
            self._reap()
        return outs

    def _admit(self, event: Inbound) -> None:
        """Raise :class:`LimitExceeded` if ``event`` may not start more planning now (lock held)."""
        req = event.request
        if isinstance(req, AssignTask):
            self._sched.admit(event.agent, fresh=True)
        elif isinstance(req, NextAction):
            self._sched.admit(event.agent, fresh=False)

    def _apply(self, event: Event, outcome: JobResult | None = None) -> list[Output]:
        """Apply, replicate, record and dispatch one event (lock held)."""
        outs = self.engine.apply(event, outcome)
        if self.role == "leader":
            self._replicate(event)
        wire = None
        rec = self.recorder
        if rec is not None and getattr(rec, "takes_answers", False):  # (encoded once, for both)
            wire = [CANONICAL.encode(o.answer) if type(o) is SendReply else None for o in outs]
            cast(Any, rec)(event, outs, wire)
        elif rec is not None:
            rec(event, outs)
        for i, o in enumerate(outs):  # answers first: a reply never waits for publications
            if isinstance(o, SendReply):
                self._dispatch(o, None if wire is None else wire[i])
        for o in outs:
            if not isinstance(o, SendReply):
                self._dispatch(o)
        return outs

    def _reap(self) -> None:
        """Stop every job the engine no longer wants (lock held): a queued one never starts, a
        running one has its flag set; for each, ``PlanFinished(cancelled=True)`` is applied
        (an event: recorded and replicated, so a replay knows it never ran)."""
        while True:
            removed, running = self._sched.reap(self.engine.wanted)
            running = [j for j in running if j not in self._cancelled]
            if not removed and not running:
                return
            for j in removed:
                self._queued_jobs.pop(j, None)
            for j in running:
                self._flags[j].set()
                self._cancelled.add(j)
            for j in sorted((*removed, *running)):
                self._apply(PlanFinished(self.clock(), j, cancelled=True))

    def _start_jobs(self, jobs: list[PlanJob]) -> None:
        """Queue ``jobs`` (announced earlier: a promotion or a resume runs them again)."""
        with self._lock:
            for job in jobs:
                task = self.engine.tasks.get(job.agent)
                self._queue(job, "" if task is None else task.map_id)
            self._reap()

    def _queue(self, job: PlanJob, map_id: str) -> None:
        if self._state != "serving" or not self._working:
            return  # stopping: its waiting requests are answered by close()
        self._sched.push(job.job, job.agent, map_id, job.reason)
        self._queued_jobs[job.job] = job
        self._work.notify()

    def _dispatch(self, o: Output, data: bytes | None = None) -> None:
        """Act on one output (``data``: a reply's answer, encoded already; lock held)."""
        if isinstance(o, SendReply):
            held = self._queries.pop(o.rid, None)
            if held is not None:
                self._send(held[0], held[1], o.answer, data)
        elif isinstance(o, SendUpdate):
            self._put(self.keys.updates(o.agent), o.update)
        elif isinstance(o, SendKnowledge):
            self._put(self.keys.knowledge(o.update.map), o.update)
        elif isinstance(o, StartPlan):
            self._queue(self.engine.job(o.job), o.map)
        elif isinstance(o, Logged):
            log.info("%s: %s", o.code, o.message)
        elif isinstance(o, PlanDone) and not o.used:
            log.debug("plan %s for %s not used: %s", o.summary.plan, o.agent, o.note)

    def _work_loop(self) -> None:
        """A planning worker: the scheduler's next job, run with its cancel flag; its result
        is applied unless the job was cancelled meanwhile (or the service is stopping)."""
        with contextlib.suppress(OSError, AttributeError):  # (not on every platform)
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), WORKER_NICE)
        while True:
            with self._lock:
                ticket = self._sched.pop() if self._working else None
                while ticket is None and self._working:
                    self._work.wait()
                    ticket = self._sched.pop() if self._working else None
                if ticket is None:
                    return
                job = self._queued_jobs.pop(ticket.job)
                flag = self._flags[ticket.job] = CancelFlag()
            t0 = time.monotonic()
            result = self._run(job, flag)
            cost = time.monotonic() - t0
            with self._lock:
                self._sched.finish(ticket.job, cost)
                del self._flags[ticket.job]
                if ticket.job in self._cancelled:
                    self._cancelled.discard(ticket.job)
                    continue
                if (
                    self.role not in ("single", "leader")
                    or self._abandoned
                    or (self._state != "serving" and isinstance(result, Cancelled))
                ):
                    continue  # stopped by close(): announced, never finished (a resume runs it again)
                try:
                    self._apply(PlanFinished(self.clock(), ticket.job), result)
                    self._reap()
                except Exception:  # a bug: keep the worker and the service alive, and say so
                    log.exception("planning job %s failed", ticket.job)

    def _run(self, job: PlanJob, flag: CancelFlag) -> JobResult:
        if job.needs_exclusive:  # the core holds no lock: the adapter owns the concurrency
            with self._deciding:
                return job.run(flag)
        return job.run(flag)

    def _send(self, q: zenoh.Query, key: str, answer: msgspec.Struct, data: bytes | None = None) -> None:
        """Answer ``q`` with ``answer`` (``data``: its JSON, if encoded already) and end it."""
        try:
            if data is None:
                data = encode(answer)
            if isinstance(answer, ErrorReply):
                signed = data if self.signer is None else self.signer.error_for_query(q, data)
                q.reply_err(signed, encoding=JSON)
            else:
                att = None if self.signer is None else self.signer.for_query(q, key, data)
                q.reply(key, data, encoding=JSON, attachment=att)
        except zenoh.ZError as exc:
            log.warning("could not answer %s: %s", escape(key), exc)
        finally:
            cast(Any, q).drop()  # (untyped in the zenoh stubs)

    def _put(self, key: str, msg: msgspec.Struct) -> None:
        try:
            data = encode(msg)
            att = None if self.signer is None else self.signer.publication(key, data)
            self.session.put(key, data, encoding=JSON, attachment=att)
        except zenoh.ZError as exc:
            log.warning("could not publish on %s: %s", escape(key), exc)

    # ------------------------------------------------------------------ callbacks

    def _request(self, q: zenoh.Query, op: str, decoder: Any) -> None:
        key = str(q.key_expr)
        agent = None
        try:
            route = self._routes.get(key)
            if route is None:
                route = (self.keys.chunk(key, 1), "")
                route = (route[0], self.keys.agent(route[0], op))
                if len(self._routes) >= 100_000:
                    self._routes.clear()
                self._routes[key] = route
            agent, reply_key = route
            if self._state != "serving":
                raise Unavailable("the planner service is stopping")
            payload = q.payload
            data = None if payload is None else payload.to_bytes()
            self._check_size(data, f"{op} request")
            if self.authority is not None:
                self.authority.check(agent, key, q.attachment, data, query=True)
            try:
                req = (
                    decode(decoder, data, f"{op} request from {agent!r}", self._decode_limits)
                    if data
                    else None
                )
            except msgspec.DecodeError:
                req = None
            if req is None:  # the slow path says what is wrong
                req = decode(decoder, data, f"{op} request from {agent!r}", self._decode_limits)
        except PlannerError as exc:
            if exc.code == "malformed":
                self.malformed += 1
            elif isinstance(exc, LimitExceeded):
                self.refused += 1
            self._send(q, key, error_reply(exc, agent))
            return
        rid = next(self._rid)
        self.submit(Inbound(self.clock(), agent, req, rid), query=(q, reply_key))

    def _check_size(self, data: bytes | None, what: str) -> None:
        """Refuse a payload over ``max_payload_bytes`` before anything decodes it."""
        n = 0 if data is None else len(data)
        if n > self.limits.max_payload_bytes:
            raise LimitExceeded(
                "max_payload_bytes", n, self.limits.max_payload_bytes, f"{what} payload bytes"
            )

    def _on_task(self, q: zenoh.Query) -> None:
        self._request(q, "task", TASK_DECODER)

    def _on_next(self, q: zenoh.Query) -> None:
        self._request(q, "next", NEXT_DECODER)

    def _on_report(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            agent = self.keys.chunk(key, 1)
        except PlannerError as exc:
            log.warning("report on %s ignored: %s", escape(key[:200]), exc.message)
            return
        try:
            data = sample.payload.to_bytes()
            self._check_size(data, "report")
            if self.authority is not None:
                self.authority.check(agent, key, sample.attachment, data, query=False)
            req = decode(REPORT_DECODER, data, f"report from {agent!r}", self._decode_limits)
        except PlannerError as exc:
            if isinstance(exc, LimitExceeded):
                self.refused += 1
            else:
                self.malformed += 1
            if self.role in ("single", "leader"):
                self._put(self.keys.updates(agent), Notice(exc.code, exc.message, agent))
            return
        if self._state != "serving":
            return
        if self.role in ("follower", "joining"):
            with self._lock:
                if self.role in ("follower", "joining"):
                    self._reports.received(agent, req)
                    return
        self.submit(Inbound(self.clock(), agent, req))

    def _on_status(self, q: zenoh.Query) -> None:
        """The status, one page of agents (``?offset=N;limit=M``, at most ``max_status_agents``);
        re-sent as computed last for the same page if that was less than its cost divided by
        ``status_share`` ago (a flood of status requests holds the engine lock at most that
        share of the time)."""
        try:
            page = status_query(str(q.parameters))
        except PlannerError as exc:
            self._send(q, self.keys.status, error_reply(exc))
            return
        now = time.monotonic()
        cached = self._status_cache
        if cached is not None and cached[0] == page and now < cached[1] and self._state == "serving":
            self._send(q, self.keys.status, cached[2], cached[3])
            return
        try:
            with self._lock:
                t0 = time.monotonic()
                fleet = self.engine.status(*page)
                role, leader, term = self.role, self.leader, self.term
                queued, running = self._sched.queued, len(self._sched.running)
                cost = time.monotonic() - t0
        except PlannerError as exc:
            self._send(q, self.keys.status, error_reply(exc))
            return
        status = ServiceStatus(
            service=self.service_id,
            software=__version__,
            protocol=PROTOCOL,
            state="serving" if self._state == "serving" else "stopping",
            fleet=fleet,
            live_agents=tuple(sorted(self._live)),
            malformed=self.malformed,
            workers=self.workers,
            role=role if self.replicate else None,
            leader=leader,
            term=term,
            log_seq=self.log.last,
            queued_jobs=queued,
            running_jobs=running,
            refused=self.refused,
            live_ignored=self.live_ignored,
        )
        data = encode(status)
        self._status_cache = (page, now + cost / self.limits.status_share, status, data)
        self._send(q, self.keys.status, status, data)

    def _on_knowledge(self, q: zenoh.Query) -> None:
        self._lookup(q, lambda m: self.engine.knowledge_snapshot(m), self.keys.knowledge)

    def _on_map(self, q: zenoh.Query) -> None:
        self._lookup(q, lambda m: self.engine.map_document(m), self.keys.map)

    def _lookup(
        self, q: zenoh.Query, get: Callable[[str], msgspec.Struct], key_of: Callable[[str], str]
    ) -> None:
        key = str(q.key_expr)
        try:
            map_id = self.keys.chunk(key, 1)
            with self._lock:
                answer = get(map_id)
            self._send(q, key_of(map_id), answer)
        except PlannerError as exc:
            self._send(q, key, error_reply(exc))

    def _on_voi(self, q: zenoh.Query) -> None:
        key = str(q.key_expr)
        try:
            map_id = self.keys.chunk(key, 1)
            with self._lock:
                graph = self.engine.graph(map_id)
                tasks = self.engine.fleet_tasks(map_id)
                kn = self.engine.maps[map_id].knowledge
                knowledge, version = kn.knowledge, kn.version
                budget = self.engine.config.default_budget
        except PlannerError as exc:
            self._send(q, key, error_reply(exc))
            return

        def compute() -> None:
            try:
                report = fleet_voi(graph, knowledge, tasks, map_id=map_id, version=version, budget=budget)
                self._send(q, self.rkeys.voi(map_id), report)
            except PlannerError as exc:
                self._send(q, key, error_reply(exc))
            except Exception as exc:  # a bug: answer it, keep serving
                log.exception("value of information for %s failed", map_id)
                self._send(q, key, error_reply(InternalError(f"{type(exc).__name__}: {exc}")))

        if self._state != "serving":
            self._send(q, key, error_reply(Unavailable("the planner service is stopping")))
            return
        try:
            self._voi.put_nowait(compute)
        except queue.Full:
            self.refused += 1
            n = self.limits.max_queued_voi
            self._send(
                q,
                key,
                error_reply(
                    LimitExceeded("max_queued_voi", n + 1, n, "value-of-information requests waiting")
                ),
            )

    def _voi_loop(self) -> None:
        while self._working:
            try:
                compute = self._voi.get(timeout=0.2)
            except queue.Empty:
                continue
            if compute is None:
                return
            compute()

    def _on_live(self, sample: zenoh.Sample) -> None:
        try:
            agent = self.keys.chunk(str(sample.key_expr), 2)
        except PlannerError:
            return
        with self._lock:
            if sample.kind != zenoh.SampleKind.PUT:
                self._live.discard(agent)
            elif agent in self._live or len(self._live) < self.limits.max_live_agents:
                self._live.add(agent)
            else:  # over the bound: not tracked (a token cannot be refused), counted
                self.live_ignored += 1

    # ------------------------------------------------------------------ replication: leader

    def _replicate(self, event: Event) -> None:
        """Append ``event`` to the log and wait for the followers' acknowledgements (lock held)."""
        entry = ReplicaEntry(self.log.last + 1, self.term, self.service_id, event)
        self.log.append(entry)
        self._track(event, False)
        try:  # (no follower: zero replies at once)
            replies = self.session.get(
                self.rkeys.all_append,
                payload=encode(entry),
                encoding=JSON,
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=self.replica_timeout,
            )
            for r in replies:
                if r.ok is None:
                    log.warning("a follower refused log entry %s: %s", entry.seq, _err_text(r))
        except zenoh.ZError as exc:
            log.warning("could not replicate log entry %s: %s", entry.seq, exc)

    def _track(self, event: Event, follower: bool) -> None:
        if isinstance(event, Inbound):
            if event.rid is not None and event.rid > self._max_rid:
                self._max_rid = event.rid
            if follower and isinstance(event.request, SwitchReport) and event.rid is None:
                self._reports.logged(event.agent, event.request)

    def _held(self) -> int:
        """The last seq this replica holds without a gap (applied, or waiting in the inbox)."""
        last = self.log.last
        return last + len(self._inbox.following(last))

    def _on_state(self, q: zenoh.Query) -> None:
        # no engine lock: a follower may be planning in place, and the leader waits for nobody
        info = ReplicaInfo(self.service_id, self.role, self.term, self._held(), self.leader, self._max_rid)
        self._send(q, self.rkeys.state(self.service_id), info)

    def _on_log(self, q: zenoh.Query) -> None:
        try:
            first = int(q.parameters.get("from", "1") or "1")
        except ValueError:
            self._send(q, str(q.key_expr), error_reply(InvalidRequest("from= must be an integer")))
            return
        entries = self.log.page(first, LOG_PAGE)
        last = self.log.last
        if len(entries) < LOG_PAGE:  # entries held but not applied yet count too (a promotion needs them)
            more = [e for e in self._inbox.following(last) if e.seq >= first]
            entries = (*entries, *more[: LOG_PAGE - len(entries)])
        held = entries[-1].seq if entries else last
        self._send(q, self.rkeys.log(self.service_id), ReplicaLog(self.service_id, max(last, held), entries))

    # ------------------------------------------------------------------ replication: follower

    def _on_append(self, q: zenoh.Query) -> None:
        key = self.rkeys.append(self.service_id)
        try:
            payload = q.payload
            entry = decode(REPLICA_DECODER, None if payload is None else payload.to_bytes(), "log entry")
        except PlannerError as exc:
            self._send(q, key, error_reply(exc))
            return
        with self._electing_state:  # not the engine lock: the leader waits for this answer
            if self.role == "leader" or entry.term < self.term:
                self._send(q, key, error_reply(StaleTerm(f"term {entry.term} < {self.term} ({self.role})")))
                return
            refused = _implausible(entry, self.log.last, self._replicas | {self.leader or ""})
            if refused is not None:  # checked before anything changes (issue 16)
                self._send(q, key, error_reply(RefusedEntry(refused)))
                return
            if entry.term > self.term:
                self.term, self.leader = entry.term, entry.leader
        self._inbox.put([entry], self.log.last)
        self._send(q, key, ReplicaInfo(self.service_id, self.role, self.term, entry.seq, self.leader))

    def _apply_loop(self) -> None:
        """The follower's applier: entries in seq order; fetches a gap from a peer."""
        gap_since: float | None = None
        while not self._stop.is_set() and self.role != "leader":
            with self._inbox.cv:
                e = self._inbox.peek(self.log.last)
                if e is None:
                    gap = self._inbox.gap(self.log.last)
                    if gap is None:
                        gap_since = None
                        self._inbox.cv.wait(0.2)
                        continue
            if e is not None:
                self._apply_entry(e)
                continue
            now = time.monotonic()
            if gap_since is None:
                gap_since = now
            elif now - gap_since > 0.5 and self.leader is not None:
                self._fetch(self.leader, self.log.last + 1, self._inbox.highest())
                gap_since = None
            time.sleep(0.02)

    def _apply_entry(self, e: ReplicaEntry) -> None:
        outcome = self._follow_job(e.event)
        if isinstance(outcome, Cancelled):
            return  # stopping: close() set the flag
        with self._lock:
            if e.seq != self.log.last + 1 or self.role == "leader":
                return
            outs = self.engine.apply(e.event, outcome)
            self.log.append(e)
            self._track(e.event, True)
            if self.recorder is not None:
                self.recorder(e.event, outs)

    def _follow_job(self, event: Event) -> JobResult | None:
        """A follower plans a finished job of the log in place, but off the engine lock and
        with a cancel flag (so that close() is not held up by it); ``None``: not a job to run.
        (Only the applier thread changes a follower's engine, so the job cannot go away.)"""
        if not isinstance(event, PlanFinished) or event.cancelled:
            return None
        job = self.engine.jobs.get(event.job)
        if job is None:
            return None
        flag = self._follower_flag = CancelFlag()
        if self._stop.is_set():
            flag.set()
        try:
            return self._run(job, flag)
        finally:
            self._follower_flag = None

    def _fetch(self, replica: str, first: int, upto: int | None = None) -> int:
        """Fetch log entries from ``replica`` from ``first`` on (up to ``upto`` or its end) into
        the inbox; returns the last seq received (``first - 1`` if none)."""
        got = first - 1
        while not self._stop.is_set():
            try:
                replies = list(
                    self.session.get(
                        f"{self.rkeys.log(replica)}?from={got + 1}", timeout=self.replica_timeout
                    )
                )
            except zenoh.ZError as exc:
                log.warning("cannot fetch the log of %s: %s", replica, exc)
                return got
            ok = next((r.ok for r in replies if r.ok is not None), None)
            if ok is None:
                return got
            try:
                page = decode(REPLICA_ANSWER_DECODER, ok.payload.to_bytes(), f"log of {replica}")
            except PlannerError as exc:
                log.warning("%s", exc.message)
                return got
            if not isinstance(page, ReplicaLog) or not page.entries:
                return got
            self._inbox.put(page.entries, self.log.last)
            got = page.entries[-1].seq
            if (upto is not None and got >= upto) or got >= page.last:
                return got
        return got

    def _catch_up(self) -> None:
        """Before leading, apply every entry this replica holds (it acknowledged them: the old
        leader may have answered agents with them).  Applying is local work, planning in place
        included, so there is no time limit; it stops only at a gap no live peer could fill."""
        while not self._stop.is_set():
            target = self._inbox.highest()
            if self.log.last >= target:
                return
            if not self._inbox.following(self.log.last):
                log.warning(
                    "replica %s leads from seq %s: entries after a gap (up to %s) are lost",
                    self.service_id,
                    self.log.last,
                    target,
                )
                return
            time.sleep(0.005)

    def _wait_applied(self, seq: int, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while self.log.last < seq:
            if time.monotonic() > end or self._stop.is_set():
                return False
            time.sleep(0.005)
        return True

    def _states(self) -> list[ReplicaInfo]:
        """Every other live replica's :class:`ReplicaInfo`."""
        out = []
        try:
            replies = self.session.get(
                self.rkeys.all_state,
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=self.replica_timeout,
            )
            for r in replies:
                if r.ok is None:
                    continue
                with contextlib.suppress(PlannerError):
                    info = decode(REPLICA_ANSWER_DECODER, r.ok.payload.to_bytes(), "replica state")
                    if isinstance(info, ReplicaInfo) and info.replica != self.service_id:
                        out.append(info)
        except zenoh.ZError as exc:
            log.warning("cannot ask the replicas' states: %s", exc)
        return sorted(out, key=lambda i: i.replica)

    def _join(self) -> None:
        """Find the leader and catch up with its log, or become the leader (module doc)."""
        end = time.monotonic() + self.join_timeout
        while time.monotonic() < end and not self._stop.is_set():
            states = self._states()
            leaders = [s for s in states if s.role == "leader"]
            if leaders:
                lead = max(leaders, key=lambda s: (s.term, s.seq))
                with self._electing_state:
                    self.term = max(self.term, lead.term)
                    self.leader = lead.replica
                got = self._fetch(lead.replica, self.log.last + 1)
                if self._wait_applied(got, self.join_timeout):
                    with self._lock:
                        if self.role == "joining":
                            self.role = "follower"
                    log.info("replica %s follows %s from seq %s", self.service_id, lead.replica, got)
                    return
                continue
            others = {s.replica for s in states} | (self._replicas - {self.service_id})
            if elect(others | {self.service_id}) == self.service_id:
                time.sleep(0.05)  # a replica that started at the same moment may be declaring
                if not any(s.role == "leader" for s in self._states()):
                    self._promote(None)
                    return
            time.sleep(0.1)
        raise Unavailable(f"replica {self.service_id} found no leader and was not elected")

    def _on_replica(self, sample: zenoh.Sample) -> None:
        try:
            replica = self.keys.chunk(str(sample.key_expr), 2)
        except PlannerError:
            return
        if sample.kind == zenoh.SampleKind.PUT:
            self._replicas.add(replica)
            return
        self._replicas.discard(replica)
        if replica == self.leader and self.role == "follower" and self._state == "serving":
            threading.Thread(target=self._elect, args=(replica,), name="planner-elect", daemon=True).start()

    def _elect(self, dead: str) -> None:
        with self._electing:
            if self.role != "follower" or self.leader != dead:
                return
            winner = elect(self._replicas | {self.service_id}, {dead})
            log.info("leader %s is gone; %s is elected", dead, winner)
            if winner == self.service_id:
                self._promote(dead)
            else:
                with self._electing_state:
                    self.leader = winner  # its first entry (a new term) confirms it

    def _promote(self, dead: str | None) -> None:
        """Become the leader: catch up with the most advanced peer, take a new term, serve."""
        for s in self._states():
            if s.seq > self.log.last and s.replica != dead:
                self._fetch(s.replica, self.log.last + 1, s.seq)
        self._catch_up()
        with self._declaring:  # close() either comes first (nothing is led) or undeclares after
            with self._lock, self._electing_state:
                if self._state != "serving":  # closed while this election ran: lead nothing
                    return
                self.role = "leader"
                self.term += 1
                self.leader = self.service_id
                self.failovers += dead is not None
                self._rid = itertools.count(self._max_rid + 1)
                pending = [self.engine.job(j) for j in sorted(self.engine.jobs)]
                maps = [
                    (m, spec)
                    for m, spec in self._deferred_maps
                    if m not in self.engine.maps or self.engine.maps[m].graph.spec != spec
                ]  # (the others came with the log)
                self._deferred_maps = []
                reports = self._reports.drain()
            if self._append_entity is not None:
                _undeclare(self._append_entity)
                self._append_entity = None
            self._declare_agents()
        if self._state != "serving":
            return  # closed meanwhile: the jobs, maps and reports are not worth starting
        log.info(
            "replica %s leads (term %s) from seq %s: %s jobs resumed, %s reports applied",
            self.service_id,
            self.term,
            self.log.last,
            len(pending),
            len(reports),
        )
        self._start_jobs(pending)
        for map_id, spec in maps:
            try:
                self.load_map(map_id, spec)
            except PlannerError as exc:
                log.warning("deferred map %s: %s", map_id, exc.message)
        for agent, req in reports:
            self.submit(Inbound(self.clock(), agent, req))


def _err_text(r: zenoh.Reply) -> str:
    err = r.err
    return "" if err is None else bytes(err.payload.to_bytes()).decode("utf-8", "replace")


def _undeclare(entity: Any) -> None:
    try:
        entity.undeclare()
    except zenoh.ZError as exc:  # the session may be closing already
        log.debug("undeclare: %s", exc)

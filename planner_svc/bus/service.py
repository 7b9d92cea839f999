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
them, in order), never anyone else's.  Outputs are queued while the lock is held and sent after
it is released (:mod:`.outbox`: the replies of an event first, then its publications, events
in the engine's order, whichever thread sends them), and a recorder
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
``workers`` threads, which run niced (:data:`.workers.WORKER_NICE`); with
``workers_kind="process"`` each thread runs its plan jobs in its own process instead
(:mod:`.procpool`: no planner holds this process's GIL).  A request that would exceed a
scheduling bound (:class:`ServiceLimits`) is answered ``limit_exceeded`` by the service
*before* the engine sees the request: the service applies a
:class:`~planner_svc.messages.Refused` event instead (the request, the bound and both
values), which the engine answers with that ``limit_exceeded`` and nothing else, so the
refusal is recorded, replicated and replayed byte for byte; the status counts it
(``refused``).  After every event
the service asks :meth:`Engine.wanted` about each queued and running job: an unwanted queued
job is removed, an unwanted running job has its :class:`~planner_svc.planning.base.CancelFlag`
set, and for each the service applies ``PlanFinished(job, cancelled=True)`` at once (an
event: recorded, replicated, never run by replay); whatever the stopped job returns later is
dropped.  Payloads over ``max_payload_bytes`` are refused before decoding; liveliness tokens
beyond ``max_live_agents`` are not tracked; the status is recomputed at most
``status_share`` of the time; value-of-information requests wait in a queue of
``max_queued_voi``.

Replicas
--------
With ``replicate=True`` the service is one replica of an active/standby cluster: the protocol
(leader append, follower apply, join, election, promotion, signed replica traffic) is
:mod:`.replication`, the role and lifecycle tables :mod:`.roles`, and the read-only gets every
replica answers :mod:`.reads`.

Value of information: a get on ``P/voi/{map}`` answers a
:class:`~planner_svc.messages.VoiReport` for the current knowledge and the agents with live
tasks on the map (:mod:`planner_svc.fleet.voi`), computed off the engine lock.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import msgspec
import zenoh

from planner_svc.errors import (
    Cancelled,
    InternalError,
    InvalidRequest,
    LimitExceeded,
    PlannerError,
    ServiceError,
    Unavailable,
)
from planner_svc.fleet.engine import Engine
from planner_svc.fleet.jobs import JobResult, PlanJob
from planner_svc.fleet.plans import WAITED_FOR
from planner_svc.messages import (
    NEXT_DECODER,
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
    SendKnowledge,
    SendReply,
    SendUpdate,
    StartPlan,
    decode,
    encode,
    error_reply,
)
from planner_svc.model.limits import DEFAULT_LIMITS
from planner_svc.model.spec import MapSpec
from planner_svc.names import escape
from planner_svc.planning.base import CancelFlag
from planner_svc.record.format import CANONICAL
from planner_svc.record.sink import EventSink, PlainRecorder, as_sink

from .agentauth import AgentAuthority
from .keys import DEFAULT_PREFIX, Keys
from .outbox import Outbox
from .preempt import PREEMPT_AFTER, RunTimes
from .procpool import process_pool
from .reads import Reads
from .replica import EventLog
from .replication import MAX_AHEAD, ReplicaKeys, Replication, undeclare
from .roles import Lifecycle, LifecycleTrigger, Role, step_lifecycle
from .scheduler import Preemption, Scheduler, refusal
from .signing import ReplySigner
from .workers import lower_priority

__all__ = ["MAX_AHEAD", "PlannerService", "Recorder", "ReplicaKeys", "Role", "ServiceLimits"]

log = logging.getLogger("planner_svc.bus.service")
JSON = zenoh.Encoding.APPLICATION_JSON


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
    - ``max_queue_wait``: seconds a job someone waits for (a fresh assign, a next, a decision
      to answer) may wait to start; then it expires, and ``PlanFinished(waited_ms=...)`` is
      applied: its requests get ``limit_exceeded`` instead of a client's timeout (0: no bound;
      the default is below :class:`~planner_svc.bus.client.PlannerClient`'s 30 s timeout).
    - ``preempt_after``: seconds a running job keeps its worker before a due urgent job of
      another map may run in its place (:mod:`.preempt`).
    - ``max_preempted``: express jobs running at once in preempted jobs' places (``None``: one
      per worker; 0: no preemption).
    """

    max_queued_jobs: int = 256
    max_jobs_per_agent: int = 4
    max_payload_bytes: int = DEFAULT_LIMITS.max_payload_bytes
    max_live_agents: int = 10_000
    max_queued_voi: int = 8
    status_share: float = 0.1
    stop_timeout: float = 5.0
    max_queue_wait: float = 20.0
    preempt_after: float = PREEMPT_AFTER
    max_preempted: int | None = None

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
        if not 0 <= self.max_queue_wait <= 86_400:
            raise InvalidRequest("need 0 <= max_queue_wait <= 86400 seconds")
        if not (0 <= self.preempt_after <= 3600) or (
            self.max_preempted is not None and self.max_preempted < 0
        ):
            raise InvalidRequest("need 0 <= preempt_after <= 3600 and max_preempted >= 0")
        return self


Recorder = EventSink | PlainRecorder
"""What records events (:mod:`planner_svc.record.sink`): an :class:`EventSink` such as
:class:`planner_svc.record.Recorder`, called ``sink(event, outputs, answers)`` after every event
(with ``takes_answers``, beside each output the JSON of a reply's answer, which the service
then sends as it is: each answer encoded once), or any plain ``recorder(event, outputs)``."""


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
        workers_kind: str = "thread",
    ) -> None:
        self.session = session
        self.engine = engine or Engine()
        self.keys = Keys(prefix)
        self.service_id = service_id or f"svc-{session.zid()}"
        self.keys.live_service(self.service_id)  # checks the name
        self.workers = workers
        self._pool = process_pool(workers_kind, workers)  # None: plan jobs run in the threads
        self.clock = clock
        self._sink = as_sink(recorder)
        self.replicate = replicate
        self.limits = (limits or ServiceLimits()).check()
        self._decode_limits = DEFAULT_LIMITS.updated(max_payload_bytes=self.limits.max_payload_bytes)
        self.malformed = 0
        self.refused = 0  # requests refused by a service bound (LimitExceeded) before the engine
        self._lock = threading.Lock()
        self._deciding = threading.Lock()  # decide jobs, one at a time (PlanJob.needs_exclusive)
        self._queries: dict[int, tuple[zenoh.Query, str]] = {}
        self._outbox = Outbox()  # replies and publications, sent off the lock in order (outbox.py)
        self._rid = itertools.count(1)
        # planning jobs (module doc, "Scheduling and cancellation"): all under self._lock
        self._sched = Scheduler(self.limits.max_queued_jobs, self.limits.max_jobs_per_agent)
        self._work = threading.Condition(self._lock)
        self._queued_jobs: dict[int, PlanJob] = {}
        self._queued_at: dict[int, float] = {}  # monotonic time each queued job was queued
        self._flags: dict[int, CancelFlag] = {}  # running jobs' cancels
        self._cancelled: set[int] = set()  # running jobs whose cancelled PlanFinished was applied
        self._working = False
        self._abandoned = False
        self._workers: list[threading.Thread] = []
        # preemption (preempt.py): express lanes, run times, paused jobs (under self._lock)
        mp = self.limits.max_preempted
        self.max_preempted = workers if mp is None else mp
        self._express = threading.Condition(self._lock)
        self._times = RunTimes()
        self._voi: queue.Queue[Callable[[], None] | None] = queue.Queue(self.limits.max_queued_voi)
        self._voi_worker: threading.Thread | None = None
        self._state = Lifecycle.NEW
        self._entities: list[Any] = []
        self._agent_entities: list[Any] = []
        self._token: zenoh.LivelinessToken | None = None
        self._routes: dict[str, tuple[str, str]] = {}  # query key -> (agent, reply key)
        self._stop = threading.Event()
        self._closing = threading.Lock()
        self._declaring = threading.Lock()  # the agents' entities: declared by one, undeclared by close()
        self.signer: ReplySigner | None = None  # signs replies, publications, replica traffic
        self.authority: AgentAuthority | None = None  # refuses unsigned agent requests (bus/agentauth.py)
        self.replication = Replication(self, replica_timeout=replica_timeout, join_timeout=join_timeout)
        self.rkeys = self.replication.rkeys
        self.reads = Reads(self)

    # ------------------------------------------------------------------ the replica's view

    @property
    def role(self) -> Role:
        return self.replication.role

    @property
    def term(self) -> int:
        return self.replication.term

    @property
    def leader(self) -> str | None:
        return self.replication.leader

    @property
    def failovers(self) -> int:
        return self.replication.failovers

    @property
    def log(self) -> EventLog:
        return self.replication.log

    @property
    def recorder(self) -> EventSink | None:
        """What records the events (set it before :meth:`start`; a plain
        ``recorder(event, outputs)`` is wrapped: :func:`~planner_svc.record.sink.as_sink`)."""
        return self._sink

    @recorder.setter
    def recorder(self, recorder: Recorder | None) -> None:
        self._sink = as_sink(recorder)

    def _continue_rids(self, last: int) -> None:
        """Number the next requests after ``last`` (a new leader, a resume; lock held or not started)."""
        self._rid = itertools.count(last + 1)

    def continue_after(self, max_rid: int) -> None:
        """Before :meth:`start`: go on from a recording whose largest request id is ``max_rid``
        (a pending request's id is never reused)."""
        self._continue_rids(max_rid)
        self.replication.max_rid = max_rid

    # ------------------------------------------------------------------ lifecycle

    def _step(self, trigger: LifecycleTrigger) -> None:
        self._state = step_lifecycle(self._state, trigger)

    def start(self) -> PlannerService:
        if self._state is not Lifecycle.NEW:
            raise InternalError(f"cannot start a service that is {self._state}")
        if self._pool is not None:  # (before anything is declared: nobody waits for its spawn)
            self._pool.start()
        k = self.keys
        s = self.session
        try:
            self._entities = [s.declare_subscriber(k.all_agents("reports"), self._on_report)]
            if self.replicate:
                self._entities += [*self.reads.declare(s), *self.replication.declare()]
                self._token = s.liveliness().declare_token(k.live_service(self.service_id))
        except zenoh.ZError as exc:
            raise Unavailable(f"cannot declare the service's key expressions: {exc}") from None
        self._step(LifecycleTrigger.START)
        self._start_workers()
        if self.replicate:
            self.replication.start()
            return self
        self._serve_agents()
        # announced (status, liveliness) only once agents are served: a client that saw the
        # service answer must find its task and next keys declared, not a request with no reply
        try:
            self._token = s.liveliness().declare_token(k.live_service(self.service_id))
            self._entities += self.reads.declare(s)
        except zenoh.ZError as exc:
            raise Unavailable(f"cannot declare the service's key expressions: {exc}") from None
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
        for i in range(self.max_preempted):  # (preempt.py)
            w = threading.Thread(target=self._express_loop, name=f"planner-express-{i}", daemon=True)
            w.start()
            self._workers.append(w)
        self._voi_worker = threading.Thread(target=self._voi_loop, name="planner-voi", daemon=True)
        self._voi_worker.start()
        if self.limits.max_queue_wait > 0:
            threading.Thread(target=self._expiry_loop, name="planner-expiry", daemon=True).start()

    def _serve_agents(self) -> None:
        """Declare the agents' queryables, unless :meth:`close` has begun."""
        with self._declaring:
            if self._state is Lifecycle.SERVING:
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
        return self.start() if self._state is Lifecycle.NEW else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop serving (module doc): idempotent, joins the workers, answers what is waiting."""
        with self._closing:  # (two threads closing at once: one closes, the other returns)
            if self._state.closing:
                return
            self._step(LifecycleTrigger.CLOSE)
        self._stop.set()
        with self._declaring:  # (after this, _serve_agents declares nothing)
            for e in (*self._agent_entities, *self._entities):
                undeclare(e)
            self._agent_entities = []
            self._entities = []
            self.replication.undeclare()
        end = time.monotonic() + self.limits.stop_timeout
        self.replication.stop(self.limits.stop_timeout)
        with self._lock:  # queued jobs never start; running ones are asked to stop
            self._working = False
            for j in self._sched.drain():
                self._queued_jobs.pop(j, None)
                self._queued_at.pop(j, None)
            for j, flag in self._flags.items():
                flag.set()
                self._resume(j)  # (a paused job must run to see its flag, or be killed)
            self._work.notify_all()
            self._express.notify_all()
        with contextlib.suppress(queue.Full):
            self._voi.put_nowait(None)
        for w in (*self._workers, self._voi_worker):
            if w is not None:
                w.join(max(0.0, end - time.monotonic()))
        with self._lock:
            self._abandoned = True  # a job that returns from now on is dropped
        if self._pool is not None:
            self._pool.close()  # (a planning process still running is killed)
        alive = [w.name for w in (*self._workers, self._voi_worker) if w is not None and w.is_alive()]
        if alive:
            log.warning(
                "still running %s s after the stop: %s (abandoned)",
                self.limits.stop_timeout,
                ", ".join(alive),
            )
        self._outbox.flush(wait=True)  # what the engine answered goes first
        with self._lock:
            stopping = error_reply(Unavailable("the planner service is stopping"))
            for rid in sorted(self._queries):
                q, key = self._queries[rid]
                self._send(q, key, stopping)
            self._queries.clear()
        if self._token is not None:
            undeclare(self._token)
            self._token = None
        self._step(LifecycleTrigger.STOPPED)

    @property
    def state(self) -> Lifecycle:
        return self._state

    def load_map(self, map_id: str, spec: MapSpec) -> str:
        """Load ``spec`` as ``map_id`` (through the engine, so it is an event); returns the log
        message; raises :class:`PlannerError` if the engine refused it.  Call it before
        :meth:`start` to have the maps loaded before the first query is answered.  A follower keeps the
        map and loads it if it becomes leader (it has the leader's maps from the log)."""
        deferred = self.replication.defer_map(map_id, spec)
        if deferred is not None:
            return deferred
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
        queue its jobs and stop the jobs it made unwanted; then, off the lock, send its replies
        and publications (:mod:`.outbox`).  A follower refuses (its engine follows the leader's
        log).  A request (``query`` given) over a scheduling bound never reaches the engine as
        itself: its :class:`Refused` event does, answered ``limit_exceeded`` (module doc)."""
        try:
            return self._submit(event, outcome, query)
        finally:
            self._outbox.flush()

    def _submit(
        self, event: Event, outcome: JobResult | None, query: tuple[zenoh.Query, str] | None
    ) -> list[Output]:
        with self._lock:
            if query is not None and self._state is not Lifecycle.SERVING:  # close() answered the others
                self._refuse(query[0], query[1], Unavailable("the planner service is stopping"))
                return []
            if not self.role.answers_agents:
                if query is not None:
                    self._refuse(query[0], query[1], Unavailable("this replica is not the leader"))
                return []
            if query is not None and isinstance(event, Inbound):
                try:
                    self._admit(event)
                except LimitExceeded as exc:
                    self.refused += 1
                    log.warning("refused a request of %s: %s", escape(event.agent), exc.message)
                    if event.rid is not None:
                        self._queries[event.rid] = query
                    return self._apply(refusal(event, exc))  # (an event: recorded, replayed)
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
        if self.role is Role.LEADER:
            self.replication.replicate(event)
        wire = None
        sink = self._sink
        if sink is not None:
            if sink.takes_answers:  # (encoded once, for both)
                wire = [CANONICAL.encode(o.answer) if type(o) is SendReply else None for o in outs]
            sink(event, outs, wire)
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
                self._queued_at.pop(j, None)
            for j in running:
                self._flags[j].set()
                self._resume(j)  # (a paused job sees its flag only when it runs)
                self._cancelled.add(j)
            for j in sorted((*removed, *running)):
                self._apply(PlanFinished(self.clock(), j, cancelled=True))

    def _expiry_loop(self) -> None:
        """Expire the jobs someone waits for that have not started within ``max_queue_wait``
        (:class:`ServiceLimits`), a few times per bound, until the service stops."""
        bound = self.limits.max_queue_wait
        while not self._stop.wait(min(1.0, bound / 4)):
            with self._lock:
                if self._state is not Lifecycle.SERVING or not self.role.answers_agents:
                    continue
                try:
                    self._expire(time.monotonic(), bound)
                except Exception:  # a bug: keep the service alive, and say so
                    log.exception("expiring queued jobs failed")
            self._outbox.flush()

    def _expire(self, now: float, bound: float) -> None:
        """Apply ``PlanFinished(waited_ms=...)`` for every job queued longer than ``bound``
        seconds that someone waits for (lock held); background replans wait as long as needed."""
        late = {
            j: now - t
            for j, t in self._queued_at.items()
            if now - t > bound and j in self._queued_jobs and self._queued_jobs[j].reason in WAITED_FOR
        }
        if not late:
            return
        removed, _ = self._sched.reap(lambda j: j not in late)
        bound_ms = round(bound * 1000)
        for j in removed:
            self._queued_jobs.pop(j, None)
            self._queued_at.pop(j, None)
            waited = max(bound_ms + 1, int(late[j] * 1000))
            self._apply(PlanFinished(self.clock(), j, waited_ms=waited, max_wait_ms=bound_ms))
        self._reap()

    def _start_jobs(self, jobs: list[PlanJob]) -> None:
        """Queue ``jobs`` (announced earlier: a promotion or a resume runs them again)."""
        with self._lock:
            for job in jobs:
                task = self.engine.tasks.get(job.agent)
                self._queue(job, "" if task is None else task.map_id)
            self._reap()
        self._outbox.flush()

    def _queue(self, job: PlanJob, map_id: str) -> None:
        if self._state is not Lifecycle.SERVING or not self._working:
            return  # stopping: its waiting requests are answered by close()
        self._sched.push(job.job, job.agent, map_id, job.reason)
        self._queued_jobs[job.job] = job
        self._queued_at[job.job] = time.monotonic()
        self._work.notify()
        if self.max_preempted and self._sched.could_preempt_for(map_id):
            self._express.notify_all()

    def _dispatch(self, o: Output, data: bytes | None = None) -> None:
        """Act on one output (``data``: a reply's answer, encoded already; lock held)."""
        if isinstance(o, SendReply):
            held = self._queries.pop(o.rid, None)
            if held is not None:
                self._outbox.add(self._send, held[0], held[1], o.answer, data)
        elif isinstance(o, SendUpdate):
            self._outbox.add(self._put, self.keys.updates(o.agent), o.update)
        elif isinstance(o, SendKnowledge):
            self._outbox.add(self._put, self.keys.knowledge(o.update.map), o.update)
        elif isinstance(o, StartPlan):
            self._queue(self.engine.job(o.job), o.map)
        elif isinstance(o, Logged):
            log.info("%s: %s", o.code, o.message)
        elif isinstance(o, PlanDone) and not o.used:
            log.debug("plan %s for %s not used: %s", o.summary.plan, o.agent, o.note)

    def _work_loop(self) -> None:
        """A planning worker: the scheduler's next job, run with its cancel flag; its result
        is applied unless the job was cancelled meanwhile (or the service is stopping)."""
        if self._pool is None:
            lower_priority()  # (workers.py; a process pool's processes are niced instead)
        while True:
            with self._lock:
                ticket = self._sched.pop() if self._working else None
                while ticket is None and self._working:
                    self._work.wait()
                    ticket = self._sched.pop() if self._working else None
                if ticket is None:
                    return
                job = self._queued_jobs.pop(ticket.job)
                self._queued_at.pop(ticket.job, None)
                flag = self._flags[ticket.job] = CancelFlag()
                self._times.start(ticket.job, time.monotonic())
                if self.max_preempted and self._sched.queued:
                    self._express.notify_all()  # (what waits may preempt this job after a slice)
            result = self._run(job, flag)
            self._job_done(ticket.job, result)
            self._outbox.flush()

    def _express_loop(self) -> None:
        """An express lane (:mod:`.preempt`): wait until the scheduler says an urgent job is
        due while every worker is busy, pause the victim where possible, run the due job here
        (in place), resume the victim."""
        lower_priority()
        while True:
            with self._lock:
                pre: Preemption | None = None
                while self._working:
                    now = time.monotonic()
                    got = self._sched.preemption(
                        self._times.ran(now), self.limits.preempt_after, self.workers, self.max_preempted
                    )
                    if isinstance(got, Preemption):
                        pre = got
                        break
                    self._express.wait(got)
                if pre is None:
                    return
                ticket = self._sched.pop_due(pre)
                job = self._queued_jobs.pop(ticket.job)
                self._queued_at.pop(ticket.job, None)  # (running now: it can no longer expire)
                flag = self._flags[ticket.job] = CancelFlag()
                self._times.start(ticket.job, now)
                if self._pool is not None and self._pool.pause(pre.victim):
                    self._times.pause(pre.victim, now)
                log.debug("job %s runs in job %s's place", ticket.job, pre.victim)
            result = self._run(job, flag, in_place=True)
            self._job_done(ticket.job, result)
            self._outbox.flush()

    def _resume(self, job: int) -> None:
        """Let a paused job run again (lock held; nothing if it is not paused)."""
        if self._times.paused(job):
            self._times.resume(job, time.monotonic())
            if self._pool is not None:
                self._pool.resume(job)

    def _job_done(self, job: int, result: JobResult) -> None:
        """A job returned (a worker's or an express lane's): charge it, resume the job it ran
        in place of, apply its result unless it was cancelled meanwhile or the service stops."""
        with self._lock:
            lanes = self._sched.express
            victim = self._sched.finish(job, self._times.end(job, time.monotonic()))
            if victim is not None:
                self._resume(victim)
            if self._sched.express < lanes:
                self._express.notify_all()  # (an express lane is free again)
            del self._flags[job]
            if job in self._cancelled:
                self._cancelled.discard(job)
                return
            if (
                not self.role.answers_agents
                or self._abandoned
                or (self._state is not Lifecycle.SERVING and isinstance(result, Cancelled))
            ):
                return  # stopped by close(): announced, never finished (a resume runs it again)
            try:
                self._apply(PlanFinished(self.clock(), job), result)
                self._reap()
            except Exception:  # a bug: keep the worker and the service alive, and say so
                log.exception("planning job %s failed", job)

    def _run(self, job: PlanJob, flag: CancelFlag, in_place: bool = False) -> JobResult:
        if self._pool is not None and job.kind == "plan" and not in_place:
            return self._pool.run(job, flag)  # (procpool.py)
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

    def _refuse(self, q: zenoh.Query, key: str, exc: PlannerError, agent: str | None = None) -> None:
        """Answer ``q`` with the error reply of ``exc`` (a declared code: :func:`error_reply`)
        and end it: every error the service sends goes through here."""
        self._send(q, key, error_reply(exc, agent))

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
            if self._state is not Lifecycle.SERVING:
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
            self._refuse(q, key, exc, agent)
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
            if self.role.answers_agents:
                self._put(self.keys.updates(agent), Notice(exc.code, exc.message, agent))
            return
        if self._state is not Lifecycle.SERVING:
            return
        if self.replication.buffer_report(agent, req):
            return
        self.submit(Inbound(self.clock(), agent, req))

    def _voi_loop(self) -> None:
        while self._working:
            try:
                compute = self._voi.get(timeout=0.2)
            except queue.Empty:
                continue
            if compute is None:
                return
            compute()

"""The planning service: the fleet engine on a zenoh session (key expressions in :mod:`.keys`).

Threads and order
-----------------
Zenoh runs each declared entity's callbacks on its own thread.  A callback decodes the payload
(a bad one is answered at once with a ``malformed`` error), stamps an
:class:`~planner_svc.messages.Inbound` event with a request id and the time, and applies it to
the engine under one lock.  Engine steps are short (dictionary look-ups, a shortest path on
the key graph); planning is not done there: every :class:`~planner_svc.messages.StartPlan`
output goes to a worker pool, and the worker applies ``PlanFinished`` with the result.  So a
slow plan delays only the requests of its own agent (the engine queues them, in order), never
anyone else's.  Outputs are dispatched while the lock is held (the replies of an event first,
then its publications, each in the engine's order), and a recorder (``recorder=``) sees events
and outputs in exactly the engine's order.

A query is held (not dropped) until the engine answers it; on :meth:`PlannerService.close` the
service stops taking requests, lets running jobs finish (their answers go out), answers every
request still waiting with ``unavailable``, and joins its workers.  Nothing is left hanging.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, cast

import msgspec
import zenoh

from planner_svc import __version__
from planner_svc.errors import InternalError, PlannerError
from planner_svc.fleet.engine import Engine
from planner_svc.fleet.errors import ServiceError, Unavailable
from planner_svc.fleet.jobs import JobResult, PlanJob
from planner_svc.messages import (
    NEXT_DECODER,
    PROTOCOL,
    REPORT_DECODER,
    TASK_DECODER,
    ErrorReply,
    Event,
    Inbound,
    Logged,
    MapLoaded,
    Notice,
    Output,
    PlanDone,
    PlanFinished,
    SendKnowledge,
    SendReply,
    SendUpdate,
    ServiceStatus,
    StartPlan,
    decode,
    encode,
)
from planner_svc.model.spec import MapSpec

from .keys import DEFAULT_PREFIX, Keys

log = logging.getLogger("planner_svc.bus.service")
JSON = zenoh.Encoding.APPLICATION_JSON
Recorder = Callable[[Event, list[Output]], None]


class PlannerService:
    """Serve ``engine`` on ``session`` under ``prefix`` (see the module doc).

    ``clock`` (ns) stamps events; ``recorder(event, outputs)`` is called under the engine lock
    after every event.  Call :meth:`start`, then :meth:`close` (also a context manager).  The
    session belongs to the caller, who closes it after :meth:`close`.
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
    ) -> None:
        self.session = session
        self.engine = engine or Engine()
        self.keys = Keys(prefix)
        self.service_id = service_id or f"svc-{session.zid()}"
        self.workers = workers
        self.clock = clock
        self.recorder = recorder
        self.malformed = 0
        self._lock = threading.Lock()
        self._queries: dict[int, tuple[zenoh.Query, str]] = {}
        self._rid = itertools.count(1)
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="planner-job")
        self._state = "new"
        self._entities: list[Any] = []
        self._token: zenoh.LivelinessToken | None = None
        self._live: set[str] = set()
        self._routes: dict[str, tuple[str, str]] = {}  # query key -> (agent, reply key)

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> PlannerService:
        if self._state != "new":
            raise InternalError(f"cannot start a service that is {self._state}")
        k = self.keys
        s = self.session
        try:
            self._entities = [
                s.declare_queryable(k.all_agents("task"), self._on_task),
                s.declare_queryable(k.all_agents("next"), self._on_next),
                s.declare_subscriber(k.all_agents("reports"), self._on_report),
                s.declare_queryable(k.status, self._on_status),
                s.declare_queryable(k.all_knowledge, self._on_knowledge),
                s.declare_queryable(k.all_maps, self._on_map),
                s.liveliness().declare_subscriber(k.live_agents, self._on_live, history=True),
            ]
            self._token = s.liveliness().declare_token(k.live_service(self.service_id))
        except zenoh.ZError as exc:
            raise Unavailable(f"cannot declare the service's key expressions: {exc}") from None
        self._state = "serving"
        return self

    def __enter__(self) -> PlannerService:
        return self.start() if self._state == "new" else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop serving (module doc): idempotent, joins the workers, answers what is waiting."""
        if self._state in ("stopping", "stopped"):
            return
        self._state = "stopping"
        for e in self._entities:
            _undeclare(e)
        self._entities = []
        self._pool.shutdown(wait=True, cancel_futures=True)
        with self._lock:
            stopping = ErrorReply("unavailable", "the planner service is stopping")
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
        message; raises :class:`PlannerError` if the engine refused it."""
        outs = self.submit(MapLoaded(self.clock(), map_id, spec))
        for o in outs:
            if isinstance(o, Logged) and o.code not in ("map_loaded", "map_unchanged"):
                raise ServiceError(o.code, o.message)
        return "; ".join(o.message for o in outs if isinstance(o, Logged))

    # ------------------------------------------------------------------ engine access

    def submit(
        self, event: Event, outcome: JobResult | None = None, query: tuple[zenoh.Query, str] | None = None
    ) -> list[Output]:
        """Apply ``event`` under the engine lock, dispatch its outputs, start its jobs."""
        jobs: list[PlanJob] = []
        with self._lock:
            if query is not None and isinstance(event, Inbound) and event.rid is not None:
                self._queries[event.rid] = query
            outs = self.engine.apply(event, outcome)
            if self.recorder is not None:
                self.recorder(event, outs)
            for o in outs:  # answers first: a reply never waits for publications
                if isinstance(o, SendReply):
                    self._dispatch(o, jobs)
            for o in outs:
                if not isinstance(o, SendReply):
                    self._dispatch(o, jobs)
        for job in jobs:
            if self._state != "serving":
                continue  # stopping: its waiting requests are answered by close()
            with contextlib.suppress(RuntimeError):  # the pool shut down meanwhile
                self._pool.submit(self._run, job)
        return outs

    def _dispatch(self, o: Output, jobs: list[PlanJob]) -> None:
        if isinstance(o, SendReply):
            held = self._queries.pop(o.rid, None)
            if held is not None:
                self._send(held[0], held[1], o.answer)
        elif isinstance(o, SendUpdate):
            self._put(self.keys.updates(o.agent), o.update)
        elif isinstance(o, SendKnowledge):
            self._put(self.keys.knowledge(o.update.map), o.update)
        elif isinstance(o, StartPlan):
            jobs.append(self.engine.job(o.job))
        elif isinstance(o, Logged):
            log.info("%s: %s", o.code, o.message)
        elif isinstance(o, PlanDone) and not o.used:
            log.debug("plan %s for %s not used: %s", o.summary.plan, o.agent, o.note)

    def _run(self, job: PlanJob) -> None:
        try:
            result = job.run()
            self.submit(PlanFinished(self.clock(), job.job), result)
        except Exception:  # a bug: keep the worker and the service alive, and say so
            log.exception("planning job %s failed", job.job)

    def _send(self, q: zenoh.Query, key: str, answer: msgspec.Struct) -> None:
        try:
            if isinstance(answer, ErrorReply):
                q.reply_err(encode(answer), encoding=JSON)
            else:
                q.reply(key, encode(answer), encoding=JSON)
        except zenoh.ZError as exc:
            log.warning("could not answer %s: %s", key, exc)
        finally:
            cast(Any, q).drop()  # (untyped in the zenoh stubs)

    def _put(self, key: str, msg: msgspec.Struct) -> None:
        try:
            self.session.put(key, encode(msg), encoding=JSON)
        except zenoh.ZError as exc:
            log.warning("could not publish on %s: %s", key, exc)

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
            try:
                req = decoder.decode(data) if data else None
            except msgspec.DecodeError:
                req = None
            if req is None:  # the slow path says what is wrong
                req = decode(decoder, data, f"{op} request from {agent!r}")
        except PlannerError as exc:
            if exc.code == "malformed":
                self.malformed += 1
            self._send(q, key, ErrorReply(exc.code, exc.message, agent))
            return
        rid = next(self._rid)
        self.submit(Inbound(self.clock(), agent, req, rid), query=(q, reply_key))

    def _on_task(self, q: zenoh.Query) -> None:
        self._request(q, "task", TASK_DECODER)

    def _on_next(self, q: zenoh.Query) -> None:
        self._request(q, "next", NEXT_DECODER)

    def _on_report(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            agent = self.keys.chunk(key, 1)
        except PlannerError as exc:
            log.warning("report on %s ignored: %s", key, exc.message)
            return
        try:
            req = decode(REPORT_DECODER, sample.payload.to_bytes(), f"report from {agent!r}")
        except PlannerError as exc:
            self.malformed += 1
            self._put(self.keys.updates(agent), Notice(exc.code, exc.message, agent))
            return
        if self._state == "serving":
            self.submit(Inbound(self.clock(), agent, req))

    def _on_status(self, q: zenoh.Query) -> None:
        with self._lock:
            fleet = self.engine.status()
        status = ServiceStatus(
            service=self.service_id,
            software=__version__,
            protocol=PROTOCOL,
            state="serving" if self._state == "serving" else "stopping",
            fleet=fleet,
            live_agents=tuple(sorted(self._live)),
            malformed=self.malformed,
            workers=self.workers,
        )
        self._send(q, self.keys.status, status)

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
            self._send(q, key, ErrorReply(exc.code, exc.message))

    def _on_live(self, sample: zenoh.Sample) -> None:
        try:
            agent = self.keys.chunk(str(sample.key_expr), 2)
        except PlannerError:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.add(agent)
            else:
                self._live.discard(agent)


def _undeclare(entity: Any) -> None:
    try:
        entity.undeclare()
    except zenoh.ZError as exc:  # the session may be closing already
        log.debug("undeclare: %s", exc)

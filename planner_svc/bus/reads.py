"""The read-only queries that every replica answers (status, knowledge, maps, value of
information) and the agents' liveliness: the part of the service that changes nothing.

Zenoh runs each on its own thread.  They take the engine lock only to read (a status at most
``status_share`` of the time: :class:`~.service.ServiceLimits`); the value of information is
computed off the lock, by the service's worker (its queue is bounded: ``max_queued_voi``).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import msgspec
import zenoh

from planner_svc import __version__
from planner_svc.errors import InternalError, LimitExceeded, PlannerError, Unavailable
from planner_svc.fleet.engine import Engine
from planner_svc.fleet.voi import fleet_voi
from planner_svc.messages import PROTOCOL, ServiceStatus, encode, status_query

from .keys import Keys
from .replica import EventLog
from .replication import ReplicaKeys
from .roles import Lifecycle, Role
from .scheduler import Scheduler

log = logging.getLogger("planner_svc.bus.service")


class Bounds(Protocol):
    """The bounds these handlers keep (:class:`~.service.ServiceLimits`)."""

    @property
    def status_share(self) -> float: ...

    @property
    def max_queued_voi(self) -> int: ...

    @property
    def max_live_agents(self) -> int: ...


class ReadHost(Protocol):
    """What :class:`Reads` uses of its service (:class:`~.service.PlannerService`)."""

    engine: Engine
    keys: Keys
    rkeys: ReplicaKeys
    service_id: str
    workers: int
    replicate: bool

    @property
    def limits(self) -> Bounds: ...

    malformed: int
    refused: int
    _lock: threading.Lock
    _sched: Scheduler
    _voi: queue.Queue[Callable[[], None] | None]

    @property
    def state(self) -> Lifecycle: ...

    @property
    def role(self) -> Role: ...

    @property
    def leader(self) -> str | None: ...

    @property
    def term(self) -> int: ...

    @property
    def log(self) -> EventLog: ...

    def _send(self, q: zenoh.Query, key: str, answer: msgspec.Struct, data: bytes | None = None) -> None: ...

    def _refuse(self, q: zenoh.Query, key: str, exc: PlannerError, agent: str | None = None) -> None: ...


class Reads:
    """The read-only handlers of one service (module doc)."""

    def __init__(self, host: ReadHost) -> None:
        self.host = host
        self._status_cache: tuple[tuple[int, int | None], float, ServiceStatus, bytes] | None = None
        self._live: set[str] = set()
        self.live_ignored = 0  # liveliness tokens over max_live_agents

    def declare(self, session: zenoh.Session) -> list[Any]:
        """Declare the handlers (raises ``zenoh.ZError``); returns the entities."""
        k = self.host.keys
        return [
            session.declare_queryable(k.status, self._on_status),
            session.declare_queryable(k.all_knowledge, self._on_knowledge),
            session.declare_queryable(k.all_maps, self._on_map),
            session.declare_queryable(self.host.rkeys.all_voi, self._on_voi),
            session.liveliness().declare_subscriber(k.live_agents, self._on_live, history=True),
        ]

    def _on_status(self, q: zenoh.Query) -> None:
        """The status, one page of agents (``?offset=N;limit=M``, at most ``max_status_agents``);
        re-sent as computed last for the same page if that was less than its cost divided by
        ``status_share`` ago (a flood of status requests holds the engine lock at most that
        share of the time)."""
        h = self.host
        try:
            page = status_query(str(q.parameters))
        except PlannerError as exc:
            h._refuse(q, h.keys.status, exc)
            return
        now = time.monotonic()
        cached = self._status_cache
        if cached is not None and cached[0] == page and now < cached[1] and h.state is Lifecycle.SERVING:
            h._send(q, h.keys.status, cached[2], cached[3])
            return
        try:
            with h._lock:
                t0 = time.monotonic()
                fleet = h.engine.status(*page)
                role, leader, term = h.role, h.leader, h.term
                queued, running = h._sched.queued, len(h._sched.running)
                cost = time.monotonic() - t0
        except PlannerError as exc:
            h._refuse(q, h.keys.status, exc)
            return
        status = ServiceStatus(
            service=h.service_id,
            software=__version__,
            protocol=PROTOCOL,
            state="serving" if h.state is Lifecycle.SERVING else "stopping",
            fleet=fleet,
            live_agents=tuple(sorted(self._live)),
            malformed=h.malformed,
            workers=h.workers,
            role=role.wire if h.replicate else None,
            leader=leader,
            term=term,
            log_seq=h.log.last,
            queued_jobs=queued,
            running_jobs=running,
            refused=h.refused,
            live_ignored=self.live_ignored,
        )
        data = encode(status)
        self._status_cache = (page, now + cost / h.limits.status_share, status, data)
        h._send(q, h.keys.status, status, data)

    def _on_knowledge(self, q: zenoh.Query) -> None:
        h = self.host
        self._lookup(q, lambda m: h.engine.knowledge_snapshot(m), h.keys.knowledge)

    def _on_map(self, q: zenoh.Query) -> None:
        h = self.host
        self._lookup(q, lambda m: h.engine.map_document(m), h.keys.map)

    def _lookup(
        self, q: zenoh.Query, get: Callable[[str], msgspec.Struct], key_of: Callable[[str], str]
    ) -> None:
        h = self.host
        key = str(q.key_expr)
        try:
            map_id = h.keys.chunk(key, 1)
            with h._lock:
                answer = get(map_id)
            h._send(q, key_of(map_id), answer)
        except PlannerError as exc:
            h._refuse(q, key, exc)

    def _on_voi(self, q: zenoh.Query) -> None:
        h = self.host
        key = str(q.key_expr)
        try:
            map_id = h.keys.chunk(key, 1)
            with h._lock:
                graph = h.engine.graph(map_id)
                tasks = h.engine.fleet_tasks(map_id)
                kn = h.engine.maps[map_id].knowledge
                knowledge, version = kn.knowledge, kn.version
                budget = h.engine.config.default_budget
        except PlannerError as exc:
            h._refuse(q, key, exc)
            return

        def compute() -> None:
            try:
                report = fleet_voi(graph, knowledge, tasks, map_id=map_id, version=version, budget=budget)
                h._send(q, h.rkeys.voi(map_id), report)
            except PlannerError as exc:
                h._refuse(q, key, exc)
            except Exception as exc:  # a bug: answer it, keep serving
                log.exception("value of information for %s failed", map_id)
                h._refuse(q, key, InternalError(f"{type(exc).__name__}: {exc}"))

        if h.state is not Lifecycle.SERVING:
            h._refuse(q, key, Unavailable("the planner service is stopping"))
            return
        try:
            h._voi.put_nowait(compute)
        except queue.Full:
            h.refused += 1
            n = h.limits.max_queued_voi
            exceeded = LimitExceeded("max_queued_voi", n + 1, n, "value-of-information requests waiting")
            h._refuse(q, key, exceeded)

    def _on_live(self, sample: zenoh.Sample) -> None:
        h = self.host
        try:
            agent = h.keys.chunk(str(sample.key_expr), 2)
        except PlannerError:
            return
        with h._lock:
            if sample.kind != zenoh.SampleKind.PUT:
                self._live.discard(agent)
            elif agent in self._live or len(self._live) < h.limits.max_live_agents:
                self._live.add(agent)
            else:  # over the bound: not tracked (a token cannot be refused), counted
                self.live_ignored += 1

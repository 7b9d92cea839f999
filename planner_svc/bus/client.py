"""The agent client library: talk to a planner service over zenoh.

::

    import zenoh
    from planner_svc.bus.config import make_config
    from planner_svc.client import PlannerClient

    with zenoh.open(make_config(mode="client")) as session:
        with PlannerClient(session, "robot-7") as c:
            task = c.assign("office", "lobby", "lab")      # TaskAssigned: the plan's summary
            a = c.next_action("lobby", [("yard-gate", False)])
            while a.kind == "move":
                ...                                         # walk a.path, observe at its end
                a = c.next_action(a.path[-1], observations)

Every call either returns the answer type it names or raises a
:class:`~planner_svc.errors.PlannerError`: for an error reply, :func:`~planner_svc.errors.remote`
of its code, an instance of both :class:`~planner_svc.errors.ServiceError` and the class that
declares the code (``except UnknownAgent`` works; a code this library does not know gives a bare
``ServiceError``),
:class:`~planner_svc.errors.Unavailable` when no service answers, or
:class:`~planner_svc.errors.RequestTimeout`.  No zenoh or msgspec exception escapes.

Plan updates (someone else's discovery changed this agent's plan) and notices arrive on the
agent's updates key: :meth:`PlannerClient.updates` returns those received so far, and
``on_update`` (called on a zenoh thread) is told at once.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any, TypeVar, cast

import msgspec
import zenoh

from planner_svc.bus.keys import DEFAULT_PREFIX, Keys
from planner_svc.errors import (
    MalformedMessage,
    PlannerError,
    RequestTimeout,
    ServiceError,
    Unavailable,
    remote,
)
from planner_svc.messages import (
    ANSWER_DECODER,
    KNOWLEDGE_DECODER,
    MAP_DOCUMENT_DECODER,
    STATUS_DECODER,
    UPDATE_DECODER,
    Action,
    AssignTask,
    CancelTask,
    ErrorReply,
    KnowledgeSnapshot,
    MapDocument,
    NextAction,
    ServiceStatus,
    SwitchObs,
    SwitchReport,
    TaskAssigned,
    TaskCancelled,
    Update,
    decode,
    encode,
)

JSON = zenoh.Encoding.APPLICATION_JSON
_A = TypeVar("_A")
Observations = Iterable[SwitchObs | tuple[str, bool]]


def _obs(observations: Observations) -> tuple[SwitchObs, ...]:
    return tuple(o if isinstance(o, SwitchObs) else SwitchObs(o[0], bool(o[1])) for o in observations)


def _get(
    getter: Callable[[bytes | None], Any],
    payload: bytes | None,
    what: str,
    timeout: float,
    grace: float = 0.0,
) -> bytes:
    """One get: the first successful reply's bytes, as soon as it arrives (the service's final
    message, which ends the query, is not waited for); error replies raise (module doc).  With no replies at
    all it tries again for up to ``grace`` seconds: usually no service matched, so nothing was
    done (a session that has just connected may not know the service's declarations yet); if a
    leader died after applying the request, the next leader has it from the log and applies it
    again, which the engine's rules make harmless (a re-ask at the same vertex; the same task
    assigned again, under a new task id)."""
    end = time.monotonic() + grace
    while True:
        replies = []
        try:
            for r in getter(payload):
                if r.ok is not None:  # done: no need to wait for the end of the query
                    return cast(bytes, r.ok.payload.to_bytes())
                replies.append(r)
        except zenoh.ZError as exc:
            raise Unavailable(f"{what}: {exc}") from None
        if replies:
            break
        if time.monotonic() >= end:
            raise Unavailable(f"{what}: no planner service answers (is one running on this prefix?)")
        time.sleep(0.02)
    err = replies[0].err
    data = b"" if err is None else err.payload.to_bytes()
    try:
        e = msgspec.json.decode(data, type=ErrorReply)
    except msgspec.DecodeError:
        text = data.decode("utf-8", "replace")
        if "timeout" in text.lower():
            raise RequestTimeout(f"{what}: no answer within {timeout} s") from None
        raise ServiceError("error", f"{what}: {text}") from None
    raise remote(e.code, e.message)


def _expect(data: bytes, decoder: Any, tp: type[_A], what: str) -> _A:
    answer = decode(decoder, data, what)
    if isinstance(answer, ErrorReply):
        raise remote(answer.code, answer.message)
    if not isinstance(answer, tp):
        raise MalformedMessage(f"{what}: expected {tp.__name__}, got {type(answer).__name__}")
    return answer


class PlannerClient:
    """One agent's connection to the service (``agent`` is its id: one key chunk).

    Declares the agent's liveliness token (``liveliness=False`` to skip) and subscribes to its
    updates.  ``timeout`` (seconds) bounds every get; ``grace`` is how long a request that no
    service received is retried (a freshly connected session learns routes within ms).
    Requests of one client are sent one at a time; use one client per agent.
    """

    def __init__(
        self,
        session: zenoh.Session,
        agent: str,
        *,
        prefix: str = DEFAULT_PREFIX,
        timeout: float = 30.0,
        liveliness: bool = True,
        on_update: Callable[[Update], None] | None = None,
        grace: float = 1.0,
    ) -> None:
        self.session = session
        self.agent = agent
        self.keys = keys = Keys(prefix)
        self.timeout = timeout
        self.grace = grace
        self.task_id: int | None = None
        self._updates: queue.Queue[Update] = queue.Queue()
        self._on_update = on_update
        self._lock = threading.Lock()
        try:
            self._next = session.declare_querier(keys.next(agent), timeout=timeout)
            self._task = session.declare_querier(keys.task(agent), timeout=timeout)
            self._sub = session.declare_subscriber(keys.updates(agent), self._received)
            self._token = session.liveliness().declare_token(keys.live_agent(agent)) if liveliness else None
        except zenoh.ZError as exc:
            raise Unavailable(f"cannot declare the client's key expressions: {exc}") from None

    # ------------------------------------------------------------------ requests

    def assign(
        self,
        map_id: str,
        start: str,
        goal: str,
        *,
        planner: str | None = None,
        budget: int | None = None,
        observations: Observations = (),
        share: bool = True,
        seed: int = 0,
    ) -> TaskAssigned:
        """Assign this agent a task; returns the initial plan's summary (``summary``)."""
        req = AssignTask(
            map_id,
            start,
            goal,
            planner=planner,
            budget=budget,
            observations=_obs(observations),
            share=share,
            seed=seed,
        )
        a = self._call(self._task, req, TaskAssigned, "assign")
        self.task_id = a.task
        return a

    def next_action(self, at: str, observations: Observations = ()) -> Action:
        """What to do at ``at``, having observed ``observations`` there."""
        return self._call(self._next, NextAction(at, _obs(observations), self.task_id), Action, "next action")

    def cancel(self, reason: str | None = None) -> TaskCancelled:
        return self._call(self._task, CancelTask(reason), TaskCancelled, "cancel")

    def report(self, switch: str, is_open: bool, *, at: str | None = None, map_id: str | None = None) -> None:
        """Publish a switch status for the fleet (problems come back as a ``Notice`` update)."""
        msg = SwitchReport(switch, is_open, at=at, map=map_id, time_ns=time.time_ns())
        try:
            self.session.put(self.keys.reports(self.agent), encode(msg), encoding=JSON)
        except zenoh.ZError as exc:
            raise Unavailable(f"report: {exc}") from None

    def _call(self, querier: zenoh.Querier, msg: msgspec.Struct, tp: type[_A], what: str) -> _A:
        with self._lock:
            data = _get(
                lambda p: querier.get(payload=p, encoding=JSON),
                encode(msg),
                f"{what} for {self.agent!r}",
                self.timeout,
                self.grace,
            )
        return _expect(data, ANSWER_DECODER, tp, what)

    # ------------------------------------------------------------------ updates

    def _received(self, sample: zenoh.Sample) -> None:
        try:
            u = decode(UPDATE_DECODER, sample.payload.to_bytes(), "update")
        except PlannerError:
            return  # not for us to crash on; a newer service's new update type
        self._updates.put(u)
        if self._on_update is not None:
            self._on_update(u)

    def updates(self) -> list[Update]:
        """The updates received since the last call, oldest first."""
        out: list[Update] = []
        while True:
            try:
                out.append(self._updates.get_nowait())
            except queue.Empty:
                return out

    def wait_update(self, timeout: float) -> Update | None:
        """The next update, waiting up to ``timeout`` seconds (``None`` if none came)."""
        try:
            return self._updates.get(timeout=timeout)
        except queue.Empty:
            return None

    # ------------------------------------------------------------------ lifecycle

    def close(self) -> None:
        for e in (self._sub, self._next, self._task, self._token):
            if e is not None:
                with contextlib.suppress(zenoh.ZError):
                    cast(Any, e).undeclare()  # (untyped in the zenoh stubs)
        self._token = None

    def __enter__(self) -> PlannerClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def status(
    session: zenoh.Session,
    *,
    prefix: str = DEFAULT_PREFIX,
    timeout: float = 5.0,
    offset: int = 0,
    limit: int | None = None,
) -> ServiceStatus:
    """The service's status and health, with one page of agents (``limit`` of them from the
    ``offset``-th in id order; default: the service's first page; see
    :class:`~planner_svc.messages.FleetStatus`)."""
    key = Keys(prefix).status
    params = ([f"offset={offset}"] if offset else []) + ([] if limit is None else [f"limit={limit}"])
    if params:
        key += "?" + ";".join(params)
    data = _get(lambda p: session.get(key, timeout=timeout), None, "status", timeout)
    return _expect(data, STATUS_DECODER, ServiceStatus, "status")


def wait_for_service(
    session: zenoh.Session, *, prefix: str = DEFAULT_PREFIX, timeout: float = 10.0, poll: float = 0.1
) -> ServiceStatus:
    """Ask for the status until a service on ``prefix`` answers (a session that has just
    connected, or a service still starting); its status.  After ``timeout`` seconds the last
    error is raised (:class:`~planner_svc.errors.Unavailable` when nobody answered)."""
    end = time.monotonic() + timeout
    while True:
        try:
            return status(session, prefix=prefix, timeout=min(2.0, max(timeout, 0.1)))
        except PlannerError:
            if time.monotonic() > end:
                raise
            time.sleep(poll)


def knowledge(
    session: zenoh.Session, map_id: str, *, prefix: str = DEFAULT_PREFIX, timeout: float = 5.0
) -> KnowledgeSnapshot:
    """Everything the fleet knows about ``map_id``'s switches."""
    key = Keys(prefix).knowledge(map_id)
    data = _get(lambda p: session.get(key, timeout=timeout), None, "knowledge", timeout)
    return _expect(data, KNOWLEDGE_DECODER, KnowledgeSnapshot, "knowledge")


def map_document(
    session: zenoh.Session, map_id: str, *, prefix: str = DEFAULT_PREFIX, timeout: float = 5.0
) -> MapDocument:
    """The map ``map_id`` as the service has it (spec and digest)."""
    key = Keys(prefix).map(map_id)
    data = _get(lambda p: session.get(key, timeout=timeout), None, "map", timeout)
    return _expect(data, MAP_DOCUMENT_DECODER, MapDocument, "map")

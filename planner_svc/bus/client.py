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

**Verified answers** (``verify=ReplyVerifier.from_file("DIR/signing/public.pem")``, with a
service run as ``serve --sign-key DIR/signing/key.pem``; see :mod:`planner_svc.bus.signing`):
every get sends a fresh nonce and accepts only a reply signed over its key, that nonce and its
payload, and an error reply only if its signature member verifies over its key, that nonce
and its JSON (zenoh's ``reply_err`` has no attachment); unsigned or forged replies of either
kind are skipped, and if only such replies came the call raises
:class:`~planner_svc.errors.Unauthenticated` (or :class:`~planner_svc.errors.RequestTimeout` if
zenoh's own query timeout was among them).  Updates that do not verify are dropped and
counted (:attr:`PlannerClient.forged`); so are genuine updates seen before
(:attr:`PlannerClient.replayed`): every signed publication carries the service process's
epoch and a sequence number, and a :class:`~planner_svc.bus.signing.ReplayGuard` takes each
once (late ones up to 1024 numbers behind the newest; 16 epochs remembered).  What it cannot
tell: a genuine update published before this client first heard from that service process
(its epoch), or from an epoch it has forgotten, is taken once.

**Signed requests** (``sign=RequestSigner.from_file("DIR/agent-r1/key.pem")``, from
:mod:`planner_svc.bus.agentauth`): every request and report carries the agent's signature, so
a service run as ``serve --require-signed DIR`` can tell them from a forger's under this
agent's key.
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

from planner_svc.bus.agentauth import RequestSigner
from planner_svc.bus.keys import DEFAULT_PREFIX, Keys
from planner_svc.bus.signing import ReplayGuard, ReplyVerifier, new_nonce
from planner_svc.errors import (
    MalformedMessage,
    PlannerError,
    RequestTimeout,
    ServiceError,
    Unauthenticated,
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
_EVERY_REPLY: dict[str, Any] = {
    "target": zenoh.QueryTarget.ALL,
    "consolidation": zenoh.ConsolidationMode.NONE,
}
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
    accept: Callable[[Any], bool] | None = None,
    accept_err: Callable[[bytes], bytes | None] | None = None,
) -> bytes:
    """One get: the first successful reply's bytes, as soon as it arrives (the service's final
    message, which ends the query, is not waited for); error replies raise (module doc).
    ``accept(sample)``: whether a successful reply is genuine (verified answers, module doc);
    ``accept_err(payload)``: a genuine error reply's payload without its signature, else
    ``None``.  A reply that is not genuine is skipped, and only such replies raise
    ``Unauthenticated`` -- or ``RequestTimeout`` if zenoh's own unsigned ``Timeout`` error
    (from this session or its router) was among them: nothing genuine came in time, which is
    all a forger sending that text can make the client say.  With no replies at
    all it tries again for up to ``grace`` seconds: usually no service matched, so nothing was
    done (a session that has just connected may not know the service's declarations yet); if a
    leader died after applying the request, the next leader has it from the log and applies it
    again, which the engine's rules make harmless (a re-ask at the same vertex; the same task
    assigned again, under a new task id)."""
    end = time.monotonic() + grace
    while True:
        replies: list[bytes] = []
        forged = 0
        timed_out = False
        try:
            for r in getter(payload):
                if r.ok is not None:  # done: no need to wait for the end of the query
                    if accept is None or accept(r.ok):
                        return cast(bytes, r.ok.payload.to_bytes())
                    forged += 1
                    continue
                err = r.err
                data = b"" if err is None else bytes(err.payload.to_bytes())
                genuine = data if accept_err is None else accept_err(data)
                if genuine is not None:
                    replies.append(genuine)
                elif data.strip().lower() == b"timeout":
                    timed_out = True
                else:
                    forged += 1
        except zenoh.ZError as exc:
            raise Unavailable(f"{what}: {exc}") from None
        if replies:
            break
        if timed_out:
            raise RequestTimeout(f"{what}: no answer within {timeout} s")
        if forged:
            raise Unauthenticated(
                f"{what}: {forged} answer(s) came, none signed by the service this client trusts"
            )
        if time.monotonic() >= end:
            raise Unavailable(f"{what}: no planner service answers (is one running on this prefix?)")
        time.sleep(0.02)
    data = replies[0]
    try:
        e = msgspec.json.decode(data, type=ErrorReply)
    except (msgspec.DecodeError, RecursionError):  # (a forged reply nested deep: not a traceback)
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
    updates.  ``verify``: accept only answers and updates signed by the service; ``sign``: sign
    requests and reports with this agent's key (module doc).
    ``timeout`` (seconds) bounds every get; ``grace`` is how long a request that no service
    received is retried (a freshly connected session learns routes within ms).  Requests of
    one client are sent one at a time; use one client per agent.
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
        verify: ReplyVerifier | None = None,
        sign: RequestSigner | None = None,
    ) -> None:
        self.session = session
        self.verify = verify
        self.sign = sign
        self.forged = 0
        """Updates dropped because they were not signed by the trusted service (``verify``)."""
        self.replayed = 0
        """Genuine updates dropped because this client had taken them already (``verify``)."""
        self._guard = ReplayGuard()
        self.agent = agent
        self.keys = keys = Keys(prefix)
        self.timeout = timeout
        self.grace = grace
        self.task_id: int | None = None
        self._updates: queue.Queue[Update] = queue.Queue()
        self._on_update = on_update
        self._lock = threading.Lock()
        try:
            # verified: ask every queryable and keep every reply (a forger must not win a race
            # for the one best-matching queryable, nor have the real answer consolidated away)
            kw: dict[str, Any] = {} if verify is None else _EVERY_REPLY
            self._next = session.declare_querier(keys.next(agent), timeout=timeout, **kw)
            self._task = session.declare_querier(keys.task(agent), timeout=timeout, **kw)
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
        key, data = self.keys.reports(self.agent), encode(msg)
        att = None if self.sign is None else self.sign.attachment(key, b"", data)
        try:
            self.session.put(key, data, encoding=JSON, attachment=att)
        except zenoh.ZError as exc:
            raise Unavailable(f"report: {exc}") from None

    def _call(self, querier: zenoh.Querier, msg: msgspec.Struct, tp: type[_A], what: str) -> _A:
        with self._lock:
            getter, checks = _signed(
                lambda p, a: querier.get(payload=p, encoding=JSON, attachment=a),
                self.verify,
                str(querier.key_expr),
                self.sign,
            )
            data = _get(getter, encode(msg), f"{what} for {self.agent!r}", self.timeout, self.grace, **checks)
        return _expect(data, ANSWER_DECODER, tp, what)

    # ------------------------------------------------------------------ updates

    def _received(self, sample: zenoh.Sample) -> None:
        if self.verify is not None:
            pub = self.verify.sample_id(sample)
            if pub is None:
                self.forged += 1  # (not signed by the service: dropped)
                return
            if not self._guard.fresh(*pub):
                self.replayed += 1  # (a genuine update seen before: dropped)
                return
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


def _signed(
    get: Callable[[bytes | None, bytes | None], Any],
    verify: ReplyVerifier | None,
    key: str,
    sign: RequestSigner | None = None,
) -> tuple[Callable[[bytes | None], Any], dict[str, Any]]:
    """A getter and the reply checks (:func:`_get`'s keywords) for one get on ``key``: with
    ``verify``, a fresh nonce goes with the query and a reply, successful or error, is accepted
    only if signed over it; with ``sign``, the nonce and the agent's signature (module doc)."""
    nonce = new_nonce()

    def getter(p: bytes | None) -> Any:
        return get(p, nonce if sign is None else sign.attachment(key, nonce, p or b""))

    if verify is None:
        return (getter if sign is not None else (lambda p: get(p, None))), {}
    return getter, {
        "accept": lambda sample: verify.sample(sample, nonce),
        "accept_err": lambda data: verify.error(key, nonce, data),
    }


def _session_get(
    session: zenoh.Session, key: str, what: str, timeout: float, verify: ReplyVerifier | None
) -> bytes:
    kw: dict[str, Any] = {} if verify is None else _EVERY_REPLY
    getter, checks = _signed(
        lambda p, a: session.get(key, timeout=timeout, attachment=a, **kw),
        verify,
        key.split("?", 1)[0],
    )
    return _get(getter, None, what, timeout, **checks)


def status(
    session: zenoh.Session,
    *,
    prefix: str = DEFAULT_PREFIX,
    timeout: float = 5.0,
    offset: int = 0,
    limit: int | None = None,
    verify: ReplyVerifier | None = None,
) -> ServiceStatus:
    """The service's status and health, with one page of agents (``limit`` of them from the
    ``offset``-th in id order; default: the service's first page; see
    :class:`~planner_svc.messages.FleetStatus`); ``verify``: accept only a signed answer
    (module doc)."""
    key = Keys(prefix).status
    params = ([f"offset={offset}"] if offset else []) + ([] if limit is None else [f"limit={limit}"])
    if params:
        key += "?" + ";".join(params)
    data = _session_get(session, key, "status", timeout, verify)
    return _expect(data, STATUS_DECODER, ServiceStatus, "status")


def wait_for_service(
    session: zenoh.Session,
    *,
    prefix: str = DEFAULT_PREFIX,
    timeout: float = 10.0,
    poll: float = 0.1,
    verify: ReplyVerifier | None = None,
) -> ServiceStatus:
    """Ask for the status until a service on ``prefix`` answers (a session that has just
    connected, or a service still starting); its status.  After ``timeout`` seconds the last
    error is raised (:class:`~planner_svc.errors.Unavailable` when nobody answered)."""
    end = time.monotonic() + timeout
    while True:
        try:
            return status(session, prefix=prefix, timeout=min(2.0, max(timeout, 0.1)), verify=verify)
        except PlannerError:
            if time.monotonic() > end:
                raise
            time.sleep(poll)


def knowledge(
    session: zenoh.Session,
    map_id: str,
    *,
    prefix: str = DEFAULT_PREFIX,
    timeout: float = 5.0,
    verify: ReplyVerifier | None = None,
) -> KnowledgeSnapshot:
    """Everything the fleet knows about ``map_id``'s switches."""
    data = _session_get(session, Keys(prefix).knowledge(map_id), "knowledge", timeout, verify)
    return _expect(data, KNOWLEDGE_DECODER, KnowledgeSnapshot, "knowledge")


def map_document(
    session: zenoh.Session,
    map_id: str,
    *,
    prefix: str = DEFAULT_PREFIX,
    timeout: float = 5.0,
    verify: ReplyVerifier | None = None,
) -> MapDocument:
    """The map ``map_id`` as the service has it (spec and digest)."""
    data = _session_get(session, Keys(prefix).map(map_id), "map", timeout, verify)
    return _expect(data, MAP_DOCUMENT_DECODER, MapDocument, "map")

"""The serve wiring, written once: a :class:`PlannerService` on an open session, its recorder and
maps, serving until a stop is asked, then closed in order.

``planner-svc serve`` (:mod:`planner_svc.cli.serve`) and one replica process of a trial
(:mod:`planner_svc.cli.replica`) both run :func:`serve_until`; what differs between them (how
the recorder is made, what is printed, a resume) comes in as arguments.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import FrameType

import zenoh

from planner_svc.fleet.engine import Engine
from planner_svc.model.spec import MapSpec
from planner_svc.record.writer import Recorder

from .agentauth import AgentAuthority
from .keys import DEFAULT_PREFIX
from .service import PlannerService, ServiceLimits
from .signing import ReplySigner

Hook = Callable[[PlannerService], None]


@dataclass(frozen=True, slots=True)
class Serving:
    """What to serve: the service's options (see :class:`PlannerService`) and the maps to load.

    Maps are loaded before :meth:`~PlannerService.start` by an unreplicated service (its first
    answer already knows every map) and after it by a replica (a follower keeps them for when it
    leads)."""

    engine: Engine
    prefix: str = DEFAULT_PREFIX
    workers: int = 2
    service_id: str | None = None
    replicate: bool = False
    limits: ServiceLimits | None = None
    signer: ReplySigner | None = None
    maps: Sequence[tuple[str, MapSpec]] = ()
    authority: AgentAuthority | None = None  # serve --require-signed (bus/agentauth.py)
    workers_kind: str = "thread"  # serve --workers-kind (bus/procpool.py)


def stop_on_signals(stop: threading.Event) -> None:
    """Let SIGINT and SIGTERM set ``stop`` (only the main thread may install handlers)."""

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)


def serve_until(
    session: zenoh.Session,
    serving: Serving,
    stop: threading.Event,
    *,
    recorder: Callable[[PlannerService], Recorder | None] | None = None,
    close_recorder: Callable[[Recorder], None] = Recorder.close,
    before_start: Hook | None = None,
    after_start: Hook | None = None,
    on_serving: Hook | None = None,
    on_stopping: Hook | None = None,
    say: Callable[[str], None] | None = None,
    poll: float = 0.2,
) -> None:
    """Serve ``serving`` on ``session`` until ``stop`` is set; the session stays the caller's.

    In order: the service is made (with the signer); ``recorder(svc)`` makes its recorder (it
    may raise: nothing has started yet); ``before_start(svc)``; an unreplicated service loads
    its maps (``say`` gets each message); :meth:`~PlannerService.start`; ``after_start(svc)``;
    a replica loads its maps; ``on_serving(svc)``; then the wait, and ``on_stopping(svc)`` when
    it ends.  However it ends, the service is closed, then ``close_recorder(rec)``.  Raises what
    the service raises (:class:`~planner_svc.errors.PlannerError`)."""
    svc = PlannerService(
        session,
        serving.engine,
        prefix=serving.prefix,
        workers=serving.workers,
        service_id=serving.service_id,
        replicate=serving.replicate,
        limits=serving.limits,
        workers_kind=serving.workers_kind,
    )
    svc.signer, svc.authority = serving.signer, serving.authority
    rec = None if recorder is None else recorder(svc)
    svc.recorder = rec  # (before start: no event has been applied yet)
    try:
        if before_start is not None:
            before_start(svc)
        if not serving.replicate:
            _load(svc, serving.maps, say)
        svc.start()
        if after_start is not None:
            after_start(svc)
        if serving.replicate:
            _load(svc, serving.maps, say)
        if on_serving is not None:
            on_serving(svc)
        while not stop.wait(poll):
            pass
        if on_stopping is not None:
            on_stopping(svc)
    finally:
        svc.close()
        if rec is not None:
            close_recorder(rec)


def _load(
    svc: PlannerService, maps: Sequence[tuple[str, MapSpec]], say: Callable[[str], None] | None
) -> None:
    for map_id, spec in maps:
        message = svc.load_map(map_id, spec)
        if say is not None:
            say(message)

"""Drive an :class:`~planner_svc.fleet.engine.Engine` in memory: the swappable transport.

:class:`SyncDriver` stands where the zenoh service stands: it stamps events with a
deterministic clock and request ids, runs planning jobs (at once, in order, or later when the
test says so with ``auto_plan=False``), and keeps the log of every event applied and every
output produced.  :func:`replay` feeds such a log to a fresh engine; equal output bytes are
the determinism contract that recordings (issue 6) rely on.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from planner_svc.fleet.engine import Engine
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.messages import (
    Answer,
    Event,
    Inbound,
    MapLoaded,
    Output,
    PlanFinished,
    Request,
    SendReply,
    SendUpdate,
    StartPlan,
    Update,
    encode,
)
from planner_svc.model.mapfile import load_map
from planner_svc.model.spec import MapSpec


class SyncDriver:
    """Run an engine without threads.  ``auto_plan`` false: jobs wait in :attr:`jobs` until
    :meth:`finish` runs them (to test interleavings)."""

    def __init__(
        self, engine: Engine | None = None, *, auto_plan: bool = True, config: EngineConfig | None = None
    ) -> None:
        self.engine = engine or Engine(config, raise_internal=True)
        self.auto_plan = auto_plan
        self.events: list[Event] = []
        self.outputs: list[list[Output]] = []
        self.jobs: list[int] = []
        self._time = 0
        self._rid = 0
        self._updates: dict[str, list[Update]] = {}

    def now(self) -> int:
        self._time += 1_000
        return self._time

    def apply(self, event: Event) -> list[Output]:
        """Apply ``event`` and, with ``auto_plan``, every job it starts; all outputs in order."""
        produced = list(self._apply(event))
        if not self.auto_plan:
            return produced
        i = 0
        while i < len(produced):
            o = produced[i]
            i += 1
            if isinstance(o, StartPlan):
                self.jobs.remove(o.job)
                produced.extend(self._apply(PlanFinished(self.now(), o.job)))
        return produced

    def finish(self, job: int | None = None) -> list[Output]:
        """Finish job ``job`` (default: the oldest waiting one)."""
        if job is None:
            job = self.jobs[0]
        self.jobs.remove(job)
        return self._apply(PlanFinished(self.now(), job))

    def cancel(self, job: int) -> list[Output]:
        """Report waiting job ``job`` stopped by its runner (``PlanFinished(cancelled=True)``),
        as the service does for a job the engine no longer wants (:meth:`Engine.wanted`)."""
        self.jobs.remove(job)
        return self._apply(PlanFinished(self.now(), job, cancelled=True))

    def _apply(self, event: Event) -> list[Output]:
        outs = self.engine.apply(event)
        self.events.append(event)
        self.outputs.append(outs)
        for o in outs:
            if isinstance(o, StartPlan):
                self.jobs.append(o.job)
            elif isinstance(o, SendUpdate):
                self._updates.setdefault(o.agent, []).append(o.update)
        return outs

    def load(self, map_id: str, source: str | Path | MapSpec) -> list[Output]:
        spec = source if isinstance(source, MapSpec) else load_map(source).spec
        return self.apply(MapLoaded(self.now(), map_id, spec))

    def request(self, agent: str, req: Request) -> Answer | None:
        """Send ``req`` as a query; its answer, or ``None`` while it waits for a plan."""
        self._rid += 1
        rid = self._rid
        for o in self.apply(Inbound(self.now(), agent, req, rid)):
            if isinstance(o, SendReply) and o.rid == rid:
                return o.answer
        return None

    def answer(self, rid: int) -> Answer | None:
        """The answer to request ``rid`` if one has been produced."""
        for outs in self.outputs:
            for o in outs:
                if isinstance(o, SendReply) and o.rid == rid:
                    return o.answer
        return None

    @property
    def last_rid(self) -> int:
        return self._rid

    def publish(self, agent: str, req: Request) -> list[Output]:
        return self.apply(Inbound(self.now(), agent, req))

    def updates(self, agent: str) -> list[Update]:
        """The updates published to ``agent`` since the last call."""
        return self._updates.pop(agent, [])


def replay(events: Iterable[Event], config: EngineConfig | None = None) -> list[list[Output]]:
    """Feed ``events`` to a fresh engine (planning in place); the outputs of each event."""
    engine = Engine(config)
    return [engine.apply(e) for e in events]


def output_bytes(outputs: Iterable[Iterable[Output]]) -> list[bytes]:
    """The encoded outputs, flattened: what a byte-for-byte replay comparison compares."""
    return [encode(o) for outs in outputs for o in outs]

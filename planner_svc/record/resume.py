"""Resume a service from its recording: rebuild the engine by replaying it, then carry on.

:func:`resume` is what ``planner-svc serve --record DIR --resume`` does before it serves:

1. open the recording in ``DIR`` (exactly one run; every segment, read by the strict reader of
   :mod:`.reader`: any damage is :class:`~.errors.RecordingError`, and nothing starts).  A
   segment that a live process still writes (it holds the file's lock) is
   :class:`~.errors.RecordingBusy`: two services never write one recording;
2. feed every complete event, in order, to a fresh :class:`~planner_svc.fleet.engine.Engine`
   built from the *recorded* configuration, planning jobs in place (as ``planner-replay
   check`` does), and compare each event's outputs byte for byte with the recorded ones: a
   recording this software does not reproduce is refused (the state it would rebuild is not
   the state the agents saw);
3. if the writer was killed (the last segment ends without its summary, or was not compacted
   yet), make that segment a finished, indexed file with :func:`~.recover.recover` (the
   event whose outputs were cut off is dropped: none of its answers had left the service),
   and remove the temporaries of rewrites the kill interrupted (as ``planner-replay recover
   DIR`` does);
4. return a :class:`ResumePoint`: the engine (knowledge with provenance and lifetimes, tasks,
   plans, counters: everything the engine holds is a function of its events), where the
   recorder continues (same ``run_id``, the next segment, the next event and output
   sequence numbers, the last log time), the largest request id seen, and the planning jobs
   that were announced (``StartPlan``) but never finished (no ``PlanFinished`` in the
   recording): the service starts them again.  Planning is a pure function of the job, so a
   restarted job finishes with the result the lost one would have had.

What a resume cannot give back: requests in flight when the process died (their zenoh queries
died with it; the agents' clients time out and ask again), and events that were not yet
flushed (with the default flush policy only events that answered nothing: a planning job
that finished unused, which is then simply restarted).

The module is pure apart from reading and rewriting the recording's files: no zenoh, no
threads, no clock.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from planner_svc.errors import PlannerError
from planner_svc.fleet.engine import Engine
from planner_svc.messages import Event, Inbound, Refused
from planner_svc.record.errors import RecordingBusy, RecordingError
from planner_svc.record.format import CANONICAL, FILE_SUFFIX
from planner_svc.record.lock import is_locked
from planner_svc.record.reader import Recording, RunInfo, open_recordings
from planner_svc.record.recover import RecoverReport, recover, remove_stale_temporaries
from planner_svc.record.scene import SceneBuilder


@dataclass(frozen=True, slots=True)
class ResumePoint:
    """Where a resumed service continues (module doc).  ``segment`` is the last segment's
    number (the recorder opens ``segment + 1``); ``events`` and ``outputs`` the numbers of the
    last event and output recorded; ``pending_jobs`` in job order."""

    engine: Engine
    run: RunInfo
    directory: Path
    segment: int
    events: int
    outputs: int
    last_time: int
    max_rid: int
    pending_jobs: tuple[int, ...]
    maps: dict[str, str]
    recovered: RecoverReport | None = None
    notes: tuple[str, ...] = field(default=())
    scene: SceneBuilder | None = None
    """The scene state after the last event (:mod:`.scene`): the recorder goes on from it."""
    log: tuple[Event, ...] = ()
    """Every event replayed, in order (only with ``resume(..., keep_events=True)``): a replica's
    recording is its replicated log, which a resumed replica serves to the others again."""

    def describe(self) -> str:
        jobs = len(self.pending_jobs)
        fixed = "" if self.recovered is None else f"; {self.recovered.describe()}"
        return (
            f"resumed run {self.run.run_id} from {self.directory}: {self.events} events replayed,"
            f" {len(self.engine.tasks)} tasks, {len(self.engine.maps)} maps, {jobs} planning job"
            f"{'s' if jobs != 1 else ''} restarted{fixed}"
        )


def has_recording(directory: str | Path) -> bool:
    """Whether ``directory`` holds any recording file (a first start has none)."""
    d = Path(directory)
    return d.is_dir() and any(p.suffix == FILE_SUFFIX and p.is_file() for p in d.iterdir())


def resume(
    directory: str | Path, *, progress: Callable[[int], None] | None = None, keep_events: bool = False
) -> ResumePoint:
    """Rebuild the state recorded in ``directory`` (module doc); ``keep_events``: also return
    every event (:attr:`ResumePoint.log`).  Raises
    :class:`~.errors.RecordingError` (or a subclass: too new, incomplete, busy) for a recording
    that cannot be resumed, ``OSError`` for I/O."""
    d = Path(directory)
    removed = remove_stale_temporaries(d)  # (of a compaction the kill interrupted; nobody holds them)
    recs = open_recordings([d])
    if len(recs) != 1:
        runs = ", ".join(r.run.run_id for r in recs)
        raise RecordingError(
            f"{d}: {len(recs)} recorded runs ({runs}); a resume continues one: move the others away"
        )
    (rec,) = recs
    last = rec.segments[-1]
    if is_locked(last.path):
        raise RecordingBusy(
            f"{last.path}: a live process is writing this recording (it holds the file's lock);"
            " stop it before resuming from it"
        )
    scene = SceneBuilder()
    kept: list[Event] | None = [] if keep_events else None
    engine, events, outputs, last_time, max_rid, last_start = _replay(rec, progress, scene, kept)
    recovered = None
    if last.problem is not None or not last.finished or not last.chunked:
        recovered = recover(last.path, scene=last_start)
    maps = {m: engine.maps[m].graph.digest for m in sorted(engine.maps)}
    return ResumePoint(
        engine=engine,
        run=rec.run,
        directory=d,
        segment=last.run.segment,
        events=events,
        outputs=outputs,
        last_time=last_time,
        max_rid=max_rid,
        pending_jobs=tuple(sorted(engine.jobs)),
        maps=maps,
        recovered=recovered,
        scene=scene,
        notes=(*rec.notes, *(f"{p}: removed (a killed rewrite's temporary)" for p in removed)),
        log=() if kept is None else tuple(kept),
    )


def _replay(
    rec: Recording, progress: Callable[[int], None] | None, scene: SceneBuilder, kept: list[Event] | None
) -> tuple[Engine, int, int, int, int, SceneBuilder | None]:
    """Replay into a fresh engine (and ``scene``; each event into ``kept`` too); the scene
    state at the last segment's start."""
    try:
        engine = Engine(rec.run.config)
    except PlannerError as exc:
        raise RecordingError(
            f"{rec.label}: the recorded engine configuration cannot be used ({exc.code}: {exc.message})"
        ) from None
    encode = CANONICAL.encode
    apply = engine.apply
    events = outputs = last_time = max_rid = 0
    last_first = rec.segments[-1].run.first_event
    last_start: SceneBuilder | None = None
    for e in rec.entries(progress):
        if e.seq == last_first:
            last_start = scene.copy()
        outs = apply(e.event)
        got = [encode(o) for o in outs]
        if got != e.outputs:
            raise RecordingError(
                f"{rec.label}: event {e.seq} does not replay to its recorded outputs (planner-replay"
                " check shows how): this software cannot rebuild the state the agents saw"
            )
        scene.apply(e.event, outs)
        if kept is not None:
            kept.append(e.event)
        events = e.seq
        outputs += len(got)
        last_time = e.log_time
        ev = e.event
        if (type(ev) is Inbound or type(ev) is Refused) and ev.rid is not None and ev.rid > max_rid:
            max_rid = ev.rid
    return engine, events, outputs, last_time, max_rid, last_start

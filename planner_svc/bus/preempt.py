"""Preemption's bookkeeping: how long each running job has run, paused time left out (issue 15,
item 3: a fresh assign must not wait behind a running hard job).

The decision is the scheduler's (:meth:`~.scheduler.Scheduler.preemption`, pure); this module
holds what it needs from the clock, and :class:`PlannerService` acts on it:

- the due job runs at once on an **express lane**: one of ``max_preempted`` extra threads of
  the service (niced as the workers are), which runs exactly that job, in place (in the
  service's process, whatever ``--workers-kind``), then goes back to waiting;
- the **victim** is paused where that is possible: with ``--workers-kind process`` its
  planning process gets ``SIGSTOP`` (it takes no CPU and keeps its memory; the computation is
  not touched, so its result is the same bytes) and ``SIGCONT`` when the express job ends, is
  cancelled, or the service stops.  With ``--workers-kind thread`` a compiled kernel cannot be
  stopped from outside, so the victim runs on beside the express job (one more planning thread
  on the machine's cores while it runs);
- the victim's run time excludes the time it was paused (:class:`RunTimes`), so the fair
  queue charges it only for work done.

The clock here is ``time.monotonic``, read by the service under its lock; nothing it decides
reaches an answer: which job runs when changes, not what any job computes.
"""

from __future__ import annotations

PREEMPT_AFTER = 0.05
"""Seconds a running job keeps its worker before a due urgent job of another map may take it
(``serve --preempt-after``)."""


class RunTimes:
    """Seconds each running job has run, paused time not counted (all calls under one lock;
    ``now`` from a monotonic clock)."""

    __slots__ = ("_paused", "_since", "_start")

    def __init__(self) -> None:
        self._start: dict[int, float] = {}
        self._paused: dict[int, float] = {}  # job -> seconds paused so far
        self._since: dict[int, float] = {}  # job -> when its current pause began

    def start(self, job: int, now: float) -> None:
        self._start[job] = now

    def pause(self, job: int, now: float) -> None:
        if job in self._start and job not in self._since:
            self._since[job] = now

    def resume(self, job: int, now: float) -> None:
        since = self._since.pop(job, None)
        if since is not None:
            self._paused[job] = self._paused.get(job, 0.0) + max(now - since, 0.0)

    def paused(self, job: int) -> bool:
        return job in self._since

    def end(self, job: int, now: float) -> float:
        """Forget ``job``; returns the seconds it ran (its cost for the fair queue)."""
        self.resume(job, now)
        ran = now - self._start.pop(job, now) - self._paused.pop(job, 0.0)
        return max(ran, 0.0)

    def ran(self, now: float) -> dict[int, float]:
        """Seconds run so far by every running job."""
        out = {}
        for job, start in self._start.items():
            since = self._since.get(job)
            paused = self._paused.get(job, 0.0) + (0.0 if since is None else now - since)
            out[job] = max(now - start - paused, 0.0)
        return out

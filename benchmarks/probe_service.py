"""``planner-svc serve`` with timing inside: where a request's time goes (issue 15, item 3).

Run as the service of ``bench_soak.py --probe FILE`` (or by hand: ``PLANNER_PROBE_OUT=FILE
python benchmarks/probe_service.py serve ...``).  For every callback kind (``_on_next``,
``_on_task``, ``_on_report``, ``_on_status``) and for the planning workers it records:

- ``wall``: time in the callback; ``cpu``: the thread's CPU time in it; ``runq``: time the
  thread waited for a core in it (``/proc/self/task/TID/schedstat``, Linux);
- ``lock_wait`` and ``lock_hold``: waiting for the engine lock, and holding it;

and a probe thread that sleeps 1 ms in a loop records how late it wakes (``late``: waiting for a
core and for the GIL) and the run-queue part of that (``runq``): what ``late`` has beyond
``runq`` is the GIL.  What a client sees beyond ``wall`` is outside the callback: zenoh's queue
in front of the callback thread (one thread per queryable runs its callbacks one at a time),
the transport and the client itself.

SIGUSR1 writes the figures so far to ``FILE.unloaded`` and starts afresh; the rest is written to
``FILE`` when the service exits.  It patches the service's private attributes: a measuring
tool for this tree, not an interface.
"""

from __future__ import annotations

import atexit
import os
import signal
import sys
import threading
import time
from collections import defaultdict
from typing import Any

from planner_svc.bus import reads as R
from planner_svc.bus import service as S
from planner_svc.cli import main  # (planner-svc; its argv starts with "serve")

_tl = threading.local()
_stats: defaultdict[str, defaultdict[str, list[float]]] = defaultdict(lambda: defaultdict(list))


def _runq() -> float:
    try:
        with open(f"/proc/self/task/{threading.get_native_id()}/schedstat") as f:
            return int(f.read().split()[1]) / 1e9
    except (OSError, IndexError, ValueError):
        return 0.0


def _kind() -> str:
    kind = getattr(_tl, "kind", None)
    return kind or threading.current_thread().name.rsplit("-", 1)[0]


class TimedLock:
    """A lock that records how long its takers waited for it and held it."""

    def __init__(self) -> None:
        self._lock = threading.Lock()

    def acquire(self, blocking: bool = True, timeout: float = -1) -> bool:
        t = time.perf_counter()
        ok = self._lock.acquire(blocking, timeout)
        if ok:
            now = time.perf_counter()
            _stats[_kind()]["lock_wait"].append(now - t)
            _tl.held = now
        return ok

    def release(self) -> None:
        held = getattr(_tl, "held", None)
        if held is not None:
            _stats[_kind()]["lock_hold"].append(time.perf_counter() - held)
            _tl.held = None
        self._lock.release()

    def __enter__(self) -> bool:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()

    def locked(self) -> bool:
        return self._lock.locked()


def _patch() -> None:
    init = S.PlannerService.__init__

    def patched_init(self: Any, *a: Any, **k: Any) -> None:
        init(self, *a, **k)
        old, self._lock = self._lock, TimedLock()
        for name, attr in list(vars(self).items()):  # every condition on the engine lock: on this one
            if isinstance(attr, threading.Condition) and attr._lock is old:  # type: ignore[attr-defined]
                setattr(self, name, threading.Condition(self._lock))

    S.PlannerService.__init__ = patched_init  # type: ignore[method-assign]
    for name in ("_on_next", "_on_task", "_on_report"):
        _time_callback(S.PlannerService, name)
    _time_callback(R.Reads, "_on_status")  # (the read-only gets: bus/reads.py)


def _time_callback(cls: Any, name: str) -> None:
    f = getattr(cls, name)

    def timed(self: Any, *a: Any, **k: Any) -> Any:
        _tl.kind = name
        w0, c0, r0 = time.perf_counter(), time.thread_time(), _runq()
        try:
            return f(self, *a, **k)
        finally:
            st = _stats[name]
            st["wall"].append(time.perf_counter() - w0)
            st["cpu"].append(time.thread_time() - c0)
            st["runq"].append(_runq() - r0)
            _tl.kind = None

    setattr(cls, name, timed)


def _prober() -> None:
    while True:
        r0, t = _runq(), time.perf_counter()
        time.sleep(0.001)
        _stats["probe-1ms-sleep"]["late"].append(time.perf_counter() - t - 0.001)
        _stats["probe-1ms-sleep"]["runq"].append(_runq() - r0)


def _q(xs: list[float], p: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(p * len(s)))]


def write(path: str) -> None:
    snapshot = {k: {m: list(v) for m, v in d.items()} for k, d in list(_stats.items())}
    with open(path, "w") as f:
        f.write("| where | what | n | p50 ms | p90 ms | p99 ms | max ms | mean ms |\n")
        f.write("|---|---|---:|---:|---:|---:|---:|---:|\n")
        for kind in sorted(snapshot):
            for m in sorted(snapshot[kind]):
                xs = snapshot[kind][m]
                if not xs:
                    continue
                f.write(
                    f"| {kind} | {m} | {len(xs)} | {_q(xs, 0.5) * 1e3:.3f} | {_q(xs, 0.9) * 1e3:.3f} |"
                    f" {_q(xs, 0.99) * 1e3:.3f} | {max(xs) * 1e3:.2f} | {sum(xs) / len(xs) * 1e3:.3f} |\n"
                )


def run(argv: list[str]) -> int:
    out = os.environ.get("PLANNER_PROBE_OUT", "probe-service.md")

    windows = [0]

    def phase(*_a: object) -> None:
        windows[0] += 1  # (PLANNER_PROBE_WINDOWS: bench_soak --ab numbers the files)
        write(f"{out}.{windows[0]}" if os.environ.get("PLANNER_PROBE_WINDOWS") else f"{out}.unloaded")
        _stats.clear()

    _patch()
    threading.Thread(target=_prober, name="probe", daemon=True).start()
    signal.signal(signal.SIGUSR1, phase)
    atexit.register(lambda: write(out))
    return main(argv)


if __name__ == "__main__":
    sys.exit(run(sys.argv[1:]))

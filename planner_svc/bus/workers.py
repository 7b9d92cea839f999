"""How many planning workers a service runs by default, and how the service process shares
its cores with them (issue 15, item 3: a cached answer must not wait for the planners).

Where the time went (``benchmarks/bench_soak.py --probe``, README "Scheduling, cancellation
and stopping"): with a planning worker on every core, a cached next-action's time inside the
service was a few milliseconds, but the client saw ten times that: the request waited for a
core and for zenoh's callback thread (one per queryable, running its callbacks one at a time)
behind reports, assigns and status requests of a flood, each of which held the engine lock
while it encoded and sent its answers.  Three changes answer that in the design:

- the engine lock no longer covers encoding and sending (:mod:`.outbox`);
- by default the planners take every core **but one** (:func:`default_workers`), so the
  threads that answer agents always have a core, whatever the planners do;
- the interpreter's thread switch interval is shortened in a serving process
  (:data:`SWITCH_INTERVAL`): a callback thread that wants the GIL while a flood's callbacks run
  Python waits at most that long for it, not CPython's default 5 ms, per acquisition.

Planning workers still run niced (:data:`WORKER_NICE`, per thread on Linux).

``serve --workers-kind process`` (:mod:`.procpool`) runs each worker thread's plan jobs in its
own process instead: the planners then hold no GIL of the service at all (their Python parts,
not only the compiled kernels), the process is niced as a whole, and the worker thread only
waits on a pipe; plans come back with their compiled memo (:mod:`planner_svc.planning.shipping`)
and are the same as plans made in place.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading

WORKER_NICE = 10
"""Planning workers run at this nice value above the service's (Linux: per thread), so the
threads that answer agents get a core first when the pool saturates every core: a cached
next-action does not wait for a time slice behind two compiled plans."""
SWITCH_INTERVAL = 0.001
"""Seconds a thread waiting for the GIL waits before it asks the holder to let go (CPython's
default is 0.005): set by :func:`serving_process` for ``planner-svc serve``."""


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity where the platform tells it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def default_workers(cores: int | None = None) -> int:
    """Planning workers by default: every usable core but one, at least one (1 on 2 cores, 3 on
    4): the last core is the answering threads' (module doc)."""
    n = usable_cores() if cores is None else cores
    return max(1, n - 1)


def lower_priority() -> None:
    """Called by a planning worker thread on itself: nice it by :data:`WORKER_NICE`."""
    with contextlib.suppress(OSError, AttributeError):  # (not on every platform)
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), WORKER_NICE)


def serving_process() -> None:
    """Tune the interpreter of a process whose job is to serve (``planner-svc serve``)."""
    sys.setswitchinterval(SWITCH_INTERVAL)

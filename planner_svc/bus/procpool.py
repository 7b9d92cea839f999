"""Planning jobs in worker processes (``serve --workers-kind process``; issue 15, item 3).

Why: a planning worker *thread* shares the service's interpreter.  The compiled kernels run
without the GIL, but the Python parts of planning (building the key graph and the plan, typed
dict work, the sampling planners' loops) hold it, and a niced thread holding the GIL can be
descheduled while a callback thread that answers a cached next-action waits for it.  A worker
process has its own interpreter: nothing it does holds the service's GIL.

How (one :class:`ProcessPool` per service; each planning worker thread of the service owns one
process and blocks on its pipe, without the GIL, while the process plans):

- a **plan job** (:class:`~planner_svc.fleet.jobs.PlanJob`, kind ``plan``; pure) is pickled by
  :mod:`planner_svc.planning.shipping`: its map travels as its digest, and the map itself is
  sent once per process (each keeps the last :data:`MAPS_PER_PROCESS` maps it was sent; the
  service side decides which and tells the process what to forget, so both agree);
- the outcome comes back the same way: a plan's compiled memo as arrays, its map resolved to
  the engine's own map object.  The plan is the same as one computed in place (same entries,
  same order), so every answer and recording is the same bytes (replay runs jobs in place);
- an outcome that cannot be shipped (a planner whose policy holds something else that does not
  pickle) is computed again in the service's thread, as without the pool: the answer is the
  same, only slower;
- **decide jobs** stay in the service (they ask a cached plan's policy, which lives there);
- **cancel**: each process has a one-byte cancel flag in shared memory; while a job runs, the
  job's :class:`~planner_svc.planning.base.CancelFlag` *is* that byte (its array is a view of
  it), so ``flag.set()`` from any thread of the service stops the job at its planner's next
  poll, as with threads;
- **stop**: :meth:`ProcessPool.close` asks idle processes to exit and kills those still running
  (:meth:`PlannerService.close` calls it after ``stop_timeout``): a job that ignores its flag
  cannot keep the service from stopping, and nothing is left behind;
- a process that dies (killed, out of memory) fails its job with ``internal`` and is replaced;
- **pause** (preemption, :mod:`.preempt`): :meth:`ProcessPool.pause` stops the process that
  runs a job with ``SIGSTOP`` and :meth:`ProcessPool.resume` continues it with ``SIGCONT``; the
  job computes exactly what it would have (it is only not scheduled meanwhile), a process is
  continued before it takes another job, and :meth:`close` kills stopped processes as well.

The processes are started with ``spawn`` (the service has zenoh's threads running: ``fork``
would copy their locks), niced by :data:`~.workers.WORKER_NICE`, and each loads the compiled
kernels from numba's cache on its first job.  Memory: a process holds its maps and one job's
working set at a time; plans live in the service (the plan cache's byte bound applies there).
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
from collections import OrderedDict
from multiprocessing.sharedctypes import RawArray
from pathlib import Path
from typing import Any

from planner_svc.errors import Cancelled, InternalError, InvalidRequest
from planner_svc.fleet.jobs import JobResult, PlanJob
from planner_svc.planning.base import CancelFlag

from .workers import WORKER_NICE

log = logging.getLogger("planner_svc.bus.procpool")

MAPS_PER_PROCESS = 16
"""Maps a planning process keeps (least recently used out): a job on another map ships it."""
KINDS = ("thread", "process")
"""``serve --workers-kind``: where plan jobs run."""
DEFAULT_KIND = "thread"
"""``serve --workers-kind`` by default (README "Scheduling, cancellation and stopping")."""

_UNSHIPPABLE = b"unshippable"


def _child_main(conn: multiprocessing.connection.Connection, cancel: Any, nice: int) -> None:
    """A planning process: receive (forget, maps, job), plan, send the outcome; until EOF."""
    import numpy as np

    from planner_svc.planning import shipping

    with contextlib.suppress(OSError, AttributeError):
        os.nice(nice)
    flag = CancelFlag()
    flag.array = np.frombuffer(cancel, dtype=np.uint8)
    graphs: dict[str, Any] = {}
    _warm_up()
    while True:
        try:
            header = conn.recv_bytes()
            body = conn.recv_bytes()
        except (EOFError, OSError):
            return
        forget, new_maps = shipping.loads(header)
        for d in forget:
            graphs.pop(d, None)
        for g in new_maps:
            graphs[g.digest] = g
        job: PlanJob = shipping.loads(body, graphs)
        result = job.run(flag)
        try:
            out = shipping.dumps(result, graphs)
        except Exception as exc:  # (a policy holding what does not pickle: the service runs it)
            out = _UNSHIPPABLE + repr(exc).encode()[:200]
        try:
            conn.send_bytes(out)
        except (EOFError, OSError):
            return


def _warm_up() -> None:
    """Load the compiled kernels (numba's cache) before the first job: plan a bundled example
    and ship the plan, as a job does; a failure here is the first job's to report."""
    with contextlib.suppress(Exception):
        from planner_svc.model.mapfile import load_map
        from planner_svc.planning import shipping
        from planner_svc.planning.base import Task

        path = Path(__file__).resolve().parents[1] / "examples" / "figure2.json"
        graph = load_map(path)
        job = PlanJob(0, "warm-up", 0, Task.by_ids(graph, "A", "D"), "exact", 0, 1000, "assign", 0)
        shipping.loads(shipping.dumps(job.run(), {graph.digest: graph}), {graph.digest: graph})


class _Proc:
    """One planning process and the service side's view of it."""

    def __init__(self, ctx: Any, nice: int) -> None:
        import numpy as np

        self.cancel = RawArray("B", 1)
        self.flag_array = np.frombuffer(self.cancel, dtype=np.uint8)
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(
            target=_child_main, args=(child, self.cancel, nice), name="planner-process", daemon=True
        )
        self.proc.start()
        child.close()
        self.maps: OrderedDict[str, None] = OrderedDict()
        self.paused = False

    def signal(self, sig: int) -> bool:
        pid = self.proc.pid
        if pid is None:
            return False
        try:
            os.kill(pid, sig)
        except OSError:
            return False
        return True

    def kill(self) -> None:
        with contextlib.suppress(Exception):
            self.conn.close()
        with contextlib.suppress(Exception):
            self.proc.kill()
        with contextlib.suppress(Exception):
            self.proc.join(5)


class ProcessPool:
    """``n`` planning processes (module doc); :meth:`run` is called by the service's worker
    threads, at most ``n`` at once."""

    def __init__(self, n: int, nice: int = WORKER_NICE) -> None:
        if n < 1:
            raise InternalError("a process pool needs at least one process")
        self.n = n
        self.nice = nice
        self._ctx = multiprocessing.get_context("spawn")
        self._idle: list[_Proc] = []
        self._busy: set[_Proc] = set()
        self._lock = threading.Lock()
        self._closed = False
        self.restarts = 0
        self.unshippable = 0
        self._by_job: dict[int, _Proc] = {}  # running job -> its process

    def start(self) -> ProcessPool:
        """Spawn the processes (each warms its kernels), and load the kernels that take plans
        back in this process too, on a daemon thread (not in the first answer)."""
        with self._lock:
            while len(self._idle) < self.n:
                self._idle.append(_Proc(self._ctx, self.nice))
        threading.Thread(target=_warm_up, name="planner-warm-up", daemon=True).start()
        return self

    def pids(self) -> list[int]:
        with self._lock:
            return sorted(p.proc.pid for p in (*self._idle, *self._busy) if p.proc.pid is not None)

    def run(self, job: PlanJob, flag: CancelFlag) -> JobResult:
        """``job.run(flag)`` in a planning process (module doc); the same outcome."""
        from planner_svc.planning import shipping

        with self._lock:
            if self._closed:
                return Cancelled("the planner service is stopping")
            p = self._idle.pop() if self._idle else _Proc(self._ctx, self.nice)
            self._busy.add(p)
            self._by_job[job.job] = p
        graph = job.task.graph
        ok = False
        try:
            p.flag_array[0] = 0
            old, flag.array = flag.array, p.flag_array  # flag.set() now writes the shared byte
            if old[0]:
                p.flag_array[0] = 1
            new_maps = []
            forget: list[str] = []
            if graph.digest in p.maps:
                p.maps.move_to_end(graph.digest)
            else:
                p.maps[graph.digest] = None
                new_maps.append(graph)
                while len(p.maps) > MAPS_PER_PROCESS:
                    forget.append(p.maps.popitem(last=False)[0])
            graphs = {graph.digest: graph}
            p.conn.send_bytes(shipping.dumps((forget, new_maps)))
            p.conn.send_bytes(shipping.dumps(job, graphs))
            out = p.conn.recv_bytes()
            ok = True
        except (EOFError, OSError):
            if self._closed:
                return Cancelled("planning stopped: the service is stopping")
            p.proc.join(1)
            code = p.proc.exitcode
            log.error("planning process %s exited (%s) during job %s", p.proc.pid, code, job.job)
            return InternalError(f"the planning process exited (code {code}) during job {job.job}")
        except Exception as exc:  # (a bug: the job fails, the process is replaced, the service lives)
            log.exception("job %s could not be run in a planning process", job.job)
            return InternalError(f"job {job.job} could not be run in a planning process: {exc}")
        finally:
            flag.array = flag.array.copy()  # (the job's flag keeps its value, off the shared byte)
            with self._lock:
                self._busy.discard(p)
                if self._by_job.get(job.job) is p:
                    del self._by_job[job.job]
                if p.paused:  # (stopped after it answered: it must run before its next job)
                    p.paused = not p.signal(signal.SIGCONT)
                if ok and not self._closed:
                    self._idle.append(p)
                else:
                    p.kill()
                    if not ok and not self._closed:
                        self.restarts += 1
                        self._idle.append(_Proc(self._ctx, self.nice))
        if out.startswith(_UNSHIPPABLE):
            self.unshippable += 1
            log.info("job %s: outcome not shippable (%s): planned again in the service", job.job, out[11:])
            return job.run(flag)
        result: JobResult = shipping.loads(out, graphs)
        return result

    def pause(self, job: int) -> bool:
        """Stop the process running ``job`` (``SIGSTOP``); ``False`` if no process runs it or it
        is paused already."""
        with self._lock:
            p = self._by_job.get(job)
            if p is None or p.paused or self._closed:
                return False
            p.paused = p.signal(signal.SIGSTOP)
            return p.paused

    def resume(self, job: int) -> bool:
        """Continue the process running ``job`` (``SIGCONT``) if it was paused."""
        with self._lock:
            p = self._by_job.get(job)
            if p is None or not p.paused:
                return False
            p.signal(signal.SIGCONT)
            p.paused = False
            return True

    def close(self) -> None:
        """Stop every process: idle ones are asked to exit, running ones killed (their jobs
        return ``Cancelled``).  Idempotent."""
        with self._lock:
            self._closed = True
            idle, busy = self._idle, list(self._busy)
            self._idle = []
        procs = [*idle, *busy]
        for p in idle:
            with contextlib.suppress(Exception):
                p.conn.close()  # (EOF: an idle process returns)
        for p in busy:
            with contextlib.suppress(Exception):
                p.proc.kill()  # (its worker thread reads EOF and returns Cancelled)
        for p in procs:
            p.proc.join(0.5)
            if p.proc.is_alive():
                p.kill()


def process_pool(kind: str, workers: int) -> ProcessPool | None:
    """The pool for ``serve --workers-kind``: ``process``, a pool of ``workers`` processes (not
    started yet); ``thread``, none (plan jobs run in the service's worker threads)."""
    if kind not in KINDS:
        raise InvalidRequest(f"workers kind must be one of {', '.join(KINDS)}, not {kind!r}")
    return ProcessPool(workers) if kind == "process" else None

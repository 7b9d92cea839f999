"""Pausing a planning process (bus/procpool.py, preemption: issue 15 item 3): a paused process
takes no CPU, its plan is the same bytes as one never paused (the expected value is the job
run in this process, as replay runs it), a paused job is still cancelled once continued, and
closing the pool kills a paused process."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from planner_svc.bus.procpool import ProcessPool
from planner_svc.errors import Cancelled
from planner_svc.planning.base import CancelFlag, Plan
from tests.paths import EXAMPLES

from .test_procpool import _hard, _job, _run_in_thread, _summary


@pytest.fixture(scope="module")
def pool() -> Iterator[ProcessPool]:
    p = _warm(ProcessPool(1).start())
    try:
        yield p
    finally:
        p.close()


def _warm(p: ProcessPool) -> ProcessPool:
    """Run a small job first: the process has loaded its kernels, so the next job computes."""
    assert isinstance(p.run(_job(EXAMPLES / "figure2.json", "A", "D", 1000, n=99), CancelFlag()), Plan)
    return p


def _pause_when_running(pool: ProcessPool, job: int) -> None:
    """Pause ``job`` once its process runs it (the pool's first job waits for this process's
    kernels to load: seconds on a loaded machine)."""
    end = time.monotonic() + 120
    while job not in pool._by_job:
        assert time.monotonic() < end, f"job {job} never ran"
        time.sleep(0.05)
    time.sleep(1.0)  # (it computes now)
    while not pool.pause(job):
        assert time.monotonic() < end, f"job {job} never ran"
        time.sleep(0.05)


def _stat(pid: int) -> tuple[str, float]:
    """(state, CPU seconds used) of process ``pid``."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return fields[0], (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_a_paused_process_takes_no_cpu_and_runs_on_after(pool: ProcessPool, tmp_path: Path) -> None:
    (pid,) = pool.pids()
    job = _job(_hard(tmp_path), "1", "12", 5_000_000, n=3)
    flag = CancelFlag()
    t, out = _run_in_thread(pool, job, flag)
    assert not pool.pause(99)  # (no such job)
    _pause_when_running(pool, 3)
    assert not pool.pause(3)  # paused already
    time.sleep(0.1)
    state, cpu0 = _stat(pid)
    time.sleep(1.0)
    state2, cpu1 = _stat(pid)
    assert state == state2 == "T"
    assert cpu1 - cpu0 <= 0.02, cpu1 - cpu0
    flag.set()  # a paused process does not see its flag ...
    time.sleep(0.5)
    assert t.is_alive()
    assert pool.resume(3) and not pool.resume(3)
    t.join(30)  # ... until it is continued
    assert not t.is_alive() and isinstance(out[0], Cancelled)
    assert _stat(pid)[0] != "T"


def test_a_plan_paused_many_times_is_the_same_plan(pool: ProcessPool) -> None:
    """test00_20_T (20 vertices): the job is stopped and continued every 20 ms while it runs."""
    job = _job(EXAMPLES / "test00_20_T.graph", "1", "20", 200_000, n=5)
    here = job.run()
    out: list[object] = []
    t = threading.Thread(target=lambda: out.append(pool.run(job, CancelFlag())), daemon=True)
    t.start()
    pauses = 0
    while t.is_alive():
        if pool.pause(5):
            pauses += 1
            time.sleep(0.02)
            pool.resume(5)
        time.sleep(0.02)
    t.join()
    there = out[0]
    assert _summary(there) == _summary(here)
    if isinstance(here, Plan):
        assert isinstance(there, Plan)
        solver_here, solver_there = here.policy.solver, there.policy.solver  # type: ignore[attr-defined]
        assert list(solver_there.memo.items()) == list(solver_here.memo.items())
    assert pauses >= 1, "the job ended before it could be paused: choose a longer one"


def test_closing_the_pool_kills_a_paused_process(tmp_path: Path) -> None:
    p = _warm(ProcessPool(1).start())
    (pid,) = p.pids()
    t, out = _run_in_thread(p, _job(_hard(tmp_path), "1", "12", 5_000_000, n=4), CancelFlag())
    _pause_when_running(p, 4)
    time.sleep(0.1)
    assert _stat(pid)[0] == "T"
    t0 = time.monotonic()
    p.close()
    t.join(30)
    assert time.monotonic() - t0 < 5
    assert isinstance(out[0], Cancelled)
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)

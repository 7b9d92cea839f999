"""Plan jobs in worker processes give the same outcome as in place, stop on their cancel flag,
survive a killed process and stop with the pool (bus/procpool.py; issue 15, item 3).

The expected values come from running the same job in this process (``job.run()``), which is
what replay does; the pool's outcome must equal it: the same summary bytes, the same memo
entries in the same order, the same decision bytes in every configuration tried."""

from __future__ import annotations

import os
import random
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from planner_svc.bus.procpool import ProcessPool, process_pool
from planner_svc.errors import Cancelled, InternalError, InvalidRequest, PlannerError
from planner_svc.fleet.jobs import PlanJob, summarize
from planner_svc.messages import encode
from planner_svc.model.knowledge import Config
from planner_svc.model.mapfile import load_map
from planner_svc.planning.base import CancelFlag, Decision, Plan, Task
from tests.paths import EXAMPLES


@pytest.fixture(scope="module")
def pool() -> Iterator[ProcessPool]:
    p = ProcessPool(1).start()
    try:
        yield p
    finally:
        p.close()


def _job(graph_path: Path, start: str, goal: str, budget: int, planner: str = "exact", n: int = 1) -> PlanJob:
    graph = load_map(graph_path)
    return PlanJob(n, "a", n, Task.by_ids(graph, start, goal), planner, 0, budget, "assign", 0)


def _summary(result: object) -> bytes:
    assert not isinstance(result, BaseException), result
    return encode(summarize(result, plan_id=1, planner="x", origin="o", knowledge_version=0, budget=1))  # type: ignore[arg-type]


def _decisions(plan: Plan, task: Task, n: int = 40) -> list[tuple[object, ...]]:
    """The policy's decisions along walks of random worlds (seeded): what the engine asks."""
    g = task.graph
    rng = random.Random(5)
    out: list[tuple[object, ...]] = []
    for _ in range(n):
        world = [rng.random() < 0.5 for _ in range(len(g.switches))]
        pos, known, on = task.start, 0, 0
        for _step in range(20):
            m = g.incident[pos]
            known |= m
            on |= sum(1 << s for s in range(len(world)) if (m >> s) & 1 and world[s])
            d: Decision = plan.policy.decide(Config(pos, known, on))
            out.append((d.kind, d.path, d.cost, d.expected_cost, d.p_success))
            if d.kind not in ("explore", "goal") or len(d.path) < 2:
                break
            pos = d.path[-1]
    return out


@pytest.mark.parametrize(
    ("name", "start", "goal"),
    [("figure2.json", "A", "D"), ("office.json", "lobby", "lab"), ("test00_8.graph", "1", "8")],
)
def test_a_plan_from_a_process_equals_the_plan_made_in_place(
    pool: ProcessPool, name: str, start: str, goal: str
) -> None:
    job = _job(EXAMPLES / name, start, goal, 100_000)
    here = job.run()
    there = pool.run(job, CancelFlag())
    assert isinstance(here, Plan) and isinstance(there, Plan)
    assert _summary(there) == _summary(here)
    assert there.policy.kg.graph is job.task.graph  # type: ignore[attr-defined]  # (the caller's)
    solver_here, solver_there = here.policy.solver, there.policy.solver  # type: ignore[attr-defined]
    assert list(solver_there.memo.items()) == list(solver_here.memo.items())
    assert _decisions(there, job.task) == _decisions(here, job.task)


def test_a_budget_outcome_and_an_error_come_back_as_in_place(pool: ProcessPool) -> None:
    job = _job(EXAMPLES / "test00_8.graph", "1", "8", 3)
    assert _summary(pool.run(job, CancelFlag())) == _summary(job.run())
    bad = _job(EXAMPLES / "office.json", "lobby", "lab", 1000, planner="exact:bogus=1")
    here, there = bad.run(), pool.run(bad, CancelFlag())
    assert isinstance(here, PlannerError) and isinstance(there, type(here))
    assert (there.code, there.message) == (here.code, here.message)


def _hard(tmp: Path) -> Path:
    rng = random.Random(3)
    edges: set[tuple[int, int]] = set()
    while len(edges) < 30:
        a, b = sorted(rng.sample(range(1, 13), 2))
        edges.add((a, b))
    lines = [f"p 12 {len(edges)}"]
    lines += [f"e {a} {b} {rng.uniform(0.3, 0.9):.3f} {rng.randint(2, 50)}" for a, b in sorted(edges)]
    path = tmp / "hard.graph"
    path.write_text("\n".join(lines) + "\n")
    return path


def _run_in_thread(
    pool: ProcessPool, job: PlanJob, flag: CancelFlag
) -> tuple[threading.Thread, list[object]]:
    out: list[object] = []
    t = threading.Thread(target=lambda: out.append(pool.run(job, flag)), daemon=True)
    t.start()
    return t, out


def test_the_cancel_flag_stops_a_job_in_its_process(pool: ProcessPool, tmp_path: Path) -> None:
    job = _job(_hard(tmp_path), "1", "12", 5_000_000, n=7)
    flag = CancelFlag()
    t, out = _run_in_thread(pool, job, flag)
    time.sleep(1.5)
    assert t.is_alive(), "a 5M-expansion plan should still run"
    t0 = time.monotonic()
    flag.set()
    t.join(30)
    assert not t.is_alive()
    assert isinstance(out[0], Cancelled), out
    assert time.monotonic() - t0 < 10
    assert flag.is_set()  # the job's flag keeps its value after the job
    job2 = _job(EXAMPLES / "figure2.json", "A", "D", 1000)  # the same process plans on
    assert isinstance(pool.run(job2, CancelFlag()), Plan)


def test_a_killed_process_fails_its_job_and_is_replaced(tmp_path: Path) -> None:
    p = ProcessPool(1).start()
    try:
        (pid,) = p.pids()
        job = _job(_hard(tmp_path), "1", "12", 5_000_000)
        t, out = _run_in_thread(p, job, CancelFlag())
        time.sleep(1.0)
        os.kill(pid, signal.SIGKILL)
        t.join(30)
        assert isinstance(out[0], InternalError) and "exited" in out[0].message
        assert p.restarts == 1 and p.pids() != [pid]
        assert isinstance(p.run(_job(EXAMPLES / "figure2.json", "A", "D", 1000), CancelFlag()), Plan)
    finally:
        p.close()


def test_closing_the_pool_stops_a_running_job_and_its_processes(tmp_path: Path) -> None:
    p = ProcessPool(2).start()
    pids = p.pids()
    assert len(pids) == 2
    job = _job(_hard(tmp_path), "1", "12", 5_000_000)
    t, out = _run_in_thread(p, job, CancelFlag())  # ignores its flag: nobody sets it
    time.sleep(1.0)
    p.close()
    t.join(30)
    assert isinstance(out[0], Cancelled)
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    assert isinstance(p.run(job, CancelFlag()), Cancelled)  # a closed pool runs nothing


def test_the_kind_is_checked() -> None:
    assert process_pool("thread", 2) is None
    assert isinstance(process_pool("process", 2), ProcessPool)
    with pytest.raises(InvalidRequest, match="workers kind"):
        process_pool("fiber", 2)

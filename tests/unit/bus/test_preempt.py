"""Preemption decisions (planner_svc.bus.scheduler.Scheduler.preemption) and the run-time
bookkeeping (planner_svc.bus.preempt.RunTimes).  Pure: no zenoh, no threads, no clock."""

from __future__ import annotations

import pytest

from planner_svc.bus.preempt import RunTimes
from planner_svc.bus.scheduler import EPSILON, Preemption, Scheduler
from planner_svc.errors import InternalError

AFTER = 0.05


def busy(hard_jobs: int = 1) -> Scheduler:
    """One worker running job 1 (agent h0 on map "hard"), ``hard_jobs - 1`` more queued there."""
    s = Scheduler(max_queued_jobs=100, max_jobs_per_agent=100)
    for j in range(1, hard_jobs + 1):
        s.push(j, f"h{j - 1}", "hard", "assign")
    t = s.pop()
    assert t is not None and t.job == 1
    return s


def test_a_due_assign_of_another_map_preempts_a_job_that_ran_a_slice() -> None:
    s = busy()
    s.push(10, "good", "small", "assign")
    # not yet: the running job has run less than a slice; ask again when it will have
    got = s.preemption({1: 0.02}, AFTER, workers=1, max_preempted=1)
    assert got == pytest.approx(AFTER - 0.02)
    got = s.preemption({1: 0.06}, AFTER, workers=1, max_preempted=1)
    assert isinstance(got, Preemption) and got.due.job == 10 and got.victim == 1
    t = s.pop_due(got)
    assert t.job == 10 and s.running == [1, 10] and s.express == 1 and s.preempted_by(1) == 10
    assert s.queued == 0
    # the express job ends first: its victim is named, to resume
    assert s.finish(10, 0.01) == 1
    assert s.express == 0 and s.preempted_by(1) is None
    assert s.finish(1, 0.5) is None


def test_no_preemption_while_a_worker_is_free_or_nothing_urgent_waits() -> None:
    s = busy()
    s.push(10, "good", "small", "assign")
    assert s.preemption({1: 9.0}, AFTER, workers=2, max_preempted=2) is None  # a worker is free
    s2 = busy()
    s2.push(10, "good", "small", "update")  # background: nobody waits for it
    assert s2.preemption({1: 9.0}, AFTER, workers=1, max_preempted=1) is None
    s3 = busy()
    assert s3.preemption({1: 9.0}, AFTER, workers=1, max_preempted=1) is None  # nothing queued


def test_jobs_of_one_map_never_preempt_each_other() -> None:
    """40 agents with a hard plan each on one map (issue 15's flood): however long the running
    one has run, the others wait for the worker; they cannot fill the express lanes."""
    s = busy(hard_jobs=40)
    assert s.preemption({1: 60.0}, AFTER, workers=1, max_preempted=4) is None
    s.push(100, "good", "small", "assign")  # ... but another map's assign goes at once
    got = s.preemption({1: 60.0}, AFTER, workers=1, max_preempted=4)
    assert isinstance(got, Preemption) and got.due.job == 100


def test_the_bound_on_express_jobs() -> None:
    s = busy()
    s.push(10, "g1", "small", "assign")
    s.push(11, "g2", "other", "assign")
    assert s.preemption({1: 1.0}, AFTER, workers=1, max_preempted=0) is None  # disabled
    p = s.preemption({1: 1.0}, AFTER, workers=1, max_preempted=1)
    assert isinstance(p, Preemption)
    first = s.pop_due(p)
    # at the bound: the second due job waits (for the worker or the express lane), as before
    assert s.preemption({1: 1.0, first.job: 1.0}, AFTER, workers=1, max_preempted=1) is None
    # with two lanes the running express job (another map, a slice run) may be preempted in turn
    got = s.preemption({1: 1.0, first.job: 1.0}, AFTER, workers=1, max_preempted=2)
    assert isinstance(got, Preemption) and got.victim == first.job
    # a job is a victim once at a time
    assert s.preempted_by(1) == first.job


def test_victim_order_background_then_longest_then_lowest_id() -> None:
    s = Scheduler(max_queued_jobs=100, max_jobs_per_agent=100)
    s.push(1, "a", "m1", "assign")
    s.push(2, "b", "m2", "refresh")
    s.push(3, "c", "m3", "assign")
    for _ in range(3):
        assert s.pop() is not None
    s.push(9, "g", "small", "assign")
    ran = {1: 5.0, 2: 0.1, 3: 9.0}
    got = s.preemption(ran, AFTER, workers=3, max_preempted=1)
    assert isinstance(got, Preemption) and got.victim == 2  # the background one
    ran = {1: 5.0, 2: 0.01, 3: 9.0}  # it has not run a slice: the longest urgent one
    got = s.preemption(ran, AFTER, workers=3, max_preempted=1)
    assert isinstance(got, Preemption) and got.victim == 3
    got = s.preemption({1: 9.0, 2: 0.0, 3: 9.0}, AFTER, workers=3, max_preempted=1)
    assert isinstance(got, Preemption) and got.victim == 1  # a tie: the lower job id


def test_a_map_that_used_more_than_the_running_one_does_not_preempt_it() -> None:
    """Fairness decides: the due job's map has used 10 s of work, the running job's map (with
    its running time) 0.2 s: the due job waits for the worker."""
    s = Scheduler(max_queued_jobs=100, max_jobs_per_agent=100)
    s.push(1, "a", "busy", "assign")
    t = s.pop()
    assert t is not None
    s.finish(1, 10.0)  # map "busy" has used 10 s
    s.push(2, "a", "busy", "assign")  # it has a job queued again (kept at 10 s)
    s.push(3, "b", "light", "assign")
    t = s.pop()
    assert t is not None and t.job == 3  # the light map goes first (fair order)
    # now "busy"'s job is due and "light"'s runs: light used 0 + 0.2 s < busy's 10 s; if
    # nothing else happens, light will have used more once it has run 9.8 s more: ask again then
    got = s.preemption({3: 0.2}, AFTER, workers=1, max_preempted=1)
    assert got == pytest.approx(10.0 - 0.2 + EPSILON)
    assert s.preemption({3: 10.0}, AFTER, workers=1, max_preempted=1) == pytest.approx(EPSILON)
    # after 10.5 s of running, light has used more than busy: busy's job may run in its place
    got = s.preemption({3: 10.5}, AFTER, workers=1, max_preempted=1)
    assert isinstance(got, Preemption) and got.due.job == 2 and got.victim == 3


def test_a_victim_that_ends_first_leaves_nothing_to_resume() -> None:
    s = busy()
    s.push(10, "good", "small", "assign")
    p = s.preemption({1: 1.0}, AFTER, workers=1, max_preempted=1)
    assert isinstance(p, Preemption)
    s.pop_due(p)
    assert s.finish(1, 1.0) is None  # (a thread victim runs on beside its express job)
    assert s.finish(10, 0.1) is None
    assert s.express == 0 and s.running == []


def test_a_stale_preemption_is_refused() -> None:
    s = busy()
    s.push(10, "good", "small", "assign")
    p = s.preemption({1: 1.0}, AFTER, workers=1, max_preempted=1)
    assert isinstance(p, Preemption)
    s.finish(1, 1.0)
    with pytest.raises(InternalError):
        s.pop_due(p)


def test_a_cancelled_due_job_is_reaped_from_the_queue_not_run() -> None:
    s = busy()
    s.push(10, "good", "small", "assign")
    removed, running = s.reap(lambda j: j != 10)
    assert removed == [10] and running == []
    assert s.preemption({1: 1.0}, AFTER, workers=1, max_preempted=1) is None


def test_run_times_leave_paused_time_out() -> None:
    rt = RunTimes()
    rt.start(1, 100.0)
    rt.start(2, 100.5)
    assert rt.ran(101.0) == {1: 1.0, 2: 0.5}
    rt.pause(1, 101.0)
    assert rt.paused(1) and not rt.paused(2)
    assert rt.ran(103.0) == {1: 1.0, 2: 2.5}
    rt.resume(1, 104.0)
    rt.pause(1, 105.0)
    rt.resume(1, 106.0)
    assert rt.ran(107.0)[1] == pytest.approx(3.0)
    assert rt.end(1, 108.0) == pytest.approx(4.0)
    rt.pause(2, 108.0)  # ended while paused: the pause ends with it
    assert rt.end(2, 110.0) == pytest.approx(7.5)
    assert rt.ran(111.0) == {}
    rt.pause(7, 1.0)  # (not running: nothing)
    assert not rt.paused(7)


def test_an_assign_right_after_its_maps_last_job_still_preempts_a_long_running_job() -> None:
    """The fresh-assign tail behind held hard plans (bench_soak --ab --flood-every 0: p50 about
    the 50 ms slice, the slowest 1-1.4 s): the good map's first assign preempts the running hard
    job; its next, a second later while the same job runs on, must too.  Before, the good map's
    tag (the hard map's virtual time plus its last job's 10 ms) put it behind the hard map's
    queued jobs, whose running job's 1.5 s were not counted, and the due job was a hard one,
    which cannot preempt its own map: the assign waited for the running job to end."""
    s = busy(hard_jobs=40)
    s.push(100, "good", "small", "assign")
    got = s.preemption({1: 0.5}, AFTER, workers=1, max_preempted=1)
    assert isinstance(got, Preemption) and got.due.job == 100 and got.victim == 1
    s.pop_due(got)
    assert s.finish(100, 0.01) == 1  # (job 1 resumes)
    s.push(101, "good", "small", "assign")
    got = s.preemption({1: 1.5}, AFTER, workers=1, max_preempted=1)
    assert isinstance(got, Preemption) and got.due.job == 101 and got.victim == 1
    # ... and fairness still holds: once the running job has run less than the good map's
    # work beyond it, the good map's assign waits (ask again when the hard map has used more)
    s2 = busy(hard_jobs=40)
    s2.push(100, "good", "small", "assign")
    p = s2.preemption({1: 0.5}, AFTER, workers=1, max_preempted=1)
    assert isinstance(p, Preemption)
    s2.pop_due(p)
    assert s2.finish(100, 2.0) == 1  # a 2 s job of the good map: it has used more than 0.5 s
    s2.push(101, "good", "small", "assign")
    assert s2.preemption({1: 0.6}, AFTER, workers=1, max_preempted=1) == pytest.approx(2.0 - 0.6 + EPSILON)

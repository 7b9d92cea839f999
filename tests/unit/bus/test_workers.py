"""Default planning workers leave one core to the threads that answer agents (bus/workers.py)."""

from __future__ import annotations

import sys

from planner_svc.bus.workers import SWITCH_INTERVAL, default_workers, serving_process, usable_cores
from planner_svc.cli import serve as commands


def test_the_planners_take_every_core_but_one_and_at_least_one() -> None:
    assert [default_workers(n) for n in (1, 2, 3, 4, 16)] == [1, 1, 2, 3, 15]
    assert default_workers() == max(1, usable_cores() - 1)


def test_serve_defaults_to_them() -> None:
    assert commands.serve_parser().parse_args([]).workers == default_workers()


def test_a_serving_process_switches_threads_sooner() -> None:
    before = sys.getswitchinterval()
    try:
        serving_process()
        assert sys.getswitchinterval() == SWITCH_INTERVAL < 0.005
    finally:
        sys.setswitchinterval(before)


def test_serve_runs_plan_jobs_in_threads_unless_told() -> None:
    ap = commands.serve_parser()
    assert ap.parse_args([]).workers_kind == "thread"
    assert ap.parse_args(["--workers-kind", "process"]).workers_kind == "process"

"""Issue 15, the planners' part: one work budget that no option exceeds, and a cooperative cancel.

Work is counted, not timed: a spy on :meth:`KeyArrays.sample_worlds` and
:meth:`KeyArrays.enumerate_worlds` (the only places the sampling planners get their worlds)
records how many worlds each call asks for and refuses any request over the budget *before*
allocating it, so on the code before issue 15 these tests fail fast instead of running for
minutes.  The cancel tests set the flag from another thread (which needs the GIL: a kernel that
held it would make them fail) and allow a generous 5 s for the planner to return.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

from planner_svc.errors import Cancelled, InternalError, InvalidRequest
from planner_svc.fleet.jobs import PlanJob
from planner_svc.model.ctp import parse_ctp
from planner_svc.model.knowledge import Config
from planner_svc.model.mapfile import load_map
from planner_svc.model.ugraph import UGraph
from planner_svc.planning import rollout
from planner_svc.planning.base import CancelFlag, Plan, Task
from planner_svc.planning.registry import PLANNERS, planner_from_spec
from tests.paths import EXAMPLES
from tests.randmaps import random_case


def ctp_task(name: str) -> Task:
    g = UGraph(parse_ctp((EXAMPLES / name).read_text()))
    return Task(g, 0, g.n_vertices - 1)


def figure2() -> Task:
    return Task.by_ids(load_map(EXAMPLES / "figure2.json"), "A", "B")


def observed(task: Task) -> Config:
    """The configuration after observing at the start (every incident switch open)."""
    inc = task.graph.incident[task.start]
    return Config(task.start, task.knowledge.known | inc, task.knowledge.on | inc)


class WorldSpy:
    """Counts the worlds the sampling planners ask for; refuses a request over ``limit``."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, limit: int) -> None:
        self.limit = limit
        self.requests: list[int] = []
        sample = rollout.KeyArrays.sample_worlds
        enum = rollout.KeyArrays.enumerate_worlds
        spy = self

        def sample_worlds(self: Any, rng: Any, status: Any, m: int, pos: int, *rest: Any) -> Any:
            spy.check(m)
            return sample(self, rng, status, m, pos, *rest)

        def enumerate_worlds(self: Any, status: Any, pos: int, condition: str, limit: int) -> Any:
            out = enum(self, status, pos, condition, limit)
            if out is not None:
                spy.check(len(out.rows))
            return out

        monkeypatch.setattr(rollout.KeyArrays, "sample_worlds", sample_worlds)
        monkeypatch.setattr(rollout.KeyArrays, "enumerate_worlds", enumerate_worlds)

    def check(self, m: int) -> None:
        self.requests.append(m)
        if m > self.limit:
            raise AssertionError(f"a decision asked for {m} worlds, over the budget {self.limit}")


# ---- work: the reproducers of issue 15 -----------------------------------------------------


def test_auto_rollouts_option_cannot_exceed_the_budget(monkeypatch: pytest.MonkeyPatch) -> None:
    """``auto:rollouts=20000000`` with budget 1: 13 s per decision before (20M rollouts each)."""
    task = ctp_task("test00_8.graph")
    spy = WorldSpy(monkeypatch, limit=1)
    out = planner_from_spec("auto:rollouts=20000000").plan(task, 1)
    assert isinstance(out, Plan) and out.planner == "ucto"
    out.policy.decide(observed(task))
    assert spy.requests and max(spy.requests) <= 1


def test_auto_hop_fallback_cannot_exceed_the_budget(monkeypatch: pytest.MonkeyPatch) -> None:
    """``auto:fallback=hop,rollouts=100000000``: no answer in 60 s and 3.6 GB rising before."""
    task = ctp_task("test00_8.graph")
    spy = WorldSpy(monkeypatch, limit=5)
    out = planner_from_spec("auto:fallback=hop,rollouts=100000000").plan(task, 5)
    assert isinstance(out, Plan) and out.planner == "hop"
    out.policy.decide(observed(task))
    assert spy.requests and max(spy.requests) <= 5


def test_optimistic_samples_cannot_exceed_the_budget(monkeypatch: pytest.MonkeyPatch) -> None:
    """``optimistic:samples=20000000`` with budget 1000: 37 s per next-action before."""
    task = ctp_task("test00_8.graph")
    spy = WorldSpy(monkeypatch, limit=1000)
    out = planner_from_spec("optimistic:samples=20000000").plan(task, 1000)
    assert isinstance(out, Plan)
    d = out.policy.decide(observed(task))
    assert d.kind in ("explore", "goal")
    assert spy.requests and max(spy.requests) <= 1000


def test_enumeration_is_work_too(monkeypatch: pytest.MonkeyPatch) -> None:
    """``enumerate_up_to=20`` enumerates up to 2^20 worlds per decision whatever the budget."""
    task = ctp_task("test00_8.graph")  # 15 switches: 2^13 or more worlds at the start
    spy = WorldSpy(monkeypatch, limit=64)
    out = planner_from_spec("hop:enumerate_up_to=20").plan(task, 64)
    assert isinstance(out, Plan)
    assert spy.requests and max(spy.requests) <= 64


@pytest.mark.parametrize("spec", ["ucto:announce=1000000000", "hop:announce=1000000000"])
def test_announce_episodes_are_bounded(monkeypatch: pytest.MonkeyPatch, spec: str) -> None:
    """``announce=N`` simulated N episodes (N worlds drawn at once) whatever the budget."""
    task = ctp_task("test00_8.graph")
    spy = WorldSpy(monkeypatch, limit=8)
    out = planner_from_spec(spec).plan(task, 8)
    assert spy.requests and max(spy.requests) <= 8
    # whatever the outcome, the plan's own work stays within PLAN_DECISIONS x budget (+ one decision)
    assert out.states_expanded <= (rollout.PLAN_DECISIONS + 1) * 8 * 8


def test_exact_seed_option_is_an_invalid_request() -> None:
    """``exact:seed=1`` was an ``internal`` error (a TypeError)."""
    with pytest.raises(InvalidRequest, match="seed"):
        planner_from_spec("exact:seed=1")
    job = PlanJob(1, "a", 1, figure2(), "exact:seed=1", 0, 100, "assign", 0)
    result = job.run()
    assert isinstance(result, InvalidRequest) and not isinstance(result, InternalError)
    assert result.code == "invalid_request"


def test_objective_in_a_spec_wins_over_the_tasks() -> None:
    """``exact:objective=worst`` with the task's objective given was a TypeError (``internal``)."""
    job = PlanJob(1, "a", 1, figure2(), "exact:objective=worst", 0, 100, "assign", 0)
    result = job.run()
    assert isinstance(result, Plan) and result.objective == "worst"


# ---- cancel ----------------------------------------------------------------------------------

EVERY_PLANNER = [
    "exact",
    "exact:objective=A",
    "exact:objective=worst",
    "exact:objective=within,limit=60",
    "optimistic",
    "hop",
    "oro",
    "ucto",
    "ucto:announce=4",
    "auto",
    "auto:exact_budget=1",
]


def test_every_registered_planner_is_listed() -> None:
    assert {s.partition(":")[0] for s in EVERY_PLANNER} == set(PLANNERS)


@pytest.mark.parametrize("spec", EVERY_PLANNER)
def test_every_planner_raises_cancelled_with_a_set_flag(spec: str) -> None:
    flag = CancelFlag()
    flag.set()
    with pytest.raises(Cancelled):
        planner_from_spec(spec).plan(figure2(), 1000, stop=flag)
    job = PlanJob(1, "a", 1, figure2(), spec, 0, 1000, "assign", 0)
    assert isinstance(job.run(flag), Cancelled)


@pytest.mark.parametrize("spec", EVERY_PLANNER)
def test_an_unset_flag_changes_nothing(spec: str) -> None:
    task = figure2()
    a = planner_from_spec(spec, seed=2).plan(task, 1000)
    b = planner_from_spec(spec, seed=2).plan(task, 1000, stop=CancelFlag())
    assert type(a) is type(b) and a.states_expanded == b.states_expanded
    if isinstance(a, Plan) and isinstance(b, Plan):
        assert (a.expected_cost, a.p_success) == (b.expected_cost, b.p_success)


def cancel_after(delay: float, call: Any) -> tuple[BaseException | None, float, bool]:
    """Run ``call(flag)`` on a thread, set the flag after ``delay`` s; returns what it raised,
    seconds from set() to its end (5 s at most waited) and whether it finished."""
    flag = CancelFlag()
    box: list[BaseException | None] = [None]

    def run() -> None:
        try:
            call(flag)
        except BaseException as exc:
            box[0] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    time.sleep(delay)
    t0 = time.monotonic()
    flag.set()
    t.join(5.0)
    return box[0], time.monotonic() - t0, not t.is_alive()


HARD = [  # each runs for minutes on test00_20_T (49 switches) on this machine
    ("exact", 5_000_000),
    ("ucto", 200_000),
    ("hop", 200_000),
    ("oro", 50_000),
    ("optimistic", 2_000_000),
]


@pytest.mark.parametrize(("spec", "budget"), HARD)
def test_cancel_from_another_thread_stops_a_long_plan(spec: str, budget: int) -> None:
    task = ctp_task("test00_20_T.graph")
    planner_from_spec(spec).plan(ctp_task("test00_5.graph"), 50)  # compile outside the timing
    exc, seconds, finished = cancel_after(0.5, lambda f: planner_from_spec(spec).plan(task, budget, stop=f))
    assert finished, f"{spec} still running 5 s after the cancel"
    assert isinstance(exc, Cancelled), exc
    assert seconds < 5.0


def test_cancel_stops_a_long_decision() -> None:
    """A decide job of a sampling policy (UCT, a big budget) honours the flag too."""
    task = ctp_task("test00_20_T.graph")
    plan = planner_from_spec("ucto").plan(task, 20)
    assert isinstance(plan, Plan)
    plan.policy.rollouts = 200_000  # type: ignore[attr-defined]
    plan.policy.cap = None  # type: ignore[attr-defined]
    config = observed(task)
    exc, _, finished = cancel_after(0.5, lambda f: plan.policy.decide(config, stop=f))  # type: ignore[call-arg]
    assert finished and isinstance(exc, Cancelled), exc
    assert config not in plan.policy.memo  # type: ignore[attr-defined]


# ---- determinism: outcomes as on main (commit 5e1b718, the same calls) -------------------------

MAIN = [  # (map, spec, budget, expected_cost, p_success, work) printed by main's code, seed 3
    ("figure2", "exact", None, 7.3999999999999995, 1.0, 1),
    ("figure2", "ucto", 300, 7.334745762711864, 1.0, 300),
    ("office", "exact:objective=worst", None, 60.0, 1.0, 2),
    ("trap", "exact", None, 1.0, 0.75, 8),
    ("trap", "optimistic", 300, 1.0, 0.75, 768),
    ("trap", "oro", 300, 0.9949999999999988, 0.7449999999999988, 1200),
    ("ctp8", "optimistic", None, 122.5215, 0.8310000000000006, 2000),
    ("ctp8", "hop", 300, 99.09975123907658, 0.8393320600148824, 4800),
    ("ctp8", "ucto:announce=8", 300, 115.875, 0.875, 5700),
]


def golden_task(name: str) -> Task:
    if name == "figure2":
        return figure2()
    if name == "office":
        return Task.by_ids(load_map(EXAMPLES / "office.json"), "workshop", "lobby")
    if name == "trap":  # a random map where an agent can strand itself (tests.reference.trap_free)
        case = random_case(223)
        return Task(case.graph, case.start, case.goal)
    return ctp_task("test00_8.graph")


@pytest.mark.parametrize(("name", "spec", "budget", "ev", "p", "work"), MAIN)
def test_outcomes_are_those_of_main(
    name: str, spec: str, budget: int | None, ev: float, p: float, work: int
) -> None:
    """Within their bounds, jobs give what they gave before issue 15, with or without a flag."""
    for stop in (None, CancelFlag()):
        out = planner_from_spec(spec, seed=3).plan(golden_task(name), budget, stop=stop)
        assert isinstance(out, Plan)
        assert (out.expected_cost, out.p_success, out.states_expanded) == (ev, p, work)

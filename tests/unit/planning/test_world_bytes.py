"""``max_search_bytes`` also bounds the worlds a decision samples or enumerates (issue 15, item 1).

Every sampling planner holds its worlds as one array of ``worlds x switches`` bytes: a request's
``samples`` (up to ``max_budget``, 5,000,000) times a large map's switches was memory no bound
covered (``hop:samples=5000000`` on a 1,000-switch map: 5 GB).  Over the bound the decision is
refused before the array exists, ``limit_exceeded`` naming ``max_search_bytes``, the bytes and
the bound; at the bound it plans, and a planner without a tree plans exactly as with no bound.

The expected byte counts are computed here from the map (its switches, their probabilities) and
the options, not read from the planners."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest

from planner_svc.bus.procpool import ProcessPool
from planner_svc.errors import LimitExceeded
from planner_svc.fleet.driver import SyncDriver
from planner_svc.fleet.jobs import EngineConfig, PlanJob
from planner_svc.messages import AssignTask, ErrorReply
from planner_svc.model.mapfile import load_map
from planner_svc.planning.base import CancelFlag, Plan, Task
from planner_svc.planning.registry import planner_from_spec
from planner_svc.record import Recorder, RecordOptions, open_recordings
from replay.check import check
from tests.paths import EXAMPLES

MAP = load_map(EXAMPLES / "test00_20_T.graph")
TASK = Task(MAP, 0, len(MAP.vertex_ids) - 1)
K = MAP.n_switches

# spec, the most worlds one of its rounds holds, and whether it builds a tree (also bounded)
CASES = [
    ("optimistic:plan_samples=3000", 3000, False),  # the plan's estimate
    ("hop:samples=300", 300, False),
    ("oro:samples=300", 300, False),
    ("hop:samples=100,announce=500", 500, False),  # the announcement's episodes
    ("ucto:rollouts=300", 300, True),
    ("auto:exact_budget=1,rollouts=300", 300, True),  # auto's ucto fallback
    ("auto:exact_budget=1,rollouts=300,fallback=hop", 300, False),  # and its others
    ("auto:exact_budget=1,rollouts=300,fallback=oro", 300, False),
    ("auto:exact_budget=1,fallback=optimistic", 2000, False),  # (its plan_samples)
]


def _plan(spec: str, bound: int) -> Plan:
    out = planner_from_spec(spec, max_search_bytes=bound).plan(TASK)
    assert isinstance(out, Plan), out
    return out


@pytest.mark.parametrize(("spec", "worlds", "tree"), CASES, ids=[c[0] for c in CASES])
def test_worlds_over_the_bound_are_refused_before_they_exist(spec: str, worlds: int, tree: bool) -> None:
    need = worlds * K
    with pytest.raises(LimitExceeded) as info:
        planner_from_spec(spec, max_search_bytes=need - 1).plan(TASK)
    e = info.value
    assert (e.limit, e.value, e.bound) == ("max_search_bytes", need, need - 1)
    assert f"{worlds} worlds x {K} switches" in str(e)
    at = _plan(spec, need)  # at the bound: planned
    if not tree:  # (a tree is bounded by the same bytes, so ucto's differs: the tree got there)
        free = _plan(spec, 0)
        same = (at.expected_cost, at.p_success, at.planner)
        assert same == (free.expected_cost, free.p_success, free.planner)


def test_enumerated_worlds_are_bounded_too() -> None:
    graph = load_map(EXAMPLES / "test00_8.graph")
    task = Task.by_ids(graph, "1", "8")
    seen = graph.incident[task.start]  # (observed at the start: the first decisions know them)
    free = sum(1 for i, s in enumerate(graph.switches) if 0.0 < s.p_open < 1.0 and not seen >> i & 1)
    assert free > 4
    need = (1 << free) * graph.n_switches
    spec = f"hop:enumerate_up_to={free}"
    with pytest.raises(LimitExceeded, match="enumerated worlds") as info:
        planner_from_spec(spec, max_search_bytes=need - 1).plan(task)
    assert (info.value.value, info.value.bound) == (need, need - 1)
    at = planner_from_spec(spec, max_search_bytes=need).plan(task)
    unbounded = planner_from_spec(spec).plan(task)
    assert isinstance(at, Plan) and isinstance(unbounded, Plan)
    assert at.expected_cost == unbounded.expected_cost


def test_the_refusal_reaches_the_agent_from_the_engine_and_from_a_planning_process(tmp_path: Path) -> None:
    """The engine's job gets the bound (``EngineConfig.max_search_bytes``), the assign its typed
    error; the same job run in a planning process comes back as the same error (it is pickled:
    ``LimitExceeded`` did not unpickle before)."""
    need = 300 * K
    config = EngineConfig(default_planner="hop", max_search_bytes=need - 1)
    d = SyncDriver(config=config)
    d.load("m", MAP.spec)
    reply = d.request("r", AssignTask("m", MAP.vertex_ids[0], MAP.vertex_ids[-1], budget=300))
    assert isinstance(reply, ErrorReply) and reply.code == "limit_exceeded", reply
    assert f"max_search_bytes exceeded (sampled worlds: 300 worlds x {K} switches" in reply.message
    for name, said in (("run", config), ("forged", EngineConfig(default_planner="hop", max_search_bytes=0))):
        rec = Recorder(tmp_path / name, said, options=RecordOptions())
        for ev, outs in zip(d.events, d.outputs, strict=True):
            rec(ev, outs)
        rec.close()
        (recording,) = open_recordings([tmp_path / name])
        report = check(recording)  # replay reruns the job with the recorded bound
        assert report.ok == (name == "run"), "\n".join(report.lines())  # (unbounded, it plans)
    job = PlanJob(1, "r", 1, TASK, "hop", 0, 300, "assign", 0, search_bytes=need - 1)  # (budget: worlds)
    here = job.run()
    assert isinstance(here, LimitExceeded)
    pool = ProcessPool(1).start()
    try:
        there = pool.run(job, CancelFlag())
    finally:
        pool.close()
    assert type(there) is LimitExceeded and str(there) == str(here)
    assert (there.limit, there.value, there.bound) == (here.limit, here.value, here.bound)
    assert pickle.loads(pickle.dumps(here)).__dict__ == here.__dict__


def test_the_samplers_scratch_is_bounded_by_bytes_and_draws_the_same_worlds(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The sampler draws its floats in rounds of :func:`world_chunk` rows, 9 bytes per switch
    each: 65,536 rows on a 1,000-switch map were 590 MB of scratch.  Rounds of any size draw
    the same worlds (checked with rounds of 7 rows against one round)."""
    from planner_svc.planning import rollout

    assert rollout.world_chunk(K) == rollout.WORLD_CHUNK  # (small maps: as before)
    assert rollout.world_chunk(1000) == (32 * 1024 * 1024) // 9000
    assert rollout.world_chunk(4_000_000) == 1
    for k in (1, 1000, 4_000_000):
        assert rollout.world_chunk(k) * 9 * k <= max(rollout.SCRATCH_BYTES, 9 * k)

    def draw() -> object:
        a = rollout.KeyArrays(TASK)
        st = a.status(0, 0)
        return a.sample_worlds(rollout.rng_for("chunk-test"), st, 300, a.start, "solvable").rows

    whole = draw()
    monkeypatch.setattr(rollout, "SCRATCH_BYTES", 9 * K * 7)
    assert rollout.world_chunk(K) == 7
    chunked = draw()
    assert chunked.tobytes() == whole.tobytes()  # type: ignore[attr-defined]

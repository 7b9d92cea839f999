"""The numba kernels and shared helpers of the sampling planners, against independent references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner_svc.model import loads_map
from planner_svc.planning import kernels_rollout as K
from planner_svc.planning.base import Task
from planner_svc.planning.optimistic import OptimisticPlanner
from planner_svc.planning.rollout import KeyArrays, mix_seed, rng_for
from tests.randmaps import random_case
from tests.reference import Net, evaluate_policy

INF = math.inf


def _knowledge(rng: np.random.Generator, k: int) -> tuple[int, int]:
    known = on = 0
    for s in range(k):
        r = rng.random()
        if r < 1 / 3:
            known |= 1 << s
        elif r < 2 / 3:
            known |= 1 << s
            on |= 1 << s
    return known, on


@pytest.mark.parametrize("seed", range(60))
def test_dist_to_goal_matches_reference_dijkstra(seed: int) -> None:
    case = random_case(seed)
    a = KeyArrays(Task(case.graph, case.start, case.goal))
    net = Net(case.graph)
    known, on = _knowledge(np.random.default_rng(seed), a.k)
    st = a.status(known, on)
    for optimistic, mask in ((True, net.optimistic(known, on)), (False, on)):
        ref = net.dist_to(case.goal, mask)
        got = np.empty(a.n)
        K.dist_to_goal(a.n, a.goal, a.rptr, a.rfrom, a.rw, a.rsw, st, optimistic, got)
        for i, v in enumerate(a.kg.keys):
            assert got[i] == pytest.approx(ref[v], rel=1e-12), f"{case.dump()} key {v}"
        fwd = np.empty(a.n)
        K.dist_from(a.n, a.start, a.fptr, a.fto, a.fw, a.fsw, st, optimistic, fwd)
        assert fwd[a.goal] == pytest.approx(got[a.start], rel=1e-12), case.dump()


@pytest.mark.parametrize("objective", ["safe", "A"])
@pytest.mark.parametrize("seed", range(40))
def test_optimistic_rollout_is_the_optimistic_policy(seed: int, objective: str) -> None:
    """In every world the rollout kernel costs exactly what the policy's decisions cost, and
    reaches the goal exactly when they do (the safe variant too, on the maps with traps)."""
    case = random_case(seed)
    planner = OptimisticPlanner(samples=4, plan_samples=4, objective=objective)
    plan = planner.plan(Task(case.graph, case.start, case.goal))
    a = plan.policy.arrays  # type: ignore[attr-defined]
    ev = evaluate_policy(plan)
    st = a.status(0, 0)
    rows = np.array([[(r.on >> s) & 1 for s in range(a.k)] for r in ev.worlds], dtype=np.int8).reshape(
        len(ev.worlds), a.k
    )
    out = np.empty(len(rows))
    reached = np.empty(len(rows), dtype=np.bool_)
    K.rollouts_from(
        a.n,
        a.goal,
        a.start,
        a.fptr,
        a.fto,
        a.fw,
        a.fsw,
        a.rptr,
        a.rfrom,
        a.rw,
        a.rsw,
        a.iptr,
        a.isw,
        st,
        rows,
        out,
        reached,
        plan.policy.safe,  # type: ignore[attr-defined]
        np.zeros(1, dtype=np.uint8),  # no cancel
    )
    for r, c, ok in zip(ev.worlds, out, reached, strict=True):
        assert c == pytest.approx(r.cost, rel=1e-9, abs=1e-12), f"world {r.on:#x}: {case.dump()}"
        assert bool(ok) == r.reached, f"world {r.on:#x}: {case.dump()}"


def test_sampled_worlds_respect_knowledge_and_condition() -> None:
    g = loads_map(
        b"p 5 7\ne 1 2 0.5 1\ne 2 5 0.5 1\ne 1 3 0.5 1\ne 3 5 0.5 1\ne 1 4 0.2 1\ne 4 5 0.2 1\ne 2 3 0.5 1\n",
        "ctp",
    )
    a = KeyArrays(Task(g, 0, 4))
    known, on = 0b0000101, 0b0000001  # 1-2 known on, 1-3 known off
    st = a.status(known, on)
    w = a.sample_worlds(rng_for("t", 1), st, 500, a.start, "none")
    assert w.rows.shape == (500, 7) and not w.conditioned
    assert (w.rows[:, 0] == 1).all() and (w.rows[:, 2] == 0).all()
    assert abs(w.rows[:, 4].mean() - 0.2) < 0.06
    c = a.sample_worlds(rng_for("t", 1), st, 500, a.start, "solvable")
    assert c.conditioned and len(c.rows) == 500
    reach = np.empty(len(c.rows), dtype=np.bool_)
    K.reachable_in_worlds(a.n, a.goal, a.start, a.fptr, a.fto, a.fsw, c.rows, reach)
    assert reach.all()
    again = a.sample_worlds(rng_for("t", 1), st, 500, a.start, "solvable")
    assert (again.rows == c.rows).all()
    e = a.enumerate_worlds(st, a.start, "none", 10)
    assert e is not None and len(e.rows) == 32 and math.isclose(float(e.weights.sum()), 1.0)
    # exact P(reach): 1-2 open, so the goal is reached iff 2-5, or 2-3-5 (3-5 open), or 1-4-5
    p_via_2 = 1 - (1 - 0.5) * (1 - 0.5 * 0.5)
    expected = 1 - (1 - p_via_2) * (1 - 0.2 * 0.2)
    assert math.isclose(e.p_reach, expected, rel_tol=1e-12)
    assert math.isclose(abs(c.p_reach - expected), 0.0, abs_tol=0.05)
    assert a.enumerate_worlds(st, a.start, "none", 4) is None


def test_direct_segments_stop_at_every_key_vertex() -> None:
    """A certain corridor a-b-c with a switch at b: the walk from a to c must pass b as a key."""
    doc = (
        b'{"vertices": [{"id": "a"}, {"id": "b"}, {"id": "c"}, {"id": "d"}],'
        b' "edges": [{"from": "a", "to": "b", "weight": 1}, {"from": "b", "to": "c", "weight": 1}],'
        b' "switches": [{"id": "s", "from": "b", "to": "d", "p_open": 0.5, "weight": 1},'
        b' {"id": "t", "from": "c", "to": "d", "p_open": 0.5, "weight": 5}]}'
    )
    g = loads_map(doc, "json")
    a = KeyArrays(Task(g, 0, 3))
    heads = {
        (int(a.kg.keys[i]), int(a.kg.keys[a.fto[k]]))
        for i in range(a.n)
        for k in range(a.fptr[i], a.fptr[i + 1])
    }
    assert (0, 1) in heads and (1, 2) in heads
    assert (0, 2) not in heads  # a->c passes the key b: not direct
    d = np.empty(a.n)
    K.dist_from(a.n, 0, a.fptr, a.fto, a.fw, a.fsw, a.status(0, 0), False, d)
    assert d[2] == 2.0  # chaining a->b->c keeps the distance


def test_mix_seed_is_stable_and_typed() -> None:
    assert mix_seed(0) == mix_seed(0)
    assert mix_seed(1, "x") != mix_seed("1", "x")
    assert mix_seed(1, 2) != mix_seed(12)
    # pinned: seeds recorded in benchmark reports must stay valid
    assert mix_seed("episodes", 0, "test00_20_T.graph", "solvable") == 2655912510231424416
    assert 0 <= mix_seed(2**70) < 2**63


def test_kernels_compile_without_a_writable_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    """A read-only install: numba refuses ``cache=True`` (no writable locator); ``_jit`` compiles
    without the cache instead."""
    real = K.numba.njit
    calls: list[bool] = []

    def njit(*args: object, **kwargs: object) -> object:
        calls.append(bool(kwargs.get("cache")))
        if kwargs.get("cache"):
            raise RuntimeError("cannot cache function: no locator available")
        return real(*args, **kwargs)

    monkeypatch.setattr(K.numba, "njit", njit)

    def add(a: float, b: float) -> float:
        return a + b

    fn = K._jit(add)
    assert fn(1.5, 2.0) == 3.5 and calls == [True, False]
    calls.clear()
    assert K._jit(add, cache=False)(1.0, 1.0) == 2.0 and calls == [False]

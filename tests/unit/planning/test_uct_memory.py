"""The memory of a UCT job is bounded by its work units (issue 15): the search preallocates its
node arrays for the iterations of one decision (``len(worlds)``, at most the job's budget, itself
at most ``max_budget``) and grows its action slots with the tree it builds.

The bound below is derived from the array layout in :func:`planner_svc.planning.uct.uct_search`
(not measured): per iteration one node (10 node arrays, 8 of 8 bytes and 2 of 1 byte, and 3
child arrays of 8 bytes: 90 bytes), one sampled world (a row of ``int8`` per switch plus 16
bytes of weight and reachability), and at most ``n + 1`` action slots of 73 bytes (9 arrays of
8 bytes and one of 1 byte), counted three times (capacity doubles, and the old array lives
while it is copied).  The job runs in a subprocess under an address-space limit, so a job whose
memory is not bounded by its budget fails there (``MemoryError``) without hurting the machine.
Peak resident growth is read from ``VmHWM`` after resetting it (``/proc/self/clear_refs``).

``max_search_bytes`` (``EngineConfig``, ``serve``/``plan --max-search-bytes``) bounds the tree
itself: a full tree goes on iterating without storing new nodes.  Tested below: a bound the
tree never reaches changes nothing (every array the search returns, and the plans, bit for
bit); a reached one keeps the tree under it, its stored part being the unbounded tree's first
nodes; a decision with a small bound and a large budget stays under it in resident memory too.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner_svc.errors import InvalidRequest
from planner_svc.fleet.context import check_config
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.model.ctp import parse_ctp
from planner_svc.model.knowledge import Config
from planner_svc.model.ugraph import UGraph
from planner_svc.planning.auto import AutoPlanner
from planner_svc.planning.base import Plan, Task
from planner_svc.planning.registry import get_planner, planner_from_spec
from planner_svc.planning.rollout import rng_for, world_chunk
from planner_svc.planning.uct import ACTION_BYTES, NODE_BYTES, UCTPlanner
from tests.paths import EXAMPLES, ROOT

MAP = EXAMPLES / "test00_8.graph"
BUDGET = 100_000
"""The job's budget (a service with ``max_budget`` 100,000, the task at that maximum)."""
SLACK = 64 * 2**20
"""Interpreter and allocator noise (bytes)."""
ADDRESS_SPACE = 2048 * 2**20
"""The subprocess's address-space limit: about 350 MiB are mapped once the kernels compiled."""

_CHILD = r"""
import json, resource, sys
resource.setrlimit(resource.RLIMIT_AS, (int(sys.argv[1]),) * 2)
from pathlib import Path
from planner_svc.model.ctp import parse_ctp
from planner_svc.model.knowledge import Config
from planner_svc.model.ugraph import UGraph
from planner_svc.planning.base import Task
from planner_svc.planning.registry import planner_from_spec

def status(field):
    for line in open("/proc/self/status"):
        if line.startswith(field):
            return int(line.split()[1]) * 1024

g = UGraph(parse_ctp(Path(sys.argv[2]).read_text()))
task = Task(g, 0, g.n_vertices - 1)
inc = g.incident[0]
cfg = Config(0, task.knowledge.known | inc, task.knowledge.on | inc)
budget = int(sys.argv[3])
bound = int(sys.argv[4])  # max_search_bytes (0: none)
planner_from_spec("ucto:rollouts=100", seed=1).plan(task, 100).policy.decide(cfg)  # compiled
peaks = {}
for spec in sys.argv[5:]:
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # reset the peak
    base = status("VmRSS")
    plan = planner_from_spec(spec, seed=1, max_search_bytes=bound).plan(task, budget)
    plan.policy.decide(cfg)
    peaks[spec] = status("VmHWM") - base
    peaks[spec + " tree"] = plan.policy.tree_bytes
    del plan
print(json.dumps(peaks))
"""


def _bound(path: Path, budget: int) -> int:
    g = UGraph(parse_ctp(path.read_text()))
    per_rollout = 90 + 16 + g.n_switches + 3 * 73 * (g.n_vertices + 1)
    return SLACK + per_rollout * budget


@pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(), reason="needs Linux /proc")
def test_a_ucto_job_at_the_max_budget_stays_within_its_work_bound() -> None:
    specs = [f"ucto:rollouts={BUDGET}", "ucto:rollouts=1000000000"]  # at the bound; absurd, clamped
    cmd = [sys.executable, "-c", _CHILD, str(ADDRESS_SPACE), str(MAP), str(BUDGET), "0", *specs]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    peaks = json.loads(r.stdout.strip().splitlines()[-1])
    bound = _bound(MAP, BUDGET)
    for spec in specs:
        assert 0 <= peaks[spec] <= bound, (spec, peaks[spec], bound)


# --------------------------------------------------------------------------- max_search_bytes


def _search(name: str, rollouts: int, seed: int, bound: int, backup: str = "bellman") -> tuple[Any, ...]:
    """The arrays of the search ``ucto``'s plan runs from the uncontrolled start of map
    ``name`` (start 1, goal N), with ``max_search_bytes=bound``."""
    g = UGraph(parse_ctp((EXAMPLES / name).read_text()))
    task = Task(g, 0, g.n_vertices - 1)
    pol = UCTPlanner(seed, rollouts, backup=backup, max_search_bytes=bound).policy(task, rollouts)
    a = pol.arrays
    st = a.status(task.knowledge.known, task.knowledge.on)
    rng = rng_for("ucto-plan", seed, task.start, task.knowledge.known, task.knowledge.on)
    out, _, _, _ = pol.search(rng, a.start, st)
    assert pol.tree_bytes == out[16]
    return out


CASES = [
    ("test00_8.graph", 3000, 0, "bellman"),
    ("test00_8.graph", 3000, 1, "mean"),
    ("test00_10.graph", 2000, 2, "bellman"),
    ("test00_20_T.graph", 2000, 3, "bellman"),
    ("test00_20_T.graph", 1500, 4, "mean"),
]


@pytest.mark.parametrize(("name", "rollouts", "seed", "backup"), CASES)
def test_a_bound_the_tree_never_reaches_changes_nothing(
    name: str, rollouts: int, seed: int, backup: str
) -> None:
    """With the bound at exactly the most the unbounded search held, every array it returns is
    the same, bit for bit (values, visits, the tree's shape), and so is the peak."""
    free = _search(name, rollouts, seed, 0, backup)
    peak = int(free[16])
    used = NODE_BYTES * len(free[0]) + ACTION_BYTES * len(free[5])
    assert used <= peak  # (the arrays' own sizes: the peak counts their capacity)
    for bound in (peak, 2**40):
        held = _search(name, rollouts, seed, bound, backup)
        assert int(held[16]) == peak
        tried = free[7] > 0  # (an untried action's Q is never written: no value to compare)
        assert np.array_equal(free[7], held[7])
        for i, (x, y) in enumerate(zip(free[:16], held[:16], strict=True)):
            assert np.array_equal(x[tried], y[tried]) if i in (8, 12) else np.array_equal(x, y), (bound, i)


def test_plans_and_decisions_under_an_unreached_bound_are_the_unbounded_ones() -> None:
    for name, seed in (("test00_8.graph", 1), ("test00_20_T.graph", 5)):
        g = UGraph(parse_ctp((EXAMPLES / name).read_text()))
        task = Task(g, 0, g.n_vertices - 1)
        inc = g.incident[0]
        cfg = Config(0, task.knowledge.known | inc, task.knowledge.on | inc)
        got = []
        for bound in (0, 2**30):
            plan = planner_from_spec("ucto", seed=seed, max_search_bytes=bound).plan(task, 1500)
            assert isinstance(plan, Plan)
            got.append((plan.expected_cost, plan.p_success, plan.policy.decide(cfg)))
        assert got[0] == got[1], name


@pytest.mark.parametrize(("name", "rollouts", "seed", "backup"), CASES)
def test_a_full_tree_keeps_the_first_nodes_and_goes_on_iterating(
    name: str, rollouts: int, seed: int, backup: str
) -> None:
    """A bound of a quarter of the unbounded peak is reached: the tree stays under it; what it
    stored is the unbounded tree's first nodes (same configurations, actions and links, in the
    same order: the search was the same until it was full); every iteration still went through
    the root (``act_n[0]``)."""
    free = _search(name, rollouts, seed, 0, backup)
    bound = int(free[16]) // 4
    held = _search(name, rollouts, seed, bound, backup)
    assert int(held[16]) <= bound
    k, acts = len(held[0]), len(held[5])
    assert 0 < k < len(free[0]) and acts < len(free[5])
    for i in (0, 1, 3, 9, 10):  # node_act0, node_nact, node_term, child_node, child_next
        assert np.array_equal(held[i], free[i][:k]), i
    for i in (5, 6):  # act_target, act_cost
        assert np.array_equal(held[i], free[i][:acts]), i
    assert 0 <= held[11] < k  # the root's last stored outcome heads its list
    assert held[7][0] == free[7][0] == rollouts  # every iteration backed up through action 0
    tried = held[7] > 0
    assert all(np.isfinite(held[8][tried])) and all(np.isfinite(held[4]))  # (Bellman of unstored outcomes)


def test_a_search_returns_the_same_arrays_whatever_the_allocator_left_in_memory() -> None:
    """Every slot the search returns is written or zeroed, an untried action's ``Q`` included:
    the same search run after the heap was filled with NaN-filled blocks of the tree's first
    sizes returns the same arrays, bit for bit.  (With uninitialised arrays an untried root
    action's ``Q`` came back NaN after such a heap; CI's full run hit it.)"""
    free = _search("test00_20_T.graph", 2000, 3, 0)
    bound = int(free[16]) // 4
    clean = _search("test00_20_T.graph", 2000, 3, bound)
    for _ in range(3):
        junk = [np.full(size, np.nan) for size in range(1, 64) for _ in range(200)]
        del junk
        dirty = _search("test00_20_T.graph", 2000, 3, bound)
        for i, (x, y) in enumerate(zip(clean[:16], dirty[:16], strict=True)):
            assert np.array_equal(x, y, equal_nan=False), i


SMALL_BOUND = 12 * 2**20
"""``max_search_bytes`` of the test below: far under the unbounded tree of its budget, over its
sampled worlds' 9.8 MB (which the same bound covers, separately: under it they are refused)."""
BIG_BUDGET = 200_000
"""Unbounded, on ``test00_20_T``: a tree of 118 MiB (the search's own peak) and 144 MiB of peak
resident growth for the plan and its first decision (measured)."""
TIGHT_ADDRESS_SPACE = 1024 * 2**20
"""About 350 MiB mapped once the kernels compiled, and room for the interpreter."""
NOISE = 8 * 2**20
"""Interpreter and allocator noise (bytes) beside the tree and the sampled worlds."""


@pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(), reason="needs Linux /proc")
def test_a_decision_with_a_small_bound_and_a_large_budget_stays_under_it() -> None:
    """``ucto`` on ``test00_20_T`` with a budget whose unbounded tree is 118 MiB and a bound of
    12 MiB: the plan's and the decision's trees stay under the bound, and the resident growth
    under it plus the sampled worlds (per iteration a row of one byte per switch, under the
    same bound, and its weight and two reachability flags) and the sampler's scratch (a round
    of at most ``world_chunk`` rows of floats and flags), plus :data:`NOISE`."""
    path = EXAMPLES / "test00_20_T.graph"
    g = UGraph(parse_ctp(path.read_text()))
    worlds = BIG_BUDGET * (g.n_switches + 8 + 1 + 1)
    assert BIG_BUDGET * g.n_switches <= SMALL_BOUND  # (else its worlds are refused)
    scratch = min(BIG_BUDGET, world_chunk(g.n_switches)) * g.n_switches * (8 + 1)
    spec = "ucto"
    args = [str(TIGHT_ADDRESS_SPACE), str(path), str(BIG_BUDGET), str(SMALL_BOUND), spec]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(
        [sys.executable, "-c", _CHILD, *args],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
        env=env,
    )
    assert r.returncode == 0, r.stderr[-2000:]  # (a MemoryError under the address-space limit fails)
    peaks = json.loads(r.stdout.strip().splitlines()[-1])
    assert SMALL_BOUND // 2 < peaks[spec + " tree"] <= SMALL_BOUND, peaks  # (the bound was reached)
    assert 0 <= peaks[spec] <= SMALL_BOUND + worlds + scratch + NOISE, (peaks, worlds, scratch)


def test_the_bound_is_the_services_not_a_planner_option() -> None:
    with pytest.raises(InvalidRequest, match="'max_search_bytes' is not a planner option"):
        planner_from_spec("ucto:max_search_bytes=0")
    planner_says = r"^max_search_bytes must be an integer from 0 \(no bound\) to 2\*\*63-1"
    engine_says = r"^engine configuration: max_search_bytes must be an integer from 0"
    for bad in (-1, 2**63, 10**30, 1.5, True):  # (2**63 overflows the compiled search's int64)
        for name in ("ucto", "auto"):
            with pytest.raises(InvalidRequest, match=planner_says):
                get_planner(name, max_search_bytes=bad)
        with pytest.raises(InvalidRequest, match=engine_says):
            check_config(EngineConfig(max_search_bytes=bad))  # type: ignore[arg-type]
    check_config(EngineConfig(max_search_bytes=2**63 - 1))
    assert get_planner("ucto", max_search_bytes=2**63 - 1).max_search_bytes == 2**63 - 1  # type: ignore[attr-defined]
    planner = planner_from_spec("auto:exact_budget=1", max_search_bytes=12345)
    assert isinstance(planner, AutoPlanner)
    fallback = planner._fallback()
    assert isinstance(fallback, UCTPlanner) and fallback.max_search_bytes == 12345

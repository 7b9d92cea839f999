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
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from planner_svc.model.ctp import parse_ctp
from planner_svc.model.ugraph import UGraph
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
planner_from_spec("ucto:rollouts=100", seed=1).plan(task, 100).policy.decide(cfg)  # compiled
peaks = {}
for spec in sys.argv[4:]:
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # reset the peak
    base = status("VmRSS")
    plan = planner_from_spec(spec, seed=1).plan(task, budget)
    plan.policy.decide(cfg)
    peaks[spec] = status("VmHWM") - base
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
    cmd = [sys.executable, "-c", _CHILD, str(ADDRESS_SPACE), str(MAP), str(BUDGET), *specs]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    peaks = json.loads(r.stdout.strip().splitlines()[-1])
    bound = _bound(MAP, BUDGET)
    for spec in specs:
        assert 0 <= peaks[spec] <= bound, (spec, peaks[spec], bound)

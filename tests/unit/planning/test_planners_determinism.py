"""Same seed and budget, same decisions: across planner instances, processes and hash seeds."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from planner_svc.evaluate import DecisionCache, Instance, run_episode, sample_episodes
from planner_svc.model import load_map
from planner_svc.planning.registry import planner_from_spec
from tests.paths import CTP_DIR, ROOT

CTP = CTP_DIR
SPECS = (
    "optimistic",
    "hop:samples=64",
    "oro:samples=32",
    "ucto:rollouts=300",
    "ucto:rollouts=300,condition=solvable",
    "auto:exact_budget=10,rollouts=200",
)


def _map_path() -> Path:
    p = CTP / "test03_10.graph"
    if p.exists():
        return p
    # a small stand-in with the same format when the shared benchmarks are absent
    alt = Path(tempfile.gettempdir()) / "planner_svc_determinism_map.graph"
    if not alt.exists():
        lines = ["p 6 9"] + [
            f"e {u} {v} {p} {w}"
            for u, v, p, w in [(1, 2, 0.6, 3), (1, 3, 0.5, 2), (2, 4, 0.4, 4), (3, 4, 0.7, 5), (2, 5, 0.5, 2),
                               (4, 6, 0.5, 3), (5, 6, 0.6, 6), (3, 5, 0.3, 2), (1, 6, 0.1, 20)]
        ]  # fmt: skip
        alt.write_text("\n".join(lines) + "\n")
    return alt


def decisions_trace(path: str, seed: int) -> list[list[object]]:
    """Every decision met in 6 episodes, for every spec, as plain lists."""
    g = load_map(path)
    inst = Instance(Path(path).name, g, 0, g.n_vertices - 1)
    eps = sample_episodes(inst, 6, seed, "prior")
    out: list[list[object]] = []
    for spec in SPECS:
        plan = planner_from_spec(spec, seed=seed).plan(inst.task)
        cache = DecisionCache(plan.policy)  # type: ignore[union-attr]
        for w in eps.worlds:
            run_episode(inst, w, cache)
        for cfg, d in cache.decisions.items():
            out.append([spec, list(cfg), d.kind, list(d.path), round(d.cost, 9), round(d.expected_cost, 6)])
        out.append([spec, "plan", round(plan.expected_cost, 6)])  # type: ignore[union-attr]
    return out


def test_same_seed_same_decisions_in_process() -> None:
    p = str(_map_path())
    assert decisions_trace(p, 5) == decisions_trace(p, 5)


def test_same_decisions_for_any_hash_seed() -> None:
    p = str(_map_path())
    here = json.loads(json.dumps(decisions_trace(p, 3)))
    code = (
        "import json, sys; sys.path.insert(0, sys.argv[1]);"
        "from tests.unit.planning.test_planners_determinism import decisions_trace;"
        "print(json.dumps(decisions_trace(sys.argv[2], 3)))"
    )
    for hash_seed in ("0", "1", "987654"):
        env = dict(os.environ, PYTHONHASHSEED=hash_seed)
        res = subprocess.run(
            [sys.executable, "-c", code, str(ROOT), p], capture_output=True, text=True, env=env, check=True
        )
        assert json.loads(res.stdout) == here, f"PYTHONHASHSEED={hash_seed}"

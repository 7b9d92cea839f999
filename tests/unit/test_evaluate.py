"""The evaluation harness: episodes, step checks, statistics, and the command end to end."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import statistics
from dataclasses import dataclass
from pathlib import Path

import pytest

from planner_svc.cli.evaluate import evaluate_main
from planner_svc.evaluate import (
    DecisionCache,
    EpisodeError,
    Instance,
    Stat,
    paired_ratio,
    run_episode,
    sample_episodes,
)
from planner_svc.model import Config, loads_map
from planner_svc.planning.base import Decision, Plan, Task
from planner_svc.planning.registry import get_planner
from tests.paths import CTP_DIR as CTP
from tests.randmaps import random_case
from tests.reference import evaluate_policy, p_goal_reachable

FIG2 = b"""{"vertices": [{"id": "A"}, {"id": "B"}, {"id": "C"}, {"id": "D"}],
 "edges": [{"from": "A", "to": "B", "weight": 10}, {"from": "A", "to": "C", "weight": 1},
           {"from": "D", "to": "B", "weight": 1}],
 "switches": [{"id": "s", "from": "C", "to": "D", "p_open": 0.5, "weight": 1}]}"""


def _fig2() -> Instance:
    g = loads_map(FIG2, "json")
    return Instance("fig2", g, g.index["A"], g.index["B"])


@pytest.mark.parametrize("seed", range(30))
@pytest.mark.parametrize("name", ["exact", "ucto", "oro"])
def test_episodes_agree_with_the_reference_world_by_world(seed: int, name: str) -> None:
    case = random_case(seed)
    inst = Instance("r", case.graph, case.start, case.goal)
    opts = {"rollouts": 300} if name == "ucto" else {"samples": 32} if name == "oro" else {}
    plan = get_planner(name, **opts).plan(inst.task)
    assert isinstance(plan, Plan)
    ref = evaluate_policy(plan)
    cache = DecisionCache(plan.policy)
    total = 0.0
    for run in ref.worlds:
        r = run_episode(inst, run.on, cache)
        assert math.isclose(r.cost, run.cost, rel_tol=1e-9, abs_tol=1e-12), case.dump()
        assert r.reached == run.reached
        total += run.probability * r.cost
    assert math.isclose(total, ref.expected_cost, rel_tol=1e-9, abs_tol=1e-12)


@dataclass
class _Liar:
    """A policy that breaks one rule (``how``) at its first decision."""

    how: str
    inst: Instance

    def decide(self, config: Config) -> Decision:
        g = self.inst.graph
        a, b, c, d = (g.index[x] for x in "ABCD")
        if self.how == "cost":
            return Decision("goal", (a, b), 9.0, 9.0, 1.0)
        if self.how == "unknown-switch":
            return Decision("goal", (a, c, d, b), 3.0, 3.0, 1.0)
        if self.how == "unproven":
            return Decision("unreachable", (a,), 0.0, 0.0, 0.0)
        if self.how == "not-goal":
            return Decision("goal", (a, c), 1.0, 1.0, 1.0)
        if self.how == "elsewhere":
            return Decision("explore", (c, d), 1.0, 1.0, 1.0)
        return Decision("explore", (config.pos,), 0.0, 0.0, 1.0)  # loops


@pytest.mark.parametrize("how", ["cost", "unknown-switch", "unproven", "not-goal", "elsewhere", "loop"])
def test_the_harness_rejects_policies_that_break_the_semantics(how: str) -> None:
    inst = _fig2()
    with pytest.raises(EpisodeError):
        run_episode(inst, 1, DecisionCache(_Liar(how, inst)))


def test_episode_sampling_is_seeded_and_conditioned() -> None:
    case = random_case(81)  # 5 uncertain switches, P(goal reachable) = 0.32
    inst = Instance("r81", case.graph, case.start, case.goal)
    a = sample_episodes(inst, 2000, 1, "prior")
    assert a == sample_episodes(inst, 2000, 1, "prior")
    assert a.worlds != sample_episodes(inst, 2000, 2, "prior").worlds
    p = p_goal_reachable(case.graph, case.start, case.goal)
    assert abs(a.p_bad_estimate - (1 - p)) < 4 * math.sqrt(p * (1 - p) / 2000) + 1e-12
    s = sample_episodes(inst, 300, 1, "solvable")
    assert all(s.solvable) and len(s.worlds) == 300
    assert abs(s.p_bad_estimate - (1 - p)) < 0.1


def test_stat_and_paired_ratio() -> None:
    xs = [3.0, 1.0, 4.0, 1.0, 5.0, 9.0]
    st = Stat.of(xs)
    assert st.mean == statistics.fmean(xs) and st.n == 6
    assert math.isclose(st.se, statistics.stdev(xs) / math.sqrt(6))
    ys = [2.0 * x for x in xs]
    r = paired_ratio(ys, xs)
    assert r.mean == 2.0 and r.se == 0.0  # exactly proportional: no spread
    assert paired_ratio(xs, [1.0, 2.0, 0.5, 1.0, 4.0, 8.0]).se > 0


def _csv_optimum() -> dict[str, float]:
    with (CTP / "exact_5_to_7.csv").open() as f:
        return {r["file"]: float(r["A_opt"]) for r in csv.DictReader(f)}


@pytest.mark.skipif(not (CTP / "exact_5_to_7.csv").exists(), reason="shared CTP benchmarks absent")
def test_evaluate_command_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    maps = [str(CTP / "test00_5.graph"), str(CTP / "test02_5.graph")]
    out_json = tmp_path / "r.json"
    out_png = tmp_path / "r.png"
    argv = [*maps, "--episodes", "200", "--seed", "4", "--exact-budget", "100000", "--planner", "exact"]
    argv += ["--planner", "optimistic", "--planner", "ucto:rollouts=300", "--json", str(out_json)]
    plot = importlib.util.find_spec("matplotlib") is not None  # the plot needs matplotlib (test extra)
    argv += ["--plot", str(out_png), "--quiet"] if plot else ["--quiet"]
    assert evaluate_main(argv) == 0
    text = capsys.readouterr().out
    assert "objective A" in text and "objective B" in text and "P(bad)" in text
    rep = json.loads(out_json.read_text())
    csv_opt = _csv_optimum()
    for name in ("test00_5.graph", "test02_5.graph"):
        # the harness's exact optimum agrees with the two independent solvers behind the CSV
        assert abs(rep["exact"][name]["optimum"] - csv_opt[name]) < 0.01
        # the exact planner run as a planner is its own reference: paired ratio exactly 1
        assert rep["ratios"]["exact"]["per_instance"][name]["paired"]["mean"] == 1.0
        assert rep["results"]["exact"][name]["objectives"]["A"]["n"] == 200
    assert rep["sums"]["optimistic"]["A"]["mean"] >= rep["sums"]["exact"]["A"]["mean"] - 1e-9
    assert rep["seed"] == 4 and rep["distribution"] == "prior"
    if plot:
        assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_objective_c_runs_only_solvable_worlds() -> None:
    case = random_case(81)
    inst = Instance("m", case.graph, case.start, case.goal)
    eps = sample_episodes(inst, 50, 0, "solvable")
    assert all(eps.solvable) and eps.drawn > 50  # P(goal reachable) = 0.32: many draws rejected
    plan = get_planner("exact").plan(Task(case.graph, case.start, case.goal))
    assert isinstance(plan, Plan)
    cache = DecisionCache(plan.policy)
    assert all(run_episode(inst, w, cache).reached for w in eps.worlds)

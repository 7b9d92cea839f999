"""Field trials in memory (:mod:`planner_svc.trial.fleetsim`, report, plot, ``trial --memory``).

Office distances as in ``test_knowledge_fleet.py``.  The independent check: without sharing each
agent is alone, so the fleet's realised cost averaged over every world (weighted by its
probability) must equal the sum of the announced expected costs.
"""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import pytest

from planner_svc.cli.trial import trial_main
from planner_svc.fleet.sim import World, worlds
from planner_svc.model import load_map
from planner_svc.trial.fleetsim import draw, make_tasks, memory_trial
from planner_svc.trial.harness import TrialOptions, memory_report
from planner_svc.trial.plot import plot_trial
from planner_svc.trial.report import TrialReport, render
from tests.paths import EXAMPLES

OFFICE = load_map(EXAMPLES / "office.json")
TASKS = [
    ("a0", "lobby", "lab"),
    ("a1", "stairs", "lobby"),
    ("a2", "storage", "workshop"),
    ("a3", "yard", "hall_w"),
]


def world(*open_switches: str) -> World:
    on = 0
    for s in open_switches:
        on |= 1 << OFFICE.switch_index(s)
    return World(OFFICE, on)


def test_a_discovery_reroutes_an_agent_already_on_its_way() -> None:
    """a0 (lobby -> lab, yard gate closed) heads for the storage door; a1 starts at the storage
    and sees the door closed; a0 gets a plan update and turns at hall_w: 10 + 20 + 20 = 50,
    against 30 + 40 + 20 = 90 alone."""
    w = world("lab-door", "fire-door")
    shared, solo, _ = memory_trial(OFFICE.spec, w, [("a0", "lobby", "lab"), ("a1", "storage", "hall_w")])
    a0, a1 = shared
    assert a0.updates == 1 and a0.visited == ["lobby", "hall_w", "hall_e", "lab"] and a0.cost == 50
    assert solo[0].visited == ["lobby", "hall_w", "storage", "hall_w", "hall_e", "lab"] and solo[0].cost == 90
    assert a1.cost == solo[1].cost == 20 and a1.updates == 0
    assert all(r.outcome == "arrived" for r in (*shared, *solo))
    assert a0.announced == solo[0].announced == pytest.approx(44.95)


def test_over_every_world_the_solo_fleet_realises_what_was_announced() -> None:
    e_shared = e_solo = 0.0
    worse = 0
    announced = 0.0
    for p, w in worlds(OFFICE):
        shared, solo, _ = memory_trial(OFFICE.spec, w, TASKS)
        a, b = sum(r.cost for r in shared), sum(r.cost for r in solo)
        e_shared += p * a
        e_solo += p * b
        worse += a > b
        announced = sum(r.announced or 0.0 for r in solo)
        assert solo[0].announced == pytest.approx(44.95)  # lobby -> lab, worked out in test_fleet_engine
        for r in (*shared, *solo):  # the route is walkable in this world and costs what was paid
            assert sum(w.hop(u, v) for u, v in zip(r.visited, r.visited[1:], strict=False)) == r.cost
    assert e_solo == pytest.approx(announced, rel=1e-12)
    assert e_shared < e_solo and worse == 0  # measured: 152.66 vs 156.54, never worse here


def test_trials_are_deterministic_and_report_everything() -> None:
    opts = TrialOptions(agents=12, seed=7)
    one, two = memory_report(OFFICE, "office", opts), memory_report(OFFICE, "office", opts)
    strip = {"seconds": 0.0}
    assert msgspec.structs.replace(one.shared, **strip) == msgspec.structs.replace(two.shared, **strip)
    assert one.solo.agents == two.solo.agents and one.world_open == two.world_open
    assert one.saving == one.solo.total - one.shared.total
    assert one.shared.total == sum(a.realised for a in one.shared.agents)
    assert [a.agent for a in one.shared.agents] == [f"a{i:02d}" for i in range(12)]
    assert {s.switch for s in one.shared.knowledge} <= {s.id for s in OFFICE.switches}
    back = msgspec.json.decode(msgspec.json.encode(one), type=TrialReport)
    assert back == one
    text = render(one)
    assert "fleet total, with sharing" in text and "a11" in text


def test_tasks_and_worlds_come_from_the_seed() -> None:
    w1, t1 = draw(OFFICE, 3, 5)
    w2, t2 = draw(OFFICE, 3, 5)
    assert (w1.on, t1) == (w2.on, t2) and all(s != g for _, s, g in t1)
    import random

    assert make_tasks(OFFICE, 3, random.Random(1), "z")[0][0] == "z00"


def test_the_plot_is_a_png(tmp_path: Path) -> None:
    rep = memory_report(OFFICE, "office", TrialOptions(agents=6, seed=2))
    p = plot_trial(OFFICE, rep, tmp_path / "t.png")
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000


def test_trial_command_in_memory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "t"
    assert (
        trial_main(["--memory", "--agents", "5", "--map", "figure2", "--seed", "4", "--out", str(out)]) == 0
    )
    assert "fleet total, without sharing" in capsys.readouterr().out
    doc = json.loads((out / "report.json").read_text())
    assert doc["format"] == "planner-svc/trial@1" and doc["agents"] == 5 and doc["transport"] == "memory"
    assert (out / "trial.png").is_file() and (out / "report.txt").is_file()
    assert trial_main(["--memory", "--agents", "0", "--out", str(out)]) == 2
    assert trial_main(["--memory", "--map", "nowhere.json", "--out", str(out)]) == 2

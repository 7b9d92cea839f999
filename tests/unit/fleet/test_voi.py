"""Value of information (:mod:`planner_svc.fleet.voi`) against values worked out by hand.

Figure 2 (A->B 9; A->C 2; C-D switch p 0.8, weight 3; D->B 1): from A, V = min(9, 2 + 0.8 * 4 +
0.2 * 11) = 7.4; knowing C-D open, V = 6 (A, C, D, B); closed, V = 9.  So a report of C-D now is
worth 7.4 - (0.8 * 6 + 0.2 * 9) = 0.8 to an agent at A.
"""

from __future__ import annotations

import json

import pytest

from planner_svc.cli.trial import voi_main
from planner_svc.fleet.voi import fleet_voi, render
from planner_svc.model import Knowledge, load_map
from tests.paths import EXAMPLES

FIG2 = load_map(EXAMPLES / "figure2.json")
OFFICE = load_map(EXAMPLES / "office.json")
A, B, C = FIG2.vertex("A"), FIG2.vertex("B"), FIG2.vertex("C")


def test_figure2_by_hand() -> None:
    r = fleet_voi(FIG2, Knowledge(), [("r1", A, B)], map_id="figure2")
    assert r.fleet_expected_cost == pytest.approx(7.4)
    (s,) = r.switches
    assert (s.switch, s.p_open, s.agents) == ("C-D", 0.8, 1)
    assert (s.cost_if_open, s.cost_if_closed) == (pytest.approx(6), pytest.approx(9))
    assert s.value == pytest.approx(0.8)
    assert r.agents[0].at == "A" and r.agents[0].expected_cost == pytest.approx(7.4)


def test_a_switch_the_agent_sees_at_its_start_is_worth_nothing_to_it() -> None:
    # at C the agent observes C-D before moving: 0.8 * 4 + 0.2 * (2 + 9) = 5.4 either way
    r = fleet_voi(FIG2, Knowledge(), [("r1", A, B), ("r2", C, B)])
    assert r.fleet_expected_cost == pytest.approx(7.4 + 5.4)
    (s,) = r.switches
    assert s.value == pytest.approx(0.8) and s.agents == 1  # only r1 gains


def test_known_switches_and_certain_tasks_have_no_value() -> None:
    cd = FIG2.switch_index("C-D")
    assert fleet_voi(FIG2, Knowledge(1 << cd, 0), [("r1", A, B)]).switches == ()
    # workshop -> lab is a certain edge of 10 that nothing can beat
    r = fleet_voi(OFFICE, Knowledge(), [("r", OFFICE.vertex("workshop"), OFFICE.vertex("lab"))])
    assert r.fleet_expected_cost == 10
    assert [s.value for s in r.switches] == [0.0] * 4
    assert [s.switch for s in r.switches] == [
        "lab-door",
        "storage-door",
        "yard-gate",
        "fire-door",
    ]  # ties: map order


def test_values_are_never_negative_and_sorted() -> None:
    lobby, lab, stairs = (OFFICE.vertex(v) for v in ("lobby", "lab", "stairs"))
    tasks = [("a", lobby, lab), ("b", stairs, lobby), ("c", OFFICE.vertex("storage"), lab)]
    r = fleet_voi(OFFICE, Knowledge(), tasks)
    vals = [s.value for s in r.switches]
    assert vals == sorted(vals, reverse=True) and min(vals) >= 0
    for s in r.switches:  # the definition, re-added from the report's own numbers
        p = s.p_open
        assert s.value == pytest.approx(
            r.fleet_expected_cost - (p * s.cost_if_open + (1 - p) * s.cost_if_closed)
        )
    assert "fleet expected cost" in render(r)


def test_the_cli_offline(capsys: pytest.CaptureFixture[str]) -> None:
    assert voi_main(["figure2", "--agent", "A:B", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["type"] == "voi" and doc["switches"][0]["value"] == pytest.approx(0.8)
    assert voi_main(["figure2", "--agent", "A:B", "--known", "C-D=closed"]) == 0
    assert "(no unknown switch)" in capsys.readouterr().out
    assert voi_main(["figure2", "--agent", "A:Z"]) == 2
    assert "error [unknown_vertex]" in capsys.readouterr().err
    assert voi_main(["figure2", "--agent", "A:B", "--known", "nope=open"]) == 2
    assert voi_main(["figure2"]) == 2

"""Field trials on a live service over zenoh (loopback), and the value-of-information key."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import pytest

from planner_svc.cli.trial import trial_main, voi_main
from planner_svc.client import PlannerClient
from planner_svc.fleet.sim import World
from planner_svc.fleet.voi import fleet_voi
from planner_svc.messages import VOI_DECODER, VoiReport
from planner_svc.model import Knowledge
from planner_svc.trial.fleetsim import simulate
from planner_svc.trial.harness import TrialOptions, memory_report
from planner_svc.trial.zport import ZenohPort

from .conftest import OFFICE, endpoint, running_service


def test_a_discovery_reroutes_a_walking_agent_over_zenoh(prefix: str) -> None:
    """A (a1) finds the storage door closed at its start; B (a0), already on its way there,
    receives a plan update and its next answer avoids the door it never saw."""
    w = World(OFFICE, (1 << OFFICE.switch_index("lab-door")) | (1 << OFFICE.switch_index("fire-door")))
    with running_service(prefix, {"office": OFFICE.spec}) as r:
        port = ZenohPort(r.agents, prefix, ["a0", "a1"])
        try:
            b, a = simulate(port, "office", w, [("a0", "lobby", "lab"), ("a1", "storage", "hall_w")])
        finally:
            port.close()
    assert b.updates == 1 and b.visited == ["lobby", "hall_w", "hall_e", "lab"] and b.cost == 50
    assert a.visited == ["storage", "hall_w"] and b.replans >= 1


def test_the_trial_command_over_zenoh_matches_the_reference(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "trial"
    assert trial_main(["--agents", "20", "--map", "office", "--seed", "3", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "fleet total, with sharing" in text and "a19" in text
    rep = json.loads((out / "report.json").read_text())
    ref = memory_report(OFFICE, "office", TrialOptions(agents=20, seed=3))
    assert rep["transport"] == "zenoh" and rep["shared"]["total"] == ref.shared.total
    assert rep["solo"]["total"] == ref.solo.total
    assert [a["route"] for a in rep["shared"]["agents"]] == [list(a.route) for a in ref.shared.agents]
    assert all(a["outcome"] == "arrived" for a in rep["shared"]["agents"])
    png = out / "trial.png"
    assert png.read_bytes()[:4] == b"\x89PNG"
    from planner_replay.check import check

    from planner_svc.record import open_recordings

    (rec,) = open_recordings(rep["recordings"])
    result = check(rec)
    assert result.ok, "\n".join(result.lines())


def test_value_of_information_on_the_live_key(prefix: str, capsys: pytest.CaptureFixture[str]) -> None:
    with (
        running_service(prefix) as r,
        PlannerClient(r.agents, "a", prefix=prefix, timeout=10) as a,
        PlannerClient(r.agents, "b", prefix=prefix, timeout=10) as b,
    ):
        a.assign("office", "lobby", "lab")
        a.next_action("lobby", [("yard-gate", False)])
        b.assign("office", "stairs", "storage")
        (reply,) = list(r.agents.get(f"{prefix}/voi/office", timeout=30))
        assert reply.ok is not None
        got = VOI_DECODER.decode(reply.ok.payload.to_bytes())
        assert isinstance(got, VoiReport) and got.knowledge_version == 1
        gate = OFFICE.switch_index("yard-gate")
        tasks = [("a", OFFICE.vertex("lobby"), OFFICE.vertex("lab"))]
        tasks.append(("b", OFFICE.vertex("stairs"), OFFICE.vertex("storage")))
        want = fleet_voi(OFFICE, Knowledge(1 << gate, 0), tasks, map_id="office", version=1)
        assert msgspec.json.encode(got) == msgspec.json.encode(want)
        assert {s.switch for s in got.switches} == {"lab-door", "storage-door", "fire-door"}
        assert got.switches[0].value > 0
        ep = endpoint(r.port)
        assert voi_main(["office", "--live", "--connect", ep, "--prefix", prefix, "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["switches"][0]["switch"] == got.switches[0].switch
        assert voi_main(["moon", "--live", "--connect", ep, "--prefix", prefix]) == 2
        assert "unknown_map" in capsys.readouterr().err

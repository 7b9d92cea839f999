"""``EngineConfig.max_search_bytes`` reaches the planners of the engine's jobs, is recorded with
a run and replayed (issue 15): ``planner-replay check`` reruns the plan jobs with the recorded
bound, and a configuration recorded before the field existed has no bound (0).

The bound here (4 KiB) is reached by ``ucto`` on the office map, so the bounded run's answers
differ from the unbounded one's (checked first: otherwise the replay test could not fail); its
1,000 rollouts' sampled worlds (one byte per switch each: 4,000 bytes on the office map's 4
switches) fit under it (over it they would be refused)."""

from __future__ import annotations

from pathlib import Path

import msgspec

from planner_svc.fleet.driver import SyncDriver
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.messages import AssignTask, NextAction, encode
from planner_svc.model import load_map
from planner_svc.planning.base import Plan
from planner_svc.planning.uct import UCTPolicy
from planner_svc.record import Recorder, RecordOptions, open_recordings
from planner_svc.record.format import canonical_config, config_from_json
from replay.check import check
from tests.paths import EXAMPLES

OFFICE = load_map(EXAMPLES / "office.json")
BOUND = 4096
PLANNER = "ucto:rollouts=1000"


def _config(bound: int) -> EngineConfig:
    return EngineConfig(
        default_planner=PLANNER, default_budget=1000, max_budget=10_000, max_search_bytes=bound
    )


def test_plan_jobs_carry_the_engines_bound_to_their_planner() -> None:
    for bound in (0, BOUND):
        d = SyncDriver(config=_config(bound), auto_plan=False)
        d.load("office", OFFICE.spec)
        assert d.request("r", AssignTask("office", "lobby", "lab")) is None  # (a job waits)
        job = d.engine.job(d.jobs[-1])
        assert job.search_bytes == bound
        plan = job.run()
        assert isinstance(plan, Plan) and isinstance(plan.policy, UCTPolicy)
        assert plan.policy.max_search_bytes == bound
        if bound:
            assert 0 < plan.policy.tree_bytes <= bound


def _run(bound: int) -> SyncDriver:
    d = SyncDriver(config=_config(bound))
    d.load("office", OFFICE.spec)
    d.request("a", AssignTask("office", "lobby", "lab"))
    d.request("b", AssignTask("office", "storage", "yard", seed=3))
    d.request("a", NextAction("lobby"))
    return d


def _record(d: SyncDriver, directory: Path, config: EngineConfig) -> None:
    rec = Recorder(directory, config, options=RecordOptions())
    for ev, outs in zip(d.events, d.outputs, strict=True):
        rec(ev, outs)
    rec.close()


def test_a_recorded_bound_replays_and_replay_uses_it(tmp_path: Path) -> None:
    bounded, free = _run(BOUND), _run(0)
    assert [encode(o) for outs in bounded.outputs for o in outs] != [
        encode(o) for outs in free.outputs for o in outs
    ]  # the bound changes this run's answers
    _record(bounded, tmp_path / "ok", bounded.engine.config)
    (rec,) = open_recordings([tmp_path / "ok"])
    report = check(rec)
    assert report.ok, "\n".join(report.lines())
    _record(bounded, tmp_path / "forged", _config(0))  # the same run, said to have had no bound
    (rec,) = open_recordings([tmp_path / "forged"])
    assert not check(rec).ok


def test_a_configuration_recorded_before_the_field_has_no_bound() -> None:
    text = canonical_config(_config(BOUND)).decode()
    assert f'"max_search_bytes":{BOUND}' in text
    old = config_from_json(text.replace(f',"max_search_bytes":{BOUND}', ""), None, "old")
    assert old.max_search_bytes == 0
    assert old == msgspec.structs.replace(_config(BOUND), max_search_bytes=0)
    assert config_from_json(text, None, "new").max_search_bytes == BOUND

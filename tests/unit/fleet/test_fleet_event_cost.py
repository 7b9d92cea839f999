"""Cost per event does not grow with the fleet (issue 15: ``Engine._expire`` scanned every map on
every event; a re-ask took 1.48x as long with 2,001 maps as with 80).  Timing is the benchmark's
(``benchmarks/bench_engine_scale.py``); here the work is counted: an event on one map looks at
no other map's knowledge, although every map holds a status whose lifetime is running."""

from __future__ import annotations

from collections import Counter
from typing import Any

import pytest

from planner_svc.fleet.driver import SyncDriver
from planner_svc.fleet.knowledge import SharedKnowledge
from planner_svc.messages import Action, AssignTask, NextAction, SwitchObs, SwitchReport, TaskAssigned
from planner_svc.model import load_map
from tests.paths import EXAMPLES

OFFICE = load_map(EXAMPLES / "office.json")
MAPS = 300


def test_an_event_on_one_map_reads_no_other_maps_knowledge(monkeypatch: pytest.MonkeyPatch) -> None:
    d = SyncDriver()
    for i in range(MAPS):
        d.load(f"m{i:03d}", OFFICE.spec)
        d.publish("scout", SwitchReport("yard-gate", True, at="yard", map=f"m{i:03d}", ttl_ns=10**15))
    assert isinstance(d.request("r", AssignTask("m000", "lobby", "lab")), TaskAssigned)
    touched: Counter[int] = Counter()
    for name in ("next_expiry", "expire"):
        original = getattr(SharedKnowledge, name)

        def counted(self: SharedKnowledge, *a: Any, _f: Any = original) -> Any:
            touched[id(self)] += 1
            return _f(self, *a)

        monkeypatch.setattr(SharedKnowledge, name, counted)
    seen = (SwitchObs("yard-gate", True),)
    for _ in range(20):  # re-asks at the start: answered from the plan
        assert isinstance(d.request("r", NextAction("lobby", seen)), Action)
    m0 = id(d.engine.maps["m000"].knowledge)
    assert set(touched) <= {m0}, f"{len(set(touched) - {m0})} other maps read per 20 events"

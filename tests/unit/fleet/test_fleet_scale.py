"""Cost per event independent of the fleet's size (issue 15): expiry by a heap keyed on time,
an ``unknown_map`` error that names a few maps, and status replies in pages."""

from __future__ import annotations

import pytest

from planner_svc.errors import InvalidRequest, LimitExceeded
from planner_svc.fleet.driver import SyncDriver
from planner_svc.fleet.engine import STATUS_PAGE
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.messages import (
    AssignTask,
    CancelTask,
    ErrorReply,
    SendKnowledge,
    SwitchReport,
    TaskAssigned,
    status_query,
)
from planner_svc.model import load_map
from tests.paths import EXAMPLES

OFFICE = load_map(EXAMPLES / "office.json")


def test_unknown_map_names_a_few_maps_and_how_many_more() -> None:
    d = SyncDriver()
    for i in range(40):
        d.load(f"m{i:02d}", OFFICE.spec)
    r = d.request("a", AssignTask("moon", "lobby", "lab"))
    assert isinstance(r, ErrorReply) and r.code == "unknown_map"
    assert r.message == "unknown map 'moon'; loaded maps: ['m00', 'm01', 'm02', 'm03', 'm04'] and 35 more"
    assert len(r.message) < 120


def test_expiry_forgets_each_map_when_its_lifetime_ends_in_map_order() -> None:
    d = SyncDriver()
    names = [f"m{i:03d}" for i in range(30)]
    for n in names:
        d.load(n, OFFICE.spec)
    t0 = d._time
    # map i learns yard-gate with a lifetime that ends at t0 + 100_000 + (i % 7) * 10_000
    ends = {}
    for i, n in enumerate(reversed(names)):
        now = d._time + 1_000  # (the driver's next event time)
        end = t0 + 100_000 + (i % 7) * 10_000
        d.publish("scout", SwitchReport("yard-gate", True, at="yard", map=n, ttl_ns=end - now))
        ends[n] = end
    seen: dict[str, int] = {}
    while d._time < t0 + 200_000:
        d._time += 5_000
        for o in d.publish("scout", SwitchReport("no-such-switch", True, map=names[0])):
            if isinstance(o, SendKnowledge) and o.update.expired:
                assert o.update.expired == ("yard-gate",)
                seen[o.update.map] = d._time
    # each map forgot it at the first event at or after its end (events every 5 us from t0)
    for n, end in ends.items():
        assert end <= seen[n] < end + 5_000 + 1_000, n
    # maps due at the same event come out in map id order
    by_time: dict[int, list[str]] = {}
    order = [
        o.update.map for outs in d.outputs for o in outs if isinstance(o, SendKnowledge) and o.update.expired
    ]
    for n in order:
        by_time.setdefault(seen[n], []).append(n)
    assert all(v == sorted(v) for v in by_time.values()) and len(order) == len(names)


def test_status_is_paged_and_counts_agents_by_state() -> None:
    d = SyncDriver(config=EngineConfig(max_status_agents=50))
    d.load("office", OFFICE.spec)
    ids = [f"r{i:03d}" for i in range(120)]
    for a in reversed(ids):
        assert isinstance(d.request(a, AssignTask("office", "lobby", "lab")), TaskAssigned)
    for a in ids[:20]:
        d.request(a, CancelTask())
    s = d.engine.status()
    assert s.agents_total == 120 and s.by_state == {"active": 100, "cancelled": 20}
    assert [a.agent for a in s.agents] == ids[: min(STATUS_PAGE, 50)]  # the default page
    pages = []
    offset = 0
    while True:
        page = d.engine.status(offset, 50)
        assert page.agents_offset == offset
        if not page.agents:
            break
        pages.extend(a.agent for a in page.agents)
        offset += len(page.agents)
    assert pages == ids
    assert [m.map for m in s.maps] == ["office"] and s.maps_total == 1
    with pytest.raises(LimitExceeded, match="max_status_agents"):
        d.engine.status(0, 51)
    with pytest.raises(InvalidRequest):
        d.engine.status(-1, 5)
    d.request(ids[0], CancelTask(release=True))
    after = d.engine.status(0, 1)
    assert after.agents_total == 119 and after.by_state["cancelled"] == 19 and after.agents[0].agent == ids[1]


def test_status_query_parameters() -> None:
    assert status_query("") == (0, None)
    assert status_query("offset=10;limit=5") == (10, 5)
    assert status_query("limit=7&offset=2") == (2, 7)
    for bad in ("offset=-1", "limit=x", "page=2", "limit=²", "limit=" + "9" * 13):
        with pytest.raises(InvalidRequest):
            status_query(bad)


def test_status_lists_a_bounded_number_of_maps() -> None:
    d = SyncDriver(config=EngineConfig(max_status_agents=3))
    for name in ("m5", "m1", "m4", "m2", "m3"):
        d.load(name, OFFICE.spec)
    s = d.engine.status()
    assert [m.map for m in s.maps] == ["m1", "m2", "m3"] and s.maps_total == 5

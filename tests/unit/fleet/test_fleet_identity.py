"""Identity lifecycle (issue 15): the ``max_agents`` cap counts agents with a slot; a slot is
freed when the task has ended and the agent has been silent for ``agent_idle_ns`` (event time),
or at once by ``CancelTask(release=True)``; ids have one length limit live, in records and in
replication."""

from __future__ import annotations

import msgspec
import pytest

from planner_svc.bus.keys import Keys
from planner_svc.errors import InvalidRequest
from planner_svc.fleet.driver import SyncDriver, output_bytes, replay
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.messages import (
    EVENT_DECODER,
    REPLICA_DECODER,
    AssignTask,
    CancelTask,
    ErrorReply,
    Inbound,
    Logged,
    NextAction,
    ReplicaEntry,
    TaskAssigned,
    TaskCancelled,
    encode,
)
from planner_svc.model import load_map
from planner_svc.names import MAX_ID
from planner_svc.record.format import config_from_json
from tests.paths import EXAMPLES

OFFICE = load_map(EXAMPLES / "office.json")
IDLE = 50_000  # ns; the driver's clock moves 1,000 ns per event


def driver(**config: int) -> SyncDriver:
    d = SyncDriver(config=EngineConfig(**config))  # type: ignore[arg-type]
    d.load("office", OFFICE.spec)
    return d


def code(answer: object) -> str:
    assert isinstance(answer, ErrorReply), answer
    return answer.code


def test_the_cap_is_a_limit_exceeded_error_naming_the_bound() -> None:
    d = driver(max_agents=2)
    assert isinstance(d.request("a", AssignTask("office", "lobby", "lab")), TaskAssigned)
    assert isinstance(d.request("b", AssignTask("office", "lobby", "lab")), TaskAssigned)
    r = d.request("c", AssignTask("office", "lobby", "lab"))
    assert code(r) == "limit_exceeded"
    assert isinstance(r, ErrorReply) and r.message.startswith("max_agents exceeded") and "3 > 2" in r.message
    # an agent that has a slot may re-assign
    assert isinstance(d.request("a", AssignTask("office", "storage", "lab")), TaskAssigned)


def test_an_ended_task_frees_its_slot_after_the_idle_time() -> None:
    d = driver(max_agents=2, agent_idle_ns=IDLE)
    for a in ("a", "b"):
        d.request(a, AssignTask("office", "lobby", "lab"))
    d.request("a", CancelTask())  # a ended; b's task is active
    assert code(d.request("c", AssignTask("office", "lobby", "lab"))) == "limit_exceeded"
    d._time += IDLE  # nothing from a or b meanwhile
    outs = d.apply_request("c", AssignTask("office", "lobby", "lab"))
    freed = [o for o in outs if isinstance(o, Logged) and o.code == "agent_freed"]
    assert [f.message.split(":")[0] for f in freed] == ["'a'"]  # b is silent too, but active
    assert any(isinstance(o.answer, TaskAssigned) for o in outs if hasattr(o, "answer"))
    assert d.engine.state_of("a") is None and d.engine.state_of("b") is not None
    assert code(d.request("a", NextAction("lobby"))) == "unknown_agent"


def test_a_request_restarts_the_idle_time() -> None:
    d = driver(max_agents=2, agent_idle_ns=IDLE)
    d.request("a", AssignTask("office", "lobby", "lab"))
    d.request("a", CancelTask())
    d._time += IDLE - 5_000
    assert isinstance(d.request("a", CancelTask()), TaskCancelled)  # (idempotent, and a sign of life)
    d._time += IDLE - 5_000
    d.request("x", NextAction("lobby"))  # (an unknown agent: time passes)
    assert d.engine.state_of("a") is not None
    d._time += 10_000
    d.request("x", NextAction("lobby"))
    assert d.engine.state_of("a") is None


def test_release_frees_the_slot_at_once_and_a_flood_of_ids_never_locks_the_cap() -> None:
    d = driver(max_agents=5, agent_idle_ns=0)  # (0: never freed by idleness)
    for i in range(200):  # forty times the cap, each id once
        a = f"flood-{i}"
        assert isinstance(d.request(a, AssignTask("office", "lobby", "lab")), TaskAssigned)
        c = d.request(a, CancelTask(release=True))
        assert isinstance(c, TaskCancelled) and c.state == "cancelled"
    assert len(d.engine.tasks) == 0 and d.engine.cache.held <= d.engine.config.plan_cache_bytes
    assert code(d.request("flood-0", NextAction("lobby"))) == "unknown_agent"
    assert isinstance(d.request("good", AssignTask("office", "lobby", "lab")), TaskAssigned)


def test_without_release_or_idle_time_the_slots_stay_taken() -> None:
    d = driver(max_agents=3, agent_idle_ns=0)
    for i in range(3):
        d.request(f"a{i}", AssignTask("office", "lobby", "lab"))
        d.request(f"a{i}", CancelTask())
    d._time += 10**12
    assert code(d.request("late", AssignTask("office", "lobby", "lab"))) == "limit_exceeded"


def test_a_run_with_freed_slots_replays_byte_for_byte() -> None:
    config = EngineConfig(max_agents=2, agent_idle_ns=IDLE)
    d = SyncDriver(config=config)
    d.load("office", OFFICE.spec)
    for i in range(6):
        d.request(f"r{i}", AssignTask("office", "lobby", "lab"))
        d.request(f"r{i}", CancelTask(release=i % 2 == 0))
        d._time += IDLE // 2
    events = [EVENT_DECODER.decode(encode(e)) for e in d.events]
    assert output_bytes(replay(events, config)) == output_bytes(d.outputs)
    assert any(isinstance(o, Logged) and o.code == "agent_freed" for outs in d.outputs for o in outs)


def test_one_id_length_limit_live_in_records_and_in_replication() -> None:
    ok, long = "a" * MAX_ID, "a" * (MAX_ID + 1)
    d = driver()
    assert isinstance(d.request(ok, AssignTask("office", "lobby", "lab")), TaskAssigned)
    assert code(d.request(long, AssignTask("office", "lobby", "lab"))) == "invalid_request"
    with pytest.raises(InvalidRequest):
        Keys().agent(long, "task")  # live: the key chunk is refused before anything is recorded
    event = Inbound(1, ok, CancelTask(), 3)
    assert EVENT_DECODER.decode(encode(event)) == event
    bad = encode(event).replace(ok.encode(), long.encode())
    with pytest.raises(msgspec.ValidationError):
        EVENT_DECODER.decode(bad)
    entry = ReplicaEntry(1, 1, ok, event)
    assert REPLICA_DECODER.decode(encode(entry)) == entry
    with pytest.raises(msgspec.ValidationError):
        REPLICA_DECODER.decode(encode(entry).replace(ok.encode(), long.encode()))


def test_recordings_made_before_the_bounds_replay_with_none_of_them() -> None:
    old = msgspec.json.encode(
        {"default_planner": "exact", "max_agents": 10_000, "plan_cache": 256, "semantics": 2}
    ).decode()
    c = config_from_json(old, None, "test")
    assert c.plan_cache_bytes == 0 and c.agent_idle_ns == 0
    new = config_from_json(msgspec.json.encode(EngineConfig()).decode(), None, "test")
    assert new == EngineConfig() and new.plan_cache_bytes > 0 and new.agent_idle_ns > 0

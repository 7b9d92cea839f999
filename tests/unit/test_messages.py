"""The wire contract: tags, strictness, defaults, round trips and schema-ability of every type."""

from __future__ import annotations

import typing

import msgspec
import pytest

from planner_svc import messages as m
from planner_svc.errors import MalformedMessage
from planner_svc.model import load_map
from planner_svc.schemagen import normalized_schema
from tests.paths import EXAMPLES

OFFICE = load_map(EXAMPLES / "office.json")

SUMMARY = m.PlanSummary(1, "exact", "solved", "lobby", 0, True, 44.95, 1.0, "A", 3, 100)
ACTION = m.Action(
    agent="r1",
    task=1,
    decision=2,
    kind="move",
    at="lobby",
    state="active",
    plan=1,
    planner="exact",
    map="office",
    knowledge_version=1,
    next_hop="yard",
    path=("lobby", "yard"),
    purpose="explore",
    path_cost=15.0,
    expected_cost=38.5,
    p_success=1.0,
    optimal=True,
    map_version="1",
)
SAMPLES: list[msgspec.Struct] = [
    m.AssignTask("office", "lobby", "lab", budget=10, observations=(m.SwitchObs("yard-gate", True),)),
    m.CancelTask("done"),
    m.NextAction("lobby", (m.SwitchObs("yard-gate", False),), task=3),
    m.SwitchReport("lab-door", False, at="hall_e", map="office", time_ns=5),
    m.TaskAssigned("r1", 1, 1, "active", "office", OFFICE.digest, 0, SUMMARY, "1"),
    ACTION,
    m.TaskCancelled("r1", 1, "cancelled"),
    m.ErrorReply("unknown_agent", "nope", "r1"),
    m.PlanUpdate("r1", 1, 2, "route_changed", ACTION),
    m.Notice("knowledge_conflict", "x", "r1"),
    m.KnowledgeUpdate("office", 2, (m.SwitchState("lab-door", False, "r1", 2, 7, "hall_e"),)),
    m.KnowledgeSnapshot("office", OFFICE.digest, 2, (m.SwitchState("lab-door", False, "r1", 2, 7),), 1),
    m.ServiceStatus("svc", "0.1", m.PROTOCOL, "serving", m.FleetStatus(1, 2, 3, 0, 0, (), ()), ("r1",), 0, 2),
    m.MapDocument("office", OFFICE.digest, OFFICE.spec),
    m.MapLoaded(1, "office", OFFICE.spec),
    m.Inbound(2, "r1", m.NextAction("lobby"), rid=4),
    m.PlanFinished(3, 1),
    m.SendReply(4, "r1", ACTION),
    m.SendUpdate("r1", m.Notice("x", "y")),
    m.SendKnowledge(m.KnowledgeUpdate("office", 1, ())),
    m.StartPlan(1, "r1", 1, "office", "lobby", "lab", "exact", 100, 0, "assign", ("a",), ("b",)),
    m.PlanDone("r1", 1, SUMMARY, True, 1),
    m.Logged("map_loaded", "ok"),
]


def _tagged(union: typing.Any) -> list[type]:
    return list(typing.get_args(union))


def test_every_union_member_has_a_unique_tag_on_the_type_field() -> None:
    tags: dict[str, type] = {}
    for union in (m.Request, m.Answer, m.Update, m.Event, m.Output):
        for cls in _tagged(union):
            info = msgspec.inspect.type_info(cls)
            assert isinstance(info, msgspec.inspect.StructType)
            assert info.tag_field == "type"
            assert isinstance(info.tag, str)
            assert tags.setdefault(info.tag, cls) is cls, f"tag {info.tag!r} used twice"
    for cls in (m.KnowledgeUpdate, m.KnowledgeSnapshot, m.ServiceStatus, m.MapDocument):
        tag = msgspec.inspect.type_info(cls).tag  # type: ignore[attr-defined]
        assert tags.setdefault(tag, cls) is cls


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda x: type(x).__name__)
def test_round_trip(msg: msgspec.Struct) -> None:
    data = m.encode(msg)
    assert msgspec.json.decode(data, type=type(msg)) == msg
    assert m.encode(msgspec.json.decode(data, type=type(msg))) == data


def test_released_encodings_are_pinned() -> None:
    # Written by hand from the contract: changing these bytes breaks agents and recordings.
    assert m.encode(m.NextAction("lobby")) == b'{"type":"next","at":"lobby"}'
    assert m.encode(m.AssignTask("office", "lobby", "lab")) == (
        b'{"type":"assign","map":"office","start":"lobby","goal":"lab"}'
    )
    assert m.encode(m.SwitchReport("lab-door", True)) == b'{"type":"report","switch":"lab-door","open":true}'
    assert (
        m.encode(m.ErrorReply("unknown_agent", "x"))
        == b'{"type":"error","code":"unknown_agent","message":"x"}'
    )
    assert m.encode(m.PlanFinished(5, 2)) == b'{"type":"plan_finished","time_ns":5,"job":2}'


def test_unions_decode_by_tag() -> None:
    assert isinstance(m.decode(m.TASK_DECODER, b'{"type":"cancel"}', "task"), m.CancelTask)
    got = m.decode(m.EVENT_DECODER, m.encode(m.Inbound(1, "r1", m.CancelTask())), "event")
    assert got == m.Inbound(1, "r1", m.CancelTask())
    assert m.decode(m.NEXT_DECODER, b'{"at":"x"}', "next") == m.NextAction("x")  # tag optional alone


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        (b"", "empty payload"),
        (b"{", "malformed"),
        (b'{"type":"next","at":"x","observation":[]}', "unknown field `observation`"),
        (b'{"type":"next"}', "missing required field `at`"),
        (b'{"type":"next","at":""}', "length >= 1"),
        (b'{"type":"next","at":"x","observations":[{"switch":"s","open":"yes"}]}', "Expected `bool`"),
        (b"[1, 2]", "Expected `object`"),
    ],
)
def test_malformed_requests_are_typed_errors(data: bytes, needle: str) -> None:
    with pytest.raises(MalformedMessage) as info:
        m.decode(m.NEXT_DECODER, data, "next-action request")
    assert info.value.code == "malformed"
    assert "next-action request" in info.value.message
    if needle != "malformed":
        assert needle in info.value.message


def test_budget_must_be_positive() -> None:
    with pytest.raises(MalformedMessage, match=">= 1"):
        m.decode(m.TASK_DECODER, b'{"type":"assign","map":"m","start":"a","goal":"b","budget":0}', "task")


def test_answers_tolerate_fields_from_a_newer_service() -> None:
    data = m.encode(ACTION)[:-1] + b',"added_later":{"x":1}}'
    assert m.decode(m.ANSWER_DECODER, data, "answer") == ACTION


def test_defaults_are_omitted() -> None:
    enc = msgspec.json.decode(m.encode(m.TaskCancelled("r1", 1, "cancelled")))
    assert enc == {"type": "cancelled", "agent": "r1", "task": 1, "state": "cancelled"}
    assert b"null" not in m.encode(ACTION)


PROPOSED_SCHEMAS = {  # the entries proposed for planner_svc.schemagen.SCHEMAS
    "bus_task_request": m.TaskRequest,
    "bus_next_request": m.NextAction,
    "bus_report": m.SwitchReport,
    "bus_answer": m.Answer,
    "bus_update": m.Update,
    "bus_knowledge": m.KnowledgeUpdate | m.KnowledgeSnapshot,
    "bus_status": m.ServiceStatus,
    "bus_map": m.MapDocument,
    "engine_event": m.Event,
    "engine_output": m.Output,
}


@pytest.mark.parametrize("name", sorted(PROPOSED_SCHEMAS))
def test_every_message_family_has_a_foxglove_schema(name: str) -> None:
    schema = normalized_schema(PROPOSED_SCHEMAS[name])
    assert schema["type"] == "object"
    assert "type" in schema["properties"]

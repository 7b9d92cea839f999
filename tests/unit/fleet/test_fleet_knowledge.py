"""Shared knowledge: versions, duplicates, conflicts and provenance."""

from __future__ import annotations

import pytest

from planner_svc.fleet.knowledge import SharedKnowledge, conflicts_with
from planner_svc.model import Knowledge, load_map
from tests.paths import EXAMPLES

G = load_map(EXAMPLES / "office.json")  # switches: 0 lab-door, 1 storage-door, 2 yard-gate, 3 fire-door


def test_learning_bumps_the_version_once_per_merge() -> None:
    k = SharedKnowledge(G)
    m = k.merge([(2, True), (0, False)], "r1", G.vertex("lobby"), 10)
    assert m.learnt == (0, 2)
    assert (k.known, k.on, k.version) == (0b101, 0b100, 1)
    m = k.merge([(1, True)], "r2", -1, 20)
    assert (m.learnt, k.version) == ((1,), 2)
    assert k.knowledge == Knowledge(0b111, 0b110)


def test_duplicates_are_idempotent() -> None:
    k = SharedKnowledge(G)
    k.merge([(0, False)], "r1", -1, 1)
    m = k.merge([(0, False)], "r2", -1, 2)
    assert (m.learnt, m.duplicates, m.conflicts, k.version) == ((), 1, (), 1)
    assert k.provenance[0].source == "r1"  # the first report keeps the provenance


def test_conflicts_are_not_applied_but_counted_and_returned() -> None:
    k = SharedKnowledge(G)
    k.merge([(3, True)], "r1", G.vertex("yard"), 5)
    m = k.merge([(3, False), (1, True)], "r2", -1, 6)
    assert m.learnt == (1,)
    assert len(m.conflicts) == 1
    c = m.conflicts[0]
    assert (c.switch, c.reported, c.source, c.known_by.source, c.known_by.version) == (
        3,
        False,
        "r2",
        "r1",
        1,
    )
    assert k.on >> 3 & 1 == 1  # first observation stands
    assert k.conflicts == 1
    assert conflicts_with(k.knowledge, [(3, False), (1, True), (0, True)]) == [3]


def test_states_are_in_index_order_with_provenance() -> None:
    k = SharedKnowledge(G)
    k.merge([(2, False)], "r9", G.vertex("lobby"), 42)
    k.merge([(0, True)], "r1", -1, 43)
    states = k.states()
    assert [s.switch for s in states] == ["lab-door", "yard-gate"]
    assert states[1].open is False and states[1].at == "lobby" and states[1].time_ns == 42
    assert states[1].version == 1 and states[0].version == 2 and states[0].at is None


def test_unknown_policy_is_rejected() -> None:
    with pytest.raises(ValueError, match="policy"):
        SharedKnowledge(G, policy="loudest")  # (first and latest are the policies)

"""The shared-knowledge rules of :mod:`planner_svc.fleet.knowledge`, one by one (no engine).

Office switches by index: 0 lab-door (hall_e - lab), 1 storage-door, 2 yard-gate (lobby - yard),
3 fire-door (yard -> workshop).
"""

from __future__ import annotations

import pytest

from planner_svc.fleet.knowledge import CONFLICT_LOG, SharedKnowledge, consistent
from planner_svc.model import Knowledge, load_map
from tests.paths import EXAMPLES

G = load_map(EXAMPLES / "office.json")
LOBBY, HALL_E = G.vertex("lobby"), G.vertex("hall_e")


def test_provenance_names_source_vertex_time_version() -> None:
    k = SharedKnowledge(G)
    k.merge([(2, False)], "r1", LOBBY, 42, now_ns=50)
    p = k.provenance[2]
    assert (p.source, p.at, p.time_ns, p.version, p.expires_ns) == ("r1", LOBBY, 42, 1, None)
    (st,) = k.states()
    assert (st.switch, st.open, st.source, st.at, st.time_ns, st.version) == (
        "yard-gate",
        False,
        "r1",
        "lobby",
        42,
        1,
    )


def test_duplicates_are_idempotent_under_both_policies() -> None:
    for policy in ("first", "latest"):
        k = SharedKnowledge(G, policy)
        k.merge([(0, True)], "r1", HALL_E, 1)
        before = (k.known, k.on, k.version, k.provenance[0], k.conflicts)
        for _ in range(3):
            m = k.merge([(0, True)], "r2", HALL_E, 9)
            assert (m.learnt, m.changed, m.conflicts, m.duplicates) == ((), (), (), 1)
        assert (k.known, k.on, k.version, k.provenance[0], k.conflicts) == before, policy


def test_first_policy_keeps_the_known_status_and_records_the_conflict() -> None:
    k = SharedKnowledge(G)
    k.merge([(0, True)], "r1", HALL_E, 1)
    m = k.merge([(0, False), (1, True)], "r2", -1, 2)
    assert m.learnt == (1,) and m.changed == ()
    (c,) = m.conflicts
    assert (c.switch, c.reported, c.source, c.outcome, c.known_by.source, c.version) == (
        0,
        False,
        "r2",
        "kept",
        "r1",
        2,
    )
    assert k.on & 1 == 1 and k.conflicts == 1
    (rec,) = k.recent_conflicts()
    assert (rec.switch, rec.outcome, rec.known_source, rec.known_version) == ("lab-door", "kept", "r1", 1)


def test_latest_policy_applies_a_contradiction_with_a_new_version_and_provenance() -> None:
    k = SharedKnowledge(G, "latest")
    k.merge([(0, True)], "r1", HALL_E, 10)
    m = k.merge([(0, False)], "r2", G.vertex("lab"), 20)
    assert m.changed == (0,) and m.learnt == () and m.updated == (0,)
    assert (k.on & 1, k.version, k.provenance[0].source, k.provenance[0].version) == (0, 2, "r2", 2)
    (c,) = m.conflicts
    assert (c.outcome, c.known_by.source, c.known_by.version, c.version) == ("applied", "r1", 1, 2)
    assert k.knowledge == Knowledge(0b1, 0b0)


def test_latest_policy_ignores_a_stale_report_of_the_same_source() -> None:
    k = SharedKnowledge(G, "latest")
    k.merge([(2, False)], "r1", LOBBY, 100)
    m = k.merge([(2, True)], "r1", LOBBY, 50)  # r1's own older observation, delivered late
    assert m.changed == () and m.conflicts[0].outcome == "stale" and k.version == 1
    assert k.on >> 2 & 1 == 0
    # another source's report is not stale whatever its clock says: engine order decides
    m = k.merge([(2, True)], "r2", LOBBY, 10)
    assert m.changed == (2,) and m.conflicts[0].outcome == "applied" and k.version == 2


def test_lifetimes_expire_at_event_times_and_bump_the_version_once() -> None:
    k = SharedKnowledge(G, "latest")
    k.merge([(0, True), (3, False)], "r1", -1, 5, now_ns=100, ttl_ns={0: 50, 3: 80})
    k.merge([(2, True)], "r1", LOBBY, 5, now_ns=100)  # no lifetime: never expires
    assert k.next_expiry() == 150 and k.provenance[0].expires_ns == 150
    assert k.expire(149) == () and k.version == 2
    assert k.expire(150) == (0,) and k.version == 3
    assert k.expire(500) == (3,) and k.version == 4
    assert k.known == 0b100 and k.next_expiry() is None and k.expire(10**12) == ()
    assert 0 not in k.provenance and k.knowledge == Knowledge(0b100, 0b100)


def test_a_reobservation_with_a_lifetime_extends_the_expiry_only_later() -> None:
    k = SharedKnowledge(G)
    k.merge([(0, True)], "r1", HALL_E, 0, now_ns=0, ttl_ns={0: 100})
    m = k.merge([(0, True)], "r2", HALL_E, 60, now_ns=60, ttl_ns={0: 100})
    assert (m.duplicates, m.refreshed, k.version) == (1, 1, 1)
    assert k.provenance[0].source == "r1" and k.provenance[0].expires_ns == 160
    m = k.merge([(0, True)], "r3", HALL_E, 61, now_ns=61, ttl_ns={0: 10})  # earlier: no change
    assert m.refreshed == 0 and k.provenance[0].expires_ns == 160
    assert k.expire(159) == () and k.expire(160) == (0,)


def test_a_forgotten_switch_is_learnt_again_as_new() -> None:
    k = SharedKnowledge(G)
    k.merge([(1, False)], "r1", -1, 0, ttl_ns={1: 10})
    k.expire(10)
    m = k.merge([(1, True)], "r2", -1, 20)  # not a conflict: nothing is known any more
    assert m.learnt == (1,) and m.conflicts == () and k.provenance[1].expires_ns is None


def test_rejected_reports_are_recorded_and_the_log_is_bounded() -> None:
    k = SharedKnowledge(G)
    k.merge([(0, True)], "r1", HALL_E, 1)
    for i in range(CONFLICT_LOG + 5):
        k.reject([(0, False)], f"r{i}", HALL_E, 10 + i)
    assert k.conflicts == CONFLICT_LOG + 5 and len(k.log) == CONFLICT_LOG
    assert k.recent_conflicts()[-1].source == f"r{CONFLICT_LOG + 4}"
    assert k.on & 1 == 1 and k.version == 1


def test_consistent_compares_only_the_basis() -> None:
    basis = Knowledge(0b011, 0b001)
    assert consistent(Knowledge(0b111, 0b101), basis)
    assert not consistent(Knowledge(0b111, 0b111), basis)  # switch 1 changed
    assert not consistent(Knowledge(0b101, 0b101), basis)  # switch 1 forgotten


def test_an_unknown_policy_is_a_value_error() -> None:
    with pytest.raises(ValueError, match="conflict policy"):
        SharedKnowledge(G, policy="loudest")


def test_the_new_wire_fields_have_defaults_and_old_encodings_stand() -> None:
    from planner_svc import messages as m

    assert m.encode(m.SwitchObs("lab-door", True)) == b'{"switch":"lab-door","open":true}'
    assert m.encode(m.SwitchReport("lab-door", True)) == b'{"type":"report","switch":"lab-door","open":true}'
    assert (
        m.encode(m.KnowledgeUpdate("office", 1, ()))
        == b'{"type":"knowledge","map":"office","version":1,"changed":[]}'
    )
    old = b'{"type":"next","at":"lobby","observations":[{"switch":"lab-door","open":false}]}'
    assert m.decode(m.NEXT_DECODER, old, "next").observations[0].ttl_ns is None
    with_ttl = m.decode(m.NEXT_DECODER, old.replace(b"false}", b'false,"ttl_ns":5}'), "next")
    assert with_ttl.observations[0].ttl_ns == 5
    with pytest.raises(m.MalformedMessage, match=">= 1"):
        m.decode(m.REPORT_DECODER, b'{"switch":"s","open":true,"ttl_ns":0}', "report")

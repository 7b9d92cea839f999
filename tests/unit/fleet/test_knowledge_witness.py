"""Conflict policy ``witness`` (issue 16, item 4): knowledge that one liar cannot poison.

Office map (``planner_svc/examples/office.json``): lobby - hall_w 10, hall_w - hall_e 20,
hall_e - stairs 10, stairs - workshop 20, workshop - lab 10; switches by index: 0 lab-door
(hall_e - lab 20, p 0.5), 1 storage-door (storage - lab 20), 2 yard-gate (lobby - yard),
3 fire-door (yard -> workshop).  Costs below are worked out by hand from these numbers.

The exhaustive part runs every sequence of reports by two honest sources and one liar on one
switch and checks properties stated independently of the implementation (what the honest
agents must be able to rely on), not the implementation's own bookkeeping.
"""

from __future__ import annotations

import itertools
from typing import Any

import pytest

from planner_svc.fleet.driver import SyncDriver, output_bytes, replay
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.fleet.knowledge import DISTRUST_AFTER, SharedKnowledge
from planner_svc.messages import (
    EVENT_DECODER,
    Action,
    AssignTask,
    ErrorReply,
    Logged,
    NextAction,
    Notice,
    SendKnowledge,
    SwitchObs,
    SwitchReport,
    TaskAssigned,
    encode,
)
from planner_svc.model import load_map
from tests.paths import EXAMPLES

OFFICE = load_map(EXAMPLES / "office.json")
HALL_E, LAB = OFFICE.vertex("hall_e"), OFFICE.vertex("lab")
LAB_DOOR = 0


def office(policy: str | None = None, **kw: Any) -> SyncDriver:
    config = EngineConfig() if policy is None else EngineConfig(conflict_policy=policy)
    d = SyncDriver(config=config, **kw)
    d.load("office", OFFICE.spec)
    return d


def lie(d: SyncDriver, switch: str = "lab-door", is_open: bool = False) -> list[Any]:
    """Mallory, who has no task and stands nowhere near, says the door is ``is_open``."""
    return d.publish("mallory", SwitchReport(switch, is_open, map="office", at="lab"))


def door(d: SyncDriver, switch: str = "lab-door") -> bool | None:
    snap = d.engine.knowledge_snapshot("office")
    return next((s.open for s in snap.switches if s.switch == switch), None)


# --- the scenario ---------------------------------------------------------------------


def test_witness_is_the_default_for_new_configurations() -> None:
    assert EngineConfig().conflict_policy == "witness"


def test_under_first_one_forged_report_poisons_the_door_for_the_agent_standing_there() -> None:
    """What the issue saw (kept as policy ``first`` for recordings that name it)."""
    d = office("first")
    lie(d)
    a = d.request("b", AssignTask("office", "hall_e", "lab", observations=(SwitchObs("lab-door", True),)))
    assert isinstance(a, ErrorReply) and a.code == "knowledge_conflict"


def test_the_agent_at_the_door_outranks_a_forged_report_and_the_liar_is_struck() -> None:
    d = office()
    lie(d)
    assert door(d) is False  # learnt: nobody knew better
    a = d.request("b", AssignTask("office", "hall_e", "lab", observations=(SwitchObs("lab-door", True),)))
    assert isinstance(a, TaskAssigned), a
    b1 = d.request("b", NextAction("hall_e"))
    assert isinstance(b1, Action) and b1.path == ("hall_e", "lab") and b1.expected_cost == 20
    assert door(d) is True
    snap = d.engine.knowledge_snapshot("office")
    (c,) = snap.recent_conflicts
    assert (c.source, c.known_source, c.outcome, c.reported) == ("b", "mallory", "applied", True)
    assert d.engine.maps["office"].knowledge.strikes == {"mallory": 1}
    assert snap.distrusted == ()


def test_on_the_way_the_honest_agent_is_not_refused_and_plans_with_what_it_sees() -> None:
    """B walks lobby -> stairs past the lab door, which mallory said was shut; at hall_e B sees
    it open and asks for the lab: answered through the door, not ``knowledge_conflict``."""
    d = office()
    lie(d)
    assert isinstance(d.request("b", AssignTask("office", "lobby", "stairs")), TaskAssigned)
    b1 = d.request("b", NextAction("lobby", (SwitchObs("yard-gate", False),)))
    assert isinstance(b1, Action) and b1.path == ("lobby", "hall_w", "hall_e", "stairs")
    b2 = d.request("b", NextAction("hall_e", (SwitchObs("lab-door", True),)))
    assert isinstance(b2, Action), b2
    assert door(d) is True


def test_the_liar_repeating_itself_is_distrusted_and_then_teaches_nothing() -> None:
    d = office()
    lie(d)
    d.request("b", AssignTask("office", "hall_e", "lab", observations=(SwitchObs("lab-door", True),)))
    outs = lie(d)  # again, against the witness: kept, struck at once
    assert door(d) is True
    logged = [o for o in outs if isinstance(o, Logged) and o.code == "source_distrusted"]
    assert len(logged) == 1 and "'mallory'" in logged[0].message
    assert d.engine.knowledge_snapshot("office").distrusted == ("mallory",)
    assert not [o for o in outs if isinstance(o, SendKnowledge)]
    outs = lie(d, "storage-door", False)  # an unknown door: not learnt from a distrusted source
    assert door(d, "storage-door") is None and not [o for o in outs if isinstance(o, SendKnowledge)]
    (n,) = d.updates("mallory")[-1:]
    assert isinstance(n, Notice) and "distrusted" in n.message
    d.publish("scout", SwitchReport("storage-door", True, map="office"))  # an honest remote report
    assert door(d, "storage-door") is True
    lie(d, "storage-door", False)  # a distrusted word against a trusted one: kept
    assert door(d, "storage-door") is True


def test_two_remote_words_against_each_other_leave_the_door_unknown() -> None:
    d = office()
    d.publish("scout", SwitchReport("lab-door", True, map="office"))
    outs = lie(d)
    assert door(d) is None
    (k,) = [o.update for o in outs if isinstance(o, SendKnowledge)]
    assert k.expired == ("lab-door",) and k.changed == ()
    assert d.engine.knowledge_snapshot("office").recent_conflicts[-1].outcome == "contested"
    # then B stands there: its observation settles it, and the one who lied is struck
    d.request("b", AssignTask("office", "hall_e", "lab", observations=(SwitchObs("lab-door", True),)))
    assert door(d) is True and d.engine.maps["office"].knowledge.strikes == {"mallory": 1}


def test_an_agent_confirming_a_door_makes_it_a_witness_s_status() -> None:
    """A scout's remote word, confirmed by B standing there: a later remote lie is kept and
    struck, not a tie of two remote words (which would forget the door)."""
    d = office()
    d.publish("scout", SwitchReport("lab-door", True, map="office"))
    d.request("b", AssignTask("office", "hall_e", "lab", observations=(SwitchObs("lab-door", True),)))
    lie(d)
    assert door(d) is True
    assert d.engine.knowledge_snapshot("office").recent_conflicts[-1].outcome == "kept"
    assert d.engine.maps["office"].knowledge.strikes == {"mallory": 1}


def test_two_agents_at_the_door_strike_an_agent_that_lied_there() -> None:
    """Mallory has a task through the lab door and says at hall_e that it is shut; B and C,
    standing there after it, see it open: the second confirmation strikes mallory."""
    d = office()
    seen = (SwitchObs("lab-door", False),)
    assert isinstance(
        d.request("mallory", AssignTask("office", "hall_e", "lab", observations=seen)), TaskAssigned
    )
    for agent in ("b", "c"):
        d.request(agent, AssignTask("office", "hall_e", "lab", observations=(SwitchObs("lab-door", True),)))
    assert door(d) is True
    assert d.engine.maps["office"].knowledge.strikes == {"mallory": 1}


def test_a_run_with_a_liar_replays_byte_for_byte_and_the_policy_is_recorded() -> None:
    d = office()
    lie(d)
    d.request("b", AssignTask("office", "hall_e", "lab", observations=(SwitchObs("lab-door", True),)))
    d.request("b", NextAction("hall_e"))
    lie(d)
    lie(d, "storage-door")
    events = [EVENT_DECODER.decode(encode(e)) for e in d.events]
    assert output_bytes(replay(events, EngineConfig())) == output_bytes(d.outputs)
    assert output_bytes(replay(events, EngineConfig(conflict_policy="first"))) != output_bytes(d.outputs)


def test_a_configuration_recorded_without_a_policy_replays_as_first() -> None:
    from planner_svc.record.format import config_from_json

    assert config_from_json('{"semantics":2}', None, "test").conflict_policy == "first"
    assert config_from_json('{"conflict_policy":"witness"}', None, "test").conflict_policy == "witness"


# --- every sequence on one switch -------------------------------------------------------------

HONEST = ("h1", "h2")
MOVES = [(src, direct) for src in (*HONEST, "liar") for direct in (True, False)]


def _run(truth: bool, seq: tuple[tuple[str, bool], ...]) -> list[tuple[int, int, dict[str, int]]]:
    """Merge ``seq`` (source, direct) into fresh knowledge; the honest sources report ``truth``,
    the liar the opposite.  Returns ``(known, on, strikes)`` after each report."""
    k = SharedKnowledge(OFFICE, "witness")
    states = []
    for t, (src, direct) in enumerate(seq):
        said = truth if src in HONEST else not truth
        k.merge([(LAB_DOOR, said)], src, HALL_E if direct else -1, t, direct=direct)
        states.append((k.known & 1, k.on & 1, dict(k.strikes)))
    return states


@pytest.mark.parametrize("truth", [True, False])
def test_every_sequence_of_five_reports_by_two_honest_sources_and_a_liar(truth: bool) -> None:
    checked = 0
    for n in range(1, 6):
        for seq in itertools.product(MOVES, repeat=n):
            states = _run(truth, seq)
            assert states == _run(truth, seq), "not deterministic"
            liar_direct = 0  # liar's direct reports so far
            honest_witness = False  # an honest direct report so far
            for i, ((src, direct), (known, on, strikes)) in enumerate(zip(seq, states, strict=True)):
                before = states[i - 1][2] if i else {}
                liar_trusted = before.get("liar", 0) < DISTRUST_AFTER
                said = truth if src in HONEST else not truth
                # 1. the agent at the door plans with what it sees (unless it is distrusted)
                if direct and before.get(src, 0) < DISTRUST_AFTER:
                    assert known and bool(on) == said, (seq[: i + 1], states[i])
                # 2. an honest source is struck only once the liar has claimed to stand at the door
                for h in HONEST:
                    if strikes.get(h, 0) > before.get(h, 0):
                        assert liar_direct or (src, direct) == ("liar", True), (seq[: i + 1], strikes)
                # 3. once distrusted, nothing the liar says changes what is known
                if src == "liar" and not liar_trusted and i:
                    assert (known, on) == states[i - 1][:2], seq[: i + 1]
                # 4. hearsay against an honest witness is struck at once (while trusted)
                if src == "liar" and not direct and honest_witness and liar_direct == 0 and liar_trusted:
                    assert strikes.get("liar", 0) == before.get("liar", 0) + 1, seq[: i + 1]
                liar_direct += src == "liar" and direct
                honest_witness |= src in HONEST and direct
                # 5. a liar who never stands at the door cannot undo an honest witness
                if honest_witness and liar_direct == 0:
                    assert known and bool(on) == truth, (seq[: i + 1], states[i])
                # 6. with honest sources only, nobody is struck and only the truth is known
                if "liar" not in {s for s, _ in seq[: i + 1]}:
                    assert strikes == {} and (not known or bool(on) == truth)
            checked += 1
    assert checked == sum(6**n for n in range(1, 6))


def test_a_liar_at_the_door_is_struck_when_two_witnesses_contradict_it() -> None:
    states = _run(True, (("liar", True), ("h1", True), ("h2", True)))
    assert states[1][2] == {} and states[2][2] == {"liar": 1}
    states = _run(True, (("liar", True), ("h1", True), ("liar", True), ("h2", True), ("h1", True)))
    assert states[-1][2].get("liar", 0) >= 1 and states[-1][1] == 1


def test_claims_per_switch_are_bounded_and_the_oldest_go_first() -> None:
    """``CLAIMS_KEPT``: 40 sources reporting one door keep the latest 32 claims, not 40."""
    from planner_svc.fleet.knowledge import CLAIMS_KEPT

    k = SharedKnowledge(OFFICE, "witness")
    sources = [f"s{i:02d}" for i in range(CLAIMS_KEPT + 8)]
    for t, src in enumerate(sources):
        k.merge([(LAB_DOOR, True)], src, -1, t)
    assert list(k.claims[LAB_DOOR]) == sources[-CLAIMS_KEPT:]


# --- limits: the strikes table is bounded; trust recovers ------------------------------------

STORAGE_DOOR, YARD_GATE = 1, 2


def _struck_at_once(k: SharedKnowledge, source: str, t: int) -> None:
    """``source`` contradicts the witnessed open lab door from afar: one strike at once."""
    k.merge([(LAB_DOOR, False)], source, -1, t)


def test_the_strikes_table_is_bounded_and_the_least_struck_oldest_go_first() -> None:
    from planner_svc.fleet.knowledge import MAX_SOURCES

    k = SharedKnowledge(OFFICE, "witness")
    k.merge([(LAB_DOOR, True)], "w", HALL_E, 0, direct=True)
    bad = [f"bad{i}" for i in range(10)]
    for i, src in enumerate(bad * DISTRUST_AFTER):
        _struck_at_once(k, src, 1 + i)
    once = [f"s{i:04d}" for i in range(MAX_SOURCES + 50)]
    for i, src in enumerate(once):
        _struck_at_once(k, src, 100 + i)
        assert len(k.strikes) <= MAX_SOURCES
    # expected from the rule alone: the distrusted stay; of the once-struck, the newest fill the rest
    assert set(k.strikes) == set(bad) | set(once[-(MAX_SOURCES - len(bad)) :])
    assert k.distrusted_sources() == tuple(sorted(bad))
    assert k.trusted("w") and k.trusted(once[0])  # forgotten: a clean slate (the price of the bound)


def test_a_distrusted_source_whose_news_witnesses_confirm_is_trusted_again() -> None:
    k = SharedKnowledge(OFFICE, "witness")
    k.merge([(LAB_DOOR, True)], "w", HALL_E, 0, direct=True)
    for t in (1, 2):
        _struck_at_once(k, "x", t)
    assert not k.trusted("x")
    # x, standing at the storage door, is the first to tell the fleet it is open; h1 confirms
    k.merge([(STORAGE_DOOR, True)], "x", LAB, 3, direct=True)
    m = k.merge([(STORAGE_DOOR, True)], "h1", LAB, 4, direct=True)
    assert k.strikes["x"] == DISTRUST_AFTER and k.credits["x"] == 1 and m.forgiven == ()
    # the same news confirmed again, or repeated by x and confirmed, earns nothing more
    k.merge([(STORAGE_DOOR, True)], "h2", LAB, 5, direct=True)
    k.merge([(STORAGE_DOOR, True)], "x", LAB, 6, direct=True)
    k.merge([(STORAGE_DOOR, True)], "h1", LAB, 7, direct=True)
    assert k.credits["x"] == 1
    # an echo of what someone else told first earns nothing either
    k.merge([(YARD_GATE, True)], "h1", OFFICE.vertex("lobby"), 8, direct=True)
    k.merge([(YARD_GATE, True)], "x", OFFICE.vertex("lobby"), 9, direct=True)
    k.merge([(YARD_GATE, True)], "h2", OFFICE.vertex("lobby"), 10, direct=True)
    assert k.credits["x"] == 1
    # the second piece of news confirmed: one strike remitted, x is trusted again (said once)
    k.merge([(3, True)], "x", OFFICE.vertex("yard"), 11, direct=True)
    m = k.merge([(3, True)], "h2", OFFICE.vertex("yard"), 12, direct=True)
    assert m.forgiven == ("x",) and k.strikes["x"] == DISTRUST_AFTER - 1 and k.trusted("x")
    assert "x" not in k.credits


def test_a_new_strike_cancels_the_credits_towards_a_remission() -> None:
    k = SharedKnowledge(OFFICE, "witness")
    k.merge([(LAB_DOOR, True)], "w", HALL_E, 0, direct=True)
    _struck_at_once(k, "x", 1)
    k.merge([(STORAGE_DOOR, True)], "x", LAB, 2, direct=True)
    k.merge([(STORAGE_DOOR, True)], "h1", LAB, 3, direct=True)
    assert k.credits["x"] == 1
    _struck_at_once(k, "x", 4)
    assert k.strikes["x"] == 2 and "x" not in k.credits and not k.trusted("x")


def test_a_liar_that_keeps_lying_never_recovers() -> None:
    """Lies are never confirmed, so they earn no credit: strikes only grow."""
    k = SharedKnowledge(OFFICE, "witness")
    k.merge([(LAB_DOOR, True)], "w", HALL_E, 0, direct=True)
    for t in range(1, 20):
        _struck_at_once(k, "liar", t)
        k.merge([(LAB_DOOR, True)], f"h{t}", HALL_E, 100 + t, direct=True)
    assert k.strikes["liar"] == 19 and "liar" not in k.credits


def test_trial_defaults_to_serves_policy() -> None:
    from planner_svc.cli import replica
    from planner_svc.cli.serve import serve_parser
    from planner_svc.cli.trial import trial_parser
    from planner_svc.trial.harness import TrialOptions

    serve_default = serve_parser().parse_args([]).conflict_policy
    assert serve_default == "witness"
    assert TrialOptions().policy == serve_default
    assert trial_parser().parse_args([]).policy == serve_default
    argv = ["--connect", "tcp/127.0.0.1:1", "--prefix", "p", "--id", "r"]
    assert replica.parser().parse_args(argv).policy == serve_default


def test_the_engine_says_in_its_log_when_a_distrusted_source_is_trusted_again() -> None:
    """The rule's outcome (``Merge.forgiven``) reaches the log, once, naming the source."""
    d = office()
    lie(d)
    d.request("b", AssignTask("office", "hall_e", "lab", observations=(SwitchObs("lab-door", True),)))
    lie(d)
    assert d.engine.knowledge_snapshot("office").distrusted == ("mallory",)
    outs: list[Any] = []
    for door_id, at, witness in (("storage-door", "lab", "h1"), ("fire-door", "yard", "h2")):
        for who in ("mallory", witness):  # mallory, standing at the door, tells first; confirmed
            seen = (SwitchObs(door_id, True),)
            outs += d.apply_request(who, AssignTask("office", at, "lobby", observations=seen))
    logged = [o for o in outs if isinstance(o, Logged) and o.code == "source_trusted"]
    assert len(logged) == 1 and "'mallory'" in logged[0].message, outs
    assert d.engine.knowledge_snapshot("office").distrusted == ()

"""The follower's inbox is bounded (issue 16), and the service sends only declared error codes
(issue 14 item 4): both checked without zenoh."""

from __future__ import annotations

import ast

from planner_svc.bus.replica import INBOX_LIMIT, Inbox
from planner_svc.messages import PlanFinished, ReplicaEntry
from tests.paths import ROOT

BUS = ROOT / "planner_svc" / "bus"


def entry(seq: int) -> ReplicaEntry:
    return ReplicaEntry(seq, 1, "r1", PlanFinished(seq, seq))


def test_the_inbox_holds_only_entries_within_its_reach_of_the_applied_seq() -> None:
    box = Inbox(limit=3)
    assert box.put([entry(2), entry(3), entry(4), entry(5)], applied=1) == 3  # 5 > 1 + 3
    assert len(box) == 3 and box.highest() == 4
    assert box.put([entry(10**9)], applied=1) == 0 and len(box) == 3  # far ahead: nothing held
    assert not box.fits(5, 1) and box.fits(4, 1)
    with box.cv:
        assert box.peek(1) == entry(2)
        assert box.peek(4) is None  # everything applied (and dropped)
        assert box.gap(4) == 5  # but an entry further on was offered: fetch from 5
    assert len(box) == 0 and box.put([entry(5), entry(6)], applied=4) == 2
    assert Inbox().limit == INBOX_LIMIT


def test_a_flood_of_numbered_entries_stays_within_the_bound() -> None:
    box = Inbox(limit=100)
    for seq in range(2, 100_000, 7):
        box.put([entry(seq)], applied=0)
    assert len(box) <= 100


def _calls(tree: ast.AST, name: str) -> list[ast.Call]:
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            called = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
            if called == name:
                out.append(node)
    return out


def test_the_bus_builds_error_replies_only_from_error_classes() -> None:
    """No hand-built ``ErrorReply(...)`` in bus/ (``error_reply(exc)`` maps an undeclared code
    to ``internal``), and ``reply_err`` is called in one place: the service's ``_send``."""
    hand_built, reply_err = [], []
    for path in sorted(BUS.glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        hand_built += [f"{path.name}:{c.lineno}" for c in _calls(tree, "ErrorReply")]
        for fn in ast.walk(tree):
            if isinstance(fn, ast.FunctionDef):
                reply_err += [f"{path.name}:{fn.name}" for _ in _calls(fn, "reply_err")]
    assert hand_built == []
    assert sorted(set(reply_err)) == ["service.py:_send"]

"""Names are checked once at the edge with one set of limits (issue 16 item 5)."""

from __future__ import annotations

import io
import logging

import pytest

from planner_svc.bus.keys import Keys
from planner_svc.errors import InvalidRequest
from planner_svc.fleet.driver import SyncDriver
from planner_svc.messages import AssignTask, ErrorReply
from planner_svc.model import load_map
from planner_svc.model.mapfile import validate
from planner_svc.names import MAX_ID, EscapingFormatter, bad_label, check_id, check_label, escape
from tests.paths import EXAMPLES

BAD_IDS = [
    "",
    "a/b",
    "a*",
    "$x",
    "q?",
    "#",
    "@replica",
    "r1\x00",
    "r1\n",
    "\x1b[31mred",
    "r\u202e1",  # right-to-left override
    "r\u200b1",  # zero-width space
    "robot 1",
    "-r1",
    ".r1",
    "r" * (MAX_ID + 1),
    "r\u00e9",  # not ASCII: ids are key chunks and certificate names
]


@pytest.mark.parametrize("name", BAD_IDS)
def test_bad_ids_are_refused_everywhere(name: str) -> None:
    with pytest.raises(InvalidRequest):
        check_id(name, "agent id")
    with pytest.raises(InvalidRequest):
        Keys("planner").next(name)
    with pytest.raises(InvalidRequest):
        Keys("planner").knowledge(name)
    d = SyncDriver()
    d.load("office", load_map(EXAMPLES / "office.json").spec)
    got = d.request(name, AssignTask("office", "lobby", "lab"))
    assert isinstance(got, ErrorReply) and got.code == "invalid_request"


@pytest.mark.parametrize("name", ["r1", "svc-1", "a.b:c", "R2_D2", "x" * MAX_ID, "k=v+1~"])
def test_good_ids_pass(name: str) -> None:
    assert check_id(name, "agent id") == name
    assert Keys("planner").next(name) == f"planner/agents/{name}/next"


def test_the_error_message_shows_a_bad_name_escaped() -> None:
    with pytest.raises(InvalidRequest) as info:
        check_id("r\u202e1\x1b[2J", "agent id")
    text = info.value.message
    assert "\u202e" not in text and "\x1b" not in text and "\\u202e" in text and "\\x1b" in text


def test_labels_refuse_control_format_and_overlong_names_only() -> None:
    assert check_label("Fire door (one way)", "switch id") == "Fire door (one way)"
    assert check_label("Tür 3", "switch id") == "Tür 3"
    for bad in ("", " lead", "a\x00", "a\u202eb", "a\u2028b", "a" * 129, "a\ud800"):
        assert bad_label(bad) is not None, bad
        with pytest.raises(InvalidRequest):
            check_label(bad, "switch id")


def test_a_map_with_a_bidi_switch_id_is_refused_with_every_problem() -> None:
    raw = {
        "format": "planner-svc/map@1",
        "vertices": [{"id": "a"}, {"id": "b\x1b"}, {"id": "c"}],
        "edges": [{"from": "a", "to": "c", "weight": 1}],
        "switches": [{"id": "d\u202e", "from": "a", "to": "c", "weight": 1, "p_open": 0.5}],
    }
    with pytest.raises(Exception) as info:
        validate(raw)
    text = str(info.value)
    assert "U+001B" in text and "U+202E" in text


def test_escape_leaves_printable_text_and_escapes_the_rest() -> None:
    assert escape("planner/agents/r1/reports") == "planner/agents/r1/reports"
    assert escape("a\nb\x1b[31m\u202ec\\") == r"a\x0ab\x1b[31m\u202ec\\"
    assert escape("\U000e0001") == "\\U000e0001"


def test_log_lines_hold_no_raw_control_characters() -> None:
    out = io.StringIO()
    h = logging.StreamHandler(out)
    h.setFormatter(EscapingFormatter("%(levelname)s %(message)s"))
    log = logging.getLogger("test-names")
    log.addHandler(h)
    log.propagate = False
    try:
        log.warning("report on %s ignored", "p/agents/x\nWARNING fake line\x1b[2J\u202e/reports")
    finally:
        log.removeHandler(h)
    line = out.getvalue()
    assert line.count("\n") == 1 and "\x1b" not in line and "\u202e" not in line
    assert "WARNING fake line" in line  # shown, but on the one real line

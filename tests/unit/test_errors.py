"""The error hierarchy: the diagram in ``planner_svc/errors.py`` against the registry, the
client's re-raising of error replies as their declared classes, and a check that no module
builds an error reply from a code that no class declares."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from planner_svc import errors
from planner_svc.errors import (
    DECLARED,
    ERRORS,
    InputError,
    PlannerError,
    ServiceError,
    StaleTerm,
    Unavailable,
    UnknownAgent,
    remote,
)
from planner_svc.messages import ErrorReply, error_reply

ROOT = Path(__file__).resolve().parents[2]
_ROW = re.compile(r'^(?P<indent>[ |]*)(?:\+-- )?(?P<name>[A-Z]\w+)\s*(?:"(?P<code>[a-z_]+)")?')


def _diagram() -> dict[str, tuple[str | None, str | None]]:
    """``name -> (parent, code)`` read from the ``::`` block of the module docstring."""
    doc = errors.__doc__ or ""
    block = doc.split("::\n", 1)[1].strip("\n").split("\n\n", 1)[0]
    out: dict[str, tuple[str | None, str | None]] = {}
    stack: list[tuple[int, str]] = []
    for line in block.splitlines():
        m = _ROW.match(line)
        assert m is not None, line
        depth = len(m["indent"])
        while stack and stack[-1][0] >= depth:
            stack.pop()
        out[m["name"]] = (stack[-1][1] if stack else None, m["code"])
        stack.append((depth, m["name"]))
    return out


def test_the_diagram_is_the_registry() -> None:
    drawn = _diagram()
    assert drawn.pop("ServiceError") == ("PlannerError", None)  # any code: the reply's
    actual = {
        cls.__name__: (
            None if cls is PlannerError else cls.__mro__[1].__name__,
            cls.code,
        )
        for cls in DECLARED
    }
    assert drawn == actual


def test_codes_are_unique_and_stable_strings() -> None:
    assert len({cls.code for cls in DECLARED}) == len(DECLARED)
    assert all(re.fullmatch(r"[a-z_]+", code) for code in ERRORS)
    assert ERRORS["stale_term"] is StaleTerm and ERRORS["unknown_agent"] is UnknownAgent


def test_remote_raises_the_declared_class() -> None:
    exc = remote("unknown_agent", "unknown agent 'r1': assign it a task first")
    assert isinstance(exc, UnknownAgent) and isinstance(exc, InputError)
    assert isinstance(exc, ServiceError)  # callers that catch every reply still do
    assert exc.code == "unknown_agent"
    assert exc.message == "unknown agent 'r1': assign it a task first"  # not re-formatted
    with pytest.raises(UnknownAgent):
        raise exc


def test_remote_keeps_an_unknown_code() -> None:
    exc = remote("from_a_newer_service", "something new")
    assert type(exc) is ServiceError
    assert (exc.code, exc.message) == ("from_a_newer_service", "something new")


def test_error_reply_sends_declared_codes_only() -> None:
    assert error_reply(Unavailable("stopping")) == ErrorReply("unavailable", "stopping")
    assert error_reply(UnknownAgent("r1"), "r1").agent == "r1"

    class Undeclared(PlannerError):
        code = "not_declared"

    reply = error_reply(Undeclared("oops"))
    assert reply.code == "internal" and "not_declared" in reply.message


def _error_reply_codes() -> list[str]:
    """Every string literal used as the code of an ``ErrorReply(...)`` in the package."""
    out = []
    for path in sorted((ROOT / "planner_svc").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Name)
                and node.func.id == "ErrorReply"
                and node.args
                and isinstance(node.args[0], ast.Constant)
            ):
                out.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.args[0].value!r}")
    return out


def test_no_error_reply_is_built_from_a_literal_code() -> None:
    """Replies are built from error instances (:func:`error_reply`), so a code that no class
    declares cannot be sent (as ``"stale_term"`` once was)."""
    assert _error_reply_codes() == []


def test_one_missing_extra_class_for_every_optional_dependency() -> None:
    """``draw`` (viz) and the commands that call ``cli.common.require`` raise the same declared class."""
    from planner_svc import viz
    from planner_svc.cli import common as cliutil
    from planner_svc.errors import MissingExtra

    assert ERRORS["missing_extra"] is MissingExtra
    assert cliutil.MissingExtra is MissingExtra and viz.MissingExtra is MissingExtra
    with pytest.raises(MissingExtra, match=r"pip install 'planner-svc\[nosuch\]'"):
        cliutil.require("planner_svc_no_such_module", "nosuch", "this check")


def _instance(cls: type[errors.PlannerError]) -> errors.PlannerError:
    """An instance of ``cls`` built with its own constructor's arguments."""
    made: dict[type[errors.PlannerError], errors.PlannerError] = {
        errors.MapError: errors.MapError([errors.Problem("$.edges[0]", "bad")], "m.json"),
        errors.UnknownVertex: errors.UnknownVertex("v9", "start"),
        errors.UnknownAgent: errors.UnknownAgent("r1"),
        errors.UnknownMap: errors.UnknownMap("x", ["a", "b"]),
        errors.UnknownSwitch: errors.UnknownSwitch("s", "office"),
        errors.LimitExceeded: errors.LimitExceeded("max_search_bytes", 5000, 4096, "sampled worlds"),
    }
    return made.get(cls) or cls("a message")


@pytest.mark.parametrize("cls", errors.DECLARED, ids=lambda c: c.__name__)
def test_every_error_pickles_as_itself(cls: type[errors.PlannerError]) -> None:
    """A planning process sends its job's error to the service pickled (``bus/procpool.py``):
    ``LimitExceeded(limit, value, bound)`` did not unpickle (``Exception`` rebuilds with
    ``cls(message)``), so a refused job would have come back as a pool failure."""
    import pickle

    e = _instance(cls)
    back = pickle.loads(pickle.dumps(e))
    assert type(back) is cls and str(back) == str(e) and back.code == e.code
    assert back.__dict__ == e.__dict__ and back.args == e.args

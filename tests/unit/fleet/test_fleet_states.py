"""The task-state table, checked against a hand-written list of allowed transitions."""

from __future__ import annotations

import itertools

import pytest

from planner_svc.errors import InternalError
from planner_svc.fleet.states import TERMINAL, TRANSITIONS, IllegalTransition, TaskState, Trigger, step

S, T = TaskState, Trigger
# Written out independently of the module (the design in states.py's docstring).
ALLOWED = {
    (S.PLANNING, T.PLAN_READY): S.ACTIVE,
    (S.PLANNING, T.PLAN_FAILED): S.FAILED,
    (S.PLANNING, T.CANCEL): S.CANCELLED,
    (S.ACTIVE, T.INVALIDATE): S.REPLANNING,
    (S.ACTIVE, T.ARRIVE): S.ARRIVED,
    (S.ACTIVE, T.PROVE_UNREACHABLE): S.UNREACHABLE,
    (S.ACTIVE, T.CANCEL): S.CANCELLED,
    (S.REPLANNING, T.PLAN_READY): S.ACTIVE,
    (S.REPLANNING, T.PLAN_FAILED): S.FAILED,
    (S.REPLANNING, T.CANCEL): S.CANCELLED,
}


def test_table_is_exactly_the_design() -> None:
    assert {k: v for k, v in TRANSITIONS.items() if k[0] is not None} == ALLOWED
    assert {k: v for k, v in TRANSITIONS.items() if k[0] is None} == {(None, T.ASSIGN): S.PLANNING}


@pytest.mark.parametrize(("state", "trigger"), list(itertools.product([None, *S], T)))
def test_every_pair(state: TaskState | None, trigger: Trigger) -> None:
    if trigger is T.ASSIGN:
        assert step(state, trigger) is S.PLANNING  # a new task from any state
    elif state is not None and (state, trigger) in ALLOWED:
        assert step(state, trigger) is ALLOWED[state, trigger]
    else:
        with pytest.raises(IllegalTransition) as info:
            step(state, trigger)
        assert isinstance(info.value, InternalError)
        assert info.value.code == "internal"
        assert trigger.value in info.value.message


def test_terminal_states_accept_only_assign() -> None:
    assert {S.ARRIVED, S.UNREACHABLE, S.FAILED, S.CANCELLED} == TERMINAL
    for state in S:
        assert state.terminal == (state in TERMINAL)
        if state.terminal:
            assert not any(k[0] is state for k in TRANSITIONS)


def test_state_values_are_the_wire_names() -> None:
    assert [s.value for s in S] == [
        "planning",
        "active",
        "replanning",
        "arrived",
        "unreachable",
        "failed",
        "cancelled",
    ]

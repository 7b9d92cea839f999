"""The replica role and service lifecycle tables (:mod:`planner_svc.bus.roles`): every
(state, trigger) pair, against an expected table written here from the diagrams of the
service's design (single -> joining -> follower / leader; new -> serving -> stopping ->
stopped), not read from the module."""

from __future__ import annotations

import pytest

from planner_svc.bus.roles import (
    IllegalTransition,
    Lifecycle,
    LifecycleTrigger,
    Role,
    RoleTrigger,
    step_lifecycle,
    step_role,
)
from planner_svc.errors import InternalError

ROLE_EXPECTED = {  # (role, trigger) -> new role; every pair not listed is illegal
    ("single", "replicate"): "joining",
    ("joining", "follow"): "follower",
    ("joining", "promote"): "leader",
    ("follower", "promote"): "leader",
}

LIFECYCLE_EXPECTED = {
    ("new", "start"): "serving",
    ("new", "close"): "stopping",
    ("serving", "close"): "stopping",
    ("stopping", "stopped"): "stopped",
}


def test_the_enums_name_exactly_the_states_of_the_design() -> None:
    assert sorted(r.value for r in Role) == ["follower", "joining", "leader", "single"]
    assert sorted(t.value for t in RoleTrigger) == ["follow", "promote", "replicate"]
    assert sorted(s.value for s in Lifecycle) == ["new", "serving", "stopped", "stopping"]
    assert sorted(t.value for t in LifecycleTrigger) == ["close", "start", "stopped"]


@pytest.mark.parametrize("role", list(Role))
@pytest.mark.parametrize("trigger", list(RoleTrigger))
def test_every_role_transition(role: Role, trigger: RoleTrigger) -> None:
    want = ROLE_EXPECTED.get((role.value, trigger.value))
    if want is None:
        with pytest.raises(IllegalTransition) as info:
            step_role(role, trigger)
        assert isinstance(info.value, InternalError) and info.value.code == "internal"
        assert repr(trigger.value) in info.value.message and repr(role.value) in info.value.message
    else:
        assert step_role(role, trigger) == want


@pytest.mark.parametrize("state", list(Lifecycle))
@pytest.mark.parametrize("trigger", list(LifecycleTrigger))
def test_every_lifecycle_transition(state: Lifecycle, trigger: LifecycleTrigger) -> None:
    want = LIFECYCLE_EXPECTED.get((state.value, trigger.value))
    if want is None:
        with pytest.raises(IllegalTransition):
            step_lifecycle(state, trigger)
    else:
        assert step_lifecycle(state, trigger) == want


def test_who_answers_agents_and_what_is_closing() -> None:
    assert {r.value for r in Role if r.answers_agents} == {"single", "leader"}
    assert {s.value for s in Lifecycle if s.closing} == {"stopping", "stopped"}
    assert {r.wire for r in Role} == {"single", "joining", "follower", "leader"}
    assert all(r.wire == r.value for r in Role)

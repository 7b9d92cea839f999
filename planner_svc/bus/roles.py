"""A replica's role and the service's lifecycle: two enums and their tables of allowed transitions.

Like :mod:`planner_svc.fleet.states` for tasks, every change of role or lifecycle state goes
through :func:`step_role` or :func:`step_lifecycle`, which look the pair up in one table and
refuse anything else with :class:`IllegalTransition` (an
:class:`~planner_svc.errors.InternalError`: a bug, never a peer's fault; a peer's bad message is
refused before it can change a role)::

    Role (one replica; an unreplicated service stays SINGLE)

    SINGLE --replicate--> JOINING --follow---> FOLLOWER
                             |                    |
                             +--promote--> LEADER <--promote--+

- ``SINGLE``: not replicated: answers agents itself, logs nothing.
- ``JOINING``: replicated, started, looking for the leader (or for its own election).
- ``FOLLOWER``: applies the leader's log; refuses agents (``unavailable``), buffers reports.
- ``LEADER``: answers agents, numbers and sends every event.  There is no way back: a leader
  stays leader until it stops (a deposed leader is one that was cut off; it is not demoted).

::

    Lifecycle (the service object)

    NEW --start--> SERVING --close--> STOPPING --stopped--> STOPPED
     |                                   ^
     +-----------------close-------------+

``close`` in ``STOPPING`` or ``STOPPED`` is no transition: :meth:`PlannerService.close` is
idempotent and checks :attr:`Lifecycle.closing` first.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Literal

from planner_svc.errors import InternalError

RoleName = Literal["single", "leader", "follower", "joining"]
"""A role as the wire types spell it (:class:`~planner_svc.messages.ReplicaInfo`, the status)."""


class Role(StrEnum):
    SINGLE = "single"
    JOINING = "joining"
    FOLLOWER = "follower"
    LEADER = "leader"

    @property
    def answers_agents(self) -> bool:
        """Whether this replica applies agents' requests itself (single or leader)."""
        return self in (Role.SINGLE, Role.LEADER)

    @property
    def wire(self) -> RoleName:
        """The role as the wire types spell it."""
        return _WIRE[self]


_WIRE: dict[Role, RoleName] = {
    Role.SINGLE: "single",
    Role.JOINING: "joining",
    Role.FOLLOWER: "follower",
    Role.LEADER: "leader",
}


class RoleTrigger(StrEnum):
    REPLICATE = "replicate"
    FOLLOW = "follow"
    PROMOTE = "promote"


ROLE_TRANSITIONS: dict[tuple[Role, RoleTrigger], Role] = {
    (Role.SINGLE, RoleTrigger.REPLICATE): Role.JOINING,
    (Role.JOINING, RoleTrigger.FOLLOW): Role.FOLLOWER,
    (Role.JOINING, RoleTrigger.PROMOTE): Role.LEADER,
    (Role.FOLLOWER, RoleTrigger.PROMOTE): Role.LEADER,
}
"""``(role, trigger) -> new role``: every change of a replica's role."""


class Lifecycle(StrEnum):
    NEW = "new"
    SERVING = "serving"
    STOPPING = "stopping"
    STOPPED = "stopped"

    @property
    def closing(self) -> bool:
        """Whether :meth:`close` has begun (or ended)."""
        return self in (Lifecycle.STOPPING, Lifecycle.STOPPED)


class LifecycleTrigger(StrEnum):
    START = "start"
    CLOSE = "close"
    STOPPED = "stopped"


LIFECYCLE_TRANSITIONS: dict[tuple[Lifecycle, LifecycleTrigger], Lifecycle] = {
    (Lifecycle.NEW, LifecycleTrigger.START): Lifecycle.SERVING,
    (Lifecycle.NEW, LifecycleTrigger.CLOSE): Lifecycle.STOPPING,
    (Lifecycle.SERVING, LifecycleTrigger.CLOSE): Lifecycle.STOPPING,
    (Lifecycle.STOPPING, LifecycleTrigger.STOPPED): Lifecycle.STOPPED,
}
"""``(state, trigger) -> new state``: every change of the service's lifecycle."""


class IllegalTransition(InternalError):
    """A role or lifecycle change that its table does not allow: a bug."""


def step_role(role: Role, trigger: RoleTrigger) -> Role:
    """The role after ``trigger``; raises :class:`IllegalTransition` if the table has no such step."""
    new = ROLE_TRANSITIONS.get((role, trigger))
    if new is None:
        raise IllegalTransition(f"illegal replica role transition: {trigger.value!r} as {role.value!r}")
    return new


def step_lifecycle(state: Lifecycle, trigger: LifecycleTrigger) -> Lifecycle:
    """The state after ``trigger``; raises :class:`IllegalTransition` if the table has no such step."""
    new = LIFECYCLE_TRANSITIONS.get((state, trigger))
    if new is None:
        raise IllegalTransition(f"illegal service transition: {trigger.value!r} when {state.value!r}")
    return new

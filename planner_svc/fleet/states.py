"""An agent's task states and the one table of allowed transitions.

::

    assign --> PLANNING --plan_ready--> ACTIVE --arrive-------------> ARRIVED
                  |                      |  ^  --prove_unreachable--> UNREACHABLE
                  |           invalidate |  | plan_ready
                  |                      v  |
                  |                   REPLANNING
                  |                      |
                  +---plan_failed--------+---plan_failed---> FAILED

    cancel: PLANNING, ACTIVE, REPLANNING --> CANCELLED

- ``PLANNING``: a task was assigned and its first plan is being computed.
- ``ACTIVE``: the agent follows a known plan; next-action answers come from it.
- ``REPLANNING``: the knowledge changed in a way that can affect the plan; a new plan is being
  computed from the agent's vertex (its requests wait, in order).
- ``ARRIVED`` / ``UNREACHABLE``: terminal outcomes of the task (goal reached; goal proven
  unreachable, which costs nothing more).  ``FAILED``: no plan within the budget, or the
  planner failed.  ``CANCELLED``: cancelled or replaced by a new assignment.

A new ``assign`` is allowed from every state (a non-terminal task is cancelled first, as
"superseded").  Anything else not in :data:`TRANSITIONS` is a bug: :func:`step` raises
:class:`IllegalTransition` (an :class:`~planner_svc.errors.InternalError`).
"""

from __future__ import annotations

from enum import StrEnum

from planner_svc.errors import InternalError


class TaskState(StrEnum):
    PLANNING = "planning"
    ACTIVE = "active"
    REPLANNING = "replanning"
    ARRIVED = "arrived"
    UNREACHABLE = "unreachable"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def terminal(self) -> bool:
        return self in TERMINAL


class Trigger(StrEnum):
    ASSIGN = "assign"
    PLAN_READY = "plan_ready"
    PLAN_FAILED = "plan_failed"
    INVALIDATE = "invalidate"
    ARRIVE = "arrive"
    PROVE_UNREACHABLE = "prove_unreachable"
    CANCEL = "cancel"


TERMINAL = frozenset({TaskState.ARRIVED, TaskState.UNREACHABLE, TaskState.FAILED, TaskState.CANCELLED})

S = TaskState
T = Trigger
TRANSITIONS: dict[tuple[TaskState | None, Trigger], TaskState] = {
    (None, T.ASSIGN): S.PLANNING,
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
"""``(state, trigger) -> new state``; ``None`` is "no task yet".  Every terminal state accepts
only a new ``assign`` (which starts a new task in ``PLANNING``, see :func:`step`)."""


class IllegalTransition(InternalError):
    """The engine tried a transition that :data:`TRANSITIONS` does not allow: a bug."""


def step(state: TaskState | None, trigger: Trigger) -> TaskState:
    """The state after ``trigger`` in ``state``; raises :class:`IllegalTransition` if not allowed.

    ``assign`` from an existing task's state (terminal or not) starts the new task: it is
    looked up as ``(None, ASSIGN)``; the engine cancels a non-terminal task before that.
    """
    if trigger is Trigger.ASSIGN:
        state = None
    new = TRANSITIONS.get((state, trigger))
    if new is None:
        name = "no task" if state is None else state.value
        raise IllegalTransition(f"illegal task transition: {trigger.value!r} in state {name!r}")
    return new

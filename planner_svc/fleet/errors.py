"""Errors of the fleet engine and its adapters, each with a stable ``code`` for error replies.

::

    PlannerError (planner_svc.errors)
     +-- InputError
     |    +-- MalformedMessage      "malformed": a payload that does not decode as its type
     |    +-- UnknownAgent          "unknown_agent": no task was ever assigned to this agent
     |    +-- UnknownMap            "unknown_map"
     |    +-- UnknownSwitch         "unknown_switch"
     |    +-- NoActiveTask          "no_active_task": the task was cancelled or replaced
     |    +-- StaleTask             "stale_task": a request names a task that is not current
     |    +-- PositionInconsistent  "position_inconsistent": not on the route the agent was given
     |    +-- InvalidObservation    "invalid_observation": a switch not observable from there
     |    +-- ObservationsMissing   "observations_missing": incident switches left unknown
     |    +-- KnowledgeConflict     "knowledge_conflict": contradicts what the fleet knows
     |    +-- MapInUse              "map_in_use": replacing a map that active tasks use
     |    +-- TooManyAgents         "too_many_agents"
     |    +-- BusConfigError        "bus_config": a zenoh configuration that cannot be used
     +-- Unavailable                "unavailable": the service is stopping or not reachable
     +-- ServiceError               the code of an error reply, raised by the client library
     +-- RequestTimeout             "timeout": no answer within the caller's timeout

``UnknownVertex`` ("unknown_vertex"), ``InvalidRequest`` ("invalid_request") and
``InternalError`` ("internal") come from :mod:`planner_svc.errors`.  A budget-exceeded plan is
an *outcome* (an answer of kind ``no_plan``), not an error.
"""

from __future__ import annotations

from planner_svc.errors import InputError, PlannerError


class MalformedMessage(InputError):
    code = "malformed"


class UnknownAgent(InputError):
    code = "unknown_agent"

    def __init__(self, agent: str) -> None:
        super().__init__(f"unknown agent {agent!r}: assign it a task first")


class UnknownMap(InputError):
    code = "unknown_map"

    def __init__(self, map_id: str, known: list[str]) -> None:
        super().__init__(f"unknown map {map_id!r}; loaded maps: {known}")


class UnknownSwitch(InputError):
    code = "unknown_switch"

    def __init__(self, switch: str, map_id: str) -> None:
        super().__init__(f"unknown switch {switch!r}: not a switch of map {map_id!r}")


class NoActiveTask(InputError):
    code = "no_active_task"


class StaleTask(InputError):
    code = "stale_task"


class Superseded(InputError):
    """A waiting request that a later request of the same agent replaced (it moved on, or it
    asked again): only the latest one is answered with an action."""

    code = "superseded"


class PositionInconsistent(InputError):
    code = "position_inconsistent"


class InvalidObservation(InputError):
    code = "invalid_observation"


class ObservationsMissing(InputError):
    code = "observations_missing"


class KnowledgeConflict(InputError):
    code = "knowledge_conflict"


class MapInUse(InputError):
    code = "map_in_use"


class TooManyAgents(InputError):
    code = "too_many_agents"


class Unavailable(PlannerError):
    code = "unavailable"


class RequestTimeout(PlannerError):
    code = "timeout"


class BusConfigError(InputError):
    """A zenoh configuration that cannot be used (a bad file, key or value)."""

    code = "bus_config"


class ServiceError(PlannerError):
    """An error reported by the service (an ``ErrorReply`` or a refused map): ``code`` is the
    code it sent."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code

"""The error hierarchy, split by who is at fault, and the one registry from code to class.

::

    PlannerError                      "error": base of every error raised on purpose
     +-- InputError                   "invalid_input": the caller sent something we cannot use
     |    +-- MapError                "map_invalid": a map file fails validation
     |    +-- UnknownVertex           "unknown_vertex"
     |    +-- InvalidRequest          "invalid_request"
     |    +-- MalformedMessage        "malformed": a payload that does not decode as its type
     |    +-- UnknownAgent            "unknown_agent": no task was ever assigned to this agent
     |    +-- UnknownMap              "unknown_map"
     |    +-- UnknownSwitch           "unknown_switch"
     |    +-- NoActiveTask            "no_active_task": the task was cancelled or replaced
     |    +-- StaleTask               "stale_task": a request names a task that is not current
     |    +-- Superseded              "superseded": a later request of the agent replaced it
     |    +-- PositionInconsistent    "position_inconsistent": not on the route it was given
     |    +-- InvalidObservation      "invalid_observation": a switch not observable from there
     |    +-- ObservationsMissing     "observations_missing": incident switches left unknown
     |    +-- KnowledgeConflict       "knowledge_conflict": contradicts what the fleet knows
     |    +-- MapInUse                "map_in_use": replacing a map that active tasks use
     |    +-- TooManyAgents           "too_many_agents"
     |    +-- BusConfigError          "bus_config": a zenoh configuration that cannot be used
     |    +-- LimitExceeded           "limit_exceeded": over a configured bound (named in it)
     +-- WorkBudgetExceeded           "budget_exceeded": a computation ran out of work budget
     +-- Cancelled                    "cancelled": a job stopped before it finished
     +-- Unavailable                  "unavailable": the service is stopping or not reachable
     +-- StaleTerm                    "stale_term": a replication entry from a deposed leader
     +-- RefusedEntry                 "refused_entry": a replication entry no real leader sent
     +-- RequestTimeout               "timeout": no answer within the caller's timeout
     +-- Unauthenticated              "unauthenticated": not signed by the trusted service or agent
     +-- MissingExtra                 "missing_extra": an optional dependency is not installed
     +-- InternalError                "internal": a bug in planner-svc
     +-- ServiceError                 an error reply the client received (any code)

Every error carries a stable machine-readable ``code`` (it goes into error replies and
recordings) and a human message.  :data:`ERRORS` maps each code to its class; the service sends
only codes that :data:`ERRORS` holds (:func:`planner_svc.messages.error_reply`), and the client
raises :func:`remote` of what it receives: the specific class, also a :class:`ServiceError`,
or a bare :class:`ServiceError` for a code it does not know (a newer service).  A test checks
this diagram against :data:`ERRORS`.  "No path to the goal exists" is *not* an error: it is a
planning outcome (a bad terminal), reported in the plan; so is a plan's exhausted budget.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final


class PlannerError(Exception):
    """Base class of every error planner-svc raises on purpose.

    Every one pickles and unpickles as itself (:meth:`__reduce__`): a planning process returns
    its job's error to the service as bytes, and a class whose ``__init__`` takes other
    arguments than its message (:class:`LimitExceeded`, :class:`UnknownVertex`, ...) would not
    be rebuilt by ``Exception``'s default, which calls ``cls(*args)``."""

    code = "error"

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def __reduce__(self) -> tuple[Any, ...]:
        return (_rebuild, (type(self), self.args, dict(self.__dict__)))


def _rebuild(cls: type[PlannerError], args: tuple[Any, ...], state: dict[str, Any]) -> PlannerError:
    """An unpickled :class:`PlannerError`: its class, message and attributes, without calling
    the class's ``__init__`` (whose arguments are not kept)."""
    error = cls.__new__(cls)
    Exception.__init__(error, *args)
    error.__dict__.update(state)
    return error


class InputError(PlannerError):
    """The caller's input is at fault; retrying the same input fails the same way."""

    code = "invalid_input"


@dataclass(frozen=True, slots=True)
class Problem:
    """One problem found in a map: where (a JSON path such as ``$.edges[3].weight``) and what."""

    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


class MapError(InputError):
    """A map failed validation.  ``problems`` lists *every* problem found, each with its path."""

    code = "map_invalid"

    def __init__(self, problems: list[Problem], source: str = "map") -> None:
        self.problems = list(problems)
        self.source = source
        n = len(self.problems)
        shown = self.problems[:50]
        lines = "\n".join(f"  {p}" for p in shown)
        if n > len(shown):
            lines += f"\n  ... and {n - len(shown)} more"
        super().__init__(f"{source}: {n} problem{'s' if n != 1 else ''}\n{lines}")


class UnknownVertex(InputError):
    """A vertex id that the map does not contain."""

    code = "unknown_vertex"

    def __init__(self, vertex: str, role: str = "vertex") -> None:
        self.vertex = vertex
        super().__init__(f"unknown {role} {vertex!r}: not a vertex of the map")


class InvalidRequest(InputError):
    """A request that is well-formed but cannot be served (for example a bad option value)."""

    code = "invalid_request"


class MalformedMessage(InputError):
    """A payload that does not decode as its type (or breaks a message invariant)."""

    code = "malformed"


class UnknownAgent(InputError):
    """An agent that was never assigned a task."""

    code = "unknown_agent"

    def __init__(self, agent: str) -> None:
        super().__init__(f"unknown agent {agent!r}: assign it a task first")


class UnknownMap(InputError):
    """A map id that no map was loaded under."""

    code = "unknown_map"

    SHOWN = 5
    """Loaded map ids named in the message at most (the smallest, in sorted order)."""

    def __init__(self, map_id: str, known: list[str], total: int | None = None) -> None:
        """``known``: loaded map ids (only the :data:`SHOWN` smallest are named; ``total``: how
        many are loaded, if ``known`` is already cut short)."""
        n = len(known) if total is None else total
        shown = sorted(known)[: self.SHOWN]
        more = f" and {n - len(shown)} more" if n > len(shown) else ""
        super().__init__(f"unknown map {map_id!r}; loaded maps: {shown}{more}")


class UnknownSwitch(InputError):
    """A switch id that the map does not contain."""

    code = "unknown_switch"

    def __init__(self, switch: str, map_id: str) -> None:
        super().__init__(f"unknown switch {switch!r}: not a switch of map {map_id!r}")


class NoActiveTask(InputError):
    """The agent's task was cancelled or replaced."""

    code = "no_active_task"


class StaleTask(InputError):
    """A request names a task that is not the agent's current one."""

    code = "stale_task"


class Superseded(InputError):
    """A waiting request that a later request of the same agent replaced (it moved on, or it
    asked again): only the latest one is answered with an action."""

    code = "superseded"


class PositionInconsistent(InputError):
    """A reported position that is not on the route the agent was given."""

    code = "position_inconsistent"


class InvalidObservation(InputError):
    """An observed switch that is not observable from the reported position."""

    code = "invalid_observation"


class ObservationsMissing(InputError):
    """Switches incident to the position were left unknown."""

    code = "observations_missing"


class KnowledgeConflict(InputError):
    """A switch report that contradicts what the fleet knows."""

    code = "knowledge_conflict"


class MapInUse(InputError):
    """Replacing a map that active tasks use."""

    code = "map_in_use"


class TooManyAgents(InputError):
    """More agents with a task than the engine allows.  No longer sent: since issue 15 the cap
    is refused as :class:`LimitExceeded` naming ``max_agents`` (kept so that clients that
    catch it still import)."""

    code = "too_many_agents"


class BusConfigError(InputError):
    """A zenoh configuration that cannot be used (a bad file, key or value)."""

    code = "bus_config"


class LimitExceeded(InputError):
    """A request or an input over one of the configured bounds (issue 15).  ``limit`` names
    the bound (as in the README's table of limits, e.g. ``max_map_vertices``), ``value`` is
    what was asked for or found, ``bound`` the configured maximum; the message says all three."""

    code = "limit_exceeded"

    def __init__(self, limit: str, value: int | float, bound: int | float, what: str = "") -> None:
        self.limit = limit
        self.value = value
        self.bound = bound
        self.what = what
        detail = f" ({what})" if what else ""
        super().__init__(f"{limit} exceeded{detail}: {value} > {bound}")


class WorkBudgetExceeded(PlannerError):
    """A computation that must finish (the value of information) ran out of its work budget.
    A *plan* that exceeds its budget is an outcome, not this error."""

    code = "budget_exceeded"


class Cancelled(PlannerError):
    """A job stopped before it finished because its runner asked it to (a cooperative cancel:
    its task ended or was superseded, or the service is stopping).  Never sent to an agent for
    a task that still wants the result."""

    code = "cancelled"


class Unavailable(PlannerError):
    """The service is stopping, not the leader, or not reachable: retry elsewhere or later."""

    code = "unavailable"


class StaleTerm(PlannerError):
    """A replication entry or vote from a leader of an older term (a deposed leader)."""

    code = "stale_term"


class RefusedEntry(PlannerError):
    """A replication entry from a leader that holds no service token, or far ahead of the log:
    refused before the follower changes anything (issue 16)."""

    code = "refused_entry"


class RequestTimeout(PlannerError):
    """No answer within the caller's timeout."""

    code = "timeout"


class Unauthenticated(PlannerError):
    """Answers came, but none signed by the service this client trusts (a forger answered, or
    the service does not sign: ``serve --sign-key``); nothing was accepted.  From a service run
    with ``serve --require-signed``: the request was not signed by the agent its key names, or
    was sent before (:mod:`planner_svc.bus.agentauth`)."""

    code = "unauthenticated"


class MissingExtra(PlannerError):
    """An optional dependency that a command needs (an extra of the package, e.g. ``plot`` for
    matplotlib) is not installed: raised before any work starts, with the ``pip install`` line."""

    code = "missing_extra"


class InternalError(PlannerError):
    """A broken invariant inside planner-svc: always a bug worth reporting."""

    code = "internal"


class ServiceError(PlannerError):
    """An error reply that the client received: ``code`` is the code the service sent.

    For a code in :data:`ERRORS` the client raises :func:`remote`, an instance of a class that
    is both this and the declared class (``except UnknownAgent`` and ``except ServiceError``
    both catch it); for an unknown code, a bare ``ServiceError``."""

    def __init__(self, code: str, message: str) -> None:
        PlannerError.__init__(self, message)  # (not super(): a remote class's declared __init__
        self.code = code  # takes other arguments)


def _declared(base: type[PlannerError]) -> list[type[PlannerError]]:
    out: list[type[PlannerError]] = []
    for cls in base.__subclasses__():
        if cls is not ServiceError and cls.__module__ == __name__:
            out.append(cls)
            out.extend(_declared(cls))
    return out


DECLARED: Final[tuple[type[PlannerError], ...]] = (PlannerError, *_declared(PlannerError))
"""Every error class declared here, parents before children (definition order)."""

ERRORS: Final[dict[str, type[PlannerError]]] = {cls.code: cls for cls in DECLARED}
"""Every declared error code and its class (the service sends no other code)."""
if len(ERRORS) != len(DECLARED):  # pragma: no cover - a duplicated code is a bug of this module
    raise AssertionError("two error classes declare the same code")

_REMOTE: Final[dict[str, type[ServiceError]]] = {
    code: type(f"Remote{cls.__name__}", (ServiceError, cls), {"__module__": __name__, "code": code})
    for code, cls in ERRORS.items()
}


def error_class(code: str) -> type[PlannerError]:
    """The class that declares ``code``; raises ``KeyError`` for an undeclared code."""
    return ERRORS[code]


def remote(code: str, message: str) -> ServiceError:
    """The error to raise for an error reply ``(code, message)`` (see :class:`ServiceError`)."""
    cls = _REMOTE.get(code)
    return cls(code, message) if cls is not None else ServiceError(code, message)

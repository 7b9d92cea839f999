"""The error hierarchy, split by who is at fault.

::

    PlannerError                      code
     +-- InputError                   the caller sent something we cannot use
     |    +-- MapError                "map_invalid": a map file fails validation
     |    +-- UnknownVertex           "unknown_vertex"
     |    +-- InvalidRequest          "invalid_request"
     +-- InternalError                "internal": a bug in planner-svc

Every error carries a stable machine-readable ``code`` (it goes into error replies and
recordings) and a human message.  "No path to the goal exists" is *not* an error: it is a
planning outcome (a bad terminal), reported in the plan.
"""

from __future__ import annotations

from dataclasses import dataclass


class PlannerError(Exception):
    """Base class of every error planner-svc raises on purpose."""

    code = "error"

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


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


class InternalError(PlannerError):
    """A broken invariant inside planner-svc: always a bug worth reporting."""

    code = "internal"

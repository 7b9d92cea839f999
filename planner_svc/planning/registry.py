"""The one registry of planners: the CLI, the service, benchmarks and tests all look here."""

from __future__ import annotations

from collections.abc import Callable

from planner_svc.errors import InvalidRequest
from planner_svc.planning.base import Planner
from planner_svc.planning.exact import ExactPlanner

PLANNERS: dict[str, Callable[[], Planner]] = {
    "exact": ExactPlanner,
}


def get_planner(name: str) -> Planner:
    """A fresh planner called ``name``; raises :class:`InvalidRequest` for an unknown name."""
    try:
        return PLANNERS[name]()
    except KeyError:
        raise InvalidRequest(f"unknown planner {name!r}; choose one of {sorted(PLANNERS)}") from None

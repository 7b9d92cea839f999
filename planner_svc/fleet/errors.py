"""The errors the fleet engine raises (declared, with every other code, in :mod:`planner_svc.errors`).

This module only names the engine's share of the one hierarchy, so that engine code reads
``from planner_svc.fleet.errors import UnknownAgent``; the classes, the diagram and the registry
from code to class are in :mod:`planner_svc.errors`.
"""

from __future__ import annotations

from planner_svc.errors import (
    InputError,
    InvalidObservation,
    KnowledgeConflict,
    MalformedMessage,
    MapInUse,
    NoActiveTask,
    ObservationsMissing,
    PlannerError,
    PositionInconsistent,
    StaleTask,
    Superseded,
    TooManyAgents,
    UnknownAgent,
    UnknownMap,
    UnknownSwitch,
)

__all__ = [
    "InputError",
    "InvalidObservation",
    "KnowledgeConflict",
    "MalformedMessage",
    "MapInUse",
    "NoActiveTask",
    "ObservationsMissing",
    "PlannerError",
    "PositionInconsistent",
    "StaleTask",
    "Superseded",
    "TooManyAgents",
    "UnknownAgent",
    "UnknownMap",
    "UnknownSwitch",
]

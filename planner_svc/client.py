"""The agent client library, :mod:`planner_svc.bus.client`, under its public name.

It lives in the zenoh adapter (it speaks the key expressions of :mod:`planner_svc.bus.keys`);
this module only re-exports it, so ``from planner_svc.client import PlannerClient`` keeps working
and the import arrows still run one way (``client`` -> ``bus``, never back).
"""

from __future__ import annotations

from planner_svc.bus.client import (
    Observations,
    PlannerClient,
    knowledge,
    map_document,
    status,
    wait_for_service,
)

__all__ = ["Observations", "PlannerClient", "knowledge", "map_document", "status", "wait_for_service"]

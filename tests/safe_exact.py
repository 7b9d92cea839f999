"""Whether the exact planner of this tree offers the safe objective (issue 12, items 1-3).

The approximate planners and ``auto`` (issue 12, item 5) were written against the registry
interface ``get_planner("exact", objective="safe" | "A")``; the exact planner's side lands in a
separate branch.  Until both are merged, tests that need an exact planner under that interface
are skipped with :data:`NEEDS_SAFE_EXACT` (never silently passed).  Once merged, the marker is
always false and can be deleted.
"""

from __future__ import annotations

import pytest

from planner_svc.errors import InvalidRequest
from planner_svc.planning.registry import get_planner


def safe_exact_available() -> bool:
    try:
        get_planner("exact", objective="safe")
        get_planner("exact", objective="A")
    except InvalidRequest:
        return False
    return True


NEEDS_SAFE_EXACT = pytest.mark.skipif(
    not safe_exact_available(), reason="needs get_planner('exact', objective='safe'|'A') (issue 12 items 1-3)"
)

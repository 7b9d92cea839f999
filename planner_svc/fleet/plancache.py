"""The plan cache: solved planning outcomes by what determines them, least recently used out.

A plan job is a pure function of its task (graph digest, start, goal, knowledge), planner spec,
seed, budget and objective, so an outcome may be re-used by any agent whose job has the same
:func:`cache_key`.  Each entry carries the decision memo of its plan (decisions by
configuration, shared by every agent following the plan).  The cache holds at most ``capacity``
entries (``EngineConfig.plan_cache``; 0 keeps nothing) and is part of the engine's state, so
replay, which rebuilds the engine from the same events, hits and misses it the same way.
"""

from __future__ import annotations

from collections import OrderedDict

from planner_svc.fleet.jobs import JobResult
from planner_svc.fleet.records import Memo
from planner_svc.planning.base import Task

CacheKey = tuple[object, ...]


def cache_key(task: Task, *, planner: str, seed: int, budget: int, objective: str) -> CacheKey:
    """What a plan job's outcome depends on (the graph by its digest)."""
    k = task.knowledge
    return (task.graph.digest, task.start, task.goal, k.known, k.on, planner, seed, budget, objective)


class PlanCache:
    """Outcomes and their decision memos by :func:`cache_key`, least recently used out."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._entries: OrderedDict[CacheKey, tuple[JobResult, Memo]] = OrderedDict()

    def __len__(self) -> int:
        return len(self._entries)

    def get(self, key: CacheKey) -> tuple[JobResult, Memo] | None:
        """The entry for ``key`` (now the most recently used), or None."""
        hit = self._entries.get(key)
        if hit is not None:
            self._entries.move_to_end(key)
        return hit

    def put(self, key: CacheKey, result: JobResult) -> Memo:
        """Remember ``result``; returns its (new, empty) decision memo, which is not kept when
        the capacity is 0."""
        memo: Memo = {}
        if self.capacity <= 0:
            return memo
        self._entries[key] = (result, memo)
        self._entries.move_to_end(key)
        while len(self._entries) > self.capacity:
            self._entries.popitem(last=False)
        return memo

"""The plan cache: solved planning outcomes by what determines them, bounded by count and bytes.

A plan job is a pure function of its task (graph digest, start, goal, knowledge), planner spec,
seed, budget and objective, so an outcome may be re-used by any agent whose job has the same
:func:`cache_key`.  Each entry carries the decision memo of its plan (decisions by
configuration, shared by every agent following the plan).  The cache is part of the engine's
state, so replay, which rebuilds the engine from the same events, hits and misses it the same
way; every size here is therefore computed from the outcome itself, never measured.

Two bounds (both :class:`~planner_svc.fleet.jobs.EngineConfig` fields):

- ``plan_cache`` entries at most (0 keeps nothing): the least recently used entry goes when a
  new one would exceed it (as before bytes were counted; an agent that follows an evicted plan
  keeps it).
- ``plan_cache_bytes`` (0: no byte bound): the engine calls :meth:`PlanCache.trim` after every
  event, which evicts least recently used entries *that no task uses* until the bytes of the
  entries kept are within the bound.  An entry a task follows is not evicted (evicting it
  would free nothing: the task holds the plan); it becomes evictable when the last task using
  it ends, moves to another plan, or is forgotten.

**The size of an entry** (:func:`entry_bytes`) is an estimate that depends only on the outcome:
:data:`ENTRY_BYTES` for any outcome, plus, for a plan, :data:`PLAN_STATE_BYTES` per
configuration the planner expanded (``states_expanded``: the exact planners keep one table row
per expanded configuration in their policy) and the memo at its bound, :data:`MEMO_LIMIT`
decisions of :data:`MEMO_ENTRY_BYTES` each.  ``benchmarks/bench_plan_memory.py`` compares the
estimate with the process's resident memory.

:attr:`PlanCache.held` is the estimate of everything the cache's outcomes hold: the entries kept
plus those evicted by count that tasks still use.
"""

from __future__ import annotations

from collections import OrderedDict

from planner_svc.fleet.jobs import JobResult
from planner_svc.fleet.records import MEMO_LIMIT, Memo
from planner_svc.planning.base import Plan, Task

CacheKey = tuple[object, ...]

ENTRY_BYTES = 4_096
"""Every entry: the key, the outcome object, its task and summary."""
PLAN_STATE_BYTES = 320
"""Per configuration a planner expanded (about 93 MB for 300k configurations of test03_10,
issue 15: 310 bytes each)."""
MEMO_ENTRY_BYTES = 512
"""Per memoised decision (the decision, its path and cumulative costs)."""


def cache_key(task: Task, *, planner: str, seed: int, budget: int, objective: str) -> CacheKey:
    """What a plan job's outcome depends on (the graph by its digest)."""
    k = task.knowledge
    return (task.graph.digest, task.start, task.goal, k.known, k.on, planner, seed, budget, objective)


def entry_bytes(result: JobResult) -> int:
    """The deterministic size estimate of a cache entry for ``result`` (module doc)."""
    if isinstance(result, Plan):
        return ENTRY_BYTES + PLAN_STATE_BYTES * max(result.states_expanded, 0) + MEMO_LIMIT * MEMO_ENTRY_BYTES
    return ENTRY_BYTES


class PlanCache:
    """Outcomes and their decision memos by :func:`cache_key` (module doc for the bounds)."""

    def __init__(self, capacity: int, max_bytes: int = 0) -> None:
        self.capacity = capacity
        self.max_bytes = max_bytes
        self._entries: OrderedDict[CacheKey, tuple[JobResult, Memo]] = OrderedDict()
        self._size: dict[CacheKey, int] = {}  # every key cached or in use
        self._users: dict[CacheKey, int] = {}  # tasks following the outcome of a key
        self.bytes = 0
        """The estimated bytes of the entries kept."""
        self.held = 0
        """The estimated bytes of every outcome kept or in use (module doc)."""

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
        the capacity is 0.  Only the count bound applies here (bytes: :meth:`trim`)."""
        memo: Memo = {}
        if self.capacity <= 0:
            return memo
        if key in self._entries:  # (a job that ran twice for one key: the newer outcome stays)
            self._drop(key)
        self._entries[key] = (result, memo)
        self._entries.move_to_end(key)
        self._track(key, result)
        self.bytes += self._size[key]
        while len(self._entries) > self.capacity:
            self._drop(next(iter(self._entries)))
        return memo

    def use(self, key: CacheKey, result: JobResult) -> None:
        """A task follows ``result`` (the outcome of ``key``): its entry is not evicted by bytes."""
        self._track(key, result)
        self._users[key] = self._users.get(key, 0) + 1

    def unuse(self, key: CacheKey) -> None:
        """A task stopped following the outcome of ``key`` (it ended, replanned or was forgotten)."""
        n = self._users.get(key, 0) - 1
        if n > 0:
            self._users[key] = n
            return
        self._users.pop(key, None)
        self._untrack(key)

    def users(self, key: CacheKey) -> int:
        return self._users.get(key, 0)

    def trim(self) -> None:
        """Evict least recently used entries that no task uses until the bytes are within
        ``max_bytes`` (0: no byte bound)."""
        if self.max_bytes <= 0 or self.bytes <= self.max_bytes:
            return
        for key in [k for k in self._entries if k not in self._users]:  # (oldest first)
            self._drop(key)
            if self.bytes <= self.max_bytes:
                return

    def _track(self, key: CacheKey, result: JobResult) -> None:
        if key not in self._size:
            size = entry_bytes(result)
            self._size[key] = size
            self.held += size

    def _untrack(self, key: CacheKey) -> None:
        if key not in self._entries and key not in self._users:
            self.held -= self._size.pop(key, 0)

    def _drop(self, key: CacheKey) -> None:
        del self._entries[key]
        self.bytes -= self._size[key]
        self._untrack(key)

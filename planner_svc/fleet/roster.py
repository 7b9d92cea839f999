"""The agents with a slot: who has a task, on which map, and when an idle slot is freed.

Theory of operation
-------------------
An agent takes a *slot* with its first task (at most ``max_agents`` at once, checked by the
engine) and keeps it across tasks: a new assignment replaces the task in the same slot.  The
slot is freed when the agent says so (``CancelTask(release=True)``), when the map its task is
on is replaced, or when its task has ended and the agent has sent nothing for
``agent_idle_ns`` (event time, so replay frees the same slots at the same events).

Two indexes are kept sorted so that nothing costs a scan of the fleet: the agents with a slot
(status pages) and the agents on each map (replanning after a knowledge change, map reloads).
The idle rule is a heap of ``(when to look at the agent again, agent)``, one valid entry per
agent (a dictionary says which): an event with nothing due costs one comparison.  Ties go by
agent id, never by hashing.
"""

from __future__ import annotations

import bisect
import heapq

from planner_svc.fleet.context import Context
from planner_svc.fleet.records import AgentTask


class Roster:
    """The slots of the agents of ``ctx.tasks`` (module doc)."""

    __slots__ = ("_ctx", "_idle", "_idle_due", "_names", "_on_map")

    def __init__(self, ctx: Context) -> None:
        self._ctx = ctx
        self._names: list[str] = []  # the agents with a task, sorted (status pages)
        self._on_map: dict[str, list[str]] = {}  # map id -> the agents with a task on it, sorted
        self._idle: list[tuple[int, str]] = []  # heap of (when to look at the agent again, agent)
        self._idle_due: dict[str, int] = {}  # agent -> its one valid entry of _idle

    def names(self, offset: int, limit: int) -> list[str]:
        """``limit`` agents with a slot from the ``offset``-th, in id order."""
        return self._names[offset : offset + limit]

    def on(self, map_id: str) -> list[str]:
        """The agents with a task on ``map_id``, sorted (a copy: the caller may change the roster)."""
        return list(self._on_map.get(map_id, ()))

    def add(self, task: AgentTask) -> None:
        """``task`` is the first of an agent without one: it takes a slot."""
        ctx = self._ctx
        ctx.tasks[task.agent] = task
        ctx.counts[task.state] += 1
        bisect.insort(self._names, task.agent)
        bisect.insort(self._on_map.setdefault(task.map_id, []), task.agent)
        if ctx.config.agent_idle_ns > 0:
            self._look_again(task.agent, task.last_ns + ctx.config.agent_idle_ns)

    def replace(self, prev: AgentTask, task: AgentTask) -> None:
        """``task`` replaces the agent's ended task ``prev`` in its slot (``prev``'s plan is released)."""
        ctx = self._ctx
        ctx.tasks[task.agent] = task
        if prev.map_id != task.map_id:
            self._unindex(task.agent, prev.map_id)
            bisect.insort(self._on_map.setdefault(task.map_id, []), task.agent)
        ctx.counts[prev.state] -= 1
        ctx.counts[task.state] += 1
        ctx.release(prev)

    def forget(self, agent: str) -> None:
        """Free ``agent``'s slot: its task (ended), plan and basis are forgotten."""
        ctx = self._ctx
        task = ctx.tasks.pop(agent)
        ctx.counts[task.state] -= 1
        ctx.release(task)
        ctx.basis.pop(agent, None)
        self._idle_due.pop(agent, None)
        _remove(self._names, agent)
        self._unindex(agent, task.map_id)

    def free_idle(self, now: int) -> None:
        """Free the slots of agents whose task has ended and that have been silent for
        ``agent_idle_ns`` by ``now`` (event time; module doc)."""
        ctx = self._ctx
        idle = ctx.config.agent_idle_ns
        heap = self._idle
        while heap and heap[0][0] <= now:
            when, agent = heapq.heappop(heap)
            if self._idle_due.get(agent) != when:
                continue  # (an entry replaced by a later one)
            del self._idle_due[agent]
            t = ctx.tasks.get(agent)
            if t is None:
                continue
            if not t.state.terminal:
                self._look_again(agent, max(t.last_ns + idle, now + idle))
                continue
            free_at = max(t.last_ns, t.ended_ns) + idle
            if free_at > now:
                self._look_again(agent, free_at)
                continue
            self.forget(agent)
            ctx.out.log(
                "agent_freed",
                f"{agent!r}: slot freed, task {t.task_id} {t.state.value} and no request for {idle} ns",
            )

    def _unindex(self, agent: str, map_id: str) -> None:
        on = self._on_map.get(map_id)
        if on is not None:
            _remove(on, agent)
            if not on:
                del self._on_map[map_id]

    def _look_again(self, agent: str, when: int) -> None:
        self._idle_due[agent] = when
        heapq.heappush(self._idle, (when, agent))


def _remove(names: list[str], name: str) -> None:
    """Remove ``name`` from the sorted list ``names`` (if there)."""
    i = bisect.bisect_left(names, name)
    if i < len(names) and names[i] == name:
        del names[i]

"""Which planning job runs next: bounded queues and fair order (issue 15).  Pure: no zenoh, no
threads, no clock; the service calls it under its engine lock and tells it how long jobs took.

Theory of operation
-------------------
Every :class:`~planner_svc.messages.StartPlan` the engine emits becomes a :class:`Ticket`
(:meth:`Scheduler.push`).  A worker asks :meth:`Scheduler.pop` for the next one and reports
:meth:`Scheduler.finish` with the job's cost (seconds of work, measured by the caller).

**Order.**  Two classes: *urgent* jobs (someone waits for them: a fresh ``assign``, a ``next``
whose plan no longer holds, a decision to ``answer``) before *background* ones (``update`` and
``refresh`` replans after knowledge changed).  Within a class, start-time fair queueing over
maps, then over the agents of the chosen map: each map and each agent carries the work it
has used (its *tag*, charged when a job ends); the map with the smallest tag among those with
queued jobs goes first (on a tie, the one with fewer jobs running), and within it the agent
chosen the same way, and within an agent its jobs in arrival order.
A key that was idle is raised to the *virtual time* (the tag of the last key served) when it
queues again, so a newcomer neither waits behind others' backlog nor, for having been idle,
gets the pool to itself.  So one agent's heavy plans cannot starve another agent's fresh
assign, nor one map's those of another map: it waits at most for a running job to end, never
for the backlog.  (Many distinct agents on *one* map, each with one job, are served in turn:
nothing tells their jobs apart before they run.)  Ties break on
the key's name and the ticket's arrival number (no hashing decides anything).

**Bounds** (:meth:`Scheduler.admit`, called by the service *before* it applies a request):
``max_queued_jobs`` jobs waiting in total (a fresh assign is refused beyond it) and
``max_jobs_per_agent`` jobs queued or running per agent (cancelled ones still count until their
worker returns: an agent cannot pile up work faster than cancellation takes it away).  Both
refusals are :class:`~planner_svc.errors.LimitExceeded`; the service records each as a
:class:`~planner_svc.messages.Refused` event (:func:`refusal`), which the engine answers.
Superseded jobs are not queued behind the new one: :meth:`Scheduler.reap` removes every
queued job the engine no longer wants and names the running ones to stop.

**Preemption** (:meth:`Scheduler.preemption`): a running job can still hold every worker for
as long as its budget allows.  When an urgent job is due, every worker is busy, and a running
job on *another* map has run at least ``after`` seconds while its map, counting that running
time, has used more work than the due job's map, the due job may run *now* on an express
lane in place of that job (the due job for a victim: the first urgent job in the fair order
with the running jobs' time counted, among the maps other than the victim's; the *victim*:
background before urgent, then the one that has run longest, then the lowest job id);
:meth:`pop_due` takes it, and :meth:`finish` of the express job names the victim to resume.
At most ``max_preempted`` express jobs run at once (at the bound a due job waits for a
worker, as without preemption), a job is a victim at most once at a time, and an express job
may itself be a victim.  Agents of the *same* map never preempt each other (40 agents with
one hard plan each on one map look alike before they run: letting them preempt would fill the
express lanes with their plans); the caller decides what pausing
means (:mod:`.preempt`).  This is the only time-dependent decision, and it changes when a job
runs, never what it computes.

Memory: a ticket per queued or running job, and a tag per map and agent with work queued or
running, or used recently (idle keys at or behind the virtual time are forgotten, and at most
:data:`IDLE_TAGS` idle keys are kept).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from planner_svc.errors import InternalError, LimitExceeded
from planner_svc.messages import SCHEDULING_LIMITS, Inbound, Refused

URGENT_REASONS = frozenset({"assign", "next", "answer"})
"""Job reasons that somebody waits for (the rest, ``update`` and ``refresh``, are background)."""
IDLE_TAGS = 4096
"""At most this many idle maps and agents keep their tags (the oldest are forgotten first)."""


def refusal(event: Inbound, exc: LimitExceeded) -> Refused:
    """The :class:`~planner_svc.messages.Refused` event that records ``event`` refused by
    :meth:`Scheduler.admit` with ``exc``: the engine answers it with exactly ``exc``'s reply."""
    if exc.limit not in SCHEDULING_LIMITS:
        raise InternalError(f"{exc.limit} is not a scheduling bound")
    value, bound = int(exc.value), int(exc.bound)
    return Refused(event.time_ns, event.agent, event.request, exc.limit, value, bound, exc.what, event.rid)


@dataclass(frozen=True, slots=True)
class Ticket:
    """A job waiting or running: its engine id, agent, map, class and arrival number."""

    job: int
    agent: str
    map: str
    urgent: bool
    seq: int


EPSILON = 1e-3
"""Seconds past the instant a running job's map has used as much as a due job's map after which
:meth:`Scheduler.preemption` asks again (at equality the fair order does not favour the due
job yet)."""


@dataclass(frozen=True, slots=True)
class Preemption:
    """An urgent job due now (``due``, still queued: take it with :meth:`Scheduler.pop_due`)
    and the running job whose worker it takes (``victim``)."""

    due: Ticket
    victim: int


class _Tags:
    """Work used per key (start-time fair queueing tags) with the virtual time."""

    def __init__(self) -> None:
        self.used: dict[str, float] = {}
        self.busy: dict[str, int] = {}  # key -> tickets queued or running
        self.running: dict[str, int] = {}  # key -> tickets running
        self.vtime = 0.0

    def join(self, key: str) -> None:
        if self.busy.get(key, 0) == 0:
            self.used[key] = max(self.used.get(key, 0.0), self.vtime)
        self.busy[key] = self.busy.get(key, 0) + 1

    def served(self, key: str) -> None:
        self.vtime = max(self.vtime, self.used.get(key, 0.0))
        self.running[key] = self.running.get(key, 0) + 1

    def leave(self, key: str, cost: float, ran: bool) -> None:
        if ran:
            r = self.running[key] - 1
            if r:
                self.running[key] = r
            else:
                del self.running[key]
        self.used[key] = self.used.get(key, self.vtime) + cost
        n = self.busy.get(key, 0) - 1
        if n > 0:
            self.busy[key] = n
            return
        self.busy.pop(key, None)
        if self.used[key] <= self.vtime:
            del self.used[key]  # it would be raised to the virtual time anyway
        elif len(self.used) - len(self.busy) > IDLE_TAGS:
            self._forget()

    def _forget(self) -> None:
        """Down to 7/8 of :data:`IDLE_TAGS` idle keys, the least used first: one sort per
        ``IDLE_TAGS // 8`` keys that go idle, not one per event (that was a sort of 4,096 keys
        under the engine lock on every job's end once that many agents had been seen)."""
        idle = sorted((u, k) for k, u in self.used.items() if k not in self.busy)
        for _, k in idle[: len(idle) - (IDLE_TAGS - IDLE_TAGS // 8)]:
            del self.used[k]

    def order(self, key: str) -> tuple[float, int, str]:
        """Who goes first: the least work used, then the fewest jobs running (a running job's
        cost is charged when it ends), then the name."""
        return self.used.get(key, self.vtime), self.running.get(key, 0), key


class Scheduler:
    """Bounded, fair job queue (module doc).  ``max_queued_jobs`` and ``max_jobs_per_agent``
    are the bounds of the README's table of limits (``serve --max-queued-jobs``,
    ``--max-jobs-per-agent``)."""

    def __init__(self, max_queued_jobs: int = 256, max_jobs_per_agent: int = 4) -> None:
        if max_queued_jobs < 1 or max_jobs_per_agent < 1:
            raise InternalError("the scheduler's bounds must be at least 1")
        self.max_queued_jobs = max_queued_jobs
        self.max_jobs_per_agent = max_jobs_per_agent
        self._queues: dict[bool, dict[str, dict[str, deque[Ticket]]]] = {True: {}, False: {}}
        self._queued: dict[int, Ticket] = {}
        self._running: dict[int, Ticket] = {}
        self._per_agent: dict[str, int] = {}  # queued + running
        self._maps = _Tags()
        self._agents = _Tags()
        self._seq = 0
        self.refused = 0
        self._express: dict[int, int | None] = {}  # express job -> its victim (None: it ended)
        self._victims: dict[int, int] = {}  # victim -> the express job that preempted it
        self.preempted = 0

    # ------------------------------------------------------------------ bounds

    def admit(self, agent: str, fresh: bool) -> None:
        """Raise :class:`LimitExceeded` if a request of ``agent`` may not start more work now:
        ``fresh`` (a new task: it will need a job) while ``max_queued_jobs`` jobs wait, or
        while the agent has ``max_jobs_per_agent`` jobs queued or running."""
        mine = self._per_agent.get(agent, 0)
        if mine >= self.max_jobs_per_agent:
            self.refused += 1
            raise LimitExceeded(
                "max_jobs_per_agent", mine + 1, self.max_jobs_per_agent, f"planning jobs of agent {agent!r}"
            )
        if fresh and len(self._queued) >= self.max_queued_jobs:
            self.refused += 1
            raise LimitExceeded(
                "max_queued_jobs", len(self._queued) + 1, self.max_queued_jobs, "jobs waiting"
            )

    # ------------------------------------------------------------------ queue

    def push(self, job: int, agent: str, map_id: str, reason: str) -> Ticket:
        """Queue job ``job`` (its reason decides its class); returns its ticket."""
        if job in self._queued or job in self._running:
            raise InternalError(f"job {job} is queued already")
        self._seq += 1
        t = Ticket(job, agent, map_id, reason in URGENT_REASONS, self._seq)
        self._queues[t.urgent].setdefault(map_id, {}).setdefault(agent, deque()).append(t)
        self._queued[job] = t
        self._per_agent[agent] = self._per_agent.get(agent, 0) + 1
        self._maps.join(map_id)
        self._agents.join(agent)
        return t

    def pop(self) -> Ticket | None:
        """The next job to run (module doc), now counted as running; ``None``: nothing waits."""
        t = self._next()
        if t is not None:
            self._take(t)
        return t

    def _next(self) -> Ticket | None:
        for urgent in (True, False):
            maps = self._queues[urgent]
            if maps:
                return self._head(maps[min(maps, key=self._maps.order)])
        return None

    def _head(self, agents: dict[str, deque[Ticket]]) -> Ticket:
        """The next ticket of one map's queue: its first agent in the fair order's first."""
        return agents[min(agents, key=self._agents.order)][0]

    def _take(self, t: Ticket) -> None:
        agents = self._queues[t.urgent][t.map]
        q = agents[t.agent]
        if q[0] is not t:
            raise InternalError(f"job {t.job} is not at the head of its queue")
        q.popleft()
        if not q:
            del agents[t.agent]
            if not agents:
                del self._queues[t.urgent][t.map]
        del self._queued[t.job]
        self._running[t.job] = t
        self._maps.served(t.map)
        self._agents.served(t.agent)

    # ------------------------------------------------------------------ preemption

    def preemption(
        self, ran: Mapping[int, float], after: float, workers: int, max_preempted: int
    ) -> Preemption | float | None:
        """Whether an urgent job should take a running job's worker now (module doc).

        ``ran``: seconds each running job has run (paused time not counted; a job missing has
        run 0 s); ``workers``: the pool's workers (express jobs are not counted among them).
        Returns the :class:`Preemption`, or the seconds after which one could become due if
        nothing else happens (ask again then), or ``None`` (nothing can become due without an
        event: no urgent job waits, a worker is free, or ``max_preempted`` express jobs run)."""
        if max_preempted < 1 or len(self._express) >= max_preempted:
            return None
        if len(self._running) - len(self._express) < workers:
            return None  # a worker is free (or about to take the job)
        firsts = self._first_urgent_maps(ran)
        order_of = dict(firsts)
        best: tuple[tuple[float, int, str], bool, float, int] | None = None
        due_map = ""
        soonest: float | None = None
        for j, t in self._running.items():
            # the due job for this victim: the first urgent map but its own (a map never
            # preempts itself; the second is first among the others)
            m = next((key for key, _ in firsts if key != t.map), None)
            if j in self._victims or m is None:
                continue
            r = max(ran.get(j, 0.0), 0.0)
            short = self._maps.order(t.map)[0] + r - self._maps.order(m)[0]  # <= 0: it used less
            if r >= after and short > 0:
                key = (order_of[m], t.urgent, -r, j)  # the fairest due, then the victim order
                if best is None or key < best:
                    best, due_map = key, m
                continue
            # when it could be a victim if nothing else happens: once it has run a slice and
            # (as it runs on) its map has used more than the due job's (a hair past equality)
            wait = max(after - r, EPSILON - short)
            soonest = wait if soonest is None else min(soonest, wait)
        if best is None:
            return soonest
        return Preemption(self._head(self._queues[True][due_map]), best[3])

    def _first_urgent_maps(self, ran: Mapping[int, float]) -> list[tuple[str, tuple[float, int, str]]]:
        """The (at most) two maps with urgent jobs queued that come first in the fair order
        with the running jobs' time counted (a map's work used plus what its running jobs have
        run, charged only when they end), each with that order.  Without the running time, a
        map just served (its tag its last job's cost past the busy map's) came after the busy
        map's own queued jobs, which cannot preempt their own map: a fresh assign waited for
        the whole running job (``bench_soak --ab --flood-every 0``: 1-1.4 s)."""
        running: dict[str, float] = {}
        for j, t in self._running.items():
            running[t.map] = running.get(t.map, 0.0) + max(ran.get(j, 0.0), 0.0)
        firsts: list[tuple[str, tuple[float, int, str]]] = []
        for key in self._queues[True]:
            used, n, name = self._maps.order(key)
            o = (used + running.get(key, 0.0), n, name)
            firsts.append((key, o))
            if len(firsts) == 3:
                firsts.remove(max(firsts, key=lambda x: x[1]))
        return sorted(firsts, key=lambda x: x[1])

    def pop_due(self, p: Preemption) -> Ticket:
        """Run ``p.due`` now as an express job in place of ``p.victim`` (:meth:`preemption`,
        under the same lock: nothing changed in between)."""
        if p.due.job not in self._queued or p.victim not in self._running or p.victim in self._victims:
            raise InternalError(f"preemption of job {p.victim} by job {p.due.job} is stale")
        self._take(p.due)
        self._express[p.due.job] = p.victim
        self._victims[p.victim] = p.due.job
        self.preempted += 1
        return p.due

    def could_preempt_for(self, map_id: str) -> bool:
        """Whether a job of ``map_id`` could ever preempt a running job (one runs on another
        map): the service wakes its express lanes only then."""
        return any(t.map != map_id for t in self._running.values())

    @property
    def express(self) -> int:
        """Express jobs running (at most ``max_preempted``)."""
        return len(self._express)

    def preempted_by(self, victim: int) -> int | None:
        """The express job running in ``victim``'s place, if any."""
        return self._victims.get(victim)

    def finish(self, job: int, cost: float) -> int | None:
        """Job ``job`` (running) has returned after ``cost`` seconds of work.  Returns the job
        to resume if ``job`` ran in a preempted job's place and that job still runs."""
        t = self._running.pop(job, None)
        if t is None:
            raise InternalError(f"job {job} is not running")
        self._release(t, max(cost, 0.0), True)
        by = self._victims.pop(job, None)
        if by is not None:
            self._express[by] = None  # (its express job runs on; nothing to resume after it)
        victim = self._express.pop(job, None)
        if victim is not None:
            del self._victims[victim]
        return victim

    def reap(self, wanted: Callable[[int], bool]) -> tuple[list[int], list[int]]:
        """Remove every queued job for which ``wanted(job)`` is false; returns ``(removed,
        running)``: the removed queued jobs and the running jobs that are not wanted (the
        caller stops those; they stay counted until :meth:`finish`), each in job order."""
        removed = sorted(j for j in self._queued if not wanted(j))
        for j in removed:
            t = self._queued.pop(j)
            agents = self._queues[t.urgent][t.map]
            q = agents[t.agent]
            q.remove(t)
            if not q:
                del agents[t.agent]
                if not agents:
                    del self._queues[t.urgent][t.map]
            self._release(t, 0.0, False)
        running = sorted(j for j in self._running if not wanted(j))
        return removed, running

    def drain(self) -> list[int]:
        """Remove every queued job (the service is stopping); returns them in job order."""
        return self.reap(lambda _j: False)[0]

    def _release(self, t: Ticket, cost: float, ran: bool) -> None:
        n = self._per_agent[t.agent] - 1
        if n:
            self._per_agent[t.agent] = n
        else:
            del self._per_agent[t.agent]
        self._maps.leave(t.map, cost, ran)
        self._agents.leave(t.agent, cost, ran)

    # ------------------------------------------------------------------ what the status shows

    @property
    def queued(self) -> int:
        return len(self._queued)

    @property
    def running(self) -> list[int]:
        return sorted(self._running)

    def jobs_of(self, agent: str) -> int:
        """Jobs of ``agent`` queued or running."""
        return self._per_agent.get(agent, 0)

    def tags(self) -> int:
        """Tags held (maps and agents): bounded (module doc)."""
        return len(self._maps.used) + len(self._agents.used)

"""Replication of the fleet engine: the event log, the follower's inbox, the report buffer.

Replicas keep identical engines by applying the same events in the same order (the engine is
deterministic: ids and versions are counters, planning is a pure function of the job).  The
*leader* numbers every event it applies (``seq`` from 1, continued by the next leader) and
sends it to every follower, which acknowledges it as soon as it holds it; only then does the
leader let the event's answers go out.  So an answer an agent has seen is always held by every
follower that acknowledged it.  The protocol is described in :mod:`planner_svc.bus.replication`,
the roles in :mod:`planner_svc.bus.roles`; this module holds the bookkeeping, with no zenoh in it.

Thread-safe: every method takes the object's own lock.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Iterable

from planner_svc.messages import ReplicaEntry, Request, encode

LOG_PAGE = 500
"""Entries per reply on a replica's log key (a late replica asks page by page)."""
REPORT_BUFFER = 10_000
"""Reports a follower remembers until the leader's log shows them (oldest dropped first)."""
INBOX_LIMIT = 10_000
"""How far past its last applied entry a follower holds entries (so at most this many wait):
an entry further ahead is refused, and fetched later, when the follower gets there."""


class EventLog:
    """The replicated event log: entries ``1..last``, in order."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._entries: list[ReplicaEntry] = []

    @property
    def last(self) -> int:
        with self._lock:
            return len(self._entries)

    def append(self, entry: ReplicaEntry) -> None:
        """Add the next entry; raises ``ValueError`` if ``entry.seq`` is not ``last + 1``."""
        with self._lock:
            if entry.seq != len(self._entries) + 1:
                raise ValueError(f"log entry {entry.seq} does not follow {len(self._entries)}")
            self._entries.append(entry)

    def page(self, first: int, limit: int = LOG_PAGE) -> tuple[ReplicaEntry, ...]:
        """Entries ``first .. first + limit - 1`` (those that exist)."""
        with self._lock:
            lo = max(first, 1) - 1
            return tuple(self._entries[lo : lo + max(limit, 0)])


class Inbox:
    """Entries a follower holds but has not applied yet, by seq (duplicates ignored): only
    those within ``limit`` of the last applied one (so at most ``limit`` entries wait)."""

    def __init__(self, limit: int = INBOX_LIMIT) -> None:
        self.cv = threading.Condition()
        self.limit = limit
        self._waiting: dict[int, ReplicaEntry] = {}
        self._offered = 0  # the highest seq refused for being too far ahead

    def put(self, entries: Iterable[ReplicaEntry], applied: int) -> int:
        """Hold ``entries`` (in seq order) up to the first one more than ``limit`` past
        ``applied``; returns how many were taken (one applied or held already counts)."""
        n = 0
        with self.cv:
            for e in entries:
                if e.seq > applied + self.limit:
                    self._offered = max(self._offered, e.seq)
                    break
                if e.seq > applied:
                    self._waiting.setdefault(e.seq, e)
                n += 1
            self.cv.notify_all()
        return n

    def fits(self, seq: int, applied: int) -> bool:
        """Whether an entry numbered ``seq`` is within the inbox's reach (see :meth:`put`);
        if not, remembers it (:meth:`gap` then asks for what lies before it)."""
        if seq <= applied + self.limit:
            return True
        with self.cv:
            self._offered = max(self._offered, seq)
            self.cv.notify_all()
        return False

    def __len__(self) -> int:
        with self.cv:
            return len(self._waiting)

    def clear(self) -> None:
        """Forget every entry held and refused (a replica that takes the lead: its own log
        numbers the entries from now on)."""
        with self.cv:
            self._waiting.clear()
            self._offered = 0
            self.cv.notify_all()

    def peek(self, applied: int) -> ReplicaEntry | None:
        """The entry that follows ``applied``, left in place until it is applied (so that what
        a replica holds is always visible, also while it applies); drops older ones (caller
        holds ``cv``)."""
        for s in [s for s in self._waiting if s <= applied]:
            del self._waiting[s]
        return self._waiting.get(applied + 1)

    def gap(self, applied: int) -> int | None:
        """The first missing seq if later entries are waiting or were refused as too far
        ahead (caller holds ``cv``), else ``None``."""
        if self._waiting and min(self._waiting) > applied + 1:
            return applied + 1
        if not self._waiting and self._offered > applied:
            return applied + 1
        return None

    def following(self, applied: int) -> list[ReplicaEntry]:
        """The waiting entries that follow ``applied`` without a gap, left in place."""
        with self.cv:
            out = []
            nxt = applied + 1
            while nxt in self._waiting:
                out.append(self._waiting[nxt])
                nxt += 1
            return out

    def highest(self) -> int:
        with self.cv:
            return max(self._waiting, default=0)


class ReportBuffer:
    """Switch reports a follower received from agents, kept until the leader's log shows them
    (they are publications: if the leader dies before it applies one, the next leader applies
    it).  Matched by agent and encoded request; arrival order is kept."""

    def __init__(self, limit: int = REPORT_BUFFER) -> None:
        self._lock = threading.Lock()
        self._pending: deque[tuple[str, bytes, Request]] = deque()
        self._logged: dict[tuple[str, bytes], int] = {}
        self._limit = limit

    def received(self, agent: str, req: Request) -> None:
        key = (agent, encode(req))
        with self._lock:
            if self._logged.get(key, 0) > 0:  # the log was faster than the publication
                self._logged[key] -= 1
                if not self._logged[key]:
                    del self._logged[key]
                return
            self._pending.append((agent, key[1], req))
            while len(self._pending) > self._limit:
                self._pending.popleft()

    def logged(self, agent: str, req: Request) -> None:
        key = (agent, encode(req))
        with self._lock:
            for i, (a, data, _) in enumerate(self._pending):
                if (a, data) == key:
                    del self._pending[i]
                    return
            self._logged[key] = self._logged.get(key, 0) + 1
            if len(self._logged) > self._limit:
                self._logged.pop(next(iter(self._logged)))

    def drain(self) -> list[tuple[str, Request]]:
        """The reports never seen in the log, in arrival order (and forget them)."""
        with self._lock:
            out = [(a, r) for a, _, r in self._pending]
            self._pending.clear()
            self._logged.clear()
            return out

    def __len__(self) -> int:
        with self._lock:
            return len(self._pending)


def elect(live: Iterable[str], excluded: Iterable[str] = ()) -> str | None:
    """The replica that becomes leader: the smallest id among ``live`` replicas not
    ``excluded`` (the dead leader), ``None`` if there is none.  Every replica that sees the same
    live set elects the same one."""
    out = sorted(set(live) - set(excluded))
    return out[0] if out else None

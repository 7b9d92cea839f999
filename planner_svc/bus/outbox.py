"""Sending off the engine lock, in the engine's order (issue 15, item 3).

The service applies an event under its engine lock and used to send the event's replies and
publications before releasing it: every reply's encoding, signature and zenoh ``reply`` (about
two thirds of a cached next-action's time in the service) held up every other request, report
and worker waiting for the lock.  Now the engine's outputs are *queued* under the lock
(:meth:`Outbox.add`, in the engine's order) and *sent* after it is released
(:meth:`Outbox.flush`).

Order: items leave in exactly the order they were added (one FIFO, drained under one send
lock), so the promise of the service module holds as before: the replies of an event before
its publications, events in the order the engine applied them, whichever thread sends.
Whoever adds an item flushes afterwards; a thread that finds another one sending leaves its
items to it (that thread checks the queue again after releasing the send lock, so nothing is
stranded), so a callback thread never waits behind another thread's sends.

Pure Python and threads only (no zenoh): unit-tested in ``tests/unit/bus/test_outbox.py``.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable
from typing import Any

log = logging.getLogger("planner_svc.bus.outbox")


class Outbox:
    """A FIFO of sends (callables with their arguments) drained off the engine lock."""

    def __init__(self) -> None:
        self._items: deque[tuple[Callable[..., None], tuple[Any, ...]]] = deque()
        self._sending = threading.Lock()

    def add(self, send: Callable[..., None], *args: Any) -> None:
        """Queue ``send(*args)`` (call it under the engine lock, in the engine's order)."""
        self._items.append((send, args))

    def flush(self, wait: bool = False) -> None:
        """Send everything queued, in order.  If another thread is sending, return at once (it
        sends these too), unless ``wait``: then wait for it and make sure the queue is empty
        (:meth:`PlannerService.close` before it answers the rest and lets the session go)."""
        while self._items:
            if not self._sending.acquire(blocking=wait):
                return  # the sender re-checks the queue after it releases the lock
            try:
                while self._items:
                    send, args = self._items.popleft()
                    try:
                        send(*args)
                    except Exception:  # a bug in one send must not strand the others
                        log.exception("sending %s failed", getattr(send, "__name__", send))
            finally:
                self._sending.release()

    def __len__(self) -> int:
        return len(self._items)

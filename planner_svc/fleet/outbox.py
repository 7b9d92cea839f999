"""The outputs of one event, in the order the engine's pieces produce them.

Theory of operation
-------------------
Every piece of the engine (:mod:`.decisions`, :mod:`.pending`, :mod:`.plans`,
:mod:`.learning`, the roster and the event handlers of :mod:`.engine`) says what it has to say
through one :class:`Outbox`, the engine's, instead of appending to a list handed down through
its signatures.  ``Engine.apply`` takes the outputs after each event (:meth:`Outbox.take`; an
event that raises, with ``raise_internal``, takes them with it), so between events the outbox
is empty, and the outputs of an event are exactly the ones its handling produced, in order.

Each method names one kind of output and builds exactly the record the engine always built
(the same wire types, the same fields), so recordings do not change by a byte.  One rule lives
here, once: a reply (an answer or an error) to a request without a request id is dropped,
because nobody waits for it.
"""

from __future__ import annotations

from planner_svc.errors import PlannerError
from planner_svc.messages import (
    Answer,
    ErrorReply,
    KnowledgeUpdate,
    Logged,
    Notice,
    Output,
    PlanDone,
    SendKnowledge,
    SendReply,
    SendUpdate,
    StartPlan,
    Update,
)


class Outbox:
    """The outputs produced so far by the current event, in order."""

    __slots__ = ("_items",)

    def __init__(self) -> None:
        self._items: list[Output] = []

    def __len__(self) -> int:
        return len(self._items)

    def take(self) -> list[Output]:
        """The outputs so far, in order; the outbox is empty afterwards."""
        items, self._items = self._items, []
        return items

    def reply(self, rid: int | None, agent: str, answer: Answer) -> None:
        """Answer request ``rid`` of ``agent`` (nothing when ``rid`` is None)."""
        if rid is not None:
            self._items.append(SendReply(rid, agent, answer))

    def error(self, rid: int | None, agent: str, exc: PlannerError) -> None:
        """Answer request ``rid`` of ``agent`` with the error ``exc`` (nothing when ``rid`` is None)."""
        if rid is not None:
            self._items.append(SendReply(rid, agent, ErrorReply(exc.code, exc.message, agent)))

    def update(self, agent: str, update: Update) -> None:
        """Publish ``update`` on ``agent``'s updates key."""
        self._items.append(SendUpdate(agent, update))

    def notice(self, agent: str, code: str, message: str) -> None:
        """Publish a :class:`~planner_svc.messages.Notice` to ``agent`` (something with no answer)."""
        self._items.append(SendUpdate(agent, Notice(code, message, agent)))

    def knowledge(self, update: KnowledgeUpdate) -> None:
        """Publish ``update`` on its map's knowledge key."""
        self._items.append(SendKnowledge(update))

    def start(self, job: StartPlan) -> None:
        """Ask the runner to run a planning job."""
        self._items.append(job)

    def done(self, done: PlanDone) -> None:
        """Say what became of a planning outcome."""
        self._items.append(done)

    def log(self, code: str, message: str) -> None:
        """A log line that concerns no agent's request."""
        self._items.append(Logged(code, message))

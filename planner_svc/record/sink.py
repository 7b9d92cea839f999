"""What the service records its events into: the :class:`EventSink` protocol.

The service calls its sink under the engine lock after every ``engine.apply`` and before any
output is dispatched: ``sink(event, outputs, answers)``.  A sink whose ``takes_answers`` is true
(:class:`~planner_svc.record.writer.Recorder`) is given, beside each output, the JSON of a
reply's answer, encoded once with :data:`~planner_svc.record.format.CANONICAL`, which the
service then sends as it is; otherwise ``answers`` is ``None``.  Any plain
``recorder(event, outputs)`` callable still works: :func:`as_sink` wraps it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from planner_svc.messages import Event, Output

if TYPE_CHECKING:
    from planner_svc.record.writer import Recorder

PlainRecorder = Callable[[Event, list[Output]], None]
"""A recorder that takes no answers: ``recorder(event, outputs)``."""


@runtime_checkable
class EventSink(Protocol):
    """Records the service's events (module doc).  Must not raise."""

    @property
    def takes_answers(self) -> bool:
        """Whether the caller should pass the replies' JSON (else ``answers`` is ``None``)."""
        ...

    def __call__(
        self, event: Event, outputs: list[Output], answers: Sequence[bytes | None] | None, /
    ) -> None:
        """Record ``event`` and its ``outputs`` (``answers``: see the module doc)."""
        ...


class PlainSink:
    """An :class:`EventSink` around a plain ``recorder(event, outputs)`` (it takes no answers)."""

    takes_answers = False

    def __init__(self, recorder: PlainRecorder) -> None:
        self.recorder = recorder

    def __call__(
        self, event: Event, outputs: list[Output], answers: Sequence[bytes | None] | None, /
    ) -> None:
        self.recorder(event, outputs)


def as_sink(recorder: EventSink | PlainRecorder | None) -> EventSink | None:
    """``recorder`` as an :class:`EventSink` (``None`` stays ``None``)."""
    if recorder is None or isinstance(recorder, EventSink):
        return recorder
    return PlainSink(recorder)


if TYPE_CHECKING:  # mypy --strict checks the recorder against the protocol

    def _the_recorder_is_a_sink(recorder: Recorder) -> EventSink:
        return recorder

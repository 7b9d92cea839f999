"""The live view: ``serve --foxglove-port N`` streams the scene over the Foxglove WebSocket protocol.

The same ``foxglove.SceneUpdate`` messages as a recording's scene channel
(:mod:`planner_svc.record.scene`, topic ``/planner/scene``, JSON with the published schema) go
to any Foxglove-compatible viewer connected to ``ws://127.0.0.1:N`` (Foxglove's "Foxglove
WebSocket" connection, Lichtblick), served by the Foxglove SDK (``pip install
planner-svc[foxglove]``, package ``foxglove-sdk``).  The server binds 127.0.0.1 only.

:class:`LiveScene` is the service's event sink (:mod:`planner_svc.record.sink`), in front of the
recorder if there is one: under the engine lock it calls the recorder, then puts the event and
its outputs on a queue, and nothing more.  A thread of its own takes them in order, applies them
to a :class:`~planner_svc.record.scene.SceneBuilder` and, only while a viewer is subscribed,
renders and sends what changed, at most :data:`PERIOD` apart (what changed meanwhile goes in one
update); a viewer that subscribes gets the whole state first.  Nothing
of it feeds back into a decision, and a viewer that is slow or gone costs the service nothing
but the SDK's bounded per-client backlog.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, cast

from planner_svc.errors import MissingExtra
from planner_svc.messages import Event, Output
from planner_svc.record.scene import SCENE_SCHEMA, SCENE_TOPIC, SceneBuilder, scene_schema_bytes
from planner_svc.record.sink import EventSink

if TYPE_CHECKING:
    from planner_svc.bus.service import PlannerService
    from planner_svc.record.writer import Recorder

log = logging.getLogger("planner_svc.foxglove")

HOST = "127.0.0.1"
PERIOD = 0.05
"""Seconds between two updates at most 20 a second: what changed meanwhile is sent at once, so
the drawing takes the service's interpreter lock a bounded number of times a second."""
_FULL = object()  # (a queue item: send the whole state, a viewer subscribed)
_STOP = object()


def _sdk() -> Any:
    try:
        import foxglove
    except ImportError:
        raise MissingExtra(
            "--foxglove-port needs the Foxglove SDK: pip install 'planner-svc[foxglove]'"
        ) from None
    return foxglove


class LiveScene:
    """Serve the scene live on ``127.0.0.1:port`` (0: a free port, see :attr:`port`); module
    doc.  Raises :class:`MissingExtra` without the SDK, ``OSError`` if the port is taken."""

    def __init__(self, port: int, inner: EventSink | None = None) -> None:
        fg = _sdk()
        self.inner = inner
        self.takes_answers = bool(inner is not None and inner.takes_answers)
        self.builder = SceneBuilder()
        self.sent = 0
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._context = fg.Context()
        live = self

        class _Listener(fg.ServerListener):  # type: ignore[misc,name-defined]
            def on_subscribe(self, client: Any, channel: Any) -> None:
                if channel.topic == SCENE_TOPIC:
                    live._queue.put(_FULL)

        self.channel = fg.Channel(
            SCENE_TOPIC,
            schema=fg.Schema(name=SCENE_SCHEMA, encoding="jsonschema", data=scene_schema_bytes()),
            message_encoding="json",
            context=self._context,
        )
        try:
            self.server = fg.start_server(
                name="planner-svc", host=HOST, port=port, server_listener=_Listener(), context=self._context
            )
        except Exception as exc:  # (the SDK raises its own error types for a port in use)
            raise OSError(f"cannot serve the Foxglove live view on {HOST}:{port}: {exc}") from None
        self.port = int(self.server.port)
        self._thread = threading.Thread(target=self._run, name="planner-foxglove", daemon=True)
        self._thread.start()

    def attach(self, svc: PlannerService) -> None:
        """Put the live view in front of ``svc``'s recorder (before :meth:`~PlannerService.start`)."""
        self.inner = svc.recorder
        self.takes_answers = bool(self.inner is not None and self.inner.takes_answers)
        svc.recorder = cast("Recorder", self)  # (an EventSink: the setter wraps only plain callables)

    def __call__(
        self, event: Event, outputs: list[Output], answers: Sequence[bytes | None] | None = None, /
    ) -> None:
        if self.inner is not None:
            self.inner(event, outputs, answers)
        self._queue.put((event, outputs))

    def _run(self) -> None:
        b = self.builder
        ch = self.channel
        while True:
            items = [self._queue.get()]
            while True:  # (everything queued meanwhile: applied at once, drawn once)
                try:
                    items.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            changed: dict[str, None] = {}
            full = False
            try:
                for item in items:
                    if item is _STOP:
                        return
                    if item is _FULL:
                        full = True
                        continue
                    event, outputs = item
                    self._last = event.time_ns
                    changed.update(dict.fromkeys(b.apply(event, outputs)))
                ids = b.entity_ids() if full else list(changed)
                if ids and (full or ch.has_sinks()):
                    ch.log(b.render(ids, self._last), log_time=self._last)
                    self.sent += 1
            except Exception:  # (never into the service; the view is best effort)
                log.exception("the Foxglove live view failed on an event")
            time.sleep(PERIOD)  # (pacing only: a viewer needs no more; nothing decides by it)

    _last = 0

    def close(self) -> None:
        """Stop the thread and the server (idempotent)."""
        if self._thread.is_alive():
            self._queue.put(_STOP)
            self._thread.join()
        self.server.stop()

    def describe(self) -> str:
        return f"Foxglove live view on ws://{HOST}:{self.port} (topic {SCENE_TOPIC})"

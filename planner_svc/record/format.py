"""The recording format, ``planner-svc/recording@2``: what is in a file, and how it evolves.

Layout of one file (an MCAP file; a rotated recording is several, one per *segment*)
-------------------------------------------------------------------------------------
While the service runs, a file is written unchunked (every record appended as it happens,
:mod:`.mcapwrite`); when it is finished it gets a summary and is *compacted*: rewritten by the
official ``mcap`` writer in compressed chunks with chunk and message indexes
(:mod:`.recover`).  The records are the same either way:

- Header: profile ``""``, library ``planner-svc/<version>`` (``+ mcap-python/<version>``
  once compacted).
- Metadata ``run`` (first record after the header), string values:

  ================== ==========================================================================
  ``format``         ``planner-svc/recording@2`` (:data:`FORMAT`; ``@1`` files are still read)
  ``software``       the planner-svc version that wrote the file
  ``protocol``       the bus message contract (:data:`planner_svc.messages.PROTOCOL`)
  ``run_id``         the same in every segment of one recording
  ``segment``        0, 1, 2, ... (the file's place in the recording)
  ``first_event``    the ``seq`` of the segment's first event (1 in segment 0)
  ``engine_config``  the full :class:`~planner_svc.fleet.jobs.EngineConfig`, canonical JSON
                     (every field, sorted keys, no spaces)
  ``engine_config_sha256``  sha256 of those bytes (hex)
  ``seeds``          JSON object of the run's seeds (for example the demo's world seed; task
                     seeds are in the recorded requests)
  ``maps``           JSON object ``{map id: sha256}`` of the maps loaded before this segment
  ``service_id``, ``python``, ``msgspec``, ``writer``, ``created_utc``, ``recorder``
                     informational (``recorder``: the flush, rotation and compaction settings)
  ================== ==========================================================================

- Metadata ``map`` after each map that loaded: ``map``, ``sha256``, ``event`` (its seq),
  ``name``, ``version``.  Metadata ``recovered`` in a file that ``recover`` rebuilt:
  ``source``, ``events``, ``dropped``, ``problem``.
- Channel :data:`EVENTS_TOPIC` (schema :data:`EVENT_SCHEMA`): one :class:`EventRecord` per
  event the engine acted on, in the engine's order.
- Channel :data:`OUTPUTS_TOPIC` (schema :data:`OUTPUT_SCHEMA`): one :class:`OutputRecord` per
  output, right after the event that produced it, in the engine's order.
- Both channels: ``message_encoding`` ``json``, ``jsonschema`` schemas (the same as
  ``schemas/record_event.schema.json`` and ``record_output.schema.json``).  MCAP ``sequence``
  is the record's ``seq`` (per channel, from 1, continuing across segments; modulo 2^32).
  ``log_time`` is the event's ``time_ns`` (the service's receive or decision time), raised to
  the previous log time if the clock stepped back, so the file is in log-time order; ties
  keep file order, and nothing depends on them.  ``publish_time`` is the event's own
  ``time_ns``.  Outputs carry their event's times.

The JSON of every record is written with :data:`CANONICAL` (msgspec, deterministic order), so
the ``output`` bytes inside an :class:`OutputRecord` are exactly what a replay compares.

Times that JavaScript reads exactly (``@2``)
--------------------------------------------
Every ``time_ns`` of today exceeds 2^53, so a JavaScript reader (Foxglove, ``JSON.parse``)
rounds the integer to the nearest representable double (a few hundred nanoseconds off).  From
format ``@2`` on, every :class:`EventRecord` and :class:`OutputRecord` also carries the event's
time as Foxglove's ``time`` type, ``{"sec": S, "nsec": N}`` (:class:`Time`: ``S`` whole seconds,
``0 <= N < 10^9``, ``S * 10^9 + N == time_ns``), two integers far below 2^53.  The nanosecond
integer stays where it was (inside ``event``), so Python readers and older tools are unchanged;
the reader checks that the two agree.  ``@1`` files have no ``time`` and are still read.
Times *inside* events and outputs (an agent's ``SwitchReport.time_ns``, a knowledge
``SwitchState.time_ns`` or ``expires_ns``) are part of the bus protocol and stay nanosecond
integers; only the envelope's copy of the event time is JavaScript-exact.

Versioning
----------
``FORMAT`` changes (``@2``) only when this layout changes incompatibly (channels, envelope
fields, metadata keys that a reader needs).  Within a format version, records evolve by
msgspec's rules: new fields get defaults that reproduce the old behaviour, nothing is renamed,
removed or re-tagged (see :mod:`planner_svc.messages`).  Hence:

- an *older* file replays with newer code: its events decode (missing fields take their
  defaults), its engine configuration decodes (new ``EngineConfig`` fields take defaults that
  keep old behaviour), and a reader keeps accepting every older format version;
- a *newer* file is refused with ``recording_too_new`` and a message naming the file's format
  and software version: a format version above :data:`FORMAT_VERSION`, or a record or
  configuration with a field this version does not know;
- a file that is not a recording at all (not MCAP, or no ``run`` metadata) is
  ``recording_invalid``.

Whether the *decisions* replay equal is another matter: a newer planner may decide
differently.  ``planner-replay check`` compares every output and says, with the versions, when
they differ.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

import msgspec

from planner_svc.fleet.jobs import EngineConfig
from planner_svc.messages import Action, Event, Output, PlanUpdate, SendReply, SendUpdate, TaskAssigned
from planner_svc.record.errors import RecordingError, RecordingTooNew
from planner_svc.schemaform import normalized_schema

FORMAT_NAME = "planner-svc/recording"
FORMAT_VERSION = 2
FORMAT = f"{FORMAT_NAME}@{FORMAT_VERSION}"
"""The format this code writes; it reads every version up to it."""

EVENTS_TOPIC = "/planner/events"
OUTPUTS_TOPIC = "/planner/outputs"
EVENT_SCHEMA = "planner_svc.record.EventRecord"
OUTPUT_SCHEMA = "planner_svc.record.OutputRecord"
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
RUN_METADATA = "run"
MAP_METADATA = "map"
RECOVERED_METADATA = "recovered"
FILE_SUFFIX = ".mcap"

CANONICAL = msgspec.json.Encoder(order="deterministic")
"""The encoder of every recorded record (struct fields in declaration order, dict keys sorted)."""
_SORTED = msgspec.json.Encoder(order="sorted")


NS_PER_SEC = 1_000_000_000


class Time(msgspec.Struct, frozen=True):
    """A time as Foxglove's ``time`` type: ``sec`` whole seconds and ``nsec`` nanoseconds
    (``0 <= nsec < 10^9``), both exact in JavaScript (module doc, format ``@2``)."""

    sec: int
    nsec: int

    @staticmethod
    def of(time_ns: int) -> Time:
        sec, nsec = divmod(time_ns, NS_PER_SEC)
        return Time(sec, nsec)

    @property
    def ns(self) -> int:
        return self.sec * NS_PER_SEC + self.nsec


class EventRecord(msgspec.Struct, frozen=True, omit_defaults=True):
    """One event the engine acted on: ``seq`` (1, 2, ... over the whole recording), how many
    outputs it produced (``outputs``: the :class:`OutputRecord` that follow), the event, and
    (format ``@2``) ``time``, the event's ``time_ns`` as ``{sec, nsec}``."""

    seq: int
    outputs: int
    event: Event
    time: Time | None = None


class OutputRecord(msgspec.Struct, frozen=True, omit_defaults=True):
    """One output: ``seq`` (1, 2, ... over the recording), the ``event`` seq that produced it,
    its ``index`` among that event's outputs (from 0), the output, and (format ``@2``) ``time``,
    its event's ``time_ns`` as ``{sec, nsec}``."""

    seq: int
    event: int
    index: int
    output: Output
    time: Time | None = None


class RawOutputRecord(msgspec.Struct, frozen=True):
    """:class:`OutputRecord` as read for a comparison: ``output`` keeps its exact bytes."""

    seq: int
    event: int
    index: int
    output: msgspec.Raw
    time: Time | None = None


EVENT_RECORD_DECODER = msgspec.json.Decoder(EventRecord)
RAW_OUTPUT_DECODER = msgspec.json.Decoder(RawOutputRecord)


def canonical_config(config: EngineConfig) -> bytes:
    """The canonical JSON of ``config``: every field, keys sorted, no whitespace."""
    return _SORTED.encode(msgspec.to_builtins(config))


def config_sha256(config_json: bytes | str) -> str:
    data = config_json.encode() if isinstance(config_json, str) else config_json
    return hashlib.sha256(data).hexdigest()


def config_from_json(text: str, sha256: str | None, where: str) -> EngineConfig:
    """The recorded engine configuration; raises :class:`RecordingError` if it does not match
    its hash, :class:`RecordingTooNew` if it has fields this version does not know."""
    if sha256 is not None and config_sha256(text) != sha256:
        raise RecordingError(f"{where}: the engine configuration does not match its sha256 (corrupt)")
    try:
        config = msgspec.json.decode(text, type=EngineConfig)
        if '"semantics"' not in text:  # recorded before the field existed: the rules of then
            config = msgspec.structs.replace(config, objective="A", semantics=1)
        if '"conflict_policy"' not in text:  # (every recording names it; the default changed)
            config = msgspec.structs.replace(config, conflict_policy="first")
        if '"plan_cache_bytes"' not in text:  # recorded before issue 15's bounds: none of them
            config = msgspec.structs.replace(config, plan_cache_bytes=0, agent_idle_ns=0)
        if '"action_poses"' not in text:  # recorded before moves carried poses (issue 18)
            config = msgspec.structs.replace(config, action_poses=False)
        if '"work_limits"' not in text:  # recorded before work options were refused (issue 15)
            config = msgspec.structs.replace(config, work_limits=False)
        if '"max_search_bytes"' not in text:  # recorded before search trees were bounded
            config = msgspec.structs.replace(config, max_search_bytes=0)
    except msgspec.ValidationError as exc:
        if "unknown field" in str(exc).lower():
            raise RecordingTooNew(
                f"{where}: the engine configuration has a field this version does not know ({exc});"
                " it was recorded by a newer planner-svc"
            ) from None
        raise RecordingError(f"{where}: bad engine configuration: {exc}") from None
    except msgspec.DecodeError as exc:
        raise RecordingError(f"{where}: bad engine configuration: {exc}") from None
    c = config
    if not (
        1 <= c.default_budget <= c.max_budget
        and c.max_agents >= 1
        and c.plan_cache >= 0
        and c.plan_cache_bytes >= 0
        and c.agent_idle_ns >= 0
        and c.max_status_agents >= 1
    ):
        raise RecordingError(
            f"{where}: an engine configuration that no service runs (budgets {c.default_budget} and"
            f" {c.max_budget}, max_agents {c.max_agents}, plan_cache {c.plan_cache}, plan_cache_bytes"
            f" {c.plan_cache_bytes}, agent_idle_ns {c.agent_idle_ns}, max_status_agents"
            f" {c.max_status_agents}): replay could not"
            " reproduce it honestly"
        )
    return config


def parse_format(value: str | None, where: str, software: str | None = None) -> int:
    """The format version of a ``run`` record's ``format`` value (module doc for the rules)."""
    name, at, version = (value or "").partition("@")
    if name != FORMAT_NAME or not at or not version.isdigit():
        raise RecordingError(f"{where}: not a planner-svc recording (format {value!r}, expected {FORMAT})")
    n = int(version)
    if n < 1:
        raise RecordingError(f"{where}: format {value!r} does not exist (versions start at @1): corrupt")
    if n > FORMAT_VERSION:
        by = f" by planner-svc {software}" if software else ""
        raise RecordingTooNew(
            f"{where}: written in format {value}{by}; this planner-svc reads up to {FORMAT}:"
            " upgrade planner-svc to replay it"
        )
    return n


def json_text(value: Any) -> str:
    """Canonical JSON text of a plain value (metadata values are strings)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def record_schema(tp: Any) -> bytes:
    """The ``jsonschema`` schema bytes of a record type (the normalised, Foxglove form)."""
    return json.dumps(normalized_schema(tp), sort_keys=True, separators=(",", ":")).encode()


def is_decision(output: Output) -> bool:
    """Whether ``output`` tells an agent what to do (an answer or a plan update)."""
    if isinstance(output, SendReply):
        return isinstance(output.answer, Action | TaskAssigned)
    return isinstance(output, SendUpdate) and isinstance(output.update, PlanUpdate)

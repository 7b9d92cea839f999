"""The bounds on inputs that a parser checks before it builds anything (issue 15).

One struct, :class:`MapLimits`, holds every bound on what a map file or a bus payload may
hold; every loader takes ``limits: MapLimits = DEFAULT_LIMITS`` and refuses an input over a
bound with :class:`~planner_svc.errors.LimitExceeded` naming the field (the names are those of
the README's table of limits).  The checks are ordered so that the cheap one comes first:

- ``max_map_bytes``: the file size, from ``stat`` before the file is read (or the length of
  in-memory data); also the largest bus payload that carries a map (a replica entry, a map
  document);
- ``max_json_depth``: nesting of ``[`` and ``{``, found by a byte scan (:func:`json_depth`)
  before any JSON decoder recurses; YAML nesting is counted on the composed node graph;
- ``max_yaml_aliases``: the nodes that YAML aliases add when they are expanded, counted on the
  composed node graph before anything is constructed (a "billion laughs" file is refused in
  time linear in its size);
- ``max_map_vertices`` and ``max_map_connections``: declared counts (a CTP header) are checked
  before any list is allocated; counted ones (JSON, YAML, GeoJSON, Open-RMF) as soon as the
  document is decoded, before the importers build their elements;
- ``max_payload_bytes``: a request an agent sends (assign, next, report).

The defaults fit a 24 GB machine: a map at the vertex bound takes about 2 GB to load as JSON,
3.5 GB as a Nav2 GeoJSON graph since its features are read one at a time (13 GB by the 1e5
figure before; 3,464 MB measured), an Open-RMF YAML 6.1 GB and a planner-svc YAML 1.7 GB since
their lean decoding (the README's figures for big maps).
Pure: no I/O, no state.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, fields, replace
from typing import Any

from planner_svc.errors import InvalidRequest, LimitExceeded


@dataclass(frozen=True, slots=True)
class MapLimits:
    """Bounds on map files and payloads (module doc).  Every field is a positive integer."""

    max_map_bytes: int = 2 << 30
    """Bytes of a map file (2 GiB: a Nav2 GeoJSON graph of 1e6 vertices is about 1 GB)."""
    max_map_vertices: int = 1_000_000
    """Vertices of a map, checked before they are built."""
    max_map_connections: int = 4_000_000
    """Edges plus switches (plus Nav2 edges, Open-RMF lanes) of a map."""
    max_yaml_aliases: int = 10_000
    """Nodes that the aliases of a YAML document add when expanded (0: no alias at all)."""
    max_json_depth: int = 64
    """Nesting depth of arrays and objects in JSON or YAML (a map needs 6)."""
    max_payload_bytes: int = 65_536
    """Bytes of one request from an agent (64 KiB; the service's ``--max-payload-bytes``)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise InvalidRequest(f"{f.name} must be an integer >= 0, got {value!r}")
            if value == 0 and f.name != "max_yaml_aliases":
                raise InvalidRequest(f"{f.name} must be positive, got 0")

    def updated(self, **changes: Any) -> MapLimits:
        """A copy with the given fields changed (``None`` values are ignored)."""
        return replace(self, **{k: v for k, v in changes.items() if v is not None})

    def check(self, limit: str, value: int, what: str = "") -> None:
        """Raise :class:`LimitExceeded` if ``value`` is over the field ``limit``."""
        bound = getattr(self, limit)
        if value > bound:
            raise LimitExceeded(limit, value, bound, what)


DEFAULT_LIMITS = MapLimits()
"""The defaults, used by every loader unless told otherwise."""

LIMIT_FIELDS = tuple(f.name for f in fields(MapLimits))

_ESCAPE = re.compile(rb"\\.", re.DOTALL)
_NOT_SPECIAL = bytes(sorted(set(range(256)) - set(b'[]{}":')))
_CHUNK = 1 << 22


def json_scan(data: bytes) -> tuple[int, int]:
    """``(depth, members)`` of JSON ``data``: the largest nesting depth of ``[``/``{`` and the
    number of ``:`` (in valid JSON, object members), both outside strings.

    A byte scan in C and numpy, in bounded memory: escapes are dropped (only if there is a
    backslash), then every byte but brackets, colons and quotes; what is left is looped over in
    Python if it is short (no numpy import for a small map), else read in chunks of 4 MiB, a
    byte being inside a string when an odd number of quotes comes before it (a running parity,
    carried from chunk to chunk with the depth).  No JSON object is built.  For malformed JSON
    (an unterminated string) the depth bounds the one a decoder reaches before it fails.
    """
    text = _ESCAPE.sub(b"", data) if b"\\" in data else data
    rest = text.translate(None, _NOT_SPECIAL)
    del text
    if len(rest) <= _SMALL_SCAN:
        return _scan_small(rest)
    return _scan_chunks(rest)


_SMALL_SCAN = 1 << 16
"""Special bytes below which :func:`json_scan` loops in Python: a small map (the CLI's start-up,
a request) does not import numpy, and the loop costs well under a millisecond."""


def _scan_small(rest: bytes) -> tuple[int, int]:
    """:func:`json_scan` of the special bytes ``rest`` in a Python loop."""
    depth = best = members = 0
    inside = False
    for b in rest:
        if b == 0x22:
            inside = not inside
        elif inside:
            continue
        elif b == 0x5B or b == 0x7B:
            depth += 1
            best = max(best, depth)
        elif b == 0x5D or b == 0x7D:
            depth -= 1
        else:  # ':'
            members += 1
    return best, members


def _scan_chunks(rest: bytes) -> tuple[int, int]:
    """:func:`json_scan` of the special bytes ``rest`` with numpy, in chunks."""
    import numpy as np  # only for large payloads: the CLI's start-up does not pay for it

    depth = best = members = 0
    odd = 0
    for k in range(0, len(rest), _CHUNK):
        a = np.frombuffer(rest, dtype=np.uint8, count=min(_CHUNK, len(rest) - k), offset=k)
        quote = a == 0x22
        inside = (np.cumsum(quote, dtype=np.uint8) + odd) & 1  # (the parity survives the wrap)
        odd = int(inside[-1])
        out = (inside == 0) & ~quote
        step = ((a == 0x5B) | (a == 0x7B)).astype(np.int8) - ((a == 0x5D) | (a == 0x7D))
        step[~out] = 0
        run = np.cumsum(step, dtype=np.int64) + depth
        best = max(best, int(run.max()))
        depth = int(run[-1])
        members += int(np.count_nonzero((a == 0x3A) & out))
    return max(0, best), members


def json_depth(data: bytes) -> int:
    """The largest nesting depth of ``[``/``{`` in JSON ``data``, outside strings (:func:`json_scan`)."""
    if b"[" not in data and b"{" not in data:
        return 0
    return json_scan(data)[0]


def check_json(
    data: bytes, limits: MapLimits, what: str, max_bytes: str | None = "max_payload_bytes"
) -> None:
    """Refuse JSON ``data`` over ``limits`` (its size against the field ``max_bytes``, unless
    ``None``, then its depth) with :class:`LimitExceeded`, before anything decodes it."""
    if max_bytes is not None:
        limits.check(max_bytes, len(data), what)
    if data.count(b"[") + data.count(b"{") > limits.max_json_depth:
        limits.check("max_json_depth", json_depth(data), what)

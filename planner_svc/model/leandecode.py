"""Lean decoding of big JSON and YAML map documents: the common case fast, in little memory.

:func:`~planner_svc.model.mapcheck.decode_document` tries these first and falls back to its
own, exact decoders (which report every problem with its line and path) whenever they decline:
they only ever return a document when it is *the same document* the exact decoders would have
returned, and otherwise return :data:`DECLINED`.  So they change time and memory, never an
answer or an error message (``tests/unit/model/test_lean_decode.py`` checks both decoders
against each other on the bundled, upstream and generated maps and on malformed inputs).

- **JSON** (:func:`decode_json`): ``msgspec.json.decode`` straight from the bytes (no ``str``
  copy of the file, no Python hook per object).  It refuses everything ``json.loads`` refuses,
  and a few things ``json.loads`` accepts (``1e400`` as infinity, a lone surrogate escape):
  those decline.  ``json.loads`` with a hook reports keys given twice; ``msgspec`` lets the
  last win silently, so duplicates are found by counting: the ``:`` outside strings (a byte
  scan in C, :func:`~.limits.json_scan`) must equal the pairs of the decoded objects, else
  the exact decoder runs.
- **A JSON collection** (:func:`decode_collection`, for a Nav2 GeoJSON route graph): the same
  document, but its big array (``features``) is kept as the raw JSON text of each element, an
  :class:`LazyItems` that decodes an element each time it is iterated over.  The importer reads
  the features a few times, one at a time, so the decoded document (20 objects a feature, 5 times
  the file) is never held whole.  Every element is decoded once up front (and the members
  counted, as above), so a document it accepts cannot fail later.
- **YAML** (:func:`decode_yaml`): libyaml's *events* (``CParser.get_event``) are built into the
  document directly, with the resolver and the safe constructors that the exact path uses, so
  that PyYAML's node graph (a node object and two marks per scalar, 10x the document) is never
  held.  It declines a document with an anchor or alias, a merge key (``<<``), an explicit tag
  other than the standard ones, a key given twice, a collection as a key or more than one
  document: the exact path handles (and checks the limits of) those.  Plain scalars resolve to
  the same values everywhere, so their values are cached (a grid map repeats its numbers).

Pure: no I/O.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any, Final

import msgspec

DECLINED: Final = object()
"""Returned when the lean decoder cannot promise the exact decoder's result."""


def _pairs(doc: Any) -> int:
    """The members of every object in ``doc`` (an explicit stack: no recursion)."""
    total = 0
    stack = [doc]
    pop, push = stack.pop, stack.extend
    while stack:
        obj = pop()
        if type(obj) is dict:
            total += len(obj)
            push([v for v in obj.values() if type(v) is dict or type(v) is list])
        elif type(obj) is list:
            push([v for v in obj if type(v) is dict or type(v) is list])
    return total


def decode_json(data: bytes, members: int) -> Any:
    """The document of UTF-8 JSON ``data`` (a leading BOM allowed) or :data:`DECLINED`;
    ``members`` is the count of ``:`` outside strings (:func:`~.limits.json_scan`)."""
    body = data[3:] if data.startswith(b"\xef\xbb\xbf") else data
    try:
        doc = msgspec.json.decode(body)
    except msgspec.MsgspecError:
        return DECLINED
    if _pairs(doc) != members:
        return DECLINED  # a key given twice: the exact decoder says which
    return doc


class LazyItems:
    """The elements of a JSON array, kept as their raw JSON text and decoded each time they are
    iterated over (:func:`decode_collection`): a sequence of equal, fresh objects each time."""

    __slots__ = ("_raws",)

    def __init__(self, raws: list[msgspec.Raw]) -> None:
        self._raws = raws

    def __len__(self) -> int:
        return len(self._raws)

    def __iter__(self) -> Iterator[Any]:
        decode = _DECODER.decode
        for raw in self._raws:
            yield decode(raw)

    def release(self) -> None:
        """Drop the raw texts (and so the file's bytes): the owner has read the elements."""
        self._raws = []


_DECODER = msgspec.json.Decoder()
_TOP = msgspec.json.Decoder(dict[str, msgspec.Raw])
_ITEMS = msgspec.json.Decoder(list[msgspec.Raw])


def decode_collection(data: bytes, members: int, key: str) -> Any:
    """The document of UTF-8 JSON ``data`` with the array at ``key`` of the top-level object as
    a :class:`LazyItems`, or :data:`DECLINED` (also when the document is not an object or has no
    array at ``key``); ``members`` as for :func:`decode_json`."""
    body = data[3:] if data.startswith(b"\xef\xbb\xbf") else data
    try:
        top = _TOP.decode(body)
        raw = top.get(key)
        if raw is None or not bytes(memoryview(raw)[:1]).startswith(b"["):
            return DECLINED
        raws = _ITEMS.decode(raw)
        doc = {k: (None if k == key else _DECODER.decode(v)) for k, v in top.items()}
        del top, raw
        pairs = _pairs(doc)
        for item in LazyItems(raws):  # every element once: one that cannot be decoded declines
            pairs += _pairs(item) if type(item) is dict or type(item) is list else 0
    except msgspec.MsgspecError:
        return DECLINED
    if pairs != members:
        return DECLINED  # a key given twice: the exact decoder says which
    doc[key] = LazyItems(raws)
    return doc


class _Decline(Exception):
    """Internal: the event stream holds something the lean YAML decoder leaves to the exact one."""


_ANCHOR = re.compile(r"&[^\s,\[\]{}]")  # (as mapcheck's: an anchor needs one of these)
_STD = "tag:yaml.org,2002:"
_SCALAR_TAGS = frozenset(_STD + t for t in ("null", "bool", "int", "float", "str", "timestamp"))
_SEQ_TAGS = frozenset((None, "!", _STD + "seq"))
_MAP_TAGS = frozenset((None, "!", _STD + "map"))
_CACHE_MAX = 1 << 16


def decode_yaml(text: str, loader_class: type[Any]) -> Any:
    """The document of YAML ``text`` as ``loader_class`` (a safe loader on libyaml's
    ``CParser``) would construct it, or :data:`DECLINED` (module doc)."""
    import yaml

    if not hasattr(loader_class, "get_event") or ("&" in text and _ANCHOR.search(text)):
        return DECLINED
    loader = loader_class(text)
    try:
        return _build(loader, yaml)
    except (_Decline, yaml.YAMLError, ValueError, TypeError, OverflowError, RecursionError):
        return DECLINED
    finally:
        loader.dispose()


def _build(loader: Any, yaml: Any) -> Any:
    ev = yaml.events
    scalar_ev, seq_ev, map_ev = ev.ScalarEvent, ev.SequenceStartEvent, ev.MappingStartEvent
    end_evs = (ev.SequenceEndEvent, ev.MappingEndEvent)
    node_cls = yaml.ScalarNode
    ctors = loader.yaml_constructors
    resolve = loader.resolve
    get = loader.get_event
    if not isinstance(get(), ev.StreamStartEvent):
        raise _Decline
    first = get()
    if isinstance(first, ev.StreamEndEvent):
        return None
    if not isinstance(first, ev.DocumentStartEvent):
        raise _Decline
    cache: dict[str, Any] = {}
    nokey = _Decline  # a sentinel no key can be
    # frames: [container, pending key]; a list's pending key is unused
    stack: list[list[Any]] = []
    root: list[Any] = []
    while True:
        e = get()
        cls = type(e)
        if cls is scalar_ev:
            if e.anchor is not None:
                raise _Decline
            tag = e.tag
            value = e.value
            if tag is None and e.implicit[0]:  # a plain scalar: its value names its tag
                try:
                    obj = cache[value]
                except KeyError:
                    tag = resolve(node_cls, value, e.implicit)
                    if tag not in _SCALAR_TAGS:  # a merge key ``<<`` among others
                        raise _Decline from None
                    obj = ctors[tag](loader, node_cls(tag, value, e.start_mark, e.end_mark, e.style))
                    if len(cache) >= _CACHE_MAX:
                        cache.clear()
                    cache[value] = obj
            else:
                if tag is None or tag == "!":
                    tag = resolve(node_cls, value, e.implicit)
                if tag not in _SCALAR_TAGS:
                    raise _Decline
                obj = ctors[tag](loader, node_cls(tag, value, e.start_mark, e.end_mark, e.style))
            if not stack:
                root.append(obj)
                continue
            frame = stack[-1]
            box = frame[0]
            if type(box) is list:
                box.append(obj)
            elif frame[1] is nokey:
                if obj in box:
                    raise _Decline  # a key given twice
                frame[1] = obj
            else:
                box[frame[1]] = obj
                frame[1] = nokey
        elif cls is seq_ev or cls is map_ev:
            if e.anchor is not None or e.tag not in (_SEQ_TAGS if cls is seq_ev else _MAP_TAGS):
                raise _Decline
            new: Any = [] if cls is seq_ev else {}
            if not stack:
                root.append(new)
            else:
                frame = stack[-1]
                box = frame[0]
                if type(box) is list:
                    box.append(new)
                elif frame[1] is nokey:
                    raise _Decline  # a collection as a key
                else:
                    box[frame[1]] = new
                    frame[1] = nokey
            stack.append([new, nokey])
        elif cls in end_evs:
            stack.pop()
        elif cls is ev.DocumentEndEvent:
            if not isinstance(get(), ev.StreamEndEvent) or len(root) != 1:
                raise _Decline  # another document: the exact path says so
            return root[0]
        else:  # an alias, or anything unexpected
            raise _Decline

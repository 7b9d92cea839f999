"""Names that are safe everywhere: in key expressions, records, replication, logs and terminals.

Two kinds, checked once where a name enters (a key, a request, a map file, a record):

- an **id** (agent, map, service, key-prefix chunk) becomes one key-expression chunk:
  1 to :data:`MAX_ID` characters from ``A-Z a-z 0-9 - _ . : ~ + =``, not starting with
  ``@`` (zenoh's private chunks) or with one of ``.-:``;
- a **label** (vertex or switch id of a map) travels in payloads only: 1 to :data:`MAX_LABEL`
  characters, no control, format (bidi overrides, zero-width), surrogate, private-use,
  unassigned or line/paragraph separator characters, no leading or trailing space.

:func:`escape` makes any text safe to print in one log line (no terminal escapes, no fake
lines, no bidi reordering).  Pure functions; no state.
"""

from __future__ import annotations

import logging
import re
import unicodedata

from planner_svc.errors import InvalidRequest

MAX_ID = 64
MAX_LABEL = 128
_ID = re.compile(r"[A-Za-z0-9_~+=][A-Za-z0-9_.:~+=-]*")
_BAD_CATEGORIES = frozenset({"Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"})


def _shown(name: object, limit: int) -> str:
    text = name if isinstance(name, str) else repr(name)
    short = text if len(text) <= limit else text[:limit] + "..."
    return repr(short)  # repr escapes every non-printable character


def check_id(name: object, what: str) -> str:
    """``name`` if it is a valid id (module doc), else :class:`InvalidRequest`."""
    if not isinstance(name, str) or not 0 < len(name) <= MAX_ID or _ID.fullmatch(name) is None:
        raise InvalidRequest(
            f"{what} {_shown(name, MAX_ID)} is not a valid name: 1 to {MAX_ID} characters from"
            " A-Z a-z 0-9 - _ . : ~ + =, not starting with '.', '-' or ':'"
        )
    return name


def bad_label(name: object) -> str | None:
    """Why ``name`` is not a valid label (module doc), or ``None`` if it is."""
    if not isinstance(name, str) or not name:
        return "an empty name"
    if len(name) > MAX_LABEL:
        return f"longer than {MAX_LABEL} characters"
    if name != name.strip():
        return "leading or trailing white space"
    if name.isascii() and name.isprintable():  # (letters, digits, punctuation, space: all fine)
        return None
    for c in name:
        if unicodedata.category(c) in _BAD_CATEGORIES:
            return f"the character U+{ord(c):04X} (control, format or unassigned)"
    return None


def check_label(name: object, what: str) -> str:
    """``name`` if it is a valid label (module doc), else :class:`InvalidRequest`."""
    why = bad_label(name)
    if why is not None:
        raise InvalidRequest(f"{what} {_shown(name, MAX_LABEL)} is not a valid name: {why}")
    return str(name)


def escape(text: object) -> str:
    """``text`` with every non-printable character (and the backslash) written as an escape."""
    s = str(text)
    if s.isprintable() and "\\" not in s:
        return s
    out = []
    for c in s:
        if c == "\\":
            out.append("\\\\")
        elif c.isprintable():
            out.append(c)
        else:
            n = ord(c)
            out.append(f"\\x{n:02x}" if n < 0x100 else f"\\u{n:04x}" if n < 0x10000 else f"\\U{n:08x}")
    return "".join(out)


class EscapingFormatter(logging.Formatter):
    """A log formatter whose lines hold no control, bidi or other non-printable character
    from the message (a traceback keeps its line breaks)."""

    def formatMessage(self, record: logging.LogRecord) -> str:
        return escape(super().formatMessage(record))

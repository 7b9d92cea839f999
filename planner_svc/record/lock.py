"""The OS lock of a recording file: held by whoever writes it (the live recorder, a compaction).

A live file is locked (``flock``, exclusive) by the recorder from its creation until it is
closed; a rewrite (:mod:`.recover`) locks its source and its temporary file while it works.
``recover`` and ``compact`` take the source's lock without waiting and refuse a file that is
locked (:class:`~.errors.RecordingBusy`): a recording that a live process still writes is
never split.  The lock dies with the process that holds it (a SIGKILL releases it), so a
killed writer's file can be recovered at once.  Readers (``check``, ``info``, ``export``) do
not lock: they read what is there.
"""

from __future__ import annotations

import fcntl
from pathlib import Path
from typing import IO, Any

from planner_svc.record.errors import RecordingBusy


def lock(f: IO[Any], path: str | Path) -> None:
    """Lock the open file ``f`` (exclusive, without waiting); raises :class:`RecordingBusy` if
    another open file holds the lock."""
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        raise RecordingBusy(
            f"{path}: a live process is writing this recording (it holds the file's lock); stop it"
            " (or let it finish) before recovering or compacting the file"
        ) from None


def is_locked(path: str | Path) -> bool:
    """Whether some process holds the lock of ``path`` (checked by taking it and letting go)."""
    try:
        with open(path, "rb") as f:
            lock(f, path)
    except RecordingBusy:
        return True
    return False

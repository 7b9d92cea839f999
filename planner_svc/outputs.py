"""Output paths checked before any work starts (an adapter helper: it asks the file system).

A long run (an evaluation, a trial, a recording, a picture) must not end in a traceback and lost
results because its output cannot be written: every command checks its outputs first.
:func:`output_file` is a file whose folder must exist; :func:`output_dir` a folder, made if
missing.  The command line (:mod:`planner_svc.cli.common`) and the image writers
(:func:`planner_svc.viz.check_output`) share these.
"""

from __future__ import annotations

import os
from pathlib import Path

from planner_svc.errors import InvalidRequest


def output_file(path: str | Path, what: str = "output file") -> Path:
    """An output file that can be written, checked before any work: not a folder, in a folder
    that exists (it is not made: a mistyped path is refused, not created) and can be written.

    Raises :class:`InvalidRequest`."""
    p = Path(path)
    if p.is_dir():
        raise InvalidRequest(f"{what} {str(p)!r} is a folder, not a file")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InvalidRequest(f"{what} {str(p)!r}: the folder {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise InvalidRequest(f"{what} {str(p)!r}: not writable")
    return p


def output_dir(path: str | Path, what: str = "output folder") -> Path:
    """An output folder that exists (made if missing) and can be written."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InvalidRequest(f"{what} {str(p)!r} exists and is not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"cannot create {what} {str(p)!r}: {exc.strerror or exc}") from None
    if not os.access(p, os.W_OK):
        raise OSError(f"cannot write into {what} {str(p)!r}: permission denied")
    return p

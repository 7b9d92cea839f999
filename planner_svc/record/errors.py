"""Errors of the recorder, the reader and the replay tool, each with a stable ``code``.

::

    PlannerError (planner_svc.errors)
     +-- InputError
          +-- RecordingError         "recording_invalid": not a usable planner-svc recording
               |                     (not MCAP, no ``run`` metadata, a corrupt record)
               +-- RecordingTooNew   "recording_too_new": written in a newer format or with
               |                     fields this version does not know; upgrade planner-svc
               +-- RecordingIncomplete  "recording_incomplete": segments of a rotated
               |                     recording are missing (replay needs all, from the first)
               +-- RecordingBusy     "recording_busy": a live process still writes or
                                     compacts the file (it holds the file's OS lock)

MCAP, msgspec and OS errors met while reading are translated into these at the reader's
boundary (:mod:`.reader`); an ``OSError`` on a path the user named stays an ``OSError``.
"""

from __future__ import annotations

from planner_svc.errors import InputError


class RecordingError(InputError):
    code = "recording_invalid"


class RecordingTooNew(RecordingError):
    code = "recording_too_new"


class RecordingIncomplete(RecordingError):
    code = "recording_incomplete"


class RecordingBusy(RecordingError):
    code = "recording_busy"

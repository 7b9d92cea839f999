"""MCAP recordings of the fleet engine: the recorder, the reader, recovery (an adapter).

- :mod:`.format`: the recording format, ``planner-svc/recording@2``, and its versioning rules.
- :mod:`.resume`: rebuild an engine from a recording and continue its run (``serve --resume``).
- :mod:`.writer`: :class:`~.writer.Recorder`, the service's ``recorder(event, outputs)``:
  flush policy, rotation, crash safety.
- :mod:`.reader`: read one file, several, or a directory of rotated segments as one
  recording, also files whose writer was killed.
- :mod:`.mcapwrite`: the live writer (unchunked, a flush is one ``write``).
- :mod:`.mcapread`: a fast streaming reader that stops cleanly at a cut.
- :mod:`.recover`: make a killed writer's file a valid indexed one; compact finished files.
- :mod:`.errors`: ``recording_invalid``, ``recording_too_new``, ``recording_incomplete``.

Replaying a recording against a fresh engine is the ``replay`` package (``planner-replay``).
"""

from planner_svc.record.errors import RecordingError, RecordingIncomplete, RecordingTooNew
from planner_svc.record.format import FORMAT, FORMAT_VERSION
from planner_svc.record.reader import Entry, Recording, RunInfo, Segment, open_recordings
from planner_svc.record.recover import RecoverReport, compact, recover
from planner_svc.record.writer import Recorder, RecordOptions

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "Entry",
    "RecordOptions",
    "Recorder",
    "Recording",
    "RecordingError",
    "RecordingIncomplete",
    "RecordingTooNew",
    "RecoverReport",
    "RunInfo",
    "Segment",
    "compact",
    "open_recordings",
    "recover",
]

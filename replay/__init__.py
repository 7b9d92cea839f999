"""planner-replay: check, inspect, export and recover planner-svc recordings.

Replay is "feed the recorded events to a fresh engine and compare": the engine is pure and
deterministic (:mod:`planner_svc.fleet.engine`), so every output must come back byte for byte.

- :mod:`.check`: the replay and its report (which decision, which field, recorded vs replayed).
- :mod:`.diff`: field-by-field differences of two JSON values.
- :mod:`.info`, :mod:`.export`: what a recording holds; its decisions as JSON Lines or CSV.
- :mod:`.progress`: a plain progress bar on stderr.
- :mod:`.cli`: the ``planner-replay`` command (``main``).

This package imports ``planner_svc``; ``planner_svc`` never imports it.
"""

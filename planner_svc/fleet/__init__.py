"""The fleet engine: events in, decisions out (pure: no zenoh, no threads, no clock).

- :mod:`.engine`: :class:`~planner_svc.fleet.engine.Engine`, the state machine of a fleet:
  dispatches events, checks requests, runs the tasks' lifecycle.  Its pieces:
  :mod:`.context` (the state they share), :mod:`.outbox` (an event's outputs),
  :mod:`.roster` (agents' slots), :mod:`.learning` (knowledge changes, expiry, replanning),
  :mod:`.decisions` (routes and answers), :mod:`.pending` (requests waiting for a job),
  :mod:`.plans` (planning jobs and their results), :mod:`.views` (status and snapshots).
- :mod:`.states`: agent task states and their transition table.
- :mod:`.knowledge`: the fleet's shared switch knowledge, versioned, with provenance.
- :mod:`.driver`: run the engine in memory, planning synchronously (tests, replay).
- :mod:`.sim`: simulated worlds and agents that follow the engine's answers.
- :mod:`.errors`: the fleet's error codes.
"""

"""The fleet engine: events in, decisions out (pure: no zenoh, no threads, no clock).

- :mod:`.engine`: :class:`~planner_svc.fleet.engine.Engine`, the state machine of a fleet.
- :mod:`.states`: agent task states and their transition table.
- :mod:`.knowledge`: the fleet's shared switch knowledge, versioned, with provenance.
- :mod:`.driver`: run the engine in memory, planning synchronously (tests, replay).
- :mod:`.sim`: simulated worlds and agents that follow the engine's answers.
- :mod:`.errors`: the fleet's error codes.
"""

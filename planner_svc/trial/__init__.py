"""Field trials and value of information (adapters over the pure core, plus one pure module).

- :mod:`.fleetsim`: simulated agents in a hidden world, in simulated time, through a port
  (in memory, or zenoh: :mod:`.zport`);
- :mod:`.harness`: a trial on a live service (router, replicas, agents as zenoh clients);
- :mod:`.report`, :mod:`.plot`: the trial's report (JSON, text) and picture (PNG);
- :mod:`.voi`: the value of information of each unknown switch for the fleet (pure);
- :mod:`.replica`: one service replica in its own process;
- :mod:`.commands`: ``planner-svc trial`` (:func:`trial_main`) and ``planner-svc voi``
  (:func:`voi_main`).
"""

from planner_svc.trial.commands import trial_main, voi_main

__all__ = ["trial_main", "voi_main"]

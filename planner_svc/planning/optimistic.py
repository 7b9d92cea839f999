"""The optimistic planner: assume every unknown switch is open, replan at every observation.

This is the free-space assumption of robot navigation (D* Lite and friends) and the "OMT"
baseline of the Canadian Traveller literature.  In a controlled configuration the policy

- stops (``unreachable``) when the optimistic graph does not reach the goal (a proof);
- walks the pessimistic shortest path to the goal when it is as short as the optimistic one (a
  good terminal: ``goal``);
- otherwise walks the optimistic shortest path up to the first key vertex with unknown switches
  and observes there (``explore``).  That prefix uses only certain and known-open connections.

It needs no search, so decisions take a few Dijkstra runs on the key graph.  Its value is an upper
bound on the optimum; the rollouts of ORO and UCTO simulate exactly this policy.

``decide`` also reports an estimate of the policy's remaining cost: the mean of ``samples``
seeded optimistic rollouts from the configuration (objective A, or B with
``condition="solvable"``).  ``plan`` reports the same estimate from the initial configuration
with ``budget`` (default ``plan_samples``) rollouts; ``optimal`` is always False.

Objectives: under ``A`` the policy is the plain free-space assumption, which can walk a one-way
connection into a dead end.  Under ``safe`` (the default), on a map where an agent can strand
itself (not trap-free), each walk goes through
:func:`~planner_svc.planning.kernels_rollout.safe_move`: it is kept when the pessimistic graph
leads from its end to the goal or back to where it began (nothing can be lost); otherwise the
policy commits to the pessimistic path to the goal if there is one, else walks to the nearest
(walk + optimistic distance) key with unknown switches that has such a way back, else keeps the
walk (no move is known to be safe).  This safe optimistic policy is also the rollout policy of
ORO and UCTO under the safe objective.  Rollouts that end in a dead end count as failures, so
on such maps the announced P(success) is the fraction of its own rollouts that reach the goal
(times P(goal reachable) when conditioned on solvable worlds), not the probability that the
goal is reachable.  On trap-free maps the two coincide (the policy
stops only on a proof) and the announcement is P(goal reachable) as before.  The plan's
``objective`` names the objective asked for (``safe`` or ``A``; ``B`` when conditioned).

``plan``'s announcement (``estimator``, ``std_error``): every world, exactly, when at most
``log2(plan_samples)`` switches are uncertain, else ``plan_samples`` sampled rollouts.  On maps
with traps under the safe objective the kernel's rollouts differ from the policy in a few
worlds (its safe moves walk other paths), so there the policy itself is simulated, in at most
:data:`SAFE_EPISODES` episodes (:func:`~planner_svc.planning.rollout.plan_by_episodes`).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from planner_svc.model.knowledge import Config
from planner_svc.planning import kernels_rollout as K
from planner_svc.planning.base import (
    CancelFlag,
    Decision,
    Plan,
    PlanOutcome,
    Task,
    check_search_bytes,
    check_stop,
    require_observed,
    stop_array,
)
from planner_svc.planning.keygraph import INF
from planner_svc.planning.rollout import (
    I8,
    MEMO_LIMIT,
    KeyArrays,
    Worlds,
    agresti_coull_se,
    check_condition,
    check_objective,
    check_positive_int,
    plan_by_episodes,
    rng_for,
    work_cap,
)

SAFE_EPISODES = 256
"""At most this many episodes of the policy itself estimate a safe plan's value on maps with traps
(each runs the policy's decisions, with their estimates, instead of one kernel rollout)."""


class OptimisticPolicy:
    """The optimistic policy of one task (deterministic; estimates seeded per configuration);
    ``safe``: the safe variant (see the module docstring)."""

    def __init__(
        self, arrays: KeyArrays, seed: int, samples: int, condition: str, safe: bool = False
    ) -> None:
        self.arrays = arrays
        self.seed = seed
        self.samples = samples
        self.condition = condition
        self.safe = safe
        self.memo: dict[Config, Decision] = {}
        self.work_done = 0  # rollouts simulated by the estimates so far
        self.cap: int | None = None  # the job's budget: an estimate's rollouts never exceed it

    cancellable = True

    def decide(self, config: Config, *, stop: CancelFlag | None = None) -> Decision:
        """The decision at ``config`` (memoised, like the search policies'); ``stop`` is polled
        by the estimate's rollouts (``Cancelled`` once set)."""
        hit = self.memo.get(config)
        if hit is None:
            hit = self._decide(config, stop)
            if len(self.memo) < MEMO_LIMIT:
                self.memo[config] = hit
        return hit

    def _decide(self, config: Config, stop: CancelFlag | None = None) -> Decision:
        check_stop(stop, "optimistic")
        a = self.arrays
        require_observed(a.graph, config)
        pos = a.key(config)
        st = a.status(config.known, config.on)
        ho = np.empty(a.n)
        hp = np.empty(a.n)
        K.dist_to_goal(a.n, a.goal, a.rptr, a.rfrom, a.rw, a.rsw, st, True, ho)
        here = a.kg.keys[pos]
        if ho[pos] == INF:
            return Decision("unreachable", (here,), 0.0, 0.0, 0.0)
        if pos == a.goal:
            return Decision("arrived", (here,), 0.0, 0.0, 1.0)
        expected, p_success = self.estimate(pos, config, st, stop)
        K.dist_to_goal(a.n, a.goal, a.rptr, a.rfrom, a.rw, a.rsw, st, False, hp)
        good = hp[pos] <= ho[pos] * (1.0 + K.REL_TOL)
        arcs = np.empty(a.n + a.k + 2, dtype=np.int64)
        h = hp if good else ho
        m = K.walk(a.n, a.goal, pos, a.fptr, a.fto, a.fw, a.fsw, a.iptr, a.isw, st, h, not good, arcs)
        if m <= 0:
            raise AssertionError("the optimistic walk made no progress")
        end = int(a.fto[arcs[m - 1]])
        if self.safe and not good and end != a.goal:
            target, _ = K.safe_move(
                a.n, a.goal, pos, end, a.fptr, a.fto, a.fw, a.fsw, a.rptr, a.rfrom, a.rw, a.rsw,
                a.iptr, a.isw, st, ho, hp,
            )  # fmt: skip
            if target != end:
                return a.decision_for(pos, config, target, target == a.goal, expected, p_success)
        path, cost = a.arcs_to_path(pos, arcs, m)
        return Decision("goal" if good else "explore", path, cost, expected, p_success)

    def estimate(
        self, pos: int, config: Config, status: I8, stop: CancelFlag | None = None
    ) -> tuple[float, float]:
        """Mean optimistic-rollout cost and P(goal reachable) from a controlled configuration,
        from ``samples`` rollouts (at most the job's budget: :attr:`cap`)."""
        a = self.arrays
        rng = rng_for("optimistic", self.seed, config.pos, config.known, config.on)
        m = work_cap(self.samples, self.cap)
        worlds = a.sample_worlds(rng, status, m, pos, self.condition, stop)
        out = np.empty(len(worlds.rows))
        reached = np.empty(len(worlds.rows), dtype=np.bool_)
        self.work_done += len(worlds.rows)
        K.rollouts_from(
            a.n, a.goal, pos, a.fptr, a.fto, a.fw, a.fsw, a.rptr, a.rfrom, a.rw, a.rsw,
            a.iptr, a.isw, status, worlds.rows, out, reached, self.safe, stop_array(stop),
        )  # fmt: skip
        check_stop(stop, "optimistic")
        return float(out.mean()), announced_p(a, worlds, reached)


def announced_p(arrays: KeyArrays, worlds: Worlds, reached: npt.NDArray[np.bool_]) -> float:
    """P(success) to announce: P(goal reachable) on trap-free maps (a correct policy attains it);
    elsewhere the policy's own rate of reaching the goal in ``worlds`` (scaled by P(goal
    reachable) when the worlds are conditioned on it)."""
    if arrays.trap_free:
        return worlds.p_reach
    rate = float(reached.mean()) if len(reached) else 0.0
    return rate * worlds.p_reach if worlds.conditioned else rate


class OptimisticPlanner:
    """Free-space-assumption planner (see the module docstring); ``seed`` only drives estimates."""

    name = "optimistic"

    def __init__(
        self,
        seed: int = 0,
        samples: int = 64,
        plan_samples: int = 2000,
        condition: str = "none",
        objective: str = "safe",
        max_search_bytes: int = 0,
    ) -> None:
        """``max_search_bytes``: the bound on the worlds a decision or the plan's estimate
        samples at once (the service's; :meth:`KeyArrays.check_worlds`; 0: none)."""
        self.seed = seed
        self.objective = check_objective(objective)
        self.samples = check_positive_int("samples", samples)
        self.plan_samples = check_positive_int("plan_samples", plan_samples)
        self.condition = check_condition(condition)
        self.max_search_bytes = check_search_bytes(max_search_bytes)

    def policy(self, task: Task) -> OptimisticPolicy:
        a = KeyArrays(task, self.max_search_bytes)
        safe = self.objective == "safe" and not a.trap_free
        return OptimisticPolicy(a, self.seed, self.samples, self.condition, safe)

    def plan(self, task: Task, budget: int | None = None, *, stop: CancelFlag | None = None) -> PlanOutcome:
        """The policy with a Monte-Carlo estimate of its value from the initial configuration.

        Work unit: one rollout (a sampled world simulated).  ``budget`` rollouts for the plan's
        estimate (it overrides ``plan_samples``); every decision's estimate does
        ``min(samples, budget)``; ``stop`` is polled per rollout."""
        check_stop(stop, "optimistic")
        pol = self.policy(task)
        pol.cap = budget
        a = pol.arrays
        m = check_positive_int("budget", budget) if budget is not None else self.plan_samples
        if pol.safe:  # the kernel's safe episodes are not exactly the policy: simulate the policy
            episodes = min(m, SAFE_EPISODES)
            obj = self.objective
            per = work_cap(self.samples, budget)
            return plan_by_episodes(self.name, task, pol, per, self.condition, obj, episodes, budget, stop)
        st = a.status(task.knowledge.known, task.knowledge.on)
        rng = rng_for("optimistic-plan", self.seed, task.start, task.knowledge.known, task.knowledge.on)
        limit = int(math.log2(m))
        enumerated = a.enumerate_worlds(st, a.start, self.condition, limit) if limit > 0 else None
        worlds = enumerated or a.sample_worlds(rng, st, m, a.start, self.condition, stop)
        out = np.empty(len(worlds.rows))
        reached = np.empty(len(worlds.rows), dtype=np.bool_)
        K.rollouts_from(
            a.n, a.goal, a.start, a.fptr, a.fto, a.fw, a.fsw, a.rptr, a.rfrom, a.rw, a.rsw,
            a.iptr, a.isw, st, worlds.rows, out, reached, pol.safe, stop_array(stop),
        )  # fmt: skip
        check_stop(stop, "optimistic")
        pol.work_done += len(worlds.rows)
        objective = "B" if worlds.conditioned else self.objective
        w = worlds.weights
        n = len(out)
        mean = float(np.dot(w, out))
        scale = worlds.p_reach if worlds.conditioned else 1.0
        rate = float(np.dot(w, reached))  # on trap-free maps: reached exactly where reachable
        if enumerated is not None:
            label, se, p_se = f"optimistic rollouts exact over {n} worlds", 0.0, 0.0
        else:
            label = f"optimistic rollouts {n}"
            se = float(out.std(ddof=1)) / math.sqrt(n) if n > 1 else 0.0
            p_se = scale * agresti_coull_se(rate, n)
        return Plan(
            task, pol, mean, rate * scale, self.name, False, m, objective,
            estimator=label, std_error=se, p_std_error=p_se,
        )  # fmt: skip

"""Hindsight optimisation (HOP) and optimistic rollout (ORO): one-step lookahead over sampled worlds.

Both choose, in a controlled configuration, among the actions of
:func:`~planner_svc.planning.kernels_rollout.actions_at` (commit to the pessimistic path, or walk
to a key vertex with unknown switches and observe there) by a Monte-Carlo estimate of each
action's cost over ``samples`` worlds drawn consistently with what is known (the same worlds for
every action: common random numbers).  They differ in what follows the action:

- **HOP** (Yoon et al.; Eyerich et al.) adds the *clairvoyant* distance from the action's end in
  each world (0 where the goal is unreachable), i.e. it assumes everything will be known after
  the action.  Its estimates are optimistic, and it is not optimal even with infinitely many
  samples (it never pays to gather information).
- **ORO** adds the cost of the optimistic policy from the action's end in each world.  With the
  exact expectation this is a policy-improvement step over the optimistic policy, so its value
  is at most the optimistic policy's; with samples that holds up to sampling error.

``enumerate_up_to=k`` replaces the samples by every world (with its probability) when at most
``k`` unknown switches are uncertain: the estimates are then exact expectations, and ORO's policy
is provably no worse than the optimistic one.  ``condition="solvable"`` samples only worlds in
which the goal is reachable from the agent (the CTP literature's setting, objective B/C); the
default samples the prior (objective A).

Objective ``safe`` (the default) on a map where an agent can strand itself (not trap-free): a
world in which the action's estimate does not reach the goal is a failure (HOP: the goal is
unreachable from the action's end in that world; ORO: the optimistic rollout after the action ends
at a bad terminal), and the action with the highest estimated P(success) is chosen, the lowest
estimated cost among those (:func:`~planner_svc.planning.rollout.lex_best`).  With the exact
expectations of ``enumerate_up_to`` ORO is then a policy-improvement step over its rollout policy
(the safe optimistic policy of :mod:`.optimistic`) for the lexicographic order: every decision
problem here is acyclic (each action observes something new or ends), and one-step improvement of
a lexicographic value is monotone, so ORO's (P(success), cost) is at least as good as its rollout
policy's.  On such maps decisions announce as P(success) the weight of the worlds where the chosen
action's estimate reaches the goal: ORO's is the P(success) of "this action, then its rollout
policy" (a lower bound on ORO's own in expectation); HOP's is its hindsight estimate, which
assumes nothing is lost after the action (an upper bound).  Objective ``A`` keeps the cost-only
choice.  On trap-free maps both objectives run the objective-A code unchanged.
Decisions are deterministic for a given ``seed``: worlds are seeded by the configuration.
A decision's ``expected_cost`` is the estimate it chose by (HOP: hindsight, optimistic; ORO:
"this action, then the optimistic policy").  By default (``announce=0``) ``plan`` averages those
over the start's outcomes (estimator ``NAME first-decision estimate``).  With ``announce=N`` it
announces an estimate of the policy's *own* value instead: the policy simulated in every world,
or in ``N`` sampled ones when there are too many, with standard errors
(:func:`~planner_svc.planning.rollout.plan_by_episodes`).  That costs up to ``N`` episodes of
decisions (measured under load: ORO, 64 episodes, a 50-vertex CTP: 294 s against 2 s), so it is
opt-in.  ``optimal`` is False.
"""

from __future__ import annotations

import numpy as np

from planner_svc.errors import InvalidRequest
from planner_svc.planning import kernels_rollout as K
from planner_svc.planning.base import (
    CancelFlag,
    PlanOutcome,
    Task,
    check_search_bytes,
    check_stop,
    stop_array,
)
from planner_svc.planning.rollout import (
    F64,
    I8,
    I64,
    ActionPolicy,
    KeyArrays,
    argmin_first,
    check_bias,
    check_condition,
    check_objective,
    check_positive_int,
    lex_best,
    plan_by_decisions,
    plan_by_episodes,
)


class HindsightPolicy(ActionPolicy):
    name = "hop"

    def __init__(
        self,
        arrays: KeyArrays,
        seed: int,
        samples: int,
        condition: str,
        enumerate_up_to: int = 0,
        objective: str = "safe",
    ) -> None:
        super().__init__(arrays, seed, condition, objective)
        self.samples = samples
        self.enumerate_up_to = enumerate_up_to

    def choose(
        self,
        rng: np.random.Generator,
        pos: int,
        status: I8,
        targets: I64,
        costs: F64,
        stop: CancelFlag | None = None,
    ) -> tuple[int, float, float]:
        a = self.arrays
        e = self.enumerate_up_to
        worlds = a.worlds_for(rng, status, self.samples, pos, self.condition, e, self.cap, stop)
        q = np.empty(len(targets))
        succ = np.empty(len(targets))
        self.work_done += len(worlds.rows)
        K.hindsight_q(
            a.n, a.goal, a.rptr, a.rfrom, a.rw, a.rsw, worlds.rows, worlds.weights, targets, costs, q, succ,
            stop_array(stop),
        )  # fmt: skip
        check_stop(stop, self.name)
        commit = targets == a.goal
        q[commit] = costs[commit]  # committing is deterministic
        succ[commit] = 1.0
        best = lex_best(q, succ) if self.safe else argmin_first(q)
        p = self.own_p_success(worlds, float(succ[best])) if self.own_p else worlds.p_reach
        return best, float(q[best]), p


class RolloutPolicy(ActionPolicy):
    name = "oro"

    def __init__(
        self,
        arrays: KeyArrays,
        seed: int,
        samples: int,
        condition: str,
        enumerate_up_to: int = 0,
        rollout_bias: float = 0.0,
        objective: str = "safe",
    ) -> None:
        super().__init__(arrays, seed, condition, objective)
        self.samples = samples
        self.enumerate_up_to = enumerate_up_to
        self.fmul, self.rmul = arrays.bias_multipliers(rollout_bias)

    def choose(
        self,
        rng: np.random.Generator,
        pos: int,
        status: I8,
        targets: I64,
        costs: F64,
        stop: CancelFlag | None = None,
    ) -> tuple[int, float, float]:
        a = self.arrays
        e = self.enumerate_up_to
        worlds = a.worlds_for(rng, status, self.samples, pos, self.condition, e, self.cap, stop)
        q = np.empty(len(targets))
        succ = np.empty(len(targets))
        commit = targets == a.goal
        self.work_done += len(worlds.rows)
        K.rollout_q(
            a.n, a.goal, a.fptr, a.fto, a.fw, a.fsw, a.rptr, a.rfrom, a.rw, a.rsw, a.iptr, a.isw,
            status, worlds.rows, worlds.weights, targets, costs, commit, self.fmul, self.rmul, q, succ,
            self.safe, stop_array(stop),
        )  # fmt: skip
        check_stop(stop, self.name)
        best = lex_best(q, succ) if self.safe else argmin_first(q)
        p = self.own_p_success(worlds, float(succ[best])) if self.own_p else worlds.p_reach
        return best, float(q[best]), p


class HindsightPlanner:
    """HOP with ``samples`` worlds per decision (``budget`` overrides it); ``objective`` is
    ``safe`` (default) or ``A`` (see the module docstring)."""

    name = "hop"
    policy_class: type[HindsightPolicy | RolloutPolicy] = HindsightPolicy

    def __init__(
        self,
        seed: int = 0,
        samples: int = 256,
        condition: str = "none",
        enumerate_up_to: int = 0,
        objective: str = "safe",
        announce: int = 0,
        max_search_bytes: int = 0,
    ) -> None:
        """``max_search_bytes``: the bound on the worlds a decision or the announcement
        samples at once (the service's; :meth:`KeyArrays.check_worlds`; 0: none)."""
        self.seed = seed
        self.max_search_bytes = check_search_bytes(max_search_bytes)
        if isinstance(announce, bool) or not isinstance(announce, int) or announce < 0:
            raise InvalidRequest(f"announce must be an integer >= 0, got {announce!r}")
        self.announce = announce
        self.objective = check_objective(objective)
        self.samples = check_positive_int("samples", samples)
        self.condition = check_condition(condition)
        if (
            isinstance(enumerate_up_to, bool)
            or not isinstance(enumerate_up_to, int)
            or not 0 <= enumerate_up_to <= 20
        ):
            raise InvalidRequest(f"enumerate_up_to must be an integer in 0..20, got {enumerate_up_to!r}")
        self.enumerate_up_to = enumerate_up_to

    def policy(self, task: Task, samples: int | None = None) -> HindsightPolicy | RolloutPolicy:
        return self.policy_class(
            KeyArrays(task, self.max_search_bytes),
            self.seed,
            samples or self.samples,
            self.condition,
            self.enumerate_up_to,
            objective=self.objective,
        )

    def plan(self, task: Task, budget: int | None = None, *, stop: CancelFlag | None = None) -> PlanOutcome:
        """Work unit: one sampled (or enumerated) world simulated for every action of a
        decision.  ``budget`` worlds per decision (it overrides ``samples``; enumerations stop
        at ``2 ** k <= budget`` worlds), at most ``PLAN_DECISIONS * budget`` for the plan's
        own decisions; ``stop`` is polled per world."""
        check_stop(stop, self.name)
        m = check_positive_int("budget", budget) if budget is not None else self.samples
        pol = self.policy(task, m)
        pol.cap = budget
        if self.announce == 0:
            return plan_by_decisions(self.name, task, pol, m, self.condition, self.objective, stop)
        return plan_by_episodes(
            self.name, task, pol, m, self.condition, self.objective, self.announce, budget, stop
        )


class RolloutPlanner(HindsightPlanner):
    """ORO with ``samples`` worlds per decision (``budget`` overrides it).  ``rollout_bias`` > 0
    makes the rollouts' base policy prefer likely connections (unknown switches weigh
    ``weight * p_open ** -rollout_bias``); 0 is the optimistic policy."""

    name = "oro"
    policy_class = RolloutPolicy

    def __init__(
        self,
        seed: int = 0,
        samples: int = 256,
        condition: str = "none",
        enumerate_up_to: int = 0,
        rollout_bias: float = 0.0,
        objective: str = "safe",
        announce: int = 0,
        max_search_bytes: int = 0,
    ) -> None:
        super().__init__(seed, samples, condition, enumerate_up_to, objective, announce, max_search_bytes)
        self.rollout_bias = check_bias(rollout_bias)

    def policy(self, task: Task, samples: int | None = None) -> RolloutPolicy:
        return RolloutPolicy(
            KeyArrays(task, self.max_search_bytes),
            self.seed,
            samples or self.samples,
            self.condition,
            self.enumerate_up_to,
            self.rollout_bias,
            self.objective,
        )

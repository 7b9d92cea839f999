"""Planning jobs: what the engine asks an executor to compute, and the engine's configuration.

A :class:`PlanJob` is a pure function call waiting to happen: ``job.run()`` plans its task with
a fresh planner from the registry and returns the outcome (or the :class:`PlannerError` the
planner raised).  It touches no engine state, so the service runs it on a worker thread; replay
runs it in place.  Either way the same job gives the same outcome.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import msgspec

from planner_svc.errors import InternalError, PlannerError
from planner_svc.messages import PlanSummary
from planner_svc.model.knowledge import Config
from planner_svc.planning.base import BudgetExceeded, CancelFlag, Decision, Plan, Task, decide_with
from planner_svc.planning.registry import MAX_SEARCH_BYTES, planner_from_spec

JobKind = Literal["plan", "decide"]
"""``plan``: plan a task; ``decide``: ask a plan's policy for one decision."""
JobReason = Literal["assign", "next", "update", "answer", "refresh"]
"""Why a job was started.  Plan jobs: ``assign`` (a new task), ``next`` (an agent asked and
its plan no longer holds), ``update`` (knowledge learnt by others invalidated the plan).
Decide jobs: ``answer`` (reply to a waiting request), ``refresh`` (compare a new decision with
the route the agent walks)."""
Objective = Literal["safe", "A"]
"""What plans optimise: ``safe`` (the highest P(success), then the lowest expected cost) or
``A`` (the paper's lowest expected cost)."""
JobResult = Plan | BudgetExceeded | Decision | PlannerError
"""What a job produces: a plan or a budget outcome (plan jobs), a decision (decide jobs), or
the typed error a planner raised."""


class EngineConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Everything that shapes the engine's decisions (recorded with a run; defaults are safe).

    - ``default_planner``, ``default_budget``: used when a task names none.  A budget counts the
      planner's work units (configurations expanded), so it bounds planning time on every map.
    - ``max_budget``: the most work units one task may ask for: a larger task budget, or a
      planner option worth more (``rollouts``, ``samples``, ... :data:`~planner_svc.planning.
      registry.WORK_OPTIONS`), is refused ``limit_exceeded`` naming ``max_budget`` (with
      ``work_limits``; without it, as recorded before the field existed, a larger budget is an
      ``invalid_request`` and options are only clamped by the task's budget).
    - ``max_agents``: agents with a task (any state) at once.
    - ``plan_cache``: solved plans kept for re-use (least recently used out).
    - ``plan_cache_bytes``: the estimated bytes of cached plans and their decision memos that
      no task uses, at most (:mod:`planner_svc.fleet.plancache`; 0: no byte bound, as in
      recordings made before the field existed).
    - ``agent_idle_ns``: an agent whose task has ended and that has sent nothing for this long
      (event time) loses its slot (0: never, as in recordings made before the field existed);
      ``CancelTask(release=True)`` frees it at once.
    - ``max_status_agents``: agents listed in one status page, at most.
    - ``conflict_policy``: what a contradicting switch report does (:mod:`.knowledge`):
      ``witness`` (the default: a direct observation outranks a remote report, sources
      contradicted by direct observations lose their weight), ``first`` (the first stands; the
      default of recordings made before ``witness`` existed, which record it) or ``latest``.
    - ``inline_decisions``: planner specs whose policies answer from a cache (the exact policy:
      a dictionary look-up), so the engine asks them directly; other policies may search at
      every decision (UCT, rollouts), so their decisions run as jobs, off the engine.
    - ``objective``: what plans optimise when a task names none: ``safe`` (the highest
      P(success), then the lowest expected cost) or ``A`` (the paper's lowest expected cost;
      on maps with one-way traps it may strand agents).
    - ``semantics``: the version of the engine's rules.  2: the above, and every
      ``unreachable`` answer says why (``reason``).  1: the rules before ``objective`` existed
      (objective A, no reasons): recordings written then have no ``objective`` or
      ``semantics`` field and replay as 1 (:func:`planner_svc.record.format.config_from_json`).
    - ``action_poses``: every ``move`` carries its vertices' poses (``Action.poses``) on maps
      that have them; recordings made before the field existed replay without them.
    - ``work_limits``: requests over ``max_budget`` are ``limit_exceeded`` (see there);
      recordings made before the field existed replay with ``False``.
    - ``max_search_bytes``: the bytes one decision's search tree (``ucto``, ``auto``'s ``ucto``
      fallback) may hold, at most (:func:`~planner_svc.planning.uct.uct_search`: a full tree
      goes on searching without storing new nodes, so no budget is refused for it); and,
      separately, the bytes of the worlds a sampling planner's decision holds at once (one per
      switch each; over it the job's result is ``limit_exceeded``); 0: no bound, as in
      recordings made before the field existed.
    """

    default_planner: str = "exact"
    default_budget: int = 100_000
    max_budget: int = 5_000_000
    max_agents: int = 10_000
    plan_cache: int = 256
    plan_cache_bytes: int = 2 * 1024**3
    agent_idle_ns: int = 600 * 10**9
    max_status_agents: int = 1_000
    conflict_policy: str = "witness"
    inline_decisions: tuple[str, ...] = ("exact",)
    objective: Objective = "safe"
    semantics: Literal[1, 2] = 2
    action_poses: bool = True
    work_limits: bool = True
    max_search_bytes: int = MAX_SEARCH_BYTES


@dataclass(frozen=True, slots=True)
class PlanJob:
    """A job: ``kind`` ``plan`` plans ``task`` with the planner spec ``planner`` (seeded with
    ``seed``) within ``budget``; ``kind`` ``decide`` asks ``plan``'s policy for the decision at
    ``config``.  ``knowledge_version`` is the shared knowledge's version when it was made.
    ``search_bytes``: the planner's bound on one decision's search tree (the engine's
    ``max_search_bytes``; a decide job's policy has its plan's)."""

    job: int
    agent: str
    task_id: int
    task: Task
    planner: str
    seed: int
    budget: int
    reason: JobReason
    knowledge_version: int
    kind: JobKind = "plan"
    plan: Plan | None = None
    config: Config | None = None
    objective: Objective = "safe"
    search_bytes: int = 0

    @property
    def needs_exclusive(self) -> bool:
        """Whether this job must not run while another such job runs (a decide job: policies
        are not thread-safe, and a cached plan's policy may be shared by several agents)."""
        return self.kind == "decide"

    def run(self, stop: CancelFlag | None = None) -> JobResult:
        """Compute.  A plan job reads only immutable data, so plan jobs may run at once on any
        threads.  A decide job asks a cached plan's policy, which several agents may share and
        which may memoise as it answers: whoever runs decide jobs on several threads serialises
        them (:attr:`needs_exclusive`; the zenoh adapter holds one lock for them, replay runs
        them in place).  ``stop``: a cooperative cancel (:class:`CancelFlag`); a stopped job
        returns :class:`~planner_svc.errors.Cancelled`.  Never raises: a planner's
        :class:`PlannerError` is returned, any other exception becomes an
        :class:`InternalError` (a planner bug, reported as ``internal``)."""
        try:
            if self.kind == "decide":
                if self.plan is None or self.config is None:
                    raise InternalError("a decide job needs a plan and a configuration")
                return decide_with(self.plan.policy, self.config, stop)
            planner = planner_from_spec(
                self.planner, seed=self.seed, objective=self.objective, max_search_bytes=self.search_bytes
            )
            return planner.plan(self.task, self.budget, stop=stop)
        except PlannerError as exc:
            return exc
        except Exception as exc:  # a bug in a planner must not take the service down
            return InternalError(f"planner {self.planner!r} raised {type(exc).__name__}: {exc}")


def summarize(
    result: JobResult, *, plan_id: int, planner: str, origin: str, knowledge_version: int, budget: int
) -> PlanSummary:
    """The wire summary of job result ``result`` as plan ``plan_id`` (``planner``: the spec
    that failed, for an error; ``origin``: the vertex id planned from)."""
    if isinstance(result, Plan):
        return PlanSummary(
            plan=plan_id,
            planner=result.planner,
            status="solved",
            origin=origin,
            knowledge_version=knowledge_version,
            optimal=result.optimal,
            expected_cost=result.expected_cost,
            p_success=result.p_success,
            objective=result.objective,
            states_expanded=result.states_expanded,
            budget=budget,
        )
    if isinstance(result, Decision):
        raise InternalError("a decision is not a planning outcome")
    if isinstance(result, BudgetExceeded):
        return PlanSummary(
            plan=plan_id,
            planner=result.planner,
            status="budget_exceeded",
            origin=origin,
            knowledge_version=knowledge_version,
            states_expanded=result.states_expanded,
            budget=budget,
        )
    return PlanSummary(
        plan=plan_id,
        planner=planner,
        status="failed",
        origin=origin,
        knowledge_version=knowledge_version,
        budget=budget,
        error=result.code,
    )

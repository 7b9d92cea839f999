"""Decisions and routes: how an agent's next-action is answered from the plan it follows.

Theory of operation
-------------------
A plan's policy gives a :class:`~planner_svc.planning.base.Decision` at a *decision point* (a
vertex where the agent observes: the plan's origin, then the end of each route).  The engine
turns a decision into a *route* (:class:`~.records.Route`: the path to the next decision point
with its cumulative costs, under a new decision id) and remembers it as the route the agent was
last given (:meth:`Decisions.issue`): it is where the agent may be until its next request.

**Positions.**  An agent may ask at any vertex of the route it was given (a re-ask at the same
vertex, or mid-route).  At the route's end it gets the plan's next decision
(:meth:`Decisions.decision`: inline for policies that answer from a cache, such as the exact
planner's, else as a *decide* job run off the engine); mid-route it gets the rest of the route
(nothing new was learnt) or a new plan (something new was learnt, or the route was given under a
plan that has since been replaced).  At the goal the answer is always ``arrived``.  A plan that
no longer holds (:func:`~.learning.holds`) is replaced: the request waits and the agent is
replanned from where it stands (the ``replan`` hook, :data:`~.context.Replan`).

**Updates.**  After a replan caused by others (a ``refresh``), the new decision is compared with
the route the agent is walking (:meth:`Decisions.use`): the same route at the same expected cost
changes nothing; otherwise a :class:`~planner_svc.messages.PlanUpdate` says ``route_changed`` or
``cost_changed``.  The decision was made where the agent last asked, and it may have walked on:
an ``unreachable`` update ends the task only if no vertex the agent may be at can still reach the
goal (with doors that change, one it walked through may have closed behind it).

The answers themselves (the wire :class:`~planner_svc.messages.Action` and
:class:`~planner_svc.messages.TaskAssigned`) are built by :mod:`.answers`.
"""

from __future__ import annotations

import math

import msgspec

from planner_svc.fleet import answers
from planner_svc.fleet.context import Context, Replan
from planner_svc.fleet.errors import ObservationsMissing
from planner_svc.fleet.jobs import JobReason, PlanJob
from planner_svc.fleet.learning import holds
from planner_svc.fleet.records import (
    MEMO_LIMIT,
    REL_TOL,
    AgentTask,
    Pending,
    Route,
    UnreachableReason,
    UpdateReason,
    path_costs,
)
from planner_svc.fleet.states import Trigger
from planner_svc.fleet.validity import arrival, can_reach
from planner_svc.messages import Action, PlanSummary, PlanUpdate, TaskAssigned
from planner_svc.model.knowledge import Config, Knowledge
from planner_svc.planning.base import Decision


class Decisions:
    """Answers next-actions from the agents' plans and issues their routes (module doc)."""

    __slots__ = ("_ctx", "_replan")

    def __init__(self, ctx: Context, *, replan: Replan) -> None:
        self._ctx = ctx
        self._replan = replan

    def answer(self, task: AgentTask, at: int, rid: int | None) -> None:
        """Answer a next-action at ``at`` (request ``rid``) from the current plan, or replan
        from ``at`` (the request then waits for the new plan)."""
        ctx = self._ctx
        plan = task.plan
        assert plan is not None
        g = ctx.maps[task.map_id].graph
        if at == task.goal:
            route = self.issue(task, arrival(at), (0.0,))
            ctx.out.reply(rid, task.agent, self.action(task, route, 0))
            return
        k = ctx.knowledge(task)
        forgotten = g.incident[at] & ~k.known
        if forgotten:  # a waiting request, and a lifetime ended meanwhile (checked on arrival)
            names = [s.id for s in g.switches if forgotten >> s.index & 1]
            raise ObservationsMissing(
                f"the status of switches {names} at {g.vertex_ids[at]!r} was forgotten before the answer"
                " (its lifetime ended): observe them again and ask again"
            )
        at_point = at == task.point
        if holds(plan, ctx.basis.get(task.agent), k, g.incident[at] if at_point else 0):
            if at_point:
                self.decision(task, at, purpose="answer", rid=rid)
                return
            # Mid-route: the rest of the route, if the current plan issued (or endorsed) it.  A
            # route the plan never issued (the agent walked on while its replacement was being
            # planned from an earlier vertex) is not the plan's, and nor is its end: replan.
            r = task.route
            if r is not None and r.plan_id == plan.plan_id and at in r.path[:-1]:
                m = ctx.maps[task.map_id]
                if not m.trap_free and at not in can_reach(g, task.goal, k, task.objective == "safe"):
                    # The plan walked the agent past a one-way connection into a dead end (only
                    # objective A does that on purpose): the goal is unreachable from here.
                    d = Decision("unreachable", (at,), 0.0, 0.0, 0.0)
                    self.use(task, d, purpose="answer", rid=rid, cum=(0.0,))
                    return
                i = r.path.index(at)
                base = r.cum[i]
                tail = tuple(c - base for c in r.cum[i:])
                task.route = Route(
                    ctx.new_decision(),
                    r.kind,
                    r.path[i:],
                    tail,
                    r.expected - base,
                    r.p_success,
                    plan.plan_id,
                )
                task.decisions += 1
                ctx.out.reply(rid, task.agent, self.action(task, task.route, 0))
                return
        ctx.step(task, Trigger.INVALIDATE)
        task.replans += 1
        task.pending.append(Pending(rid, "next", at))
        self._replan(task, at, "next")

    def decision(self, task: AgentTask, at: int, *, purpose: JobReason, rid: int | None) -> None:
        """Get the plan's decision at ``at`` (a decision point): inline for cached policies,
        else as a decide job.  ``purpose`` ``answer`` replies to ``rid``; ``refresh`` compares
        it with the agent's route after a replan caused by others."""
        ctx = self._ctx
        plan = task.plan
        assert plan is not None
        m = ctx.maps[task.map_id]
        k = ctx.knowledge(task)
        plan.accounted |= m.graph.incident[at]
        ctx.basis[task.agent] = Knowledge(k.known & plan.accounted, k.on & plan.accounted)
        config = Config(at, k.known, k.on)
        if task.planner in ctx.config.inline_decisions:
            hit = plan.memo.get(config)
            if hit is None:
                d = plan.plan.policy.decide(config)
                hit = (d, path_costs(m.graph, d, k))
                if len(plan.memo) < MEMO_LIMIT:
                    plan.memo[config] = hit
            self.use(task, hit[0], purpose=purpose, rid=rid, cum=hit[1])
            return
        if purpose == "answer":
            task.pending.append(Pending(rid, "next", at))
        job = PlanJob(
            job=ctx.new_job(),
            agent=task.agent,
            task_id=task.task_id,
            task=plan.plan.task,
            planner=task.planner,
            seed=task.seed,
            budget=task.budget,
            reason=purpose,
            knowledge_version=m.knowledge.version,
            kind="decide",
            plan=plan.plan,
            config=config,
            objective=task.objective,
        )
        ctx.announce(task, job)

    def use(
        self,
        task: AgentTask,
        d: Decision,
        *,
        purpose: JobReason,
        rid: int | None,
        cum: tuple[float, ...] | None = None,
    ) -> None:
        """Act on the plan's decision ``d`` (``cum``: its path's cumulative costs, if known):
        ``purpose`` ``answer``: issue it and reply to ``rid``; ``refresh``: publish a
        :class:`~planner_svc.messages.PlanUpdate` if it changes the agent's route (module doc)."""
        ctx = self._ctx
        if purpose == "answer":
            route = self.issue(task, d, cum)
            task.allowed = set(route.path)
            ctx.out.reply(rid, task.agent, self.action(task, route, 0))
            return
        old = task.route
        assert old is not None and task.plan is not None
        same_route = d.kind == old.kind and d.path == old.path
        if same_route and math.isclose(d.expected_cost, old.expected, rel_tol=REL_TOL, abs_tol=REL_TOL):
            task.route = msgspec.structs.replace(old, plan_id=task.plan.plan_id)
            task.point = old.path[-1]
            return
        reason: UpdateReason = "cost_changed" if same_route else "route_changed"
        g = ctx.maps[task.map_id].graph
        ending = d.kind not in ("explore", "goal")
        if ending and can_reach(g, task.goal, ctx.knowledge(task)) & task.allowed:
            # Unreachable from the vertex where the agent last asked, which it may have left for
            # one from which the goal can still be reached (statuses that change: lifetimes, the
            # latest policy): say so, but do not end the task.  Its next request decides,
            # wherever it stands (the route it walks is not this plan's: it replans from there).
            note = self.route(task, d, cum)
            update = PlanUpdate(task.agent, task.task_id, old.decision, reason, self.action(task, note, 0))
            ctx.out.update(task.agent, update)
            return
        walking = task.allowed  # the agent may be anywhere on the route it is walking
        route = self.issue(task, d, cum)
        task.allowed = walking | set(route.path)  # (also when the new decision ends the task)
        action = self.action(task, route, 0)
        ctx.out.update(task.agent, PlanUpdate(task.agent, task.task_id, old.decision, reason, action))

    def issue(self, task: AgentTask, d: Decision, cum: tuple[float, ...] | None = None) -> Route:
        """Make ``d`` the agent's route (a new decision id) and follow its state consequences.
        ``cum``: the path's cumulative costs, if known (else computed and checked here)."""
        ctx = self._ctx
        route = self.route(task, d, cum)
        task.route = route
        task.point = d.path[-1]
        task.decisions += 1
        if d.kind in ("arrived", "unreachable"):
            ctx.ended.append(task)
        if d.kind == "arrived":
            ctx.step(task, Trigger.ARRIVE)
            task.allowed = {task.goal}
        elif d.kind == "unreachable":
            ctx.step(task, Trigger.PROVE_UNREACHABLE)
            task.allowed = {d.path[0]}
            if ctx.config.semantics >= 2:
                task.unreachable_reason = self._why_unreachable(task)
        return route

    def route(self, task: AgentTask, d: Decision, cum: tuple[float, ...] | None = None) -> Route:
        """``d`` as a route with a new decision id (``cum`` as in :meth:`issue`)."""
        ctx = self._ctx
        if cum is None:
            cum = path_costs(ctx.maps[task.map_id].graph, d, ctx.knowledge(task))
        plan_id = task.plan.plan_id if task.plan is not None else 0
        return Route(ctx.new_decision(), d.kind, d.path, cum, d.expected_cost, d.p_success, plan_id)

    def _why_unreachable(self, task: AgentTask) -> UnreachableReason:
        """``unreachable_from_start``: no world consistent with what is known has a way from
        the task's start to the goal (nothing the agent did lost it); else
        ``stranded_by_move``: a one-way move made while the goal was still reachable cut the
        agent off (a risk the plan took, or one objective A chose)."""
        m = self._ctx.maps[task.map_id]
        k = self._ctx.knowledge(task)
        if task.start in can_reach(m.graph, task.goal, k, task.objective == "safe"):
            return "stranded_by_move"
        return "unreachable_from_start"

    # -- the wire answers (:mod:`.answers`)

    def action(self, task: AgentTask, r: Route, i: int) -> Action:
        """The answer for route ``r`` from its ``i``-th vertex."""
        return answers.action(task, self._ctx.maps[task.map_id], r, i, self._ctx.config.action_poses)

    def terminal(self, task: AgentTask, at: int) -> Action:
        """The answer at ``at`` in a terminal state (a new decision id)."""
        return answers.terminal_action(task, self._ctx.maps[task.map_id], at, self._ctx.new_decision())

    def assigned(self, task: AgentTask, summary: PlanSummary) -> TaskAssigned:
        """The answer to an assignment (a new decision id)."""
        return answers.assigned(task, self._ctx.maps[task.map_id], summary, self._ctx.new_decision())

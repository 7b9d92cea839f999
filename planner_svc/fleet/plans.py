"""Planning for tasks: a plan from the cache or a job to run, and what a finished job changes.

Theory of operation
-------------------
Planning is the one slow thing, so it is not done inside ``Engine.apply``: a task that needs a
plan (:meth:`Plans.start`) gets one from the plan cache (:mod:`.plancache`, keyed on the map,
origin, goal, knowledge, planner, seed, budget and objective), or a :class:`~.jobs.PlanJob` is
announced (:class:`~planner_svc.messages.StartPlan`) for the runner to compute; the runner then
applies ``PlanFinished`` with the result (:meth:`Plans.finished`).  Decide jobs (a policy that
searches at every decision, :mod:`.decisions`) come back the same way.  A task has at most one
job that matters: a new one supersedes the old, whose result is then only reported
(``PlanDone(used=False)``, "the task moved on") and cached.

A plan outcome is used only if the knowledge the task plans with has not changed meanwhile in a
way it did not account for; otherwise a new job starts from where the agent last asked.  A
solved plan becomes the task's plan (the old one is released) and the waiting requests are
served (:mod:`.pending`); after a replan caused by others (reason ``update``) the new decision is
compared with the route the agent walks (a ``refresh``, :mod:`.decisions`).  A failed plan
(budget exceeded, planner error) ends the task in ``failed`` and answers the waiting requests
from the failure.  A decide job's decision is used only if the knowledge is still the one it
was computed on, and the agent has not moved on; else the waiting requests are answered afresh.

Whatever a runner reports that cannot be the job's (a cancel of a job still wanted, an outcome
that does not fit, :func:`~.validity.outcome_fits`) is logged as ``internal`` and recomputed
here: the engine never trusts the runner with its state.
"""

from __future__ import annotations

from planner_svc.errors import Cancelled, InternalError, LimitExceeded, PlannerError
from planner_svc.fleet.context import Context
from planner_svc.fleet.decisions import Decisions
from planner_svc.fleet.jobs import JobReason, JobResult, PlanJob, summarize
from planner_svc.fleet.knowledge import consistent
from planner_svc.fleet.pending import PendingQueue, moved_on
from planner_svc.fleet.plancache import CacheKey, cache_key
from planner_svc.fleet.records import AgentTask, Memo, PlanRec
from planner_svc.fleet.states import Trigger
from planner_svc.fleet.validity import outcome_fits
from planner_svc.messages import PlanDone, PlanFinished, PlanUpdate
from planner_svc.planning.base import Decision, Plan, Task

WAITED_FOR = frozenset({"assign", "next", "answer"})
"""Job reasons somebody waits for: only these jobs can expire (``PlanFinished.waited_ms``)."""


class Plans:
    """Starts the tasks' planning jobs and takes their results (module doc)."""

    __slots__ = ("_ctx", "_decisions", "_queue")

    def __init__(self, ctx: Context, decisions: Decisions, queue: PendingQueue) -> None:
        self._ctx = ctx
        self._decisions = decisions
        self._queue = queue

    def wanted(self, job: int) -> bool:
        """Whether job ``job`` is running and still the job of its agent's current task."""
        ctx = self._ctx
        j = ctx.jobs.get(job)
        if j is None:
            return False
        t = ctx.tasks.get(j.agent)
        return t is not None and t.task_id == j.task_id and t.job == job

    def start(self, task: AgentTask, origin: int, reason: JobReason) -> None:
        """Plan ``task`` from vertex ``origin`` with the knowledge it plans with: from the cache,
        or as a new job (a job still running for the task is superseded)."""
        ctx = self._ctx
        task.job = None  # a job still running for the task is superseded (its result is ignored)
        m = ctx.maps[task.map_id]
        k = ctx.knowledge(task)
        t = Task(m.graph, origin, task.goal, k)
        key = cache_key(t, planner=task.planner, seed=task.seed, budget=task.budget, objective=task.objective)
        hit = ctx.cache.get(key)
        if hit is not None:
            self._finish(
                task,
                job=None,
                result=hit[0],
                memo=hit[1],
                key=key,
                planned=t,
                version=m.knowledge.version,
                reason=reason,
                cached=True,
            )
            return
        job = PlanJob(
            job=ctx.new_job(),
            agent=task.agent,
            task_id=task.task_id,
            task=t,
            planner=task.planner,
            seed=task.seed,
            budget=task.budget,
            reason=reason,
            knowledge_version=m.knowledge.version,
            objective=task.objective,
            search_bytes=ctx.config.max_search_bytes,
        )
        ctx.announce(task, job)

    def finished(self, ev: PlanFinished, outcome: JobResult | None) -> None:
        """Job ``ev.job`` finished with ``outcome`` (computed here when None, or when it cannot
        be the job's); use it if it is still its task's (module doc)."""
        ctx = self._ctx
        out = ctx.out
        if ev.job not in ctx.jobs:
            raise InternalError(f"plan_finished for job {ev.job}, which is not running")
        if ev.waited_ms > 0:
            if not 0 < ev.max_wait_ms < ev.waited_ms or ctx.jobs[ev.job].reason not in WAITED_FOR:
                raise InternalError(
                    f"plan_finished expires job {ev.job} ({ctx.jobs[ev.job].reason}), which no bound"
                    f" explains: waited {ev.waited_ms} ms, max_queue_wait {ev.max_wait_ms} ms"
                )
            self._expired(ctx.jobs.pop(ev.job), ev)
            return
        if ev.cancelled:
            if not self.wanted(ev.job):
                self._cancelled(ctx.jobs.pop(ev.job))
                return
            # A bug of the caller: only unwanted jobs may be stopped.  The job is run here
            # instead, so the task still gets its result (a Cancelled is never the outcome of a
            # task that wants it), and replay, which sees the same event, does the same.
            out.log("internal", f"job {ev.job} was reported cancelled but is still wanted: recomputed")
            outcome = None
        job = ctx.jobs.pop(ev.job)
        if outcome is not None and not outcome_fits(job, outcome):  # a bug of the caller
            out.log("internal", f"the outcome given for job {ev.job} is not its own: recomputed")
            outcome = None
        if outcome is None:
            outcome = job.run()
        task = ctx.tasks.get(job.agent)
        current = task is not None and task.task_id == job.task_id and task.job == job.job
        if job.kind == "decide":
            if task is not None and current:
                task.job = None
                self._decided(task, job, outcome)
            return
        if isinstance(outcome, Decision):
            raise InternalError(f"plan job {ev.job} produced a decision")
        key = cache_key(
            job.task, planner=job.planner, seed=job.seed, budget=job.budget, objective=job.objective
        )
        memo = ctx.cache.put(key, outcome)
        if task is None or not current:
            g = job.task.graph
            s = summarize(
                outcome,
                plan_id=ctx.new_plan_id(),
                planner=job.planner,
                origin=g.vertex_ids[job.task.start],
                knowledge_version=job.knowledge_version,
                budget=job.budget,
            )
            out.done(PlanDone(job.agent, job.task_id, s, False, job.job, note="the task moved on"))
            return
        task.job = None
        self._finish(
            task,
            job=job.job,
            result=outcome,
            memo=memo,
            key=key,
            planned=job.task,
            version=job.knowledge_version,
            reason=job.reason,
            cached=False,
        )

    def _expired(self, job: PlanJob, ev: PlanFinished) -> None:
        """A job someone waited for that had not started within the service's
        ``max_queue_wait`` (:class:`~planner_svc.messages.PlanFinished` with ``waited_ms``):
        never run.  Its waiting requests get ``limit_exceeded``; a plan job's task ends (the
        agent assigns again), a decide job's task goes on (the agent asks again)."""
        ctx = self._ctx
        exc = LimitExceeded(
            "max_queue_wait", ev.waited_ms, ev.max_wait_ms, "milliseconds a planning job waited to start"
        )
        self._report_unrun(job, f"expired: {exc.message}")
        task = ctx.tasks.get(job.agent)
        if task is None or task.task_id != job.task_id or task.job != job.job:
            return  # (the task moved on: nobody waits for this job)
        task.job = None
        if job.kind == "plan" and not task.state.terminal:
            ctx.step(task, Trigger.CANCEL)
            ctx.ended.append(task)
        self._queue.refuse(task, exc)

    def _cancelled(self, job: PlanJob) -> None:
        """A job its runner stopped (not wanted any more): nothing run, nothing cached."""
        self._report_unrun(job, "cancelled: its result was no longer wanted (the task moved on)")

    def _report_unrun(self, job: PlanJob, why: str) -> None:
        """``PlanDone(used=False)`` for a job that never ran (cancelled or expired)."""
        g = job.task.graph
        origin = g.vertex_ids[job.task.start if job.config is None else job.config.pos]
        s = summarize(
            Cancelled(why),
            plan_id=0,
            planner=job.planner,
            origin=origin,
            knowledge_version=job.knowledge_version,
            budget=job.budget,
        )
        self._ctx.out.done(PlanDone(job.agent, job.task_id, s, False, job.job, note=why))

    def _finish(
        self,
        task: AgentTask,
        *,
        job: int | None,
        result: JobResult,
        memo: Memo,
        key: CacheKey,
        planned: Task,
        version: int,
        reason: JobReason,
        cached: bool,
    ) -> None:
        """A plan job's result for the agent's current task (``job`` None: from the cache)."""
        ctx = self._ctx
        out = ctx.out
        m = ctx.maps[task.map_id]
        g = m.graph
        origin = planned.start
        if isinstance(result, Decision):
            raise InternalError("a decision is not a planning outcome")
        summary = summarize(
            result,
            plan_id=ctx.new_plan_id(),
            planner=task.planner,
            origin=g.vertex_ids[origin],
            knowledge_version=version,
            budget=task.budget,
        )
        accounted = planned.knowledge.known | g.incident[origin]
        now = ctx.knowledge(task)
        if now.known & ~accounted or not consistent(now, planned.knowledge):
            out.done(
                PlanDone(task.agent, task.task_id, summary, False, job, cached, "knowledge changed meanwhile")
            )
            nexts = [p.at for p in task.pending if p.kind == "next"]
            self.start(task, nexts[0] if nexts else origin, reason)
            return
        out.done(PlanDone(task.agent, task.task_id, summary, True, job, cached))
        pending, task.pending = task.pending, []
        if not isinstance(result, Plan):
            ctx.step(task, Trigger.PLAN_FAILED)
            ctx.ended.append(task)
            task.failure = summary
            if reason == "update" and task.route is not None and not pending:
                action = self._decisions.terminal(task, task.pos)
                out.update(
                    task.agent, PlanUpdate(task.agent, task.task_id, task.route.decision, "no_plan", action)
                )
            error = result if isinstance(result, PlannerError) else None
            self._queue.fail(task, pending, error=error, summary=summary)
            return
        ctx.release(task)  # (the plan it followed, if any, is replaced)
        task.plan = PlanRec(summary.plan, result, origin, accounted, summary, memo, key)
        ctx.cache.use(key, result)
        ctx.basis[task.agent] = planned.knowledge
        task.point = origin
        ctx.step(task, Trigger.PLAN_READY)
        if (
            reason == "update"
            and task.route is not None
            and not any(p.kind == "next" for p in pending)
            and not g.incident[task.pos] & ~now.known  # (else the agent must look again first)
        ):
            try:
                self._decisions.decision(task, task.pos, purpose="refresh", rid=None)
            except PlannerError as exc:  # (the waiting requests are still served)
                out.log(exc.code, f"{task.agent!r}: {exc.message}")
        self._queue.serve(task, pending)

    def _decided(self, task: AgentTask, job: PlanJob, result: JobResult) -> None:
        """A decide job's result for the agent's current task (module doc)."""
        assert job.config is not None
        ctx = self._ctx
        pending, task.pending = task.pending, []
        k = ctx.knowledge(task)
        if (k.known, k.on) != (job.config.known, job.config.on):
            # Knowledge changed while the decision was computed, in a way that did not replan
            # the agent (its own observations or reports): the decision may be stale, so the
            # waiting requests are answered afresh (a refresh is simply dropped).
            self._queue.serve(task, pending)
            return
        if job.reason == "answer" and moved_on(pending)[0]:
            self._queue.serve(task, pending)  # the agent moved on meanwhile: answered where it is
            return
        rid = None
        if job.reason == "answer":
            first = pending.pop(0)
            rid = first.rid
        try:
            if isinstance(result, PlannerError):
                raise result
            if not isinstance(result, Decision):
                raise InternalError(f"decide job {job.job} produced a {type(result).__name__}")
            self._decisions.use(task, result, purpose=job.reason, rid=rid)
        except PlannerError as exc:  # the request it was for gets the error; the others are served
            if rid is None:
                ctx.out.log(exc.code, f"{task.agent!r}: {exc.message}")
            ctx.out.error(rid, task.agent, exc)
        self._queue.serve(task, pending)

"""The safe objective, exactly: first the highest P(success), then the lowest expected cost.

Theory of operation
-------------------
On a map with one-way connections an agent can cut itself off from the goal by its own moves.
Objective A (the paper's) charges nothing once the goal is unreachable, so its optimum may walk
into a dead end on purpose.  The *safe* objective (the stochastic safest-and-shortest-path
criterion, S3P: Teichteil-Koenigsbuch, AAAI-12; iSSPUDE: Kolobov, Mausam and Weld, UAI-12) is
lexicographic: a policy is better if it reaches the goal with higher probability; among the
policies with the highest probability, the one with the lowest expected cost of objective A
(travel until the goal is reached or proven unreachable) is optimal.

The configurations form a DAG (every explore action reveals a switch; commit ends), so the
lexicographic optimum decomposes (proof: a policy with the highest P at a configuration must
have the highest P at every child it reaches with positive probability, since
``P(s) = sum q P(child)`` and no child can exceed its own optimum; its cost is then at least
the cost-optimum among those children's P-optimal policies):

1. ``P*(c)`` (:meth:`SafeSolver.p_solve`): 0 at a bad terminal, 1 with a path of known-open
   connections to the goal (walking it arrives whatever it observes on the way), else
   ``max_u sum_q q * P*(child)`` over the explore actions.  A branch and bound for the maximum
   with upper bounds (:meth:`SafeSolver.p_upper`: a goal outside what the agent can reach
   through known-open connections is reached only through an unknown switch at its edge, so
   ``P* <= 1 - prod(1 - p)`` over those): actions in order of their bounds, none searched that
   cannot beat the best so far, each outcome with the threshold that would still let its action
   win; a search below its threshold returns an upper bound, memoised and re-used.
2. ``C*(c)`` (:meth:`SafeSolver.solve`): the branch and bound of
   :class:`~planner_svc.planning.exact.PySolver` over the actions whose ``sum_q q * P*(child)``
   equals ``P*(c)`` (to within ``P_TOL``): the search, its pruning and its tie-breaking are the
   same, only the action set is filtered.

**Lower bounds for step 2 on every map** (the objective-A bounds of the exact planner are
admissible only where no agent can strand itself): in every world in which a policy reaches
the goal from ``pos``, it pays at least ``SD_opt(pos, goal)``, the optimistic distance; where it
fails it pays at least 0.  So ``C*(c) >= P*(c) * SD_opt >= rel(c) * SD_opt``, with ``rel`` the
probability that the most reliable optimistic path is open (a lower bound on ``P*``: walking it
succeeds at least when it is open), and ``= SD_opt`` when a known-open path exists (then
``P* = 1``).  These are the exact planner's trap-free bounds: the safe objective makes them
admissible everywhere.  With a known-open path, an explore action that can tie ``P* = 1`` must
succeed in every world, so its cost is at least ``SD_pess(pos, u) + SD_opt(u, goal)``.

**Bad terminals and switches that are never open.**  ``P*`` is 0 exactly when the goal is
unreachable through known-open connections and unknown switches with ``p_open > 0``: a switch
with ``p_open`` 0 is closed in every world that can happen, so it opens no way to the goal, and
an agent that can only hope for such switches stops at once (the optimum of a policy that may
stop anywhere: with ``P`` 0 either way, moving only costs).  Objective A instead walks on to
observe them; this is the one case where the two objectives differ on a trap-free map.

**Action model.**  Between observations an agent walks through vertices whose switches it
knows, so nothing it does there changes what it knows; its only choices are where it next
observes (a vertex with unknown switches: explore), walking to the goal (commit), or stopping.
Stopping before a bad terminal is never better under this objective: ``P*`` > 0 there (an
optimistic path with positive-probability switches succeeds when open), and stopping has
``P`` 0.  So these actions reach the optimum over every policy that moves one connection at a
time and may stop anywhere; the tests check that against a brute-force DP over single-edge moves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from planner_svc.planning.base import CancelFlag, check_stop
from planner_svc.planning.keygraph import INF, KeyGraph

COMMIT = -1
STOP = -2
REL_TOL = 1e-12
P_TOL = 1e-12
"""Two probabilities of success closer than this are a tie (they are sums of the same products
in different orders on every map where the objectives agree)."""

Entry = tuple[float, bool, float, int]
"""``(cost or lower bound, exact?, P(success), action)``, as in the exact planner's memo."""


class Budget(Exception):
    """The work budget ran out (caught by the planner)."""


@dataclass(slots=True)
class _Cand:
    bound: float
    u: int
    children: list[tuple[float, int, int, float]] | None = None
    finished: bool = False


class SafeSolver:
    """``P*`` and ``C*`` of controlled configurations of one key graph (module doc).

    Pure and deterministic: keys, switches and outcomes are enumerated in fixed orders.  Not
    thread-safe (the memos grow as it answers).  ``expanded`` counts configurations expanded by
    either step, against ``budget``.
    """

    def __init__(self, kg: KeyGraph, budget: int | None) -> None:
        self.kg = kg
        self.budget = budget
        self.expanded = 0
        self.all_mask = (1 << kg.n_switches) - 1
        self.possible = sum(1 << s for s, p in enumerate(kg.p_open) if p > 0.0)
        self.logp = [(-math.log(p) if p > 0 else INF) for p in kg.p_open]
        self.pmemo: dict[tuple[int, int, int], tuple[float, bool]] = {}
        self.memo: dict[tuple[int, int, int], Entry] = {}
        self.stop: CancelFlag | None = None

    def set_stop(self, stop: CancelFlag | None) -> None:
        """The cancel flag the following searches poll at every expansion (``None``: none)."""
        self.stop = stop

    # -- helpers ---------------------------------------------------------------------------

    def _tick(self) -> None:
        if self.budget is not None and self.expanded >= self.budget:
            raise Budget
        check_stop(self.stop, "safe search")
        self.expanded += 1

    def optimistic(self, known: int, on: int) -> int:
        """Switches that may be open: known open, or unknown with ``p_open > 0``."""
        return on | (self.all_mask & ~known & self.possible)

    def terminal(self, pos: int, known: int, on: int) -> Entry | None:
        """The entry of a bad or good terminal, else ``None``."""
        kg = self.kg
        d_opt = kg.shortest(pos, self.optimistic(known, on))[0][kg.goal]
        if d_opt == INF:
            return (0.0, True, 0.0, STOP)
        d_on = kg.shortest(pos, on)[0][kg.goal]
        if d_on <= d_opt * (1.0 + REL_TOL):
            return (d_on, True, 1.0, COMMIT)
        return None

    def _outcomes(self, unk: int, known: int, on: int) -> list[tuple[float, int, int]]:
        return outcomes(self.kg, unk, known, on)

    def _candidates(self, dist: list[float], known: int) -> list[int]:
        kg = self.kg
        return [u for u in range(kg.n) if dist[u] < INF and kg.incident[u] & ~known]

    def _reliability(self, src: int, usable: int, on: int) -> float:
        """P(the most reliable ``src``-goal path over ``usable`` is open): a lower bound on ``P*``."""
        kg = self.kg
        n = kg.n
        dist = [INF] * n
        done = [False] * n
        dist[src] = 0.0
        for _ in range(n):
            u, du = -1, INF
            for j in range(n):
                if not done[j] and dist[j] < du:
                    du, u = dist[j], j
            if u < 0 or u == kg.goal:
                break
            done[u] = True
            row = kg.certain[u]
            for j in range(n):
                if row[j] < INF and du < dist[j]:
                    dist[j] = du
            for j, _w, s in kg.switch_adj[u]:
                if usable >> s & 1:
                    nd = du + (0.0 if on >> s & 1 else self.logp[s])
                    if nd < dist[j]:
                        dist[j] = nd
        d = dist[kg.goal]
        return 0.0 if d == INF else math.exp(-d)

    # -- step 1: the highest probability of success ---------------------------------------

    def p_upper(self, pos: int, known: int, on: int) -> float:
        """An upper bound on ``P*``: with ``Z`` the keys reachable from ``pos`` through certain
        segments and known-open switches, a goal outside ``Z`` is reached only through an
        unknown switch usable from ``Z``: ``P* <= 1 - prod(1 - p)`` over those switches."""
        kg = self.kg
        seen = {pos}
        todo = [pos]
        boundary = 0
        while todo:
            u = todo.pop()
            if u == kg.goal:
                return 1.0
            nxt = [j for j in range(kg.n) if kg.certain[u][j] < INF]
            for j, _w, s in kg.switch_adj[u]:
                if on >> s & 1:
                    nxt.append(j)
                elif not known >> s & 1:
                    boundary |= 1 << s
            for j in nxt:
                if j not in seen:
                    seen.add(j)
                    todo.append(j)
        closed = 1.0
        for s in range(kg.n_switches):
            if boundary >> s & 1:
                closed *= 1.0 - kg.p_open[s]
        return 1.0 - closed

    def q_upper(self, u: int, known: int, on: int) -> float:
        """An upper bound on the P(success) of exploring key ``u``."""
        outs = self._outcomes(self.kg.incident[u] & ~known, known, on)
        return math.fsum(q * self.p_upper(u, k, o) for q, k, o in outs)

    def p_star(self, pos: int, known: int, on: int) -> float:
        """The highest P(success) of any policy from the controlled configuration."""
        return self.p_solve(pos, known, on, 0.0)[0]

    def p_solve(self, pos: int, known: int, on: int, need: float) -> tuple[float, bool]:
        """``(P*, True)`` if ``P*`` is at least ``need``, else ``(an upper bound < need, False)``:
        a branch and bound for the maximum, the actions in order of their upper bounds
        (:meth:`q_upper`), none searched that cannot beat the best so far."""
        key = (pos, known, on)
        ub = 1.0
        hit = self.pmemo.get(key)
        if hit is not None:
            if hit[1] or hit[0] < need - P_TOL:
                return hit
            ub = hit[0]
        kg = self.kg
        if kg.shortest(pos, self.optimistic(known, on))[0][kg.goal] == INF:
            self.pmemo[key] = (0.0, True)
            return 0.0, True
        if kg.shortest(pos, on)[0][kg.goal] < INF:  # a known-open path: walking it arrives
            self.pmemo[key] = (1.0, True)
            return 1.0, True
        ub = min(ub, self.p_upper(pos, known, on))
        if ub < need - P_TOL:
            self.pmemo[key] = (ub, False)
            return ub, False
        self._tick()
        dist = kg.shortest(pos, on, known)[0]
        cands = [(b, u) for u in self._candidates(dist, known) if (b := self.q_upper(u, known, on)) > 0.0]
        cands.sort(key=lambda c: -c[0])  # stable: map order on ties
        best, found, pending = 0.0, False, 0.0
        for b, u in cands:
            thr = max(need, best) if found else need
            if found and b <= best + P_TOL:
                break  # neither this action nor any after it can beat the best
            if b < thr - P_TOL:
                pending = max(pending, b)
                break
            v, exact = self.action_p(u, known, on, thr)
            if exact:
                if not found or v > best:
                    best, found = v, True
            else:
                pending = max(pending, v)
            if found and best >= 1.0 - P_TOL:
                break
        res = (best, True) if not cands or (found and best >= need - P_TOL) else (max(best, pending), False)
        self.pmemo[key] = res
        return res

    def _reaches(self, u: int, known: int, on: int, p_best: float) -> bool:
        """Does exploring key ``u`` reach P(success) ``p_best``?"""
        v, exact = self.action_p(u, known, on, p_best)
        return exact and v >= p_best - P_TOL

    def action_p(self, u: int, known: int, on: int, thr: float) -> tuple[float, bool]:
        """P(success) of exploring key ``u`` (then the highest P) if at least ``thr``: ``(value,
        True)``; else ``(upper bound < thr, False)``.  Outcomes likeliest first."""
        outs = self._outcomes(self.kg.incident[u] & ~known, known, on)
        ub = [self.p_upper(u, k, o) for _, k, o in outs]
        total = sum(q * b for (q, _, _), b in zip(outs, ub, strict=True))
        if total < thr - P_TOL:
            return total, False
        for i in sorted(range(len(outs)), key=lambda i: -outs[i][0]):
            q, k, o = outs[i]
            rest = total - q * ub[i]
            v, exact = self.p_solve(u, k, o, (thr - rest) / q)
            total = rest + q * v
            if not exact:
                return total, False
        return total, True

    # -- step 2: the lowest cost among the safest policies ---------------------------------

    def heuristic(self, pos: int, known: int, on: int) -> Entry:
        e = self.memo.get((pos, known, on))
        if e is not None:
            return e
        t = self.terminal(pos, known, on)
        if t is not None:
            self.memo[(pos, known, on)] = t
            return t
        kg = self.kg
        usable = self.optimistic(known, on)
        d_opt = kg.shortest(pos, usable)[0][kg.goal]
        if kg.shortest(pos, on)[0][kg.goal] < INF:
            return (d_opt, False, 0.0, 0)
        hit = self.pmemo.get((pos, known, on))
        p = hit[0] if hit is not None and hit[1] else self._reliability(pos, usable, on)
        return (d_opt * p, False, 0.0, 0)

    def solve(self, pos: int, known: int, on: int, bound: float) -> Entry:
        """The exact ``(C*, True, P*, action)`` if ``C*`` is below ``bound``; else a lower
        bound ``>= bound`` with ``exact`` false."""
        e = self.heuristic(pos, known, on)
        if e[1] or e[0] >= bound:
            return e
        p_best = self.p_star(pos, known, on)
        self._tick()
        kg = self.kg
        dist = kg.shortest(pos, on, known)[0]
        dg = dist[kg.goal]
        best, best_ps, best_act = (dg, 1.0, COMMIT) if dg < INF else (INF, 0.0, STOP)
        to_goal = [0.0] * kg.n
        if dg < INF:
            to_goal = kg.shortest_to(kg.goal, self.optimistic(known, on))
        cands = [
            _Cand(dist[u] + to_goal[u], u)
            for u in self._candidates(dist, known)
            if self.q_upper(u, known, on) >= p_best - P_TOL and self._reaches(u, known, on, p_best)
        ]
        pending = INF
        while True:
            open_ = [c for c in cands if not c.finished]
            if not open_:
                break
            cand = min(open_, key=lambda c: c.bound)  # first minimum: map order on ties
            u = cand.u
            du = dist[u]
            limit = min(best, bound)
            if cand.bound >= limit:
                pending = min(pending, cand.bound)
                break
            if cand.children is None:
                outs = self._outcomes(kg.incident[u] & ~known, known, on)
                cand.children = [(q, k, o, self.heuristic(u, k, o)[0]) for q, k, o in outs]
                cand.bound = max(cand.bound, du + sum(q * lb for q, _, _, lb in cand.children))
                continue
            cand.finished = True
            children = cand.children
            lbs = [c[3] for c in children]
            total = sum(c[0] * lb for c, lb in zip(children, lbs, strict=True))
            ok = True
            ps = 0.0
            for i in sorted(range(len(children)), key=lambda i: -children[i][0]):
                q, k, o, _ = children[i]
                rest = total - q * lbs[i]
                r = self.solve(u, k, o, (limit - du - rest) / q)
                total = rest + q * r[0]
                lbs[i] = r[0]
                if not r[1]:
                    ok = False
                    break
                ps += q * r[2]
            val = du + total
            if ok and val < limit:
                if best == INF or val < best - REL_TOL * max(1.0, abs(best)):
                    best, best_ps, best_act = val, ps, u
            else:
                pending = min(pending, val)
        if best < bound:
            e = (best, True, best_ps, best_act)
        else:
            e = (max(min(best, pending), e[0]), False, 0.0, 0)
        self.memo[(pos, known, on)] = e
        return e


class _Solves(Protocol):
    def solve(self, pos: int, known: int, on: int, bound: float) -> Entry: ...


def if_success(
    solver: _Solves, kg: KeyGraph, pos: int, known: int, on: int, memo: dict[tuple[int, int, int], float]
) -> float:
    """``E[cost * 1{success}]`` of a solved policy from a solved configuration (any solver
    with :meth:`SafeSolver.solve`'s interface; it walks the policy's own configurations only)."""
    key = (pos, known, on)
    hit = memo.get(key)
    if hit is not None:
        return hit
    cost, exact, p, act = solver.solve(pos, known, on, INF)
    if not exact:
        raise AssertionError("an unbounded search is always exact")
    if act == STOP:
        s = 0.0
    elif act == COMMIT:
        s = cost
    else:
        s = kg.shortest(pos, on, known)[0][act] * p
        for q, k, o in outcomes(kg, kg.incident[act] & ~known, known, on):
            s += q * if_success(solver, kg, act, k, o, memo)
    memo[key] = s
    return s


def outcomes(kg: KeyGraph, unk: int, known: int, on: int) -> list[tuple[float, int, int]]:
    """Every status combination of the local switches ``unk`` with probability > 0, in the
    order of the search: ``(q, known, on)``."""
    bits = [s for s in range(kg.n_switches) if unk >> s & 1]
    out: list[tuple[float, int, int]] = []
    for sub in range(1 << len(bits)):
        q = 1.0
        add = 0
        for b, s in enumerate(bits):
            if sub >> b & 1:
                q *= kg.p_open[s]
                add |= 1 << s
            else:
                q *= 1.0 - kg.p_open[s]
        if q > 0.0:
            out.append((q, known | unk, on | add))
    return out

"""UCTO: UCT over the belief MDP with optimistic rollouts (Eyerich, Keller & Helmert 2010).

Theory of operation
-------------------
Each decision runs a fresh search from the agent's configuration.  The tree alternates
*decision nodes* (a controlled configuration: its actions are those of
:func:`~planner_svc.planning.kernels_rollout.actions_at`, commit or walk to a key vertex with
unknown switches) and *outcomes* (the statuses revealed on arrival).  Iteration ``i`` draws world
``i`` (sampled in advance, consistent with what is known) and descends:

1. at a decision node, pick the untried action of lowest index, else the action minimising
   ``Q(a) - c * |V(node)| * sqrt(ln N / n(a))`` (UCB1 for costs, scaled by the node's mean cost);
2. walk the action; the world determines what is observed at its end, hence the child;
3. at a child seen for the first time, create it and estimate its value by one *optimistic
   rollout* in the same world (the optimistic policy of :mod:`.optimistic`, simulated to the
   end); terminals have exact values (0 bad, the pessimistic distance good), and *commit* ends
   the episode with its exact cost.

Costs along the path plus the leaf value are backed up into every action's mean.  The chosen
action is the most visited root action (ties: lower mean, then lower index), or with the
default Bellman backup the lowest ``Q``.

**Never worse than the base (``guard``).** With few rollouts the tree's choice is noise, and
following it can cost more than the rollout policy itself. So the decision keeps the base policy's
action (the optimistic walk's end, which is among the root's actions) unless the tree's choice
``u`` is better by more than ``guard`` standard errors in a *paired* test on the search's own
worlds: in each world, "walk to ``u``, then the optimistic policy" against "walk to the base's
end, then the optimistic policy" (:func:`~planner_svc.planning.kernels_rollout.base_gap`). Each
accepted deviation is then a statistically significant one-step improvement over the base policy
(the policy improvement step ORO takes exactly), and later decisions are guarded the same way.
Pairing matters: an earlier version compared the tree's own returns of the two actions (Welch,
from different worlds), whose world-to-world variance hid most real improvements (at 250 rollouts
on the AAAI-20 set it gave up a third of UCTO's gain over the optimistic policy). The test runs
only when the tree disagrees with the base, and costs up to two optimistic episodes per sampled
world. It is off under the safe objective on maps with traps (whose base is the safe optimistic
policy), and with biased rollouts unless ``guard_biased`` is set (their rollout policy is another
one; the test still compares against the optimistic policy, the base the contract names).

The root of ``plan``'s tree (``announce=0``) is the uncontrolled initial configuration: its
children are the start's outcomes, so
one search estimates objective A (or B) before the first observation.

Work is counted in iterations (one rollout each): ``rollouts`` per decision, ``budget``
overrides it.  Worlds come from a PCG64 generator seeded by ``(seed, configuration)``, and the
tree is explored in a fixed order, so decisions are reproducible for any ``PYTHONHASHSEED``.
With ``condition="solvable"`` only worlds where the goal is reachable are drawn (objective B/C,
the CTP literature's scoring); the default draws from the prior (objective A).  As the number of
rollouts grows the choice converges to the optimal one; no finite-rollout guarantee is claimed.

Memory: the tree's arrays grow with the nodes it stores, one per iteration at most.  With
``max_search_bytes`` (the service's bound, ``EngineConfig.max_search_bytes``) a tree that has
filled the bound stops growing: later iterations still descend, sample and back up, but a
configuration seen for the first time is evaluated by its rollout without being stored (the
usual memory-bounded UCT).  A bound the tree never reaches changes nothing, bit for bit.

Objective ``safe`` (the default) on a map where an agent can strand itself (not trap-free): an
iteration that ends without the goal in a world where the goal is reachable from the search's
root is a failure and costs :func:`~planner_svc.planning.rollout.failure_penalty` on top of its
travel, more than any episode can cost, so one failure outweighs any difference in cost
(actions are compared by P(success) first wherever the estimates differ by one failure).  The
tree keeps the failure part of every value apart, so a decision announces the objective-A cost
of the chosen action and P(success) = P(goal reachable) minus its estimated failure rate, both
from the search's own iterations.  Objective ``A`` charges nothing (the paper's objective); on
trap-free maps both objectives run exactly the objective-A search.  Under the safe objective
the rollouts simulate the safe optimistic policy (:mod:`.optimistic`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from planner_svc.planning import kernels_rollout as K
from planner_svc.planning.base import (
    CancelFlag,
    Plan,
    PlanOutcome,
    Task,
    check_search_bytes,
    check_stop,
    stop_array,
)
from planner_svc.planning.kernels_rollout import base_gap as base_gap  # (re-export: it lived here)
from planner_svc.planning.rollout import (
    F64,
    I8,
    I64,
    ActionPolicy,
    KeyArrays,
    check_bias,
    check_condition,
    check_objective,
    check_positive_int,
    failure_penalty,
    plan_by_episodes,
    rng_for,
    work_cap,
)

NODE_BYTES = 10 * 8 - 2 * 7 + 3 * 8
"""The bytes of one node slot of :func:`uct_search`: 10 node arrays (8 of 8 bytes, 2 of 1) and
its outcome-child entry (3 arrays of 8)."""
ACTION_BYTES = 9 * 8 + 1
"""The bytes of one action slot of :func:`uct_search`: 9 arrays of 8 bytes and one of 1."""


@K._jit
def _fit(cap: int, want: int, slot: int, other: int, max_bytes: int) -> tuple[int, int]:
    """How far one kind of slot (nodes or actions, ``slot`` bytes each) may grow from ``cap``
    towards ``want`` under ``max_bytes`` (0: no bound), and the bytes held while it grows: the
    grown arrays, the other kind's (``other`` bytes) and one old 8-byte array being copied.
    At the bound, the most that fits, never less than ``cap`` (``want == cap``: no room)."""
    grown = slot * want + other + 8 * cap
    if max_bytes > 0 and grown > max_bytes:
        want = max(cap, (max_bytes - other - 8 * cap) // slot)
        grown = slot * want + other + 8 * cap
    return want, grown


@K._jit
def _grow_i8(a: Any, cap: int) -> Any:
    b = np.zeros(cap, dtype=np.int64)
    b[: a.shape[0]] = a
    return b


@K._jit
def _grow_f8(a: Any, cap: int) -> Any:
    b = np.zeros(cap, dtype=np.float64)
    b[: a.shape[0]] = a
    return b


@K._jit
def _grow_b(a: Any, cap: int) -> Any:
    b = np.zeros(cap, dtype=np.bool_)
    b[: a.shape[0]] = a
    return b


@K._jit
def uct_search(
    n: int,
    goal: int,
    fptr: Any,
    fto: Any,
    fw: Any,
    fsw: Any,
    rptr: Any,
    rfrom: Any,
    rw: Any,
    rsw: Any,
    iptr: Any,
    isw: Any,
    root_pos: int,
    root_status: Any,
    worlds: Any,
    c_explore: float,
    prune: bool,
    bellman: bool,
    widen: float,
    fmul: Any,
    rmul: Any,
    root_reach: Any,
    penalty: float,
    safe: bool,
    stop: Any,
    max_bytes: int,
) -> tuple[Any, ...]:
    """Run ``len(worlds)`` UCT iterations from ``(root_pos, root_status)`` (observing there first).

    Actions are stored in order of their optimistic lower bound; with ``widen > 0`` a node visited
    ``N`` times considers only its first ``1 + floor(N ** widen)`` actions (progressive widening).
    ``bellman`` selects the backup: False averages the returns (classic UCT: ``Q(a)`` is the mean
    return of ``a``); True backs up ``Q(a) = cost(a) + sum_o freq(o) V(o)`` with ``V(node) =
    min_a Q(a)`` over the tried actions (a partial Bellman backup, "MaxUCT" of Keller & Helmert).

    Failures (the safe objective): an iteration whose episode ends without the goal although
    ``root_reach[it]`` (the goal is reachable from the root in world ``it``) is a *miss* and
    costs ``penalty`` on top of its travel.  Every value is then ``cost + penalty * miss``;
    ``act_m`` / ``node_m`` carry the miss rate alone (mean or Bellman backup alike), so callers
    can split a value into expected cost and P(success).  ``penalty == 0`` leaves every value
    exactly as objective A (misses are still counted; all False ``root_reach`` counts none).

    Returns ``(node_act0, node_nact, node_reach, node_term, node_v, act_target, act_cost,
    act_n, act_q, child_node, child_next, root_head, act_m, node_m, act_sum, act_sq)``: node
    ``j``'s actions are ``node_act0[j] : node_act0[j] + node_nact[j]``; ``act_sum`` /
    ``act_sq`` are the sums of the returns (and their squares) of the iterations through each
    action; ``node_v`` is the node's value estimate (exact at terminals, up to the
    world-dependent miss of a bad one); ``root_head`` starts the linked list (through
    ``child_next``) of the root's outcome children.  ``stop[0]`` (a cancel flag) is polled
    before every iteration; once set, the search returns what it has (the caller discards it).

    Memory: node and action arrays grow by doubling with the tree built (:data:`NODE_BYTES` per
    node, :data:`ACTION_BYTES` per action slot).  ``max_bytes > 0`` bounds their capacity, a
    grow's old array included, to ``max_bytes``; once a new node or its actions would not fit,
    the tree is *full*: the iterations go on, and a configuration seen for the first time is
    evaluated (a rollout, or its exact terminal value) without being stored.  The root and its
    actions are always stored.  The last value returned, ``peak``, is the most bytes the arrays
    held at once.  Values depend only on the nodes stored: with a bound never reached the search
    is the unbounded one, bit for bit."""
    iters = worlds.shape[0]
    need_nodes = iters + 2  # (an iteration stores at most one node)
    # both kinds of slots grow on demand (a node has at most n + 1 actions, most far fewer):
    # memory follows the tree actually built, not iterations x keys
    cap_nodes = min(need_nodes, 1024)
    cap_acts = cap_nodes * (n + 1) + 1
    if max_bytes > 0 and NODE_BYTES * cap_nodes + ACTION_BYTES * cap_acts > max_bytes:
        cap_nodes = 2  # the least that holds the root and its actions; growth fills the bound
        cap_acts = n + 2
    peak = NODE_BYTES * cap_nodes + ACTION_BYTES * cap_acts
    full = False
    # zeroed, not empty: an untried action's Q is never read, but the arrays are returned (and
    # shipped from a planning process), so no slot may hold whatever the allocator left there
    node_act0 = np.zeros(cap_nodes, dtype=np.int64)
    node_nact = np.zeros(cap_nodes, dtype=np.int64)
    node_visits = np.zeros(cap_nodes, dtype=np.int64)
    node_sum = np.zeros(cap_nodes, dtype=np.float64)
    node_reach = np.zeros(cap_nodes, dtype=np.int64)
    node_term = np.zeros(cap_nodes, dtype=np.bool_)
    node_tval = np.zeros(cap_nodes, dtype=np.float64)
    node_tm = np.zeros(cap_nodes, dtype=np.float64)  # miss part of node_tval
    node_msum = np.zeros(cap_nodes, dtype=np.float64)  # sum of misses over the node's visits
    node_bad = np.zeros(cap_nodes, dtype=np.bool_)
    act_target = np.zeros(cap_acts, dtype=np.int64)
    act_cost = np.zeros(cap_acts, dtype=np.float64)
    act_n = np.zeros(cap_acts, dtype=np.int64)
    act_sum = np.zeros(cap_acts, dtype=np.float64)
    act_sq = np.zeros(cap_acts, dtype=np.float64)  # sum of squared returns
    act_q = np.zeros(cap_acts, dtype=np.float64)
    act_msum = np.zeros(cap_acts, dtype=np.float64)
    act_qm = np.zeros(cap_acts, dtype=np.float64)  # miss part of act_q
    act_head = np.zeros(cap_acts, dtype=np.int64)
    act_commit = np.zeros(cap_acts, dtype=np.bool_)
    child_code = np.zeros(cap_nodes, dtype=np.int64)
    child_node = np.zeros(cap_nodes, dtype=np.int64)
    child_next = np.zeros(cap_nodes, dtype=np.int64)
    # action 0 is the virtual "observe where you stand" at the root
    act_target[0] = root_pos
    act_cost[0] = 0.0
    act_n[0] = 0
    act_sum[0] = 0.0
    act_head[0] = -1
    act_commit[0] = False
    n_acts = 1
    n_nodes = 0
    n_children = 0
    status = np.empty_like(root_status)
    max_depth = root_status.shape[0] + 3
    path_act = np.empty(max_depth + 1, dtype=np.int64)
    path_node = np.empty(max_depth + 1, dtype=np.int64)
    targets = np.empty(n + 1, dtype=np.int64)
    costs = np.empty(n + 1, dtype=np.float64)
    lb = np.empty(n + 1, dtype=np.float64)
    order = np.empty(n + 1, dtype=np.int64)
    ho = np.empty(n)
    hp = np.empty(n)
    bias = (fmul, rmul, np.empty(n))
    for it in range(iters):
        if stop[0] != 0:  # a cooperative cancel: the caller sees the flag and discards all this
            break
        world = worlds[it]
        status[:] = root_status
        act = 0
        depth = 0
        path_act[0] = 0
        path_node[0] = -1
        tail = 0.0
        miss = 0.0
        can_reach = root_reach[it]
        while True:
            u = act_target[act]
            _, code = K.reveal(u, iptr, isw, status, world)
            c = act_head[act]
            while c >= 0 and child_code[c] != code:
                c = child_next[c]
            if c < 0:  # a configuration seen for the first time: create it, then roll out
                m, tv = K.actions_at(
                    n, goal, u, fptr, fto, fw, fsw, rptr, rfrom, rw, rsw, iptr, isw, status, prune,
                    targets, costs, ho, hp,
                )  # fmt: skip
                bad = m < 0 and ho[u] == math.inf
                if not full and n_nodes == cap_nodes:
                    want, grown = _fit(
                        cap_nodes,
                        min(2 * cap_nodes, need_nodes),
                        NODE_BYTES,
                        ACTION_BYTES * cap_acts,
                        max_bytes,
                    )
                    if want > cap_nodes:
                        peak = max(peak, grown)
                        node_act0 = _grow_i8(node_act0, want)
                        node_nact = _grow_i8(node_nact, want)
                        node_visits = _grow_i8(node_visits, want)
                        node_sum = _grow_f8(node_sum, want)
                        node_reach = _grow_i8(node_reach, want)
                        node_term = _grow_b(node_term, want)
                        node_tval = _grow_f8(node_tval, want)
                        node_tm = _grow_f8(node_tm, want)
                        node_msum = _grow_f8(node_msum, want)
                        node_bad = _grow_b(node_bad, want)
                        child_code = _grow_i8(child_code, want)
                        child_node = _grow_i8(child_node, want)
                        child_next = _grow_i8(child_next, want)
                        cap_nodes = want
                    else:
                        full = True
                if not full and n_acts + n + 1 > cap_acts:
                    want, grown = _fit(
                        cap_acts,
                        max(2 * cap_acts, n_acts + n + 1),
                        ACTION_BYTES,
                        NODE_BYTES * cap_nodes,
                        max_bytes,
                    )
                    if want > cap_acts:
                        peak = max(peak, grown)
                        act_target = _grow_i8(act_target, want)
                        act_cost = _grow_f8(act_cost, want)
                        act_n = _grow_i8(act_n, want)
                        act_sum = _grow_f8(act_sum, want)
                        act_sq = _grow_f8(act_sq, want)
                        act_q = _grow_f8(act_q, want)
                        act_msum = _grow_f8(act_msum, want)
                        act_qm = _grow_f8(act_qm, want)
                        act_head = _grow_i8(act_head, want)
                        act_commit = _grow_b(act_commit, want)
                        cap_acts = want
                if not full and n_acts + max(m, 0) > cap_acts:
                    full = True
                if full:  # not stored: evaluated as a new leaf would be
                    if m < 0:
                        tail = tv
                        if bad and can_reach:
                            miss = 1.0
                    else:
                        tail, ok = K.optimistic_episode(
                            n, goal, u, fptr, fto, fw, fsw, rptr, rfrom, rw, rsw, iptr, isw,
                            status, world, ho, hp, bias, safe,
                        )  # fmt: skip
                        if can_reach and not ok:
                            miss = 1.0
                    break
                node = n_nodes
                n_nodes += 1
                node_visits[node] = 0
                node_sum[node] = 0.0
                node_reach[node] = 1
                node_act0[node] = n_acts
                node_nact[node] = max(m, 0)
                node_term[node] = m < 0
                node_tval[node] = tv
                node_bad[node] = bad
                # order the actions by their optimistic lower bound (stable): the optimistic
                # policy's own action comes first, so a barely visited node follows it
                for j in range(max(m, 0)):
                    lb[j] = costs[j] + ho[targets[j]]
                    order[j] = j
                for j in range(1, max(m, 0)):
                    x = order[j]
                    i = j - 1
                    while i >= 0 and lb[order[i]] > lb[x]:
                        order[i + 1] = order[i]
                        i -= 1
                    order[i + 1] = x
                for jj in range(max(m, 0)):
                    j = order[jj]
                    a2 = n_acts + jj
                    act_target[a2] = targets[j]
                    act_cost[a2] = costs[j]
                    act_n[a2] = 0
                    act_sum[a2] = 0.0
                    act_head[a2] = -1
                    act_commit[a2] = targets[j] == goal
                n_acts += max(m, 0)
                child_code[n_children] = code
                child_node[n_children] = node
                child_next[n_children] = act_head[act]
                act_head[act] = n_children
                n_children += 1
                if m < 0:
                    tail = tv
                    if node_bad[node] and can_reach:
                        miss = 1.0
                        node_msum[node] = 1.0
                        node_tm[node] = 1.0
                        node_tval[node] = tv + penalty
                else:
                    tail, ok = K.optimistic_episode(
                        n,
                        goal,
                        u,
                        fptr,
                        fto,
                        fw,
                        fsw,
                        rptr,
                        rfrom,
                        rw,
                        rsw,
                        iptr,
                        isw,
                        status,
                        world,
                        ho,
                        hp,
                        bias,
                        safe,
                    )
                    if can_reach and not ok:
                        miss = 1.0
                        node_tm[node] = 1.0
                    node_tval[node] = tail + penalty * miss  # until expanded: its first rollout
                break
            node = child_node[c]
            node_reach[node] += 1
            if node_term[node]:
                tail = node_tval[node]
                if node_bad[node]:  # its miss depends on the world (tv is 0 here)
                    tail = 0.0
                    if can_reach:
                        miss = 1.0
                        node_msum[node] += 1.0
                    node_tm[node] = node_msum[node] / node_reach[node]
                    node_tval[node] = penalty * node_tm[node]
                break
            # UCB1 for costs over the node's actions; untried actions first, in order
            a0 = node_act0[node]
            best = -1
            nv = node_visits[node]
            if bellman:
                scale = c_explore * abs(node_tval[node])
            else:
                scale = c_explore * abs(node_sum[node] / nv) if nv > 0 else 0.0
            log_n = math.log(nv) if nv > 0 else 0.0
            best_score = math.inf
            allowed = node_nact[node]
            if widen > 0.0:  # progressive widening: 1 + floor(N^widen) actions, in order
                allowed = min(allowed, 1 + int(nv**widen))
            for a2 in range(a0, a0 + allowed):
                if act_n[a2] == 0:
                    best = a2
                    break
                q = act_q[a2] if bellman else act_sum[a2] / act_n[a2]
                score = q - scale * math.sqrt(log_n / act_n[a2])
                if score < best_score:
                    best_score = score
                    best = a2
            depth += 1
            path_act[depth] = best
            path_node[depth] = node
            if act_commit[best]:
                break
            act = best
        g = tail + penalty * miss if miss > 0.0 else tail
        for d in range(depth, -1, -1):
            a2 = path_act[d]
            g += act_cost[a2]
            act_n[a2] += 1
            act_sum[a2] += g
            act_sq[a2] += g * g
            act_msum[a2] += miss
            if act_commit[a2]:
                act_q[a2] = act_cost[a2]
            elif not bellman:
                act_q[a2] = act_sum[a2] / act_n[a2]
                act_qm[a2] = act_msum[a2] / act_n[a2]
            else:  # cost plus the outcome-frequency-weighted values of the children
                acc = 0.0
                accm = 0.0
                tot = 0
                c = act_head[a2]
                while c >= 0:
                    j = child_node[c]
                    acc += node_reach[j] * node_tval[j]
                    accm += node_reach[j] * node_tm[j]
                    tot += node_reach[j]
                    c = child_next[c]
                if tot > 0:
                    act_q[a2] = act_cost[a2] + acc / tot
                    act_qm[a2] = accm / tot
                else:  # (a full tree stored none of its outcomes: the mean of its returns)
                    act_q[a2] = act_sum[a2] / act_n[a2]
                    act_qm[a2] = act_msum[a2] / act_n[a2]
            if d > 0:
                node = path_node[d]
                node_visits[node] += 1
                node_sum[node] += g
                node_msum[node] += miss
                if bellman:
                    best_q = math.inf
                    best_m = 0.0
                    for a3 in range(node_act0[node], node_act0[node] + node_nact[node]):
                        if act_n[a3] > 0 and act_q[a3] < best_q:
                            best_q = act_q[a3]
                            best_m = act_qm[a3]
                    node_tval[node] = best_q
                    node_tm[node] = best_m
                else:
                    node_tval[node] = node_sum[node] / node_visits[node]
                    node_tm[node] = node_msum[node] / node_visits[node]
    return (
        node_act0[:n_nodes],
        node_nact[:n_nodes],
        node_reach[:n_nodes],
        node_term[:n_nodes],
        node_tval[:n_nodes],
        act_target[:n_acts],
        act_cost[:n_acts],
        act_n[:n_acts],
        act_q[:n_acts],
        child_node[:n_children],
        child_next[:n_children],
        act_head[0],
        act_qm[:n_acts],
        node_tm[:n_nodes],
        act_sum[:n_acts],
        act_sq[:n_acts],
        peak,
    )


def _best_action(act0: int, nact: int, act_n: I64, act_q: F64, bellman: bool) -> int:
    """The action to take: the lowest ``Q`` among tried actions (``bellman``), or the most visited
    (classic UCT); ties: more visits, lower ``Q``, lower index."""
    best = act0
    for a in range(act0 + 1, act0 + nact):
        if act_n[a] == 0:
            continue
        if act_n[best] == 0:
            best = a
            continue
        if bellman:
            better = act_q[a] < act_q[best] or (act_q[a] == act_q[best] and act_n[a] > act_n[best])
        else:
            better = act_n[a] > act_n[best] or (act_n[a] == act_n[best] and act_q[a] < act_q[best])
        if better:
            best = a
    return best


class UCTPolicy(ActionPolicy):
    name = "ucto"

    def __init__(
        self,
        arrays: KeyArrays,
        seed: int,
        rollouts: int,
        c_explore: float,
        condition: str,
        bellman: bool,
        widen: float,
        rollout_bias: float = 0.0,
        objective: str = "safe",
        guard: float = 0.0,
        max_search_bytes: int = 0,
    ) -> None:
        super().__init__(arrays, seed, condition, objective)
        self.guard = guard
        self.max_search_bytes = max_search_bytes
        self.tree_bytes = 0
        """The most bytes one search's tree arrays held at once, over this policy's searches."""
        self.penalty = failure_penalty(arrays.graph) if self.safe else 0.0
        self.rollouts = rollouts
        self.c_explore = c_explore
        self.bellman = bellman
        self.widen = widen
        self.fmul, self.rmul = arrays.bias_multipliers(rollout_bias)

    def search(
        self, rng: np.random.Generator, pos: int, status: I8, stop: CancelFlag | None = None
    ) -> tuple[tuple[Any, ...], float, Callable[[float, float], tuple[float, float]], Any]:
        """Run the tree search; returns its arrays, P(goal reachable), a function that splits a
        value and its failure part into ``(objective-A cost, P(success))``, and the sampled
        worlds (one row per iteration).  ``stop`` is polled
        before every iteration; once set, raises ``Cancelled``."""
        a = self.arrays
        rollouts = work_cap(self.rollouts, self.cap)
        worlds = a.sample_worlds(rng, status, rollouts, pos, self.condition, stop)
        self.work_done += len(worlds.rows)
        reach = np.zeros(len(worlds.rows), dtype=np.bool_)
        if self.own_p:  # failures can happen (not trap-free): count them
            K.reachable_in_worlds(a.n, a.goal, pos, a.fptr, a.fto, a.fsw, worlds.rows, reach)
        out = uct_search(
            a.n, a.goal, a.fptr, a.fto, a.fw, a.fsw, a.rptr, a.rfrom, a.rw, a.rsw, a.iptr, a.isw,
            pos, status, worlds.rows, self.c_explore, self.prune, self.bellman, self.widen,
            self.fmul, self.rmul, reach, self.penalty, self.safe, stop_array(stop),
            self.max_search_bytes,
        )  # fmt: skip
        check_stop(stop, self.name)
        self.tree_bytes = max(self.tree_bytes, int(out[16]))
        p_reach = worlds.p_reach
        in_sample = float(reach.mean()) if len(reach) else 0.0
        penalty = self.penalty
        own_p = self.own_p

        def split(value: float, miss: float) -> tuple[float, float]:
            if not own_p:
                return value, p_reach
            if in_sample <= 0.0:
                return value - penalty * miss, 0.0
            # the sample's failure rate, from P(reachable) in the sample to P(success) overall
            p = max(0.0, in_sample - miss) / in_sample * p_reach
            return value - penalty * miss, p

        return out, p_reach, split, worlds.rows

    def choose(
        self,
        rng: np.random.Generator,
        pos: int,
        status: I8,
        targets: I64,
        costs: F64,
        stop: CancelFlag | None = None,
    ) -> tuple[int, float, float]:
        if len(targets) == 1 and targets[0] == self.arrays.goal:
            return 0, float(costs[0]), 1.0
        out, _, split, rows = self.search(rng, pos, status, stop)
        node_act0, node_nact, _, _, _, act_target, _, act_n, act_q, child_node, _, head, act_m = out[:13]
        root = int(child_node[head])  # a controlled root has a single outcome
        a0 = int(node_act0[root])
        best = _best_action(a0, int(node_nact[root]), act_n, act_q, self.bellman)
        if self.guard > 0.0 and not self.safe:
            base = self.base_target(pos, status)
            tree = [int(t) for t in act_target[a0 : a0 + int(node_nact[root])]]
            if base in tree and tree.index(base) + a0 != best:
                b = tree.index(base) + a0
                if not self.beats_base(pos, status, rows, int(best), b, out, stop):
                    best = b
        index = [int(t) for t in targets].index(int(act_target[best]))  # the tree sorts actions
        cost, p = split(float(act_q[best]), float(act_m[best]))
        return index, cost, p

    def beats_base(
        self, pos: int, status: I8, rows: Any, u: int, b: int, out: tuple[Any, ...], stop: CancelFlag | None
    ) -> bool:
        """Whether the tree's action ``u`` is better than the base action ``b`` by more than
        ``guard`` standard errors, both followed by the optimistic policy, paired on the search's
        own worlds (the same world for both: the differences are far less noisy than the tree's
        returns, which come from different worlds)."""
        a = self.arrays
        act_target, act_cost = out[5], out[6]
        tu, tb = int(act_target[u]), int(act_target[b])
        walks = np.array([tu == a.goal, tb == a.goal], dtype=np.bool_)
        total, squares, m = K.base_gap(
            a.n, a.goal, a.fptr, a.fto, a.fw, a.fsw, a.rptr, a.rfrom, a.rw, a.rsw, a.iptr, a.isw,
            status, rows, tu, float(act_cost[u]), tb, float(act_cost[b]), walks, stop_array(stop),
        )  # fmt: skip
        check_stop(stop, self.name)
        return significantly_better(total, squares, m, self.guard)

    def base_target(self, pos: int, status: I8) -> int:
        """The key the rollout policy (the optimistic policy, unbiased) would walk to from ``pos``:
        the end of its optimistic walk, or the goal at a good terminal."""
        a = self.arrays
        ho = np.empty(a.n)
        K.dist_to_goal(a.n, a.goal, a.rptr, a.rfrom, a.rw, a.rsw, status, True, ho)
        arcs = np.empty(a.n + a.k + 2, dtype=np.int64)
        m = K.walk(a.n, a.goal, pos, a.fptr, a.fto, a.fw, a.fsw, a.iptr, a.isw, status, ho, True, arcs)
        return int(a.fto[arcs[m - 1]]) if m > 0 else -1


def significantly_better(total: float, squares: float, m: int, z: float) -> bool:
    """Whether paired differences (sum ``total``, sum of squares ``squares`` over ``m`` worlds)
    have a mean below zero by more than ``z`` standard errors."""
    if m < 2:
        return False
    mean = total / m
    var = max(0.0, squares / m - mean * mean) * m / (m - 1)
    return mean + z * math.sqrt(var / m) < 0.0


BACKUPS = ("mean", "bellman")
GUARD_FULL = 250  # rollouts per decision up to which the guard keeps its full margin (0: always)


class UCTPlanner:
    """UCTO with ``rollouts`` iterations per decision (``budget`` overrides it); ``backup`` is
    ``mean`` (classic UCT) or ``bellman`` (partial Bellman backups); ``objective`` is ``safe``
    (default) or ``A`` (see the module docstring); ``guard`` (default 2, ``0`` turns it off) is
    the margin in standard errors by which the tree's action must beat the base policy's, kept in
    full up to ``guard_full`` rollouts per decision and decaying beyond (:meth:`guard_at`).
    With ``rollout_bias > 0`` the guard is off unless ``guard_biased`` is true; then the biased
    tree's choice must beat the (unbiased) optimistic policy's action in the same paired test:
    the test's continuations are optimistic episodes whatever the tree rolls out.

    ``max_search_bytes`` (0: none) bounds each search's tree arrays (:func:`uct_search`): a
    full tree goes on iterating without storing new nodes.  It is the service's bound
    (``EngineConfig.max_search_bytes``), not a planner option a spec may name
    (:func:`~planner_svc.planning.registry.planner_from_spec` refuses it there)."""

    name = "ucto"

    def __init__(
        self,
        seed: int = 0,
        rollouts: int = 4000,
        c_explore: float = 1.5,
        condition: str = "none",
        backup: str = "bellman",
        widen: float = 0.5,
        rollout_bias: float = 0.0,
        objective: str = "safe",
        announce: int = 0,
        guard: float = 2.0,
        guard_full: int = GUARD_FULL,
        guard_biased: bool = False,
        max_search_bytes: int = 0,
    ) -> None:
        from planner_svc.errors import InvalidRequest

        self.seed = seed
        self.max_search_bytes = check_search_bytes(max_search_bytes)
        if not (isinstance(guard, int | float) and not isinstance(guard, bool) and 0.0 <= guard <= 10.0):
            raise InvalidRequest(f"guard must be a number in [0, 10], got {guard!r}")
        self.guard = float(guard)
        if isinstance(guard_full, bool) or not isinstance(guard_full, int) or guard_full < 0:
            raise InvalidRequest(f"guard_full must be an integer >= 0, got {guard_full!r}")
        self.guard_full = guard_full
        if not isinstance(guard_biased, bool):
            raise InvalidRequest(f"guard_biased must be true or false, got {guard_biased!r}")
        self.guard_biased = guard_biased
        if isinstance(announce, bool) or not isinstance(announce, int) or announce < 0:
            raise InvalidRequest(f"announce must be an integer >= 0, got {announce!r}")
        self.announce = announce
        self.objective = check_objective(objective)
        self.rollouts = check_positive_int("rollouts", rollouts)
        if not (isinstance(c_explore, int | float) and math.isfinite(c_explore) and c_explore >= 0):
            raise InvalidRequest(f"c_explore must be a finite number >= 0, got {c_explore!r}")
        if backup not in BACKUPS:
            raise InvalidRequest(f"backup must be one of {list(BACKUPS)}, got {backup!r}")
        self.c_explore = float(c_explore)
        self.condition = check_condition(condition)
        self.backup = backup
        if not (isinstance(widen, int | float) and 0.0 <= widen <= 1.0):
            raise InvalidRequest(f"widen must be a number in [0, 1], got {widen!r}")
        self.widen = float(widen)
        self.rollout_bias = check_bias(rollout_bias)

    def guard_at(self, rollouts: int) -> float:
        """The guard's margin (standard errors) at ``rollouts`` per decision: ``guard`` up to
        ``guard_full`` rollouts, then falling as ``sqrt(guard_full / rollouts)`` (a larger tree's
        choice is less often noise, and more of its gain comes from lookahead the one-step test
        cannot see); ``guard_full=0`` keeps the full margin at every budget."""
        if self.guard_full == 0 or rollouts <= self.guard_full:
            return self.guard
        return self.guard * math.sqrt(self.guard_full / rollouts)

    def policy(self, task: Task, rollouts: int | None = None) -> UCTPolicy:
        r = rollouts or self.rollouts
        return UCTPolicy(
            KeyArrays(task, self.max_search_bytes),
            self.seed,
            r,
            self.c_explore,
            self.condition,
            self.backup == "bellman",
            self.widen,
            self.rollout_bias,
            self.objective,
            self.guard_at(r) if self.rollout_bias == 0.0 or self.guard_biased else 0.0,
            self.max_search_bytes,
        )

    def plan(self, task: Task, budget: int | None = None, *, stop: CancelFlag | None = None) -> PlanOutcome:
        """The policy, with one search's estimate from the uncontrolled start (``announce=0``, the
        default; estimator ``ucto tree``: the tree's mean, not the policy's value), or with
        ``announce=N`` an estimate of its own value (:func:`plan_by_episodes` over ``N`` worlds;
        about 50 times the work on an AAAI-20 instance with 16 episodes).

        Work unit: one iteration (one sampled world, one rollout).  ``budget`` iterations per
        search (it overrides ``rollouts``), at most ``PLAN_DECISIONS * budget`` for ``announce``;
        ``stop`` is polled before every iteration."""
        check_stop(stop, self.name)
        m = check_positive_int("budget", budget) if budget is not None else self.rollouts
        pol = self.policy(task, m)
        pol.cap = budget
        if self.announce > 0:
            return plan_by_episodes(
                self.name, task, pol, m, self.condition, self.objective, self.announce, budget, stop
            )
        a = pol.arrays
        st = a.status(task.knowledge.known, task.knowledge.on)
        rng = rng_for("ucto-plan", self.seed, task.start, task.knowledge.known, task.knowledge.on)
        out, _, split, _ = pol.search(rng, a.start, st, stop)
        # the root's value: its outcome children's values, weighted by how often they occurred
        node_v = out[4]
        node_reach = out[2]
        child_node, child_next, head = out[9:12]
        node_m = out[13]
        total = 0
        value = 0.0
        miss = 0.0
        c = int(head)
        while c >= 0:
            j = int(child_node[c])
            value += int(node_reach[j]) * float(node_v[j])
            miss += int(node_reach[j]) * float(node_m[j])
            total += int(node_reach[j])
            c = int(child_next[c])
        cost, p = split(value / max(total, 1), miss / max(total, 1))
        objective = "B" if pol.condition == "solvable" else "safe" if self.objective == "safe" else "A"
        return Plan(task, pol, cost, p, self.name, False, m, objective, estimator="ucto tree")

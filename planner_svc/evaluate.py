"""The evaluation harness: planners on instance sets over sampled worlds, scored honestly.

The harness is an adapter around the planning core, not part of it: it reads the clock to time
planners and decisions, parses ``planner-svc evaluate``'s command line and prints its table.

Episodes and objectives
-----------------------
For each instance the harness draws its *episodes* once: worlds (a status for every switch,
drawn independently with the map's ``p_open``) from a PCG64 generator seeded by
``mix_seed("episodes", seed, instance name, distribution)``.  Every planner runs on the same
worlds (common random numbers).  Two distributions:

- ``prior``: worlds from the prior.  Reported: **A** (mean cost over all episodes, the paper's
  objective: a bad world costs the exploration until the proof), **B** (mean over the solvable
  episodes: conditioned on solvable) and **P(bad)** (fraction of unsolvable episodes).
- ``solvable``: rejection sampling until ``episodes`` solvable worlds are found (bad worlds are
  not run).  Reported: **C** (mean cost: the policy scored on solvable worlds only, as in Bonet
  & Geffner's tables); P(bad) is estimated from the rejected draws.

In an episode the agent observes at the start, asks ``policy.decide`` in each configuration,
walks the decision's path and observes at its end only (the policy contract).  The harness
checks every step against the map: each hop must be traversable with what the agent knows and
in the world, its cost is recomputed from the map, ``goal`` must end at the goal, and
``unreachable`` must be proven (the optimistic graph misses the goal).  Decisions are cached by
configuration (every registered planner is a deterministic function of the configuration), so a
configuration met in many episodes is decided once; *decision times* are those of the uncached
calls, measured by the harness (decisions never read the clock).

Standard errors are sample standard deviations over ``sqrt(episodes)``; sums over instances add
variances.  For small instances (``exact_budget``) the exact optimum (objective A) is computed,
its policy run on the same episodes, and each planner's A is reported as a ratio to the optimum
and, paired on the same worlds, to the exact policy's mean.
"""

from __future__ import annotations

import math
import platform
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner_svc.model.knowledge import Config, Knowledge
from planner_svc.model.mapfile import load_map
from planner_svc.model.ugraph import UGraph
from planner_svc.planning.base import BudgetExceeded, Decision, Plan, Policy, Task
from planner_svc.planning.exact import ExactPlanner
from planner_svc.planning.registry import planner_from_spec
from planner_svc.planning.rollout import mix_seed

DISTRIBUTIONS = ("prior", "solvable")


class EpisodeError(AssertionError):
    """A policy broke the semantics in an episode (a bug in the planner)."""


@dataclass(frozen=True, slots=True)
class Instance:
    name: str
    graph: UGraph
    start: int
    goal: int

    @property
    def task(self) -> Task:
        return Task(self.graph, self.start, self.goal)


def load_instance(path: str | Path, start: str | None = None, goal: str | None = None) -> Instance:
    """A map file as an instance; CTP files default to start ``1`` and goal ``N``."""
    g = load_map(path)
    s = g.vertex(start, "start") if start is not None else 0
    t = g.vertex(goal, "goal") if goal is not None else g.n_vertices - 1
    return Instance(Path(path).name, g, s, t)


# ---- the map, independently of the planners ----------------------------------------------------


def _reaches(graph: UGraph, src: int, goal: int, usable: int) -> bool:
    """The goal is reachable from ``src`` using certain edges and the switches in ``usable``."""
    seen = [False] * graph.n_vertices
    seen[src] = True
    stack = [src]
    while stack:
        v = stack.pop()
        if v == goal:
            return True
        for w, _ in graph.certain_out[v]:
            if not seen[w]:
                seen[w] = True
                stack.append(w)
        for w, _, s in graph.switch_out[v]:
            if usable >> s & 1 and not seen[w]:
                seen[w] = True
                stack.append(w)
    return False


def _hop_cost(graph: UGraph, a: int, b: int, usable: int) -> float | None:
    """The cheapest connection ``a -> b`` usable with the switches in ``usable``."""
    best: float | None = None
    for w, c in graph.certain_out[a]:
        if w == b and (best is None or c < best):
            best = c
    for w, c, s in graph.switch_out[a]:
        if w == b and usable >> s & 1 and (best is None or c < best):
            best = c
    return best


# ---- episodes ------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Episodes:
    """The worlds of one instance (open-switch masks), shared by every planner."""

    worlds: tuple[int, ...]
    solvable: tuple[bool, ...]
    distribution: str
    seed: int
    drawn: int  # worlds drawn (more than len(worlds) when rejecting unsolvable ones)

    @property
    def p_bad_estimate(self) -> float:
        if self.distribution == "prior":
            return 1.0 - sum(self.solvable) / len(self.solvable)
        return 1.0 - len(self.worlds) / self.drawn


def sample_episodes(instance: Instance, n: int, seed: int, distribution: str = "prior") -> Episodes:
    """``n`` worlds for ``instance`` (see the module docstring); at most ``1000 n`` draws."""
    if distribution not in DISTRIBUTIONS:
        raise ValueError(f"distribution must be one of {DISTRIBUTIONS}")
    g = instance.graph
    s = mix_seed("episodes", seed, instance.name, distribution)
    rng = np.random.Generator(np.random.PCG64(s))
    p = np.array([sw.p_open for sw in g.switches], dtype=np.float64)
    weights = [1 << i for i in range(g.n_switches)]
    worlds: list[int] = []
    solvable: list[bool] = []
    drawn = 0
    while len(worlds) < n and drawn < 1000 * n:
        row = rng.random(g.n_switches) < p
        drawn += 1
        w = sum(b for b, on in zip(weights, row, strict=True) if on)
        ok = _reaches(g, instance.start, instance.goal, w)
        if distribution == "solvable" and not ok:
            continue
        worlds.append(w)
        solvable.append(ok)
    return Episodes(tuple(worlds), tuple(solvable), distribution, s, drawn)


@dataclass(slots=True)
class DecisionCache:
    """Decisions by configuration for one policy, plus the harness's timing of fresh ones.

    A policy with a true ``history_dependent`` attribute (the ``within`` objective) is asked
    ``decide(config, spent)`` and cached by ``(config, spent)``."""

    policy: Policy
    decisions: dict[Config | tuple[Config, float], Decision] = field(default_factory=dict)
    seconds: list[float] = field(default_factory=list)

    def decide(self, config: Config, spent: float = 0.0) -> Decision:
        history = bool(getattr(self.policy, "history_dependent", False))
        key: Config | tuple[Config, float] = (config, spent) if history else config
        hit = self.decisions.get(key)
        if hit is None:
            t0 = time.perf_counter()
            hit = self.policy.decide(config, spent) if history else self.policy.decide(config)  # type: ignore[call-arg]
            self.seconds.append(time.perf_counter() - t0)
            self.decisions[key] = hit
        return hit


@dataclass(frozen=True, slots=True)
class EpisodeResult:
    cost: float
    solvable: bool
    reached: bool
    decisions: int


def run_episode(instance: Instance, world: int, cache: DecisionCache) -> EpisodeResult:
    """Simulate the cached policy in ``world``; raises :class:`EpisodeError` on a violation."""
    g = instance.graph
    goal = instance.goal
    all_mask = (1 << g.n_switches) - 1
    kn = Knowledge().observe(g, instance.start, world)
    pos = instance.start
    cost = 0.0
    steps = 0
    while True:
        steps += 1
        if steps > g.n_switches + 2:
            raise EpisodeError(f"world {world:#x}: more decisions than switches: the policy loops")
        cfg = Config(pos, kn.known, kn.on)
        d = cache.decide(cfg, cost)
        if not d.path or d.path[0] != pos:
            raise EpisodeError(f"world {world:#x}: path {d.path} does not start at {pos}")
        walked = 0.0
        for a, b in zip(d.path, d.path[1:], strict=False):
            c = _hop_cost(g, a, b, kn.on)
            if c is None:
                raise EpisodeError(f"world {world:#x}: hop {a}->{b} at {cfg} is not known traversable")
            walked += c
        if abs(walked - d.cost) > 1e-9 * max(1.0, walked):
            raise EpisodeError(f"world {world:#x}: decision at {cfg} claims cost {d.cost}, walks {walked}")
        cost += walked
        pos = d.path[-1]
        if d.kind == "explore":
            kn = kn.observe(g, pos, world)
            continue
        if d.kind in ("goal", "arrived"):
            if pos != goal:
                raise EpisodeError(f"world {world:#x}: {d.kind} at {cfg} ends at {pos}, not the goal")
            return EpisodeResult(cost, True, True, steps)
        if d.kind == "unreachable":
            if len(d.path) != 1 or _reaches(g, pos, goal, all_mask & ~(kn.known & ~kn.on)):
                raise EpisodeError(f"world {world:#x}: unreachable claimed at {cfg} without proof")
            return EpisodeResult(cost, False, False, steps)
        raise EpisodeError(f"unknown decision kind {d.kind!r}")


# ---- statistics ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Stat:
    """A sample mean, its standard error and the sample size."""

    mean: float
    se: float
    n: int

    @staticmethod
    def of(xs: Sequence[float]) -> Stat:
        n = len(xs)
        if n == 0:
            return Stat(math.nan, math.nan, 0)
        m = math.fsum(xs) / n
        var = math.fsum((x - m) ** 2 for x in xs) / (n - 1) if n > 1 else 0.0
        return Stat(m, math.sqrt(var / n), n)


@dataclass(slots=True)
class RunResult:
    """One planner on one instance."""

    planner: str
    instance: str
    planner_seed: int
    plan_seconds: float
    plan_estimate: float
    plan_objective: str
    plan_planner: str  # the planner that produced the plan (auto: exact or its fallback)
    plan_optimal: bool
    objectives: dict[str, Stat]  # "A", "B" (prior) or "C" (solvable)
    p_bad: float
    decisions: int  # fresh (uncached) decisions
    decision_seconds_mean: float
    decision_seconds_p99: float
    decision_seconds_max: float
    costs: list[float]
    paired_ratio: Stat | None = None  # per-episode planner cost / exact-policy mean (objective A)


def evaluate_policy_on(
    instance: Instance, plan: Plan, episodes: Episodes
) -> tuple[list[EpisodeResult], DecisionCache]:
    cache = DecisionCache(plan.policy)
    return [run_episode(instance, w, cache) for w in episodes.worlds], cache


def run_planner(spec: str, instance: Instance, episodes: Episodes, seed: int) -> RunResult:
    """Plan ``instance`` with the planner ``spec`` and run it on ``episodes``."""
    planner_seed = mix_seed("planner", seed, spec, instance.name)
    planner = planner_from_spec(spec, seed=planner_seed)
    t0 = time.perf_counter()
    plan = planner.plan(instance.task)
    plan_seconds = time.perf_counter() - t0
    if isinstance(plan, BudgetExceeded):
        raise EpisodeError(f"{spec} exceeded its budget on {instance.name}")
    results, cache = evaluate_policy_on(instance, plan, episodes)
    costs = [r.cost for r in results]
    objectives: dict[str, Stat] = {}
    if episodes.distribution == "prior":
        objectives["A"] = Stat.of(costs)
        objectives["B"] = Stat.of([r.cost for r in results if r.solvable])
    else:
        objectives["C"] = Stat.of(costs)
    secs = cache.seconds
    return RunResult(
        planner=spec,
        instance=instance.name,
        planner_seed=planner_seed,
        plan_seconds=plan_seconds,
        plan_estimate=plan.expected_cost,
        plan_objective=plan.objective,
        plan_planner=plan.planner,
        plan_optimal=plan.optimal,
        objectives=objectives,
        p_bad=episodes.p_bad_estimate,
        decisions=len(secs),
        decision_seconds_mean=(math.fsum(secs) / len(secs)) if secs else 0.0,
        decision_seconds_p99=float(np.percentile(secs, 99)) if secs else 0.0,
        decision_seconds_max=max(secs, default=0.0),
        costs=costs,
    )


@dataclass(slots=True)
class ExactReference:
    instance: str
    optimum: float  # objective A, exact
    p_success: float
    states: int
    seconds: float
    costs: list[float]  # the exact policy's cost in each episode


def exact_reference(instance: Instance, episodes: Episodes, budget: int) -> ExactReference | None:
    """The exact optimum and its policy's episode costs, or None beyond ``budget`` states."""
    t0 = time.perf_counter()
    out = ExactPlanner().plan(instance.task, budget)
    seconds = time.perf_counter() - t0
    if not isinstance(out, Plan):
        return None
    results, _ = evaluate_policy_on(instance, out, episodes)
    return ExactReference(
        instance.name,
        out.expected_cost,
        out.p_success,
        out.states_expanded,
        seconds,
        [r.cost for r in results],
    )


def paired_ratio(costs: Sequence[float], exact_costs: Sequence[float]) -> Stat:
    """The ratio of means on the same worlds, with a delta-method standard error."""
    n = len(costs)
    mx = math.fsum(costs) / n
    my = math.fsum(exact_costs) / n
    if my == 0:
        return Stat(math.nan, math.nan, n)
    r = mx / my
    resid = [x - r * y for x, y in zip(costs, exact_costs, strict=True)]
    se = Stat.of(resid).se / my
    return Stat(r, se, n)


# ---- the command ---------------------------------------------------------------------------------


def _objective_names(distribution: str) -> list[str]:
    return ["A", "B"] if distribution == "prior" else ["C"]


def format_table(report: dict[str, Any]) -> str:
    """The per-instance and summary tables of a report (plain text)."""
    dist = report["distribution"]
    objs = _objective_names(dist)
    specs: list[str] = report["planners"]
    lines: list[str] = []
    lines.append(
        f"episodes: {report['episodes']} per instance, distribution {dist!r}, seed {report['seed']}"
        " (same worlds for every planner)"
    )
    exact = report.get("exact", {})
    for obj in objs:
        lines.append("")
        lines.append(f"objective {obj}: mean cost +- standard error")
        head = f"{'instance':<20}" + "".join(f"{s[:24]:>26}" for s in specs)
        if obj == "A" and exact:
            head += f"{'exact optimum A':>18}"
        lines.append(head)
        for inst in report["instances"]:
            row = f"{inst:<20}"
            for s in specs:
                st = report["results"][s][inst]["objectives"][obj]
                row += f"{st['mean']:>17.2f} +- {st['se']:<5.2f}"
            if obj == "A" and exact:
                e = exact.get(inst)
                row += f"{e['optimum']:>18.2f}" if e else f"{'-':>18}"
            lines.append(row)
        row = f"{'sum':<20}"
        for s in specs:
            st = report["sums"][s][obj]
            row += f"{st['mean']:>17.2f} +- {st['se']:<5.2f}"
        if obj == "A" and exact and report.get("exact_sum") is not None:
            row += f"{report['exact_sum']:>18.2f}"
        lines.append(row)
    if exact:
        lines.append("")
        lines.append("objective A ratio to the exact optimum (sum over instances with an exact value):")
        for s in specs:
            r = report["ratios"][s]
            lines.append(
                f"  {s:<40} sum ratio {r['sum_ratio']:.4f}   paired (same worlds) {r['paired_sum_ratio']:.4f}"
                f" +- {r['paired_sum_se']:.4f}"
            )
    lines.append("")
    lines.append("decisions (uncached) per planner: count; seconds per decision: mean, worst instance's 99th")
    lines.append("percentile, max; P(bad)")
    for s in specs:
        rs = report["results"][s]
        n = sum(rs[i]["decisions"] for i in report["instances"])
        tot = sum(rs[i]["decisions"] * rs[i]["decision_seconds_mean"] for i in report["instances"])
        p99 = max(rs[i]["decision_seconds_p99"] for i in report["instances"])
        mx = max(rs[i]["decision_seconds_max"] for i in report["instances"])
        lines.append(
            f"  {s:<40} {n:>7} decisions  mean {tot / max(n, 1):.4f} s  p99 {p99:.4f} s  max {mx:.4f} s"
        )
    pb = ", ".join(f"{i}: {report['p_bad'][i]:.3f}" for i in report["instances"])
    lines.append(f"  P(bad) estimate: {pb}")
    return "\n".join(lines)


def build_report(
    instances: Sequence[Instance],
    specs: Sequence[str],
    episodes: int,
    seed: int,
    distribution: str,
    exact_budget: int | None,
    progress: Any = None,
) -> dict[str, Any]:
    """Run every planner on every instance; the report as a JSON-ready dict."""
    results: dict[str, dict[str, Any]] = {s: {} for s in specs}
    raw: dict[str, dict[str, RunResult]] = {s: {} for s in specs}
    exact: dict[str, Any] = {}
    p_bad: dict[str, float] = {}
    sampling: dict[str, Any] = {}
    for inst in instances:
        eps = sample_episodes(inst, episodes, seed, distribution)
        p_bad[inst.name] = eps.p_bad_estimate
        sampling[inst.name] = {
            "episode_seed": eps.seed,
            "worlds_drawn": eps.drawn,
            "episodes": len(eps.worlds),
        }
        ref = None
        if exact_budget is not None and distribution == "prior":
            ref = exact_reference(inst, eps, exact_budget)
            if ref is not None:
                exact[inst.name] = {k: v for k, v in asdict(ref).items() if k != "costs"}
                exact[inst.name]["policy_mean"] = math.fsum(ref.costs) / len(ref.costs)
        for s in specs:
            rr = run_planner(s, inst, eps, seed)
            if ref is not None:
                rr.paired_ratio = paired_ratio(rr.costs, ref.costs)
            raw[s][inst.name] = rr
            d = asdict(rr)
            d.pop("costs")
            results[s][inst.name] = d
            if progress is not None:
                objs = ", ".join(f"{k} {v.mean:.2f}+-{v.se:.2f}" for k, v in rr.objectives.items())
                progress(
                    f"{inst.name} {s}: {objs}; {rr.decisions} decisions,"
                    f" mean {rr.decision_seconds_mean:.4f} s"
                )
    names = [i.name for i in instances]
    sums: dict[str, Any] = {}
    ratios: dict[str, Any] = {}
    for s in specs:
        sums[s] = {}
        for obj in _objective_names(distribution):
            stats = [raw[s][i].objectives[obj] for i in names]
            sums[s][obj] = {
                "mean": math.fsum(st.mean for st in stats),
                "se": math.sqrt(math.fsum(st.se**2 for st in stats)),
            }
        if exact:
            with_exact = [i for i in names if i in exact]
            num = math.fsum(raw[s][i].objectives["A"].mean for i in with_exact)
            den = math.fsum(exact[i]["optimum"] for i in with_exact)
            pm = math.fsum(exact[i]["policy_mean"] for i in with_exact)
            # paired: per-world sums over instances, ratio of means on the same worlds
            diff_var = 0.0
            for i in with_exact:
                rp = raw[s][i].paired_ratio
                assert rp is not None
                diff_var += (rp.se * exact[i]["policy_mean"]) ** 2
            ratios[s] = {
                "instances": with_exact,
                "sum_ratio": num / den if den else math.nan,
                "paired_sum_ratio": num / pm if pm else math.nan,
                "paired_sum_se": math.sqrt(diff_var) / pm if pm else math.nan,
                "per_instance": {
                    i: {
                        "ratio": raw[s][i].objectives["A"].mean / exact[i]["optimum"],
                        "paired": asdict(raw[s][i].paired_ratio),  # type: ignore[arg-type]
                    }
                    for i in with_exact
                },
            }
    report: dict[str, Any] = {
        "distribution": distribution,
        "episodes": episodes,
        "seed": seed,
        "sampling": (
            "worlds drawn independently per switch with p_open from"
            " PCG64(mix_seed('episodes', seed, instance,"
            " distribution)); 'solvable' rejects worlds where the goal is unreachable; the same worlds for"
            " every planner"
        ),
        "instances": names,
        "planners": list(specs),
        "results": results,
        "sums": sums,
        "p_bad": p_bad,
        "per_instance_sampling": sampling,
        "exact": exact,
        "exact_sum": math.fsum(e["optimum"] for e in exact.values()) if exact else None,
        "ratios": ratios,
        "environment": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "machine": platform.machine(),
            "processor": platform.processor(),
        },
    }
    return report


def _json_default(o: object) -> Any:
    if isinstance(o, Stat):
        return asdict(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")

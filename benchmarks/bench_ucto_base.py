"""UCTO against the optimistic policy it rolls out, paired on the same worlds (issue 19 item 3).

For every instance of a set, ``--episodes`` worlds are drawn once (``planner_svc.evaluate``:
solvable worlds, objective C, the CTP literature's scoring; or ``--worlds prior``, objective A),
and every planner is run on exactly those worlds.  Per set and planner the table prints the sum
over the instances of the mean episode cost, and beside it the paired difference to the
optimistic policy (the sum over instances of the mean per-world difference) with its standard
error (instances are independent: variances add), the difference in standard errors, how many
instances are worse by more than 2 s.e., and the median and slowest seconds per fresh decision
(measured in this run, so the planners' times are side by side under the same load).  The
``hindsight`` row is the clairvoyant lower bound on the same worlds (the mean shortest
start-goal distance with every switch known: no policy can do better in any world), and
``closed`` is the share of the optimistic policy's gap to that bound a planner closes.
``+-`` after ``sum`` is the sum's own standard error (over the sampled worlds; with a target
such as 1500 it says how far off a row is), ``diff`` the paired difference to the optimistic
policy with its standard error.
``configs`` counts the distinct configurations a planner decided over all episodes of the set
(the evaluation decides each once: every planner here is a deterministic function of the
configuration and its seed) and ``dec s`` their total (wall) seconds: the cost of the
measurement; ``cpu s`` is the row's process CPU time (plans and evaluation), which a loaded
machine does not inflate.
``vs 1st`` is a row's paired difference to the set's first UCTO row (same worlds), with its
standard error: how two variants compare, without the optimistic policy's noise in between.

Sets: ``20`` and ``50`` are the public AAAI-10 sets (``testKK_20_T`` / ``testKK_50_T``);
``sN`` the public small-graphs set of ``N`` vertices (``testKK_N``); ``dN`` is ten generated
Delaunay CTPs with ``N`` vertices, every edge a switch (seeds 0..9, start and goal the
farthest pair, ``planner_svc.model.generate.delaunay_map``).

Run from the repository root::

    python benchmarks/bench_ucto_base.py --sets 20 50 --rollouts 250 1000 4000 --episodes 100
    python benchmarks/bench_ucto_base.py --sets d100 --rollouts 250 --planner ucto:guard=0

``--planner`` (repeatable) replaces the UCTO variants: each spec gets ``rollouts=R`` (and
``condition=solvable`` for solvable worlds) appended for every ``--rollouts`` value.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import os
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from planner_svc.evaluate import Instance, evaluate_policy_on, load_instance, sample_episodes
from planner_svc.model.generate import delaunay_map
from planner_svc.model.ugraph import UGraph
from planner_svc.planning.base import BudgetExceeded
from planner_svc.planning.registry import planner_from_spec
from planner_svc.planning.rollout import mix_seed

ROOT = Path(__file__).resolve().parents[1]
CTP = Path(os.environ.get("PLANNER_SVC_CTP_DIR", ROOT.parent / "shared" / "benchmarks" / "ctp"))


def instances(name: str) -> list[Instance]:
    if name.startswith("d"):
        n = int(name[1:])
        out = []
        for seed in range(10):
            spec, s, g = delaunay_map(n, switch_fraction=1.0, seed=seed)
            graph = UGraph(spec)
            out.append(Instance(spec.name or f"delaunay{n}-{seed}", graph, graph.index[s], graph.index[g]))
        return out
    if name.startswith("s"):  # the small-graphs sets: testKK_N.graph
        return [load_instance(CTP / f"test0{i}_{name[1:]}.graph") for i in range(10)]
    return [load_instance(CTP / f"test0{i}_{name}_T.graph") for i in range(10)]


@dataclass
class Run:
    costs: list[float]
    seconds: list[float]
    answered_by: str
    cpu: float  # process CPU seconds of the plan and the evaluation (wall time inflates under load)


def clairvoyant(inst: Instance, world: int) -> float:
    """The shortest start-goal distance in ``world`` (the switches on in the mask are usable)."""
    g = inst.graph
    dist = {inst.start: 0.0}
    heap = [(0.0, inst.start)]
    while heap:
        d, v = heapq.heappop(heap)
        if v == inst.goal:
            return d
        if d > dist[v]:
            continue
        arcs = list(g.certain_out[v]) + [(w, c) for w, c, s in g.switch_out[v] if world >> s & 1]
        for w, c in arcs:
            nd = d + c
            if nd < dist.get(w, math.inf):
                dist[w] = nd
                heapq.heappush(heap, (nd, w))
    return 0.0  # an unsolvable world: objective A charges nothing once it is known


def run(spec: str, inst: Instance, worlds: object, seed: int) -> Run:
    t0 = time.process_time()
    planner = planner_from_spec(spec, seed=mix_seed("planner", seed, spec, inst.name))
    plan = planner.plan(inst.task)
    if isinstance(plan, BudgetExceeded):
        raise SystemExit(f"error [budget]: {spec} exceeded its budget on {inst.name}")
    results, cache = evaluate_policy_on(inst, plan, worlds)  # type: ignore[arg-type]
    return Run([r.cost for r in results], cache.seconds, plan.planner, time.process_time() - t0)


def paired(runs: list[Run], ref: list[Run]) -> tuple[float, float, int]:
    """The paired difference ``runs - ref`` summed over the instances (the same worlds, in the
    same order), its standard error (instances are independent: variances add) and how many
    instances are worse than ``ref`` by more than 2 s.e."""
    diff = 0.0
    var = 0.0
    worse = 0
    for x, b in zip(runs, ref, strict=True):
        d = [p - q for p, q in zip(x.costs, b.costs, strict=True)]
        m = statistics.fmean(d)
        v_i = statistics.variance(d) / len(d) if len(d) > 1 else 0.0
        diff += m
        var += v_i
        worse += m > 2 * math.sqrt(v_i) and m > 0
    return diff, math.sqrt(var), worse


def sum_se(costs: list[list[float]]) -> float:
    """The standard error of a row's sum over the instances (the sum of independent means)."""
    return math.sqrt(math.fsum(statistics.variance(c) / len(c) for c in costs if len(c) > 1))


def pair_files(a: Path, b: Path) -> int:
    """Print every row of ``a`` against every row of ``b`` with the same set, paired world by world
    (the two runs must have drawn the same worlds: same ``--seed``, ``--episodes``, ``--worlds``)."""
    ra, rb = json.loads(a.read_text()), json.loads(b.read_text())
    for ka, ca in ra.items():
        for kb, cb in rb.items():
            if ka == kb or ka.split()[0] != kb.split()[0]:
                continue
            if [len(x) for x in ca] != [len(x) for x in cb]:
                raise SystemExit("error [invalid_request]: the two runs did not sample the same episodes")
            d, se, worse = paired([Run(x, [], "", 0.0) for x in ca], [Run(x, [], "", 0.0) for x in cb])
            print(f"{ka}  -  {kb}: {d:+.1f} +- {se:.1f} (instances worse by 2 s.e.: {worse})")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sets", nargs="+", default=["20", "50"])
    ap.add_argument("--rollouts", nargs="+", type=int, default=[250, 1000, 4000])
    ap.add_argument("--planner", action="append", help="UCTO variants (default: ucto and ucto:guard=0)")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--worlds", choices=["solvable", "prior"], default="solvable")
    ap.add_argument("--instances", type=int, default=10, help="the first N instances of each set")
    ap.add_argument("--base-only", action="store_true", help="only the optimistic and hindsight rows")
    ap.add_argument("--costs", type=Path, help="write every row's per-world costs here (JSON), to pair runs")
    ap.add_argument("--pair", nargs=2, type=Path, metavar="JSON", help="pair the rows of two --costs files")
    args = ap.parse_args(argv)
    if args.pair:
        return pair_files(*args.pair)
    variants = args.planner or ["ucto", "ucto:guard=0"]
    cond = ",condition=solvable" if args.worlds == "solvable" else ""
    print(
        f"episodes {args.episodes} per instance, worlds {args.worlds} (objective "
        f"{'C' if args.worlds == 'solvable' else 'A'}), seed {args.seed}; diff = planner - optimistic, "
        "paired on the same worlds, summed over the instances",
        flush=True,
    )
    header = f"{'set':<5} {'planner':<44} {'sum':>9} {'+-':>5}"
    header += f" {'diff':>9} {'+- se':>7} {'z':>6} {'worse':>5}"
    header += f" {'med s/dec':>9} {'max s/dec':>9} {'closed':>6} {'configs':>7} {'dec s':>7}"
    header += f" {'cpu s':>7} {'vs 1st':>8} {'+- se':>7}"
    saved: dict[str, list[list[float]]] = {}
    for name in args.sets:
        insts = instances(name)[: args.instances]
        eps = [sample_episodes(i, args.episodes, args.seed, args.worlds) for i in insts]
        base = [run("optimistic", i, e, args.seed) for i, e in zip(insts, eps, strict=True)]
        saved[f"{name} optimistic"] = [b.costs for b in base]
        base_sum = math.fsum(statistics.fmean(b.costs) for b in base)
        print(header)
        secs = [s for b in base for s in b.seconds]
        med = statistics.median(secs)
        top = max(secs)
        blank = f"{'':>9} {'':>7} {'':>6} {'':>5}"
        cost = f"{'':>6} {len(secs):7d} {math.fsum(secs):7.0f} {math.fsum(b.cpu for b in base):7.0f}"
        lead = f"{name:<5} {'optimistic':<44} {base_sum:9.1f} {sum_se([b.costs for b in base]):5.1f}"
        print(f"{lead} {blank} {med:9.4f} {top:9.4f} {cost}")
        hind = [[clairvoyant(i, w) for w in e.worlds] for i, e in zip(insts, eps, strict=True)]
        hind_sum = math.fsum(statistics.fmean(h) for h in hind)
        gap = base_sum - hind_sum
        label = "hindsight (clairvoyant lower bound)"
        lead = f"{name:<5} {label:<44} {hind_sum:9.1f} {sum_se(hind):5.1f}"
        print(f"{lead} {hind_sum - base_sum:+9.1f}", flush=True)
        first: list[Run] | None = None
        for r in [] if args.base_only else args.rollouts:
            for v in variants:
                spec = f"{v}{':' if ':' not in v else ','}rollouts={r}{cond}"
                runs = [run(spec, i, e, args.seed) for i, e in zip(insts, eps, strict=True)]
                saved[f"{name} {spec}"] = [x.costs for x in runs]
                if args.costs:
                    args.costs.write_text(json.dumps(saved))
                total = math.fsum(statistics.fmean(x.costs) for x in runs)
                diff, se, worse = paired(runs, base)
                z = diff / se if se > 0 else 0.0
                secs = [s for x in runs for s in x.seconds]
                med = statistics.median(secs) if secs else 0.0
                top = max(secs) if secs else 0.0
                row = f"{name:<5} {spec:<44} {total:9.1f} {sum_se([x.costs for x in runs]):5.1f}"
                row += f" {diff:+9.1f} {se:7.1f} {z:+6.1f} {worse:5d}"
                closed = f"{-diff / gap:6.1%}" if gap > 0 else ""
                cost = f"{len(secs):7d} {math.fsum(secs):7.0f} {math.fsum(x.cpu for x in runs):7.0f}"
                if first is None:
                    first = runs
                    vs = ""
                else:  # paired on the same worlds against the first variant's row
                    d1, s1, _ = paired(runs, first)
                    vs = f" {d1:+8.1f} {s1:7.1f}"
                print(f"{row} {med:9.4f} {top:9.4f} {closed:>6} {cost}{vs}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The evaluation plot: cost against time for each planner, with standard errors.

Two panels share the cost axis (the report's first objective, summed over its instances; the
bars are +-1 standard error of that sum, so two planners whose bars overlap are not shown
apart by this run):

- left: mean seconds per fresh (uncached) decision, the response time of an online planner;
- right: seconds per instance in all, the up-front plan (:attr:`RunResult.plan_seconds`) plus
  every fresh decision: where the exact planner's up-front search shows, which the left panel
  hides (its decisions are look-ups).

A dashed line marks the exact optimum (objective A, an expected value: no error bar) when the
report has it.  Points of one planner name share a colour and are labelled with their options.
``planner-svc evaluate --plot FILE`` (:mod:`planner_svc.cli.evaluate`) checks matplotlib and the
output path before any episode runs, then calls :func:`plot_evaluation`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def _points(report: dict[str, Any], obj: str) -> list[tuple[str, float, float, float, float]]:
    """(spec, seconds per decision, seconds per instance, sum, its standard error) per planner."""
    out = []
    names = report["instances"]
    for s in report["planners"]:
        rs = report["results"][s]
        n = sum(rs[i]["decisions"] for i in names)
        dec = sum(rs[i]["decisions"] * rs[i]["decision_seconds_mean"] for i in names)
        total = (sum(rs[i]["plan_seconds"] for i in names) + dec) / max(len(names), 1)
        st = report["sums"][s][obj]
        out.append((s, max(dec / max(n, 1), 1e-7), max(total, 1e-7), st["mean"], st["se"]))
    return out


def plot_evaluation(report: dict[str, Any], path: str | Path) -> Path:
    """Write the plot of the module doc for an ``evaluate`` report (PNG or SVG by suffix)."""
    from planner_svc.viz import check_output, require_matplotlib, save

    require_matplotlib("the evaluate plot")
    out = check_output(path, option="--plot")
    import matplotlib.pyplot as plt

    obj = "A" if report["distribution"] == "prior" else "C"
    pts = _points(report, obj)
    families = sorted({s.split(":")[0] for s, *_ in pts})
    cmap = plt.get_cmap("tab10")
    color = {f: cmap(k % 10) for k, f in enumerate(families)}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8), sharey=True)
    try:
        for ax, col, xlabel in (
            (axes[0], 1, "mean seconds per fresh (uncached) decision"),
            (axes[1], 2, "seconds per instance: up-front plan + fresh decisions"),
        ):
            for fam in families:
                mine = sorted((p for p in pts if p[0].split(":")[0] == fam), key=lambda p: p[col])
                xs = [p[col] for p in mine]
                ax.errorbar(
                    xs, [p[3] for p in mine], yerr=[p[4] for p in mine], color=color[fam], marker="o",
                    ms=5, capsize=4, lw=1.2, label=fam,
                )  # fmt: skip
                for k, p in enumerate(mine):
                    opts = [
                        o for o in p[0].partition(":")[2].split(",") if o and not o.startswith("condition=")
                    ]
                    if opts:
                        ax.annotate(
                            ",".join(opts), (p[col], p[3]), fontsize=6.5, xytext=(5, 5 - 11 * (k % 2)),
                            textcoords="offset points", color=color[fam],
                        )  # fmt: skip
            if report.get("exact_sum") is not None and obj == "A":
                ax.axhline(report["exact_sum"], color="k", ls="--", lw=0.8, label="exact optimum (expected)")
            ax.set_xscale("log")
            ax.set_xlabel(xlabel, fontsize=9)
            ax.grid(True, which="major", color="0.9", lw=0.6)
        axes[0].set_ylabel(
            f"objective {obj}, sum over {len(report['instances'])} instances (+-1 SE)", fontsize=9
        )
        axes[1].legend(fontsize=8, loc="best")
        fig.suptitle(
            f"{report['episodes']} episodes per instance ({report['distribution']} worlds, the same for every"
            f" planner), seed {report['seed']}",
            fontsize=10,
        )
        fig.tight_layout()
        save(fig, out, dpi=120)
    finally:
        plt.close(fig)
    return out

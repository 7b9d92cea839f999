"""The soak and flood benchmark, short (issue 15, item 7): 20 good agents and a flooder (hard
plans re-assigned, floods of reports, oversized and malformed payloads, status floods) for
20 s against a ``planner-svc serve`` process; the bounds below are generous on purpose (a
shared 2-core machine), the benchmark prints the real figures."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

from planner_svc.bus.workers import default_workers

ROOT = Path(__file__).resolve().parents[2]
RSS_BOUND_MIB = 1500
"""Two workers holding 100,000-expansion exact plans of the hard map (about 150 MiB each),
the plan cache and the interpreter: far below this if nothing grows without bound."""
P50_FACTOR = 4.0
P99_FACTOR = 15.0
"""Generous: on the shared 2-core machine the measured ratios were 1.4-3.5 (p50) and 4.6-10
(p99) with the flooder in its own process; the issue's target (2x) is reported by the
benchmark, not asserted here."""


def _bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_soak", ROOT / "benchmarks" / "bench_soak.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_soak"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_a_short_soak_with_a_flooder_stays_bounded(tmp_path: Path) -> None:
    bench = _bench()
    args = bench.parser().parse_args(
        [
            *("--agents", "20", "--seconds", "20", "--unloaded", "8", "--flood-agents", "8"),
            *("--asks", "5", "--pace", "0.2", "--workdir", str(tmp_path)),
        ]
    )
    r = bench.soak(args)
    bench.print_tables(r, args)
    u, ld = r.unloaded, r.loaded
    assert ld.rss and max(ld.rss) < RSS_BOUND_MIB, ld.rss
    assert max(ld.queued, default=0) <= 256 and max(ld.running, default=0) <= default_workers()
    assert len(u.nxt) >= 100 and len(ld.nxt) >= 100 and len(ld.assign) >= 20
    assert bench.pct(ld.nxt, 0.5) <= P50_FACTOR * max(bench.pct(u.nxt, 0.5), 0.002)
    assert bench.pct(ld.nxt, 0.99) <= P99_FACTOR * max(bench.pct(u.nxt, 0.99), 0.005)
    assert r.bad_codes == {}, r.bad_codes
    assert not ld.good_errors, ld.good_errors  # the good agents see no error at all
    assert ld.flood_errors["limit_exceeded"] > 0 and ld.flood_errors["malformed"] > 0
    assert r.answered_after

"""The service's bounds: one name each, the same in ServiceLimits, the serve flags and the
README's table of limits; bad values are typed errors (exit 2)."""

from __future__ import annotations

import dataclasses
import re

import pytest

from planner_svc.bus.service import ServiceLimits
from planner_svc.cli.serve import serve_main, serve_parser
from planner_svc.errors import InvalidRequest
from tests.paths import ROOT


def _limits_table() -> dict[str, str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Limits\n", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        m = re.match(r"\| `([a-z_]+)` \| ([^|]+) \|", line)
        if m:
            rows[m.group(1)] = m.group(2)
    return rows


def test_every_service_bound_is_a_serve_flag_and_a_readme_row() -> None:
    table = _limits_table()
    defaults = serve_parser().parse_args([])
    for f in dataclasses.fields(ServiceLimits):
        flag = "--" + f.name.replace("_", "-")
        assert f.name in table, f"{f.name} has no row in the README's Limits table"
        assert flag in table[f.name], (f.name, table[f.name])
        assert getattr(defaults, f.name) == f.default, f.name


@pytest.mark.parametrize(
    "flag,value",
    [
        ("--max-queued-jobs", "0"),
        ("--max-jobs-per-agent", "0"),
        ("--max-payload-bytes", "0"),
        ("--max-live-agents", "0"),
        ("--max-queued-voi", "0"),
        ("--status-share", "0"),
        ("--stop-timeout", "-1"),
        ("--max-queue-wait", "-1"),
        ("--max-queue-wait", "nan"),
        ("--max-queue-wait", "inf"),
        ("--max-queue-wait", "86401"),
        ("--preempt-after", "-1"),
        ("--preempt-after", "nan"),
        ("--preempt-after", "3601"),
        ("--max-preempted", "-1"),
        ("--max-search-bytes", "-1"),
        ("--max-search-bytes", "9223372036854775808"),
    ],
)
def test_a_bound_that_cannot_work_is_a_typed_error(
    flag: str, value: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert serve_main(["--no-examples", flag, value]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error [invalid_request]:") and "Traceback" not in err, err


def test_limits_check() -> None:
    assert ServiceLimits().check() == ServiceLimits()
    with pytest.raises(InvalidRequest):
        ServiceLimits(max_queued_jobs=0).check()

"""`mavctl bench --short --json`: every benchmark still runs and reports
what the issue lists.  Benchmarks are not tests: no timing is checked."""

from __future__ import annotations

import json

import pytest

from mavctl import bench
from mavctl.cli import OneLineParser


@pytest.mark.network
def test_bench_short_json_runs_every_benchmark_and_has_the_keys(tmp_path, capsys):
    p = OneLineParser(prog="mavctl")
    bench.add_commands(p.add_subparsers(dest="cmd", required=True))
    out = tmp_path / "bench.json"
    args = p.parse_args(["bench", "--short", "--json", str(out)])
    assert args.func(args) == 0
    doc = json.loads(out.read_text())
    for key in ("controller_step_us", "physics_step_us"):
        assert {"median", "p90", "peak_rss_mb"} <= set(doc[key]) and doc[key]["median"] > 0
    for key in ("inprocess_flight_60s", "lockstep_flight_60s"):
        assert {"wall_s", "realtime_factor", "peak_rss_mb"} <= set(doc[key]) and doc[key]["wall_s"] > 0
    assert {"wall_s", "workers", "vehicle_s_per_s"} <= set(doc["sweep_1000x20s"])
    assert doc["sweep_1000x20s"]["flights"] > 0 and doc["sweep_1000x20s"]["diverged"] == 0
    assert doc["meta"]["short"] is True
    text = capsys.readouterr().out
    assert "controller step" in text and "lockstep flight" in text and "sweep" in text

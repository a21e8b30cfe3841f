"""`mavctl sweep` (mavctl.sweep): a tiny grid flown locally, resumed after
rows are lost, and on a local Dask cluster, giving the same table."""

from __future__ import annotations

import csv
import json

import pytest

from mavctl import sweep
from mavctl.cli import OneLineParser

GRID = """
[grid]
"position.K" = [2.2, 3.0]

[fixed]
"scenario.settle" = 1.0
"""


def _parser():
    p = OneLineParser(prog="mavctl")
    sweep.add_commands(p.add_subparsers(dest="cmd", required=True))
    return p


def _cmd(*argv) -> int:
    args = _parser().parse_args(["sweep", *argv])
    return args.func(args)


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep")
    grid = d / "grid.toml"
    grid.write_text(GRID)
    out = d / "local"
    # 2 settings x 2 seeds x 5 s, two per batch, on two processes
    assert _cmd("--params", "params/sitl.toml", "--grid", str(grid), "--seeds", "1-2", "--duration", "5",
                "--workers", "2", "--chunk", "2", "--out", str(out)) == 0
    return grid, out


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_a_local_sweep_writes_one_row_per_flight_a_summary_per_setting_and_a_figure_per_metric(local, capsys):
    _, out = local
    rows = _rows(out / "flights.csv")
    assert [(r["setting"], r["seed"]) for r in rows] == [("0", "1"), ("0", "2"), ("1", "1"), ("1", "2")]
    assert {r["label"] for r in rows} == {"position.K=2.2", "position.K=3.0"}
    for r in rows:
        assert r["diverged"] == "false" and r["controller"] == "c4" and float(r["duration_s"]) == 5.0
        assert all(0.0 < float(r[m]) < 0.5 for m in sweep.METRICS)
    assert rows[0]["max_abs_x"] != rows[2]["max_abs_x"]          # the gain matters
    summary = json.loads((out / "summary.json").read_text())["settings"]
    assert [s["flights"] for s in summary] == [2, 2] and [s["diverged"] for s in summary] == [0, 0]
    assert all(f"{m}_{st}" in summary[0] for m in sweep.METRICS for st in sweep.SUMMARY_STATS)
    assert len(_rows(out / "summary.csv")) == 2
    assert len(json.loads((out / "flights.json").read_text())["flights"]) == 4
    for m in sweep.METRICS:
        assert (out / f"{m}.png").stat().st_size > 5_000
    # the variants are kept beside the table
    assert len(list((out / "settings").glob("s*/variant-*.toml"))) == 2


def test_an_interrupted_sweep_resumes_where_it_stopped(local, tmp_path):
    grid, out = local
    before = (out / "flights.csv").read_text()
    lines = before.splitlines(keepends=True)
    # as if stopped after the first two flights, in the middle of writing the third
    (out / "flights.csv").write_text("".join(lines[:3]) + lines[3][:17])
    res = sweep.run("params/sitl.toml", *sweep.read_grid(grid), seeds=[1, 2], duration=5.0, workers=1,
                    out=out, chunk=2, progress=False, make_figures=False)
    assert res.flown == 2 and len(res.rows) == 4
    assert (out / "flights.csv").read_text() == before


def test_a_sweep_dir_of_another_sweep_is_refused_and_a_bad_grid_is_one_line(local, tmp_path):
    grid, out = local
    with pytest.raises(sweep.SweepError, match="another sweep"):
        sweep.run("params/sitl.toml", *sweep.read_grid(grid), seeds=[1], duration=4.0, out=out, progress=False)
    bad = tmp_path / "bad.toml"
    bad.write_text('[grid]\n"position.Kx" = [1.0]\n')
    with pytest.raises(sweep.SweepError, match="position.Kx.*not a params key"):
        sweep.read_grid(bad)
    bad.write_text('[grid]\n"position.K" = 2.0\n')
    with pytest.raises(sweep.SweepError, match="non-empty list"):
        sweep.read_grid(bad)


def test_a_setting_the_params_check_refuses_is_reported_not_flown(tmp_path):
    sets = sweep.settings("params/sitl.toml", {"delay_observer.kb": [1.0, 6.0]}, {}, "c4", None, tmp_path)
    assert not sets[0].refused and "unstable" in sets[1].refused and sets[1].raw is None


def test_the_same_sweep_on_a_local_dask_cluster_gives_the_same_table(local, tmp_path):
    distributed = pytest.importorskip("dask.distributed", reason="dask[distributed] is not installed")
    grid, out = local
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        assert _cmd("--params", "params/sitl.toml", "--grid", str(grid), "--seeds", "1-2", "--duration", "5",
                    "--workers", "2", "--chunk", "2", "--out", str(tmp_path / "dask"), "--no-figures",
                    "--scheduler", cl.scheduler_address) == 0
    assert (tmp_path / "dask" / "flights.csv").read_text() == (out / "flights.csv").read_text()
    assert (tmp_path / "dask" / "summary.csv").read_text() == (out / "summary.csv").read_text()


def test_without_dask_a_scheduler_address_is_one_clear_line(local, tmp_path, monkeypatch):
    import sys
    grid, _ = local
    monkeypatch.setitem(sys.modules, "dask.distributed", None)       # as if it were not installed
    with pytest.raises(sweep.SweepError, match=r"needs Dask distributed.*pip install"):
        sweep.run("params/sitl.toml", *sweep.read_grid(grid), seeds=[1], duration=5.0,
                  out=tmp_path / "nodask", scheduler="tcp://127.0.0.1:1", progress=False)


def test_compare_seeds_is_the_sweep_over_controllers_px4_flown_one_by_one(tmp_path):
    res = sweep.compare_seeds("params/sitl.toml", ["c4", "px4"], "infinity", 3.0, [1, 2], workers=1,
                              out=tmp_path / "cmp", progress=False, make_figures=False, fixed={"scenario.settle": 1.0})
    assert [(s["controller"], s["flights"], s["diverged"]) for s in res.summary] == [("c4", 2, 0), ("px4", 2, 0)]
    assert [r["controller"] for r in res.rows] == ["c4", "c4", "px4", "px4"]

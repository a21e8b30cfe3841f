"""`mavctl tune` (mavctl.tune): the search finds a planted optimum, a run
resumes where it was stopped without flying anything twice, a candidate the
params check refuses is never flown, the file written loads and passes
`mavctl params check`, and bad input is one line with exit status 2.

The flights are tiny (one seed, 3 s, settle 1 s) so that the module takes
seconds; the figures of a real tune are in docs/tuning.md."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest

optuna = pytest.importorskip("optuna")

from mavctl import cli, params, tune

ROOT = Path(__file__).resolve().parents[1]
SITL = ROOT / "params" / "sitl.toml"


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """sitl.toml with a settle of 1 s, so that 3 s flights have a settled part."""
    d = tmp_path_factory.mktemp("base")
    p = d / "short.toml"
    p.write_text(f'extends = "{SITL}"\n\n[scenario]\nsettle = 1.0\n')
    return p


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _tiny(base, out, **kw):
    args = {"params": str(base), "gains": "position.K[xy,z]=1.5:4", "seeds": [1], "holdout": [2], "budget": 4,
            "trajectory": "infinity", "duration": 3.0, "generation": 2, "workers": 1, "out": out, "progress": False}
    args.update(kw)
    return tune.run(**args)


# ------------------------------------------------------------ the search
@pytest.mark.parametrize("sampler", ["tpe", "cmaes"])
def test_the_search_finds_a_planted_optimum_of_a_pure_objective(sampler, tmp_path):
    # given two gains and an objective whose minimum is known: K = 3.3 (linear range), L = 40 (log range)
    hand = params.load(SITL).values
    space = tune.parse_gains("position.K[y],position_dob.L[x]=1:200", hand)
    assert [(g.name, g.log) for g in space] == [("position.K[y]", True), ("position_dob.L[x]", True)]
    if sampler == "cmaes":
        pytest.importorskip("cmaes")
    study = tune.open_study(tmp_path / "j.journal", sampler, 0, 8, {"position.K[y]": 2.6, "position_dob.L[x]": 15.0})

    def f(v):
        return (math.log(v["position.K[y]"] / 3.3)) ** 2 + (math.log(v["position_dob.L[x]"] / 40.0)) ** 2

    # when searched through the same code as a tune, 8 at a time
    tune.search(study, space, lambda cands: [f(v) for _, v in cands], budget=80, generation=8, sampler_kind=sampler)
    # then the best is within 10 % of the planted optimum on both, and the hand values were the first trial
    best = study.best_params
    assert abs(best["position.K[y]"] / 3.3 - 1) < 0.10 and abs(best["position_dob.L[x]"] / 40.0 - 1) < 0.10
    assert study.trials[0].params == {"position.K[y]": 2.6, "position_dob.L[x]": 15.0}
    assert len(study.trials) == 80


def test_a_seeded_search_is_reproducible(tmp_path):
    hand = params.load(SITL).values
    space = tune.parse_gains("position.K,position.lambda[xy,z]", hand, span=3.0)
    runs = []
    for i in range(2):
        study = tune.open_study(tmp_path / f"{i}.journal", "tpe", 7, 4, None)
        tune.search(study, space, lambda cands: [sum(v.values()) for _, v in cands], budget=12, generation=4, seed=7)
        runs.append([t.params for t in study.trials])
    assert runs[0] == runs[1]


def test_gain_names_set_one_value_per_group_of_axes():
    hand = params.load(SITL).values
    space = tune.parse_gains("attitude.K[rp],position.K", hand)
    over = tune.gain_overrides(space, {"attitude.K[rp]": 6.123456, "position.K": 3.0}, hand)
    # roll and pitch get the value (rounded to 4 digits), yaw keeps the file's; one value for x, y and z
    assert over == {"attitude.K": [6.123, 6.123, 4.0], "position.K": [3.0, 3.0, 3.0]}
    # the declared range of position.K is (0, 100]: searched from 1e-4 of it, on a log scale
    g = space[1]
    assert (g.lo, g.hi, g.log) == (pytest.approx(0.01), 100.0, True)


# ------------------------------------------------------------ a tune, flown
@pytest.fixture(scope="module")
def flown(base, tmp_path_factory):
    d = tmp_path_factory.mktemp("tune")
    worlds = d / "worlds.toml"
    worlds.write_text('[light]\n"plant.mass_scale" = 0.95\n\n[noisy]\nsensors.vel_noise = { scale = 1.5 }\n')
    out = d / "out"
    res = _tiny(base, out, worlds=str(worlds), command="mavctl tune (test)")
    return res, out


def test_a_tune_writes_a_file_that_extends_the_base_and_passes_the_params_check(flown, base, capsys):
    res, out = flown
    text = (out / "tuned.toml").read_text()
    # only the tuned key, over the base by a relative path, with the command, seeds and objective in its comment
    assert f'extends = "{Path("..") / ".." / base.parent.name / base.name}"' in text
    body = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    assert body[0].startswith("extends = ") and body[1:3] == ["[position]", body[2]] and len(body) == 3
    assert body[2].startswith("K = [")
    assert "mavctl tune (test)" in text and "seeds 1, held out 2" in text and "Objective (max, rms" in text
    p = params.load(out / "tuned.toml")
    assert list(p.values["position.K"]) == res.best["overrides"]["position.K"]
    assert cli.main(["params", "check", str(out / "tuned.toml")]) == 0
    # the report: before/after in every world, the bias of the training figure said plainly, the plot
    report = (out / "report.md").read_text()
    for w in ("base", "light", "noisy"):
        assert f"### World `{w}`" in report
    assert "biased low" in report and "held-out figure is the one that counts" in report
    assert (out / "convergence.png").stat().st_size > 5_000
    assert set(res.worlds_holdout) == {"base", "light", "noisy"}


@pytest.fixture(scope="module")
def whole(base, tmp_path_factory):
    """A tiny tune, uninterrupted, on one process."""
    out = tmp_path_factory.mktemp("whole")
    return _tiny(base, out), out


def _journal(out: Path) -> list:
    return [(t.params, t.value) for t in tune.open_study(out / "trials.journal", "tpe", 0, 2, None).trials]


def test_a_tune_that_is_stopped_resumes_and_flies_nothing_twice(base, whole, tmp_path):
    # given an uninterrupted tune, and the same tune stopped after its third chunk of flights
    whole, whole_out = whole
    chunks = []

    def stop(fl):
        chunks.append(fl.flown)
        if len(chunks) == 3:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        _tiny(base, tmp_path / "part", on_chunk=stop)
    kept = len(_rows(tmp_path / "part" / "flights.csv"))
    assert kept == chunks[-1] > 0
    # when it is run again with the same arguments
    res = _tiny(base, tmp_path / "part")
    # then it flies only what was missing, and its trials and flights are the uninterrupted run's
    rows = _rows(tmp_path / "part" / "flights.csv")
    keys = [(r["cand"], r["world"], r["trajectory"], r["seed"]) for r in rows]
    assert len(keys) == len(set(keys)) == len(_rows(whole_out / "flights.csv"))
    assert res.flown == len(rows) - kept
    assert res.best == whole.best
    journal = [tune.open_study(d / "trials.journal", "tpe", 0, 2, None).trials for d in (whole_out, tmp_path / "part")]
    assert [(t.params, t.value) for t in journal[0]] == [(t.params, t.value) for t in journal[1]]
    # and a larger budget continues the finished search, keeping its trials
    more = _tiny(base, tmp_path / "part", budget=6)
    again = tune.open_study(tmp_path / "part" / "trials.journal", "tpe", 0, 2, None).trials
    assert more.trials == len(again) == 6 and [t.params for t in again[:4]] == [t.params for t in journal[1]]
    assert more.flown >= 1


def test_the_same_tune_on_a_local_dask_cluster_gives_the_same_trials(base, whole, tmp_path):
    distributed = pytest.importorskip("dask.distributed", reason="dask[distributed] is not installed")
    whole, whole_out = whole
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        res = _tiny(base, tmp_path, workers=None, scheduler=cl.scheduler_address)
    # the batches are cut per worker, so the flights may differ in the last bit (a batch of 1 against one of 2)
    assert res.workers == 2 and res.best["values"] == whole.best["values"]
    a, b = _journal(tmp_path), _journal(whole_out)
    assert [p for p, _ in a] == [p for p, _ in b] and [v for _, v in a] == pytest.approx([v for _, v in b], rel=1e-12)


def test_a_candidate_the_params_check_refuses_is_never_flown(base, tmp_path):
    # kb must stay below k1 / the oldest sample (2 x 1.5 / 1.16 s = 2.59 1/s): most of [0, 10] is refused
    res = _tiny(base, tmp_path, gains="delay_observer.kb=0:10", budget=6, generation=3)
    trials = tune.open_study(tmp_path / "trials.journal", "tpe", 0, 3, None).trials
    refused = [t for t in trials if t.value == tune.REFUSED_J]
    assert res.refused == len(refused) >= 1
    assert all(t.params["delay_observer.kb"] > 2.5 for t in refused)
    flown = {r["cand"] for r in _rows(tmp_path / "flights.csv")}
    assert not flown & {tune._trial_cand(t.number) for t in refused}
    assert "refused by the params check and never flown" in (tmp_path / "report.md").read_text()


def test_worlds_are_overrides_of_world_keys_a_scale_of_the_base_value_or_a_value(tmp_path):
    w = tmp_path / "w.toml"
    w.write_text('[a]\nplant.mass_scale = { scale = 0.8 }\n"sensors.gps_noise" = 0.04\n\n'
                 '[b]\nweight = 0\n"scenario.dist_pos" = 0.2\n')
    a, b = tune.read_worlds(w)
    vals = tune.world_values(a, params.load(SITL).values)
    assert vals == {"plant.mass_scale": pytest.approx(0.88), "sensors.gps_noise": 0.04} and a.weight == 1.0
    assert b.weight == 0.0 and b.overrides == {"scenario.dist_pos": 0.2}


def test_a_world_of_weight_0_fails_what_diverges_there_but_its_errors_do_not_count():
    row = {f"{m}_{a}": 1.0 for m in tune.OBJECTIVES for a in tune.AXES}
    rows = {("c", "base", "infinity", 1): {**row, "diverged": False, "seed": 1, "detail": ""},
            ("c", "guard", "infinity", 1): {**{k: 5.0 for k in row}, "diverged": False, "seed": 1, "detail": ""}}
    norm = {(w, "infinity", m, a): 1.0 for w in ("base", "guard") for m in ("max",) for a in tune.AXES}
    args = (["base", "guard"], ["infinity"], [1], ["max"])
    assert tune.score(rows, "c", norm, *args, weights={"guard": 0.0}).J == 1.0
    assert tune.score(rows, "c", norm, *args).J == 3.0
    rows[("c", "guard", "infinity", 1)]["diverged"] = True
    assert tune.score(rows, "c", norm, *args, weights={"guard": 0.0}).status == "diverged"


# ------------------------------------------------------------ bad input
@pytest.mark.parametrize("argv, says", [
    (["--gains", "position.Kx"], "not a params key"),
    (["--gains", "plant.mass"], "not a controller gain"),
    (["--gains", "position.K[xq]"], "axes are groups of"),
    (["--gains", "position.K=0:500"], "within position.K's declared range"),
    (["--gains", "position.K,position.K[x]"], "named twice"),
    (["--gains", "scenario.delay_model"], "not a controller gain"),
    (["--gains", "delay_observer.compensate"], "a bool, not a number"),
    (["--gains", "position.K", "--seeds", "5-2"], "--seeds '5-2'"),
    (["--gains", "position.K", "--holdout", "x"], "--holdout 'x'"),
    (["--gains", "position.K", "--seeds", "1-10", "--holdout", "8-12"], "seeds 8, 9, 10 are also in --seeds"),
    (["--gains", "position.K", "--objective", "mean"], "--objective 'mean'"),
    (["--gains", "position.K", "--worlds", "{link}"], "the in-process world has no link"),
    (["--gains", "position.K", "--budget", "0"], "--budget"),
    (["--gains", "position.K", "--workers", "0"], "--workers 0"),
])
def test_bad_input_is_one_line_and_exit_status_2(argv, says, tmp_path, capsys):
    link = tmp_path / "link.toml"
    link.write_text('[slow]\n"link.latency" = 0.05\n')
    argv = [a.replace("{link}", str(link)) for a in argv]
    try:
        code = cli.main(["tune", "--params", str(SITL), *argv, "--out", str(tmp_path / "out")])
    except SystemExit as e:             # argparse's own errors
        code = e.code
    assert code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and says in err, err
    assert not (tmp_path / "out" / "flights.csv").exists()


def test_a_tuned_file_that_diverges_on_a_held_out_seed_is_never_accepted():
    hand = tune.Score(1.0, "ok", 40, 0)
    ok, verdict = tune.judge(hand, tune.Score(0.97, "ok", 40, 0))
    assert ok and verdict.startswith("accepted")
    ok, verdict = tune.judge(hand, tune.Score(10.25, "diverged", 40, 1, "noisy, infinity, seed 23: ..."))
    assert not ok and verdict.startswith("REJECTED: the tuned gains diverged on 1 of 40")
    ok, verdict = tune.judge(hand, tune.Score(1.01, "ok", 40, 0))
    assert not ok and "worse than the hand gains" in verdict
    # where the hand gains diverge (the penalty) and the tuned ones do not, the tuned ones win
    assert tune.judge(tune.Score(10.5, "diverged", 40, 2), tune.Score(1.04, "ok", 40, 0))[0]

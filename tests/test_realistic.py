"""The realistic world (params/sitl.toml): the paper's controller must fly
it, in process and over MAVLink with the link's latency, and the short
versions of the long studies (`mavctl seeds`, `mavctl robustness`) run.

The issue's bounds (settled max |e| <= 0.05 m and RMS <= 0.02 m per axis as
the mean over seeds 1-10) are a study, `mavctl seeds`, whose table the README
quotes; here one seed each, with bounds that catch a regression."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from mavctl import inprocess, params as P, study
from mavctl.control.observers import delay_margin_s

SITL = "params/sitl.toml"


def test_delay_margin_with_the_current_velocity_gain_is_where_the_loop_goes_unstable():
    # p~' = v~ - k1 p~(t - tau), v~' = -kv v~ - k2 p~(t - tau): integrate just
    # below and just above the computed margin
    k1, k2, kv = 1.0, 0.25, 15.0
    m = delay_margin_s(k1, k2, kv)

    def peak(tau):
        h = 0.001
        n = int(tau / h)
        p = np.zeros(n + 60000)
        p[: n + 1] = 1.0
        v = 0.0
        for k in range(n, len(p) - 1):
            pd = p[k - n]
            v += h * (-kv * v - k2 * pd)
            p[k + 1] = p[k] + h * (v - k1 * pd)
        return np.abs(p[-5000:]).max()
    assert peak(0.9 * m) < 0.05 and peak(1.1 * m) > 1.0
    assert delay_margin_s(1.2, 0.36) == pytest.approx(0.6475 / 0.6, rel=1e-3)     # kv = 0: eq. 18


def test_sitl_in_process_c4_flies_within_regression_bounds():
    p = P.load(SITL)
    log = inprocess.fly(p, "c4", "infinity", 60.0, seed=1)
    s = study.summarize(log, p.scenario.settle, p.guard.max_error, "c4", "infinity", 1)
    print("settled max", s.max_abs, "rms", s.rms)
    assert not s.diverged
    assert max(s.max_abs) < 0.09 and max(s.rms) < 0.03
    psi = np.abs(((log["psi"] - log["psi_ref"]) + math.pi) % (2 * math.pi) - math.pi)[log["t"] >= 5.0]
    assert psi.max() < 0.15                                   # the yaw is no longer lost


def test_the_same_world_on_the_x500_airframe_is_flown_closer_than_sitl_toml():
    """x500_sitl.toml: sitl.toml's sensors, plant errors and delay on PX4's
    x500 (README, "The floor"): the issue's bounds per flight, and below
    sitl.toml's flight of the same seed (whose airframe's floor is higher)."""
    out = {}
    for path in (SITL, "params/x500_sitl.toml"):
        p = P.load(path)
        log = inprocess.fly(p, "c4", "infinity", 40.0, seed=1)
        out[path] = study.summarize(log, p.scenario.settle, p.guard.max_error, "c4", "infinity", 1)
    x5 = out["params/x500_sitl.toml"]
    print("settled max", x5.max_abs, "rms", x5.rms)
    assert not x5.diverged and max(x5.max_abs) < 0.05 and max(x5.rms) < 0.02
    assert np.mean(x5.rms[:2]) < np.mean(out[SITL].rms[:2])


def test_each_sitl_ingredient_is_in_the_flight():
    """The world really is the realistic one: noise, plant error, paper delay."""
    p = P.load(SITL)
    log = inprocess.fly(p, "c4", "hover", 12.0, seed=2)
    late = log["sigma_meas"][log["t"] > 3.0]
    late = late[np.isfinite(late)]
    assert 0.25 < late.mean() < 0.8                           # the paper's delay, not the network's
    assert np.nanstd(np.diff(log["x_meas"][log["t"] > 3.0])) > 0.0
    # the disturbance estimate holds the plant's extra 10 % of mass: about -g/11 on z
    assert np.mean(log["d6_hat"][log["t"] > 6.0]) == pytest.approx(-9.8 * (1 - 1 / 1.1), abs=0.15)


def test_seeds_study_short_version_has_every_controller_and_c4_never_diverges():
    doc = study.seeds_study(SITL, ["c1", "c2", "c3", "c4", "px4"], ["infinity"], [1], duration=20.0)
    table = study.seeds_table(doc)
    print("\n" + table)
    rows = {r["controller"]: r for r in doc["rows"]}
    assert set(rows) == {"c1", "c2", "c3", "c4", "px4"}
    assert rows["c4"]["diverged"] == 0
    assert rows["c4"]["mean_max"][0] < rows["c3"]["mean_max"][0] or rows["c3"]["diverged"]


@pytest.mark.network
@pytest.mark.slow
def test_robustness_short_version_says_where_it_breaks(tmp_path):
    doc = study.robustness(SITL, seeds=(1,), duration=20.0, quick=True, directory=tmp_path)
    table = study.robustness_table(doc)
    print("\n" + table)
    by = {(r["condition"], r["value"]): r for r in doc["rows"]}
    for key in [("velocity noise", "0 m/s"), ("velocity noise", "0.05 m/s"), ("one-way latency", "0 ms"),
                ("one-way latency", "50 ms"), ("delay kind", "paper"), ("delay kind", "uniform")]:
        assert by[key]["flights"] == 1 and by[key]["diverged"] == 0, (key, by[key])
    assert len(table.splitlines()) == len(doc["rows"]) + 2


@pytest.mark.network
@pytest.mark.slow
def test_sitl_over_mavlink_with_its_link_latency_flies_with_attitude_setpoints(tmp_path):
    """Lockstep, 25 +- 5 ms each way: the lead (TIMESYNC) is measured and
    compensated, and the flight completes within the regression bounds."""
    s = study.fly_mavlink((SITL, "c4", "infinity", 1, 40.0, "attitude"))
    print("over MAVLink: settled max", s.max_abs, "rms", s.rms, s.detail)
    assert not s.diverged, s.detail
    assert max(s.max_abs) < 0.09 and max(s.rms) < 0.03


@pytest.mark.network
def test_a_lockstep_flight_over_a_link_with_latency_repeats_exactly(tmp_path):
    """The same seed and the same client give the same flight, with 50 +- 10 ms
    each way: the client's wall-clock HEARTBEAT and TIMESYNC go by the link's
    answer line (no jitter draw, no reordering of the setpoints), and a tick
    ends with its ATTITUDE (sim_bridge.link.Link.release).  Before, two runs
    of this flight parted within 2 s, and at 50 ms one in three diverged.
    The second run has the vehicle step ahead of its ticks (Bridge._look_ahead),
    the first waits for each (--no-lookahead): the same flight."""
    import csv
    from mavctl.control_step import SetpointKind
    from mavctl.mavlink_compare import fly_one
    v = study.variant(SITL, {"link.latency": 0.05, "link.jitter": 0.01}, tmp_path)
    wall = {"compute_s", "late_s"}                  # the client's own wall-clock figures
    runs = []
    for k in range(2):
        _, res = fly_one(v, "c4", "infinity", 4.0, 1, tmp_path / f"f{k}", setpoint=SetpointKind.ATTITUDE,
                         sim_args=() if k else ("--no-lookahead",))
        assert res.ending.ok, res.ending
        ahead = int(re.search(r"(\d+) steps run ahead", (res.out / "sim_bridge.log").read_text()).group(1))
        assert (ahead > 3000) if k else (ahead == 0), ahead
        rows = list(csv.reader(open(res.out / "flight.csv")))
        keep = [j for j, c in enumerate(rows[0]) if c not in wall]
        runs.append([[r[j] for j in keep] for r in rows])
    assert len(runs[0]) > 300
    assert runs[0] == runs[1]


def test_thrust_effectiveness_converges_at_its_bandwidth_and_the_gains_follow_it():
    """position.thrust_effectiveness: with z's disturbance (k - 1) U_z of a
    plant that gets k times the model's thrust, the estimate's error decays
    as exp(-omega t) (exact for a held input), and holds while U_z < 1 m/s^2;
    light_share and blend_gains take the gains from PositionGains (k <= 1)
    to LightPlantGains (k >= 1 + margin) in steps of 1/20."""
    from mavctl.control.position import LightPlantGains, PositionGains, blend_gains, light_share, thrust_effectiveness
    k_true, omega, h, ta = 1.25, 0.5, 0.01, 7.84
    k = 1.1
    for _ in range(400):
        k = thrust_effectiveness(k, h, omega, ta, (k_true - 1.0) * ta)
    assert k - k_true == pytest.approx((1.1 - k_true) * math.exp(-omega * 4.0), rel=1e-9)
    assert thrust_effectiveness(1.1, h, omega, 0.5, 3.0) == 1.1
    g = PositionGains(np.array([1.4] * 3), np.array([2.6] * 3), 0.3)
    light = LightPlantGains(np.array([1.0] * 3), np.array([2.0] * 3), 0.1, omega)
    shares = [light_share(k, 0.1) for k in (0.9, 1.0, 1.03, 1.05, 1.1, 1.3)]
    assert shares == [0.0, 0.0, 0.3, 0.5, 1.0, 1.0]
    # on the link's lead: 0 up to 2/3 of light_lead, 1 from it on; the larger share wins
    leads = [light_share(0.9, 0.1, lead, 0.18) for lead in (0.06, 0.12, 0.15, 0.18, 0.25)]
    assert leads == [0.0, 0.0, 0.5, 1.0, 1.0] and light_share(1.08, 0.1, 0.15, 0.18) == 0.8
    assert np.allclose(blend_gains(g, light, 0.0).lam, 1.4) and np.allclose(blend_gains(g, light, 1.0).K, 2.0)
    mid = blend_gains(g, light, 0.5)
    assert np.allclose(mid.lam, 1.2) and np.allclose(mid.K, 2.3) and mid.max_error == 0.3


def test_a_plant_20_percent_lighter_flies_on_the_light_gains_and_diverges_without_them(tmp_path):
    """sitl.toml with the plant 20 % lighter than the model (seed 1, 30 s in
    process): the outer poles scheduled on the thrust effectiveness fly it;
    the same flight with position.light_* off diverges (the x/y loop's
    3-4 rad/s mode once the torques saturate)."""
    errs = {}
    for name, over in (("light", {}), ("off", {"position.light_lambda": 0.0, "position.light_K": 0.0})):
        (tmp_path / name).mkdir()
        p = P.load(study.variant(SITL, {"plant.mass_scale": 0.8, **over}, tmp_path / name))
        try:
            L = inprocess.fly(p, "c4", "infinity", duration=30.0, seed=1)
            t = L["t"] > 5.0
            errs[name] = max(float(np.abs(L[a] - L[a + "_ref"])[t].max()) for a in "xyz")
        except FloatingPointError:
            errs[name] = math.inf
    assert errs["light"] < 0.1 and errs["off"] > 0.5, errs


def test_the_light_gains_give_way_to_position_gains_once_the_thrust_is_the_models():
    """An outer loop hovering a plant that is the model (velocity 0, level):
    it starts on the light gains and ends on position.lambda and K."""
    from mavctl.control.cascade import OuterLoop, kind
    from mavctl.control.reference import RefPoint
    p = P.load(SITL)
    o = OuterLoop(p.controller, p.vehicle, kind("c4"))
    o.reset(0.0, (0.0, 0.0, 1.0))
    hover = RefPoint(np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), 0.0)
    o.update(0.01, hover, (0.0, 0.0, 0.0), velocity=np.zeros(3))
    assert np.allclose(o.law.g.lam, p.controller.light.lam) and np.allclose(o.law.g.K, p.controller.light.K)
    for k in range(2, 2001):                       # 20 s at 100 Hz
        o.update(k * 0.01, hover, (0.0, 0.0, 0.0), velocity=np.zeros(3))
    assert o.law.g is p.controller.position


@pytest.mark.network
def test_over_a_100_ms_link_the_light_gains_fly_what_the_others_lose(tmp_path):
    """sitl.toml over MAVLink, lockstep, 100 +- 20 ms each way (seed 1, 20 s):
    with position.light_lead the light gains take over as the measured lead
    passes 0.12 s and the flight completes; without it the guard ends it at
    14 s (y 0.91 m)."""
    out = {}
    for name, over in (("lead", {}), ("off", {"position.light_lead": 0.0})):
        (tmp_path / name).mkdir()
        path = study.variant(SITL, {"link.latency": 0.1, "link.jitter": 0.02, **over}, tmp_path / name)
        out[name] = study.fly_mavlink((path, "c4", "infinity", 1, 20.0, "attitude"))
    assert not out["lead"].diverged and max(out["lead"].max_abs) < 0.1, out["lead"]
    assert out["off"].diverged, out["off"]


def test_the_law_given_the_truth_flies_on_it():
    """OuterLoop.update's truth: eq. 41's errors are then those of the truth,
    whatever the estimates say (the observers still run)."""
    from mavctl.control.cascade import Cascade, kind
    from mavctl.control.reference import make
    p = P.load(SITL)
    ctl = Cascade(p.controller, p.vehicle, kind("c4"))
    ref = make("infinity").at(1.0)
    ctl.reset(0.0, ref.pos, (0.0, 0.0, 0.0), vel=np.zeros(3), rates=np.zeros(3))
    pos, vel = ref.pos + (0.02, -0.03, 0.01), ref.vel + (0.1, 0.0, -0.05)
    _, o, _ = ctl.update(0.01, ref, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), velocity=np.zeros(3), truth=(pos, vel))
    assert np.allclose(o.law.e_hat, pos - ref.pos) and np.allclose(o.law.e_hat_dot, vel - ref.vel)
    _, o, _ = ctl.update(0.02, ref, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), velocity=np.zeros(3), truth=(None, vel))
    assert np.allclose(o.law.e_hat, o.observer.pos - ref.pos) and np.allclose(o.law.e_hat_dot, vel - ref.vel)
    with pytest.raises(ValueError, match="truth"):
        inprocess.fly(p, "c4", "hover", 1.0, 1, truth=("attitude",))


def test_oracle_study_short_version_shows_what_a_perfect_estimate_buys():
    """`mavctl oracle`, one seed: the law on the true velocity, position or
    both flies closer than on the estimates; the velocity error's split at
    1 Hz adds up; the table has a row per case and the two summary lines."""
    doc = study.oracle_study(SITL, seeds=[1], duration=25.0)
    table = study.oracle_table(doc)
    print("\n" + table)
    rows = {tuple(r["truth"]): r for r in doc["rows"]}
    assert set(rows) == {(), ("velocity",), ("position",), ("position", "velocity")}
    assert all(r["diverged"] == 0 for r in rows.values())
    flown, both = rows[()]["mean_rms"], rows[("position", "velocity")]["mean_rms"]
    assert all(b < 0.7 * f for b, f in zip(both, flown))
    assert all(v < f for v, f in zip(rows[("velocity",)]["mean_rms"], flown))
    for total, low, high in rows[()]["vel_err"]:
        assert 0.0 < low < total and 0.0 < high < total and math.isclose(total ** 2, low ** 2 + high ** 2, rel_tol=1e-6)
    assert len(rows[()]["rice_max"]) == 3 and all(r > 0.0 for r in rows[()]["rice_max"])
    assert len(table.splitlines()) == 2 + 4 + 3

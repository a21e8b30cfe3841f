"""The LQG floor (mavctl.floor, `mavctl floor`): what any linear controller
could reach with a params file's sensors and airframe."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from mavctl import floor, params as P

SITL = "params/sitl.toml"


@pytest.fixture(scope="module")
def sitl_x():
    return floor.AxisModel.from_params(P.load(SITL), 0, ages=(0.1, 0.5, 0.9))


def test_expected_max_matches_a_simulated_gaussian_process():
    # a second-order process (2 rad/s, damping 0.7) from seeded white noise,
    # 200 windows of 55 s: the mean of each window's max |x| against the formula
    rng = np.random.default_rng(7)
    dt, w, z = 0.01, 2.0, 0.7
    n = int(200 * 55 / dt)
    e = rng.standard_normal(n)
    x, v = np.zeros(n), 0.0
    for k in range(1, n):
        v += dt * (-2 * z * w * v - w * w * x[k - 1]) + math.sqrt(dt) * e[k]
        x[k] = x[k - 1] + dt * v
    x, xd = x[5000:], np.diff(x[5000:]) / dt
    win = int(55 / dt)
    maxes = [np.abs(x[i:i + win]).max() for i in range(0, len(x) - win, win)]
    predicted = floor.expected_max(x.std(), xd.std(), 55.0)
    assert abs(np.mean(maxes) / predicted - 1.0) < 0.04     # (without the 0.5772 term: 7 % off)


def test_with_exact_sensors_and_no_disturbance_the_floor_is_almost_zero(sitl_x):
    m = replace(sitl_x, vel_noise=0.0, vel_bias=0.0, att_noise=0.0, rate_noise=0.0, gps_noise=0.0, dist=0.0)
    assert floor.Floor(m).at(1e-4).pos_rms < 1e-3 * floor.Floor(sitl_x).at(1e-4).pos_rms


def test_the_floor_rises_with_each_sensors_noise_and_with_the_gps_age(sitl_x):
    base = floor.Floor(sitl_x).at(1e-4).pos_rms
    for change in ({"gps_noise": 0.04}, {"vel_noise": 0.1}, {"vel_bias": 0.04}, {"ages": (0.9, 1.0, 1.1)}):
        assert floor.Floor(replace(sitl_x, **change)).at(1e-4).pos_rms > base * 1.02, change


def test_more_torque_buys_a_lower_floor_and_at_torque_finds_the_torque_asked(sitl_x):
    f = floor.Floor(sitl_x)
    lo, hi = f.at_torque(0.5), f.at_torque(1.5)
    assert abs(lo.torque_rms / 0.5 - 1) < 0.01 and abs(hi.torque_rms / 1.5 - 1) < 0.01
    assert hi.pos_rms < lo.pos_rms


def test_a_lighter_airframe_has_a_lower_floor(sitl_x):
    # x500-like inertia (57 times smaller) at the same torque
    light = replace(sitl_x, inertia=sitl_x.inertia / 57.0)
    assert floor.Floor(light).at_torque(0.9).pos_rms < 0.8 * floor.Floor(sitl_x).at_torque(0.9).pos_rms


def test_gps_ages_follow_the_delay_kind():
    raw = P.read_raw(SITL)
    paper = floor.gps_ages(P.load(SITL), duration=60.0)
    assert min(paper) < 0.2 and max(paper) > 0.85 and 0.4 < np.mean(paper) < 0.7
    raw["scenario"].update(delay_model="constant", delay_max=0.5)
    const = floor.gps_ages(P.from_dict(raw, "constant"), duration=30.0)
    assert all(0.5 - 1e-9 <= a <= 0.6 + 1e-9 for a in const)      # the delay, plus up to one GPS period


def test_floor_command_prints_the_table_and_rejects_a_bad_file(tmp_path):
    r = subprocess.run([sys.executable, "-m", "mavctl", "floor", "--params", SITL, "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "position RMS floor" in r.stdout and (tmp_path / "floor.json").exists()
    rows = [ln for ln in r.stdout.splitlines() if ln.startswith("| x ") or ln.startswith("| y ")]
    assert len(rows) == 4
    bad = tmp_path / "bad.toml"
    bad.write_text("[sensors]\ngps_noise = -1\n")
    r = subprocess.run([sys.executable, "-m", "mavctl", "floor", "--params", str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "gps_noise" in r.stderr and "Traceback" not in r.stderr


def test_a_simulated_lqg_flight_has_the_floors_rms_and_torque():
    """simulate (each 10 Hz fix fused once as it arrives, a time-varying
    Kalman predictor) against Floor (the fixes spread over every step, the
    ages averaged): a constant 0.5 s delay, one 300 s flight."""
    raw = P.read_raw(SITL)
    raw["scenario"].update(delay_model="constant", delay_max=0.5)
    p = P.from_dict(raw, "constant 0.5 s")
    m = floor.AxisModel.from_params(p)
    pt = floor.Floor(m).at(1e-4)
    _, rms, torque = floor.simulate(p, 1e-4, seed=2, seconds=300.0, disturbance="process")
    print("floor", pt.pos_rms, pt.torque_rms, "simulated", rms, torque)
    assert abs(rms / pt.pos_rms - 1.0) < 0.08 and abs(torque / pt.torque_rms - 1.0) < 0.05

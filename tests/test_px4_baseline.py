"""The PX4 position-control baseline (mavctl/control/px4.py).

Closed-loop tests fly a point mass: p'' = eq. 3 (commanded attitude, thrust) - g + d,
with the inner loop taken as perfect (the measured attitude is the last setpoint),
Euler at 1 kHz, control at 100 Hz, positions sampled at 30 Hz and delivered late.
"""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mavctl.control.cascade import Cascade, OuterOutput, kind
from mavctl.control.observers import DelayObserver
from mavctl.control.position import PositionOutput, attitude_to_virtual
from mavctl.control.px4 import Px4PositionGains, Px4PositionLoop
from mavctl.control.reference import RefPoint
from mavctl.params import load

PARAMS = load(Path(__file__).resolve().parents[1] / "params" / "paper.toml")
CFG, VEH = PARAMS.controller, PARAMS.vehicle
YAW = math.pi / 3
RAW = replace(kind("c3"), delay_observer=False)     # newest raw sample, no compensation
OBS = kind("c3")                                     # delay observer, no disturbance observer


def hold(p, yaw=YAW):
    return lambda t: RefPoint(np.asarray(p, float), np.zeros(3), np.zeros(3), yaw)


def fly(loop, ref, T, d=(0.0, 0.0, 0.0), delay=0.3, p0=(0.0, 0.0, 1.0), gps_hz=30.0):
    """Returns per control step: t, true position (3), setpoint phi, theta, thrust,
    observer position (3), true velocity (3)."""
    m, g = VEH.mass_kg, VEH.gravity_m_s2
    d = np.asarray(d, float)
    p, v = np.asarray(p0, float).copy(), np.zeros(3)
    att = (0.0, 0.0, YAW)
    loop.reset(0.0, p, v, att)
    queue, n_gps, h = [], 0, 0.001
    rows = []
    for k in range(int(round(T / 0.01)) + 1):
        t = k * 0.01
        while queue and queue[0][0] + delay <= t + 1e-12:
            loop.add_position_sample(*queue.pop(0))
        o = loop.update(t, ref(t), att, v.copy())
        att = (float(o.attitude_sp[0]), float(o.attitude_sp[1]), YAW)
        rows.append((t, *p, att[0], att[1], o.thrust_n, *o.observer.pos, *v))
        for j in range(10):
            tj = t + j * h
            if tj * gps_hz >= n_gps - 1e-9:
                queue.append((tj, p.copy()))
                n_gps += 1
            a = attitude_to_virtual(*att, o.thrust_n, m) - np.array([0.0, 0.0, g]) + d
            p, v = p + h * v, v + h * a
    return np.array(rows)


def test_defaults_are_px4s():
    # PX4-Autopilot src/modules/mc_pos_control/multicopter_position_control_gain_params.c
    # (and .yaml): MPC_XY_P 0.95, MPC_Z_P 1.0, MPC_XY_VEL_P/I/D_ACC 1.8/0.4/0.2,
    # MPC_Z_VEL_P/I/D_ACC 4.0/2.0/0.0; multicopter_position_control_limits_params.yaml:
    # MPC_XY_VEL_MAX 12, MPC_Z_VEL_MAX_UP 3, MPC_Z_VEL_MAX_DN 1.5, MPC_TILTMAX_AIR 45 deg;
    # multicopter_position_control_params.yaml: MPC_THR_XY_MARG 0.3, MPC_VELD_LP 5 Hz.
    g = Px4PositionGains.px4_defaults()
    assert (g.xy_p, g.z_p) == (0.95, 1.0)
    assert (g.xy_vel_p, g.xy_vel_i, g.xy_vel_d) == (1.8, 0.4, 0.2)
    assert (g.z_vel_p, g.z_vel_i, g.z_vel_d) == (4.0, 2.0, 0.0)
    assert (g.xy_vel_max, g.z_vel_max_up, g.z_vel_max_dn) == (12.0, 3.0, 1.5)
    assert g.tilt_max == pytest.approx(math.radians(45.0))
    assert (g.thr_xy_margin, g.veld_lp_hz) == (0.3, 5.0)
    # the loop flies PX4's gains with the tilt limit every controller here shares
    assert Px4PositionLoop(CFG, VEH, OBS).gains == replace(g, tilt_max=CFG.max_tilt_rad)
    with pytest.raises(ValueError):
        replace(g, xy_vel_p=0.0)
    with pytest.raises(ValueError):
        replace(g, tilt_max=math.nan)


def test_integrator_removes_a_constant_disturbance():
    """PX4's velocity I term: no steady-state error under a constant unknown
    acceleration, with late positions (0.3 s) used as they come."""
    d = (0.05, -0.03, 0.2)
    loop = Px4PositionLoop(CFG, VEH, RAW)
    r = fly(loop, hold([0.0, 0.0, 1.0]), 30.0, d=d)
    err = np.linalg.norm(r[:, 1:4] - [0.0, 0.0, 1.0], axis=1)
    assert err.max() > 0.01                      # the disturbance did push it off
    assert err[r[:, 0] >= 20.0].max() < 1e-3
    np.testing.assert_allclose(loop.vel_int, -np.asarray(d), atol=1e-3)   # the I term holds -d


def test_on_the_delay_observer_the_estimate_converges_and_the_bias_is_eq18s():
    """With d_hat = 0 in eq. 18 (no disturbance observer) a constant d biases
    the position estimate by d / (k2 + k1 c); the integrator still drives the
    estimate to the setpoint, so the true position settles off by that bias."""
    d = np.array([0.05, -0.03, 0.2])
    loop = Px4PositionLoop(CFG, VEH, OBS)
    r = fly(loop, hold([0.0, 0.0, 1.0]), 30.0, d=d)
    late = r[:, 0] >= 20.0
    est_err = np.linalg.norm(r[late, 7:10] - [0.0, 0.0, 1.0], axis=1)
    assert est_err.max() < 1e-3
    bias = d / (CFG.delay_k2 + CFG.delay_k1 * np.asarray(VEH.drag_lin) / VEH.mass_kg)
    np.testing.assert_allclose(r[-1, 1:4] - [0.0, 0.0, 1.0], bias, rtol=0.02, atol=1e-3)


def linear_step(T, h=0.001):
    """PX4's x loop on an ideal double integrator, continuous time: the response
    the default gains stand for (P, PID on velocity, D through the 5 Hz filter)."""
    gn = Px4PositionGains.px4_defaults()
    wc = 2.0 * math.pi * gn.veld_lp_hz
    p = v = i = ad = 0.0
    out = []
    for k in range(int(round(T / h)) + 1):
        if k % 10 == 0:
            out.append(p)
        e_v = gn.xy_p * (1.0 - p) - v
        a = gn.xy_vel_p * e_v + i - gn.xy_vel_d * ad
        p, v, i, ad = p + h * v, v + h * a, i + h * gn.xy_vel_i * e_v, ad + h * wc * (a - ad)
    return np.array(out)


@pytest.mark.parametrize("delay", [0.0, 0.3, 1.0])
def test_step_of_one_metre_in_x(delay):
    loop = Px4PositionLoop(CFG, VEH, OBS)
    r = fly(loop, hold([1.0, 0.0, 1.0]), 20.0, delay=max(delay, 0.01))
    t, x = r[:, 0], r[:, 1]
    assert np.all(np.isfinite(r))
    overshoot = x.max() - 1.0
    outside = np.nonzero(np.abs(x - 1.0) > 0.05)[0]
    settle = t[outside[-1] + 1]
    assert 0.05 < overshoot < 0.2
    assert settle < 10.0
    assert abs(x[-1] - 1.0) < 0.005
    assert np.abs(r[:, 2]).max() < 1e-3 and np.abs(r[:, 3] - 1.0).max() < 1e-3   # no cross-coupling
    lin = linear_step(20.0)                     # the delay observer makes the delay invisible
    assert abs(overshoot - (lin.max() - 1.0)) < 0.02
    assert np.abs(x - lin).max() < 0.03


def test_outputs_stay_within_the_limits():
    rng = np.random.default_rng(7)
    tmax = VEH.thrust_max_n
    for gains in (Px4PositionGains.px4_defaults(),
                  replace(Px4PositionGains.px4_defaults(), tilt_max=CFG.max_tilt_rad)):
        loop = Px4PositionLoop(CFG, VEH, OBS, gains)
        loop.reset(0.0, [0.0, 0.0, 1.0])
        for k in range(1, 2000):
            ref = RefPoint(rng.uniform(-50, 50, 3), rng.uniform(-20, 20, 3), rng.uniform(-40, 40, 3),
                           float(rng.uniform(-math.pi, math.pi)))
            att = rng.uniform(-0.5, 0.5, 3) * [1, 1, 2 * math.pi]
            o = loop.update(0.01 * k, ref, att, rng.uniform(-15, 15, 3))
            assert isinstance(o, OuterOutput) and isinstance(o.law, PositionOutput)
            tilt = math.acos(math.cos(o.attitude_sp[0]) * math.cos(o.attitude_sp[1]))
            assert tilt <= gains.tilt_max + 1e-9
            assert 0.0 < o.thrust_n <= tmax + 1e-9
            assert o.law.u_virtual[2] >= CFG.uz_min - 1e-9 or o.thrust_n >= tmax - 1e-9
            assert abs(loop.vel_int[2]) <= VEH.gravity_m_s2 + 1e-12
            assert np.all(np.isfinite(o.attitude_sp)) and np.all(o.d_hat == 0.0)
            assert np.linalg.norm(loop.vel_sp[:2]) <= gains.xy_vel_max + 1e-9
            assert -gains.z_vel_max_dn - 1e-9 <= loop.vel_sp[2] <= gains.z_vel_max_up + 1e-9
    # a far step: the vehicle cruises at about MPC_XY_VEL_MAX (the I term, which
    # tracked the tilt limit while accelerating, leaves ~5 % that decays slowly)
    r = fly(Px4PositionLoop(CFG, VEH, RAW), hold([200.0, 0.0, 1.0]), 40.0, delay=0.01)
    cruise = (r[:, 1] > 60.0) & (r[:, 1] < 160.0)
    assert np.all((r[cruise, 10] > 11.5) & (r[cruise, 10] < 13.0))
    assert abs(r[-1, 1] - 200.0) < 0.5
    assert r[:, 6].max() <= tmax + 1e-9


def test_non_finite_inputs_raise():
    loop = Px4PositionLoop(CFG, VEH, OBS)
    with pytest.raises(RuntimeError):
        loop.update(0.0, hold([0, 0, 1])(0.0), (0, 0, 0))
    with pytest.raises(ValueError):
        loop.reset(0.0, [0.0, math.nan, 1.0])
    loop.reset(0.0, [0.0, 0.0, 1.0])
    good = hold([0.0, 0.0, 1.0])(0.0)
    nan3 = np.array([0.0, math.nan, 0.0])
    bad = [dict(ref=RefPoint(nan3, good.vel, good.acc, 0.0)),
           dict(ref=RefPoint(good.pos, np.full(3, math.inf), good.acc, 0.0)),
           dict(ref=RefPoint(good.pos, good.vel, nan3, 0.0)),
           dict(ref=RefPoint(good.pos, good.vel, good.acc, math.nan)),
           dict(attitude=(0.0, math.nan, 0.0)),
           dict(velocity=nan3),
           dict(t=math.nan)]
    for b in bad:
        args = dict(t=0.01, ref=good, attitude=(0.0, 0.0, 0.0), velocity=np.zeros(3)) | b
        with pytest.raises(ValueError):
            loop.update(**args)
    with pytest.raises(ValueError):
        loop.add_position_sample(0.0, nan3)
    with pytest.raises(ValueError):
        loop.commit(math.nan)
    o = loop.update(0.01, good, (0.0, 0.0, 0.0), np.zeros(3))     # still usable afterwards
    assert np.all(np.isfinite(o.attitude_sp)) and math.isfinite(o.thrust_n)


def test_drops_in_for_the_outer_loop():
    loop = Px4PositionLoop(CFG, VEH, OBS)
    assert loop.t is None and loop.samples == 0 and isinstance(loop.obs, DelayObserver)
    cas = Cascade(CFG, VEH, kind("c4"))
    cas.outer = loop
    cas.reset(0.0, [0.0, 0.0, 1.0], (0.0, 0.0, 0.0))
    assert loop.add_position_sample(0.0, [0.0, 0.0, 1.0]) and loop.samples == 1
    U, o, _ = cas.update(0.01, hold([0.0, 0.0, 1.0], 0.0)(0.01), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                         velocity=np.zeros(3))
    assert loop.t == 0.01 and o.thrust_n == pytest.approx(VEH.mass_kg * VEH.gravity_m_s2, rel=1e-3)
    assert np.all(np.isfinite(U)) and np.all(np.isnan(o.law.S_hat))
    assert loop.raw_pos is not None

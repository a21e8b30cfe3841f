"""Eq. 4 / eq. 3, the sliding laws (eq. 28-31, 39-41), the command filter."""

import math

import numpy as np
import pytest

from mavctl.control.attitude import AttitudeGains, AttitudeLaw, Surface, nftsmc_gamma, surface
from mavctl.control.filters import BandwidthSchedule, CommandFilter
from mavctl.control.position import PositionGains, PositionLaw, attitude_to_virtual, virtual_to_attitude
from mavctl.control.util import sig

GAINS = AttitudeGains(np.full(3, 2.0), np.full(3, 10.0), np.full(3, 0.2), 7, 9, 0.01, 0.05)


def test_eq4_then_eq3_returns_the_virtual_inputs():
    rng = np.random.default_rng(0)
    for _ in range(500):
        u = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(0.5, 20)])
        psi = rng.uniform(-math.pi, math.pi)
        phi, theta, u4 = virtual_to_attitude(u, psi, 2.0)       # eq. 4
        np.testing.assert_allclose(attitude_to_virtual(phi, theta, psi, u4, 2.0), u, atol=1e-9)  # eq. 3


def test_eq4_refuses_a_non_positive_uz():
    with pytest.raises(ValueError, match="U_z > 0"):
        virtual_to_attitude((0.0, 0.0, 0.0), 0.0, 2.0)


def test_sig_is_odd_and_finite_for_negative_bases():
    x = np.linspace(-2, 2, 41)
    np.testing.assert_allclose(sig(x, 7 / 9), -sig(-x, 7 / 9))
    assert np.all(np.isfinite(sig(x, 0.3)))
    assert sig(0.0, 0.5) == 0.0


def test_eq30_switches_the_exponent_between_varsigma_and_one():
    e = np.array([0.0, 0.005, 0.01, 0.011, 0.5, 0.999, 1.0, 2.0, -0.5])
    np.testing.assert_allclose(nftsmc_gamma(e, 7, 9, 0.01), [1, 1, 1, 7 / 9, 7 / 9, 7 / 9, 1, 1, 7 / 9])
    # the jump of S where |e| crosses varsigma is lambda (varsigma^(p/q) - varsigma) (SPEC 5)
    below, _ = surface(Surface.NFTSMC, np.full(3, 0.01), np.zeros(3), GAINS)
    above, _ = surface(Surface.NFTSMC, np.full(3, 0.01 + 1e-12), np.zeros(3), GAINS)
    np.testing.assert_allclose(above - below, 2.0 * (0.01 ** (7 / 9) - 0.01), rtol=1e-6)


@pytest.mark.parametrize("kind", list(Surface))
def test_attitude_law_stays_finite_as_e_goes_to_zero_with_nonzero_e_dot(kind):
    law = AttitudeLaw(kind, GAINS, [1.25, 1.25, 2.5], [0.012] * 3, 0.2, [1e9] * 3)
    outs = []
    for e in [1e-1, 1e-3, 1e-6, 1e-12, 0.0, -1e-12, -1e-6]:
        o = law.update([e, e, e], [0.5, -0.5, 0.3], np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
        assert np.all(np.isfinite(o.torque_raw_nm)), (kind, e)
        outs.append(o.torque_raw_nm)
    if kind is Surface.NFTSMC:
        # below varsigma the NFTSMC is the linear SMC exactly (SPEC 5)
        smc = AttitudeLaw(Surface.SMC, GAINS, [1.25, 1.25, 2.5], [0.012] * 3, 0.2, [1e9] * 3)
        o = smc.update([1e-6] * 3, [0.5, -0.5, 0.3], np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
        np.testing.assert_allclose(outs[2], o.torque_raw_nm)


@pytest.mark.parametrize("kind", list(Surface))
def test_attitude_law_makes_S_decay_at_rate_K_on_the_nominal_plant(kind):
    # With eta = 0 and a perfect model, eq. 31 gives S' = -K S (eq. 35 without d~).
    g = AttitudeGains(np.full(3, 2.0), np.full(3, 4.0), np.full(3, 1e-9), 7, 9, 0.01, 0.05)
    I, c = np.array([1.25, 1.25, 2.5]), np.array([0.012] * 3) * 0.2
    law = AttitudeLaw(kind, g, I, c / 0.2, 0.2, [1e9] * 3)
    x, xd, dt = np.array([0.3, -0.2, 0.4]), np.zeros(3), 1e-4
    S0 = None
    for k in range(int(0.25 / dt)):
        o = law.update(x, xd, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
        if S0 is None:
            S0 = o.S.copy()
        xdd = o.torque_raw_nm / I - c / I * xd
        x, xd = x + dt * xd, xd + dt * xdd
    o = law.update(x, xd, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(o.S / S0, math.exp(-4.0 * 0.25), rtol=0.03)


def test_position_law_cancels_the_model_and_respects_its_limits():
    law = PositionLaw(PositionGains(np.ones(3), np.full(3, 2.0)), 2.0, 9.8, [0.01] * 3, 39.2, 0.35, 2.0)
    # on the reference with no disturbance: hover thrust, level attitude
    o = law.update(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), 0.3)
    assert o.thrust_n == pytest.approx(2.0 * 9.8)
    assert abs(o.phi_d) < 1e-12 and abs(o.theta_d) < 1e-12
    # far from it: the tilt and thrust limits hold and nothing is NaN
    o = law.update(np.array([50.0, -40.0, -30.0]), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3),
                   np.zeros(3), 1.0)
    tilt = math.acos(math.cos(o.phi_d) * math.cos(o.theta_d))
    assert tilt <= 0.35 + 1e-9 and o.thrust_n <= 39.2 + 1e-9
    # the sign: a vehicle north of its reference is sent south (theta_d < 0 at psi = 0)
    o = law.update(np.array([0.1, 0.0, 0.0]), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), 0.0)
    assert o.theta_d < 0.0 and o.u_virtual[0] < 0.0


def test_command_filter_derivatives_of_a_ramp_converge_to_its_slope():
    f = CommandFilter([40.0, 40.0, 40.0])
    f.reset(np.zeros(3))
    for k in range(1, 201):
        r, rd, rdd = f.update(0.01, np.array([0.1, -0.2, 0.3]) * k * 0.01)
    # the input is a held staircase, so r' ripples within each step about the slope
    np.testing.assert_allclose(rd, [0.1, -0.2, 0.3], rtol=0.02)
    np.testing.assert_allclose(rdd, 0.0, atol=1e-6)
    # lag behind the ramp: 2 zeta / w, less half a step (update() holds the new
    # input over the step that leads to it)
    slope = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(slope * 2.0 - r, slope * (2 / 40 - 0.01 / 2), rtol=0.02)


def test_command_filter_is_stable_at_any_step():
    f = CommandFilter([400.0] * 3)
    f.reset(np.zeros(3))
    for _ in range(100):
        r, rd, _ = f.update(0.05, np.ones(3))
    np.testing.assert_allclose(r, 1.0, atol=1e-9)


def test_the_bandwidth_schedule_keeps_omega_squared_times_the_noise_at_the_budget():
    # white setpoint noise of std s at 100 Hz: q = mean of (change)^2 per second
    # = 2 s^2 * 100, and omega = (budget / q)^(1/4) on the schedule's grid
    rng = np.random.default_rng(1)
    for s in (0.002, 0.004, 0.008):
        sch = BandwidthSchedule(18.0, 2.0, 40.0)
        assert sch.reset(0.0, 0.0) == 2.0                       # it starts at omega_min
        for k in range(6000):
            w = sch.update(0.01, float(rng.normal(0, s)), float(rng.normal(0, s)))
            assert w <= 2.0 + sch.RISE * 0.01 * (k + 1) + 1e-9  # and rises slowly
        # the larger of two squared normal draws has mean 1 + 2/pi times theirs
        q_white = (1 + 2 / math.pi) * 2 * s * s * 100.0
        expect = (18.0 / q_white) ** 0.25
        assert expect - 0.5 <= w <= expect * 1.03, (s, w, expect)
    # the same noise at 250 Hz with setpoints held 2.5 steps measures the same q
    sch = BandwidthSchedule(18.0, 2.0, 40.0)
    sch.reset(0.0, 0.0)
    held = [0.0, 0.0]
    for k in range(7500):
        if k % 5 in (0, 2):
            held = [float(rng.normal(0, 0.004)), float(rng.normal(0, 0.004))]
        sch.update(0.004, *held)
    assert abs(sch.q / ((1 + 2 / math.pi) * 2 * 0.004 ** 2 * 100.0) - 1.0) < 0.2
    # no noise: the top; a step is not noise for long
    sch = BandwidthSchedule(18.0, 2.0, 10.0)
    sch.reset(0.0, 0.0)
    for _ in range(4000):
        w = sch.update(0.01, 0.1, 0.1)
    assert w == 10.0


def test_a_command_filter_given_a_new_bandwidth_keeps_its_state():
    f = CommandFilter([5.0, 5.0, 5.0])
    f.reset([0.1, 0.2, 0.3], [0.01, 0.02, 0.03])
    f.set_roll_pitch_omega(7.0)
    assert f.w.tolist() == [7.0, 7.0, 5.0]
    np.testing.assert_array_equal(f.r, [0.1, 0.2, 0.3])
    r, rd, _ = f.update(0.01, np.array([0.1, 0.2, 0.3]))
    assert np.all(np.isfinite(r)) and abs(r[0] - 0.1) < 1e-3


def test_the_saturated_surface_closes_a_large_error_at_lambda_times_max_error():
    # on a double integrator with d known: far away, S = e' + lambda e_max sign(e)
    # is reached and the speed is lambda e_max; near, eq. 39-41 as printed
    lam, K, e_max = 1.4, 2.6, 0.3
    law = PositionLaw(PositionGains(np.full(3, lam), np.full(3, K), e_max), 2.0, 9.8, [0.0] * 3, 1e3, 1.5, 0.1)
    free = PositionLaw(PositionGains(np.full(3, lam), np.full(3, K)), 2.0, 9.8, [0.0] * 3, 1e3, 1.5, 0.1)
    near = law.update([0.1, 0.0, 0.0], [0.2, 0.0, 0.0], np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), 0.0)
    same = free.update([0.1, 0.0, 0.0], [0.2, 0.0, 0.0], np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), 0.0)
    np.testing.assert_allclose(near.u_raw, same.u_raw)
    p, v, dt, speeds = -3.0, 0.0, 1e-3, []
    for _ in range(int(20 / dt)):
        out = law.update([p, 0.0, 0.0], [v, 0.0, 0.0], np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), 0.0)
        v += dt * out.u_raw[0]
        p += dt * v
        speeds.append(v)
    assert max(speeds) <= lam * e_max * 1.01 and abs(p) < 1e-3
    assert abs(np.median([s for s in speeds[5000:8000]]) - lam * e_max) < 0.01     # the cruise on S = 0


def test_the_command_filter_keeps_few_discretisations_when_every_step_differs():
    f = CommandFilter([5.0, 5.0, 5.0])
    for k in range(500):
        f.update(0.01 + 1e-6 * k, np.array([0.1, 0.0, 0.0]))     # a jittery link: no two steps alike
    assert len(f._cache) <= 64


def test_the_lead_prediction_takes_the_share_of_d_hat_that_lead_dob_gives_each_axis():
    # the same flight inputs to two outer loops, one with d_hat in the prediction over the
    # link's lead on every axis, one on z only: the predicted velocity the law acts on
    # (e_hat' = v_pred - v_d) differs by d_hat * lead on x and y, and not at all on z
    from dataclasses import replace

    from mavctl import params as P
    from mavctl.control.cascade import OuterLoop, kind
    from mavctl.control.reference import make
    p = P.load("params/sitl.toml")
    ref = make("infinity", p.scenario.yaw)
    loops = [OuterLoop(replace(p.controller, lead_dob=np.array(w)), p.vehicle, kind("c4"))
             for w in ([1.0, 1.0, 1.0], [0.0, 0.0, 1.0])]
    rng = np.random.default_rng(4)
    for lp in loops:
        lp.reset(0.0, ref.at(0.0).pos, np.zeros(3), (0.0, 0.0, 0.5))
    lead = 0.06
    for k in range(1, 200):
        t = 0.01 * k
        att, vel = (0.02 * rng.standard_normal(3) + [0.0, 0.0, 0.5]), 0.1 * rng.standard_normal(3)
        if k % 10 == 0:
            y = ref.at(t - 0.3).pos + 0.01 * rng.standard_normal(3)
            for lp in loops:
                lp.add_position_sample(t - 0.3, y)
        full, z_only = (lp.update(t, ref.at(t + lead), att, vel, lead) for lp in loops)
        d = full.floats("d_hat")
        assert d == z_only.floats("d_hat")              # the observers are not touched
        for lp in loops:                                # the same thrust sent by both, so they stay together
            lp.commit(full.thrust_n)
        dv = np.array(full.law.floats("e_hat_dot")) - np.array(z_only.law.floats("e_hat_dot"))
        np.testing.assert_allclose(dv, [d[0] * lead, d[1] * lead, 0.0], rtol=1e-9, atol=1e-12)
    assert abs(d[0]) > 1e-3 and abs(d[1]) > 1e-3     # the disturbance estimate is not trivially zero

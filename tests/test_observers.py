"""Eq. 7/8 (disturbance observers) and eq. 17-20 (delay observer), each
checked against a property that can be computed."""

import math

import numpy as np
import pytest

from mavctl.control.observers import (DelayObserver, DisturbanceObserver, RampDisturbanceObserver, delay_margin_s,
                                      make_position_dob)


def test_disturbance_observer_error_decays_like_exp_minus_L_t():
    # given x2' = a_known + d with a constant, unknown d (eq. 9), sampled every dt
    L, d, dt = np.array([5.0, 10.0, 20.0]), np.array([0.3, -0.2, 0.1]), 1e-4
    dob = DisturbanceObserver(L)
    x2 = np.zeros(3)
    dob.reset(x2)
    a_known = np.array([1.0, -2.0, 0.5])
    err = [np.abs(d - dob.d_hat)]
    for _ in range(int(0.5 / dt)):
        x2 = x2 + dt * (a_known + d)          # exact for a held input
        dob.update(dt, x2, a_known)
        err.append(np.abs(d - dob.d_hat))
    err = np.array(err)
    for t in (0.05, 0.1, 0.2):
        k = int(round(t / dt))
        # eq. 13/14: d~(t) = d~(t0) e^(-L (t - t0)); Euler at L dt <= 2e-3 is within 1 %
        np.testing.assert_allclose(err[k] / err[0], np.exp(-L * t), rtol=0.01, atol=1e-12)


def test_disturbance_observer_is_exact_on_a_slow_sine_up_to_its_lag():
    # d = 0.1 cos t: a first-order observer leaves |d~| = 0.1 / sqrt(1 + L^2)
    L, dt = 30.0, 1e-3
    dob = DisturbanceObserver([L] * 3)
    dob.reset(np.zeros(3))
    v, errs = 0.0, []
    for k in range(int(20 / dt)):
        t = k * dt
        v += 0.1 * (math.sin(t + dt) - math.sin(t))            # x2' = d exactly
        dob.update(dt, [v] * 3, np.zeros(3))
        if t > 10:
            errs.append(abs(dob.d_hat[0] - 0.1 * math.cos(t + dt)))
    assert max(errs) == pytest.approx(0.1 / math.sqrt(1 + L * L), rel=0.05)


def _run_delay_observer(kn, delay_fn, T=40.0, dt=0.01, gps_period=1 / 30, seed=3, init_err=0.5):
    """Plant p'' = u (known), p(t) = sin(0.3 t) on each axis; the observer
    gets p(t_k) at t_k + sigma_k.  Returns times and |p - p_hat| (max over axes)."""
    rng = np.random.default_rng(seed)
    p = lambda t: np.sin(0.3 * t) * np.array([1.0, 0.5, 0.2])
    v = lambda t: 0.3 * np.cos(0.3 * t) * np.array([1.0, 0.5, 0.2])
    a = lambda t: -0.09 * np.sin(0.3 * t) * np.array([1.0, 0.5, 0.2])
    obs = DelayObserver([2 * kn] * 3, [kn * kn] * 3, [0.0] * 3, [0.0] * 3, history_s=2.5)
    obs.reset(0.0, p(0.0) + init_err, v(0.0))
    pending, next_sample, errs, ts = [], 0.0, [], []
    for k in range(int(T / dt)):
        t = k * dt
        while next_sample <= t + 1e-12:
            pending.append((next_sample + delay_fn(rng), next_sample))
            next_sample += gps_period
        for rel, ts_ in sorted([q for q in pending if q[0] <= t + 1e-12]):
            obs.add_sample(ts_, p(ts_))
        pending = [q for q in pending if q[0] > t + 1e-12]
        obs.update(dt, a(t), np.zeros(3))
        ts.append(t + dt)
        errs.append(np.max(np.abs(obs.pos - p(t + dt))))
    return np.array(ts), np.array(errs), obs


def test_delay_observer_error_goes_to_zero_with_random_delay_in_0_1():
    t, e, obs = _run_delay_observer(0.6, lambda rng: rng.uniform(0.0, 1.0))
    assert e[0] > 0.4
    assert np.max(e[t > 30]) < 2e-3 * e[0] / 0.5 + 1e-3
    assert np.max(e[t > 30]) < np.max(e[(t > 5) & (t < 10)])   # still shrinking
    assert obs.superseded > 0            # samples did arrive out of order


def test_delay_observer_with_constant_delay_beyond_its_margin_diverges():
    kn = 1.0
    tau = delay_margin_s(2 * kn, kn * kn)
    assert tau == pytest.approx(0.6475 / kn, rel=1e-3)            # closed form of eq. 18's margin
    _, e_in, _ = _run_delay_observer(kn, lambda rng: 0.75 * tau, T=60.0, gps_period=0.01)
    _, e_out, _ = _run_delay_observer(kn, lambda rng: 1.3 * tau, T=60.0, gps_period=0.01)
    assert e_in[-1] < 1e-3
    assert e_out[-1] > 1.0


def test_delay_observer_reads_its_own_history_at_any_sample_time():
    obs = DelayObserver([1.2] * 3, [0.36] * 3, [0.0] * 3, [0.0] * 3, history_s=1.5)
    obs.reset(0.0, [0.0, 0.0, 0.0], [1.0, 2.0, 3.0])
    for _ in range(100):
        obs.update(0.01, np.zeros(3), np.zeros(3))
    # no measurement: p_hat = v t, so the history at 0.555 s is v * 0.555
    np.testing.assert_allclose(obs.estimate_at(0.555), [0.555, 1.11, 1.665], rtol=1e-9)
    assert obs.estimate_at(1.5) is None                           # the future
    assert obs.add_sample(0.9, [0.9, 1.8, 2.7])
    assert not obs.add_sample(0.8, [0.0, 0.0, 0.0])               # older than the one held
    assert not obs.add_sample(-1.0, [0.0, 0.0, 0.0])              # older than the history
    st = obs.update(0.01, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(st.innovation, 0.0, atol=1e-12)    # the sample agrees with history
    assert st.sigma_s == pytest.approx(0.1)


def test_outer_loop_crosses_a_stall_without_losing_its_clock():
    # a 3 s gap between updates (a stalled link): afterwards samples stamped
    # with the vehicle's time must still be taken, not refused as "future"
    from mavctl.control.cascade import OuterLoop, kind
    from mavctl.control.reference import Hover
    from mavctl.params import load
    P = load("params/paper.toml")
    ol = OuterLoop(P.controller, P.vehicle, kind("c4"))
    ol.reset(0.0, [0.0, 0.0, 1.0])
    ref = Hover(pos=(0.0, 0.0, 1.0)).at(0.0)
    ol.update(0.01, ref, (0.0, 0.0, 0.0), np.zeros(3))
    ol.update(3.01, ref, (0.0, 0.0, 0.0), np.zeros(3))
    assert ol.obs.t == pytest.approx(3.01)
    assert ol.add_position_sample(2.9, [0.0, 0.0, 1.0])
    out = ol.update(3.02, ref, (0.0, 0.0, 0.0), np.zeros(3))
    assert np.all(np.isfinite(out.attitude_sp)) and math.isfinite(out.thrust_n)


def test_the_current_velocity_gain_and_bias_estimate_remove_a_constant_velocity_bias():
    """Departure of eq. 18 (kv, kb): a vehicle at rest whose published velocity
    is off by b, positions 0.5 s late at 10 Hz: b_hat -> b and p_hat -> p."""
    from mavctl.control.observers import DelayObserver
    b = np.array([0.03, -0.02, 0.01])
    obs = DelayObserver([1.0] * 3, [0.25] * 3, np.zeros(3), np.array([0, 0, 9.8]), 2.0, kv=15.0, kb=0.35)
    obs.reset(0.0, np.zeros(3))
    dt = 0.01
    for k in range(6000):
        t = k * dt
        if k % 10 == 0 and t >= 0.5:
            obs.add_sample(t - 0.5, np.zeros(3))             # the truth: at rest at the origin
        st = obs.update(dt, np.array([0, 0, 9.8]), np.zeros(3), v_meas=b)
    assert np.allclose(obs.bias, b, atol=1e-4)
    assert np.all(np.abs(st.pos) < 1e-3) and np.all(np.abs(st.vel) < 1e-3)
    # without kb the same bias leaves the estimate off by about b / k1
    obs = DelayObserver([1.0] * 3, [0.25] * 3, np.zeros(3), np.array([0, 0, 9.8]), 2.0, kv=15.0, kb=0.0)
    obs.reset(0.0, np.zeros(3))
    for k in range(6000):
        t = k * dt
        if k % 10 == 0 and t >= 0.5:
            obs.add_sample(t - 0.5, np.zeros(3))
        st = obs.update(dt, np.array([0, 0, 9.8]), np.zeros(3), v_meas=b)
    assert np.allclose(st.pos, b / (1.0 + 0.25 / 15.0), rtol=0.05)


def _biased_at_rest(sigma: float, compensate: bool, k1=2.0, kb=1.0, T=30.0):
    """A vehicle at rest whose published velocity is off by b; positions
    sigma late at 100 Hz.  Returns max(|p_hat|, |b_hat - b|) per step."""
    b = np.array([0.03, -0.02, 0.01])
    obs = DelayObserver([k1] * 3, [k1 * k1 / 4] * 3, np.zeros(3), np.array([0, 0, 9.8]), sigma + 1.0,
                        kv=15.0, kb=kb, compensate=compensate)
    obs.reset(0.0, np.zeros(3))
    dt, errs = 0.01, []
    for k in range(int(T / dt)):
        if k * dt >= sigma:
            obs.add_sample(k * dt - sigma, np.zeros(3))
        st = obs.update(dt, np.array([0, 0, 9.8]), np.zeros(3), v_meas=b)
        errs.append(max(np.abs(st.pos).max(), np.abs(obs.bias - b).max()))
    return np.array(errs)


@pytest.mark.parametrize("sigma", [0.5, 1.0])
def test_the_compensated_innovation_decays_as_its_characteristic_polynomial_says(sigma):
    """Departure (compensate): e' = -b~ - k1 i~, b~' = kb i~, i~ = e + b~ sigma,
    i.e. s^2 + (k1 - kb sigma) s + kb.  k1 = 2, kb = 1: the slowest root has
    real part -0.75 at sigma = 0.5 s and -0.5 at 1 s (the fast kv loop makes it
    a little slower)."""
    e = _biased_at_rest(sigma, True)
    rate = math.log(e[2500] / e[1000]) / 15.0
    slowest = max(np.roots([1.0, 2.0 - sigma, 1.0]).real)
    assert rate == pytest.approx(slowest, rel=0.15)


def test_the_compensated_innovation_is_stable_below_k1_over_kb_where_eq_18_is_not():
    assert delay_margin_s(2.0, 1.0, 15.0) < 1.0            # eq. 18 with these gains: margin 0.76 s
    assert _biased_at_rest(1.0, False)[-1] > 1.0           # ... so a 1 s delay diverges
    assert _biased_at_rest(1.5, True)[-1] < 1e-4           # compensated: stable up to k1 / kb = 2 s
    assert _biased_at_rest(2.5, True)[-1] > 1.0            # and unstable beyond it


def test_the_ramp_observer_follows_a_ramp_with_no_steady_error_and_decays_like_t2_exp_minus_w_t():
    # x2' = a_known + d with d = d0 + r t: the ramp model's error has the
    # polynomial (s + w)^3, so e(t) ~ t^2 e^(-w t) and no steady error; eq. 8
    # with L = 3 w (the same high-frequency gain l1) is left r / L behind
    w, dt, r = 5.0, 1e-4, np.array([0.2, -0.1, 0.05])
    ramp, eq8 = RampDisturbanceObserver(w), DisturbanceObserver([3 * w] * 3)
    x2 = np.zeros(3)
    ramp.reset(x2)
    eq8.reset(x2)
    a_known = np.array([0.5, 0.0, -1.0])
    errs = []
    for k in range(int(6.0 / dt)):
        d = 0.3 + r * ((k + 0.5) * dt)          # the mean over the step
        x2 = x2 + dt * (a_known + d)
        ramp.update(dt, x2, a_known)
        eq8.update(dt, x2, a_known)
        errs.append(np.abs(d - ramp.d_hat))
    errs = np.array(errs)
    assert np.all(errs[-1] <= 3 * np.abs(r) * dt)            # a few steps of the ramp (Euler's lag), not r / L
    np.testing.assert_allclose(0.3 + r * 6.0 - eq8.d_hat, r / (3 * w), rtol=0.01)
    # the decay rate: ln(e / t^2) falls at w (t from 1.5 to 2.5 s)
    t1, t2 = 1.5, 2.5
    e1, e2 = errs[int(t1 / dt), 0], errs[int(t2 / dt), 0]
    rate = -np.log(e2 / e1) + 2.0 * np.log(t2 / t1)
    assert abs(rate - w) < 0.1 * w, rate


def test_the_ramp_observer_floats_and_arrays_are_one_law():
    rng = np.random.default_rng(3)
    one, many = RampDisturbanceObserver(4.0), RampDisturbanceObserver(np.full((3, 2), 4.0))
    one.reset([0.1, 0.2, 0.3])
    many.reset(np.tile([[0.1], [0.2], [0.3]], (1, 2)))
    for _ in range(200):
        x2, a = rng.normal(size=3), rng.normal(size=3)
        d1 = one.update_floats(0.01, x2.tolist(), a.tolist())
        dn = many.update(0.01, np.tile(x2[:, None], (1, 2)), np.tile(a[:, None], (1, 2)))
    np.testing.assert_allclose(dn[:, 1], d1, rtol=0, atol=1e-12)


def test_make_position_dob_picks_eq8_at_omega_zero():
    assert type(make_position_dob([10.0] * 3, 0.0)) is DisturbanceObserver
    assert type(make_position_dob([10.0] * 3, 5.0)) is RampDisturbanceObserver

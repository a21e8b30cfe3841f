"""The simulated world (mavctl.sim): sensors, delay kinds, plant errors,
motor lag and the link's delay line, each against a property it must have."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavctl import params as P
from mavctl.sim.link import DelayLine
from mavctl.sim.model import Rotors
from mavctl.sim.sensors import (AttitudeSensor, DelayedGps, DelayKind, DelayModel, PAPER_RATE,
                                VelocitySensor)
from mavctl.sim.world import World

PAPER = P.load("params/paper.toml")
SITL = P.load("params/sitl.toml")


def ages_in_use(kind: DelayKind, rate=10.0, seconds=300.0, seed=1):
    """Age of the newest sample in use at each 10 ms step, as a controller sees it."""
    gps = DelayedGps(rate, DelayModel(kind, 0.0, 1.0), np.random.default_rng(seed))
    gps.reset(0.0)
    newest, ages, order = -math.inf, [], []
    h = 0.001
    for k in range(int(seconds / h)):
        t = k * h
        if gps.sample_due(t):
            gps.take(t, (t, 0.0, 0.0))
        for s in gps.release(t + h):
            order.append(s.t_sample)
            newest = max(newest, s.t_sample)
        if k % 10 == 0 and math.isfinite(newest) and t > 2.0:
            ages.append(t + h - newest)
    return np.array(ages), np.array(order)


def test_paper_delay_is_sigma_of_t_in_order_with_mean_about_a_half():
    # eq. 16: y(t) = x(t - sigma(t)), sigma(t) in [0, 1] s; samples arrive in order
    ages, order = ages_in_use(DelayKind.PAPER)
    assert np.all(np.diff(order) > 0)                      # in order
    assert 0.4 < ages.mean() < 0.6                          # sigma(t) itself, mean about 0.5 s
    assert ages.max() <= 1.0 + 0.1 + 1e-6                  # at most max + one period
    assert np.percentile(ages, 95) > 0.85 and np.percentile(ages, 5) < 0.2   # it sweeps [0, 1]
    assert PAPER_RATE < 1.0                                 # why the order holds


def test_uniform_delay_is_the_network_case_with_much_younger_samples_in_use():
    ages, order = ages_in_use(DelayKind.UNIFORM, rate=30.0, seconds=120.0)
    assert np.any(np.diff(order) < 0)                       # out of order arrivals
    assert ages.mean() < 0.3                                # the newest of many: young


def test_gps_noise_and_dropouts_have_their_statistics():
    rng = np.random.default_rng(3)
    gps = DelayedGps(10.0, DelayModel(DelayKind.NONE), rng, noise_std_m=0.02, dropout=0.2)
    gps.reset(0.0)
    got = []
    for k in range(20000):
        t = k * 0.1
        assert gps.sample_due(t)
        gps.take(t, (1.0, 2.0, 3.0))
        got += gps.release(t)
    e = np.array([s.pos for s in got]) - (1.0, 2.0, 3.0)
    assert abs(len(got) / 20000 - 0.8) < 0.02 and gps.dropped == 20000 - len(got)
    assert np.allclose(e.std(axis=0), 0.02, rtol=0.05) and np.all(np.abs(e.mean(axis=0)) < 0.001)


def test_a_fixs_velocity_has_its_noise_and_leaves_the_positions_as_they_were():
    def fixes(vel_noise):
        gps = DelayedGps(10.0, DelayModel(DelayKind.PAPER, 0.0, 1.0), np.random.default_rng(5), noise_std_m=0.02,
                         dropout=0.1, vel_noise=vel_noise, vel_rng=np.random.default_rng(6))
        gps.reset(0.0)
        out = []
        for k in range(50000):                              # 1 kHz, 50 s
            t = k * 0.001
            if gps.sample_due(t):
                gps.take(t, (1.0, 2.0, 3.0), (0.5, -0.5, 0.1))
            out += gps.release(t)
        return out
    exact, noisy = fixes(0.0), fixes(0.05)
    assert [s.pos for s in exact] == [s.pos for s in noisy] and len(noisy) > 400
    assert all(s.vel == (0.5, -0.5, 0.1) for s in exact)
    e = np.array([s.vel for s in noisy]) - (0.5, -0.5, 0.1)
    assert np.allclose(e.std(axis=0), 0.05, rtol=0.15) and np.all(np.abs(e.mean(axis=0)) < 0.01)


def test_the_accelerometer_reads_the_specific_force_with_its_noise():
    p = P.load("params/sitl.toml")
    w = World(p.plant, p.vehicle, p.sensors, 3, 1000.0, 0.0, 0.0)
    w.place((0.0, 0.0, 2.0), hover=True)
    f = []
    for k in range(20000):                                    # a reading per millisecond, the vehicle held
        w.t_us = 1000 * k
        f.append(w.specific_force_estimate())
    f = np.array(f)
    want = w.U[3] / p.plant.vehicle.mass_kg                     # the plant's mass, not the model's
    assert abs(f[:, 2].mean() - want) < 0.02 and np.allclose(f.std(axis=0), p.sensors.acc_noise, rtol=0.05)
    assert w.specific_force_estimate() == w.specific_force_estimate()      # one reading per time
    # tilted, moving, with drag and the disturbances: the body reading turned back is eq. 1's a + g
    from dataclasses import replace
    w = World(p.plant, p.vehicle, replace(p.sensors, acc_noise=0.0), 3, 1000.0, 0.1, 0.1)
    w.s = [0.2, 0.1, -0.1, 0.0, 1.0, 0.0, 1.0, 0.5, 2.0, -0.3, 5.0, 0.2]
    w.command((0.1, -0.1, 0.05, 25.0))
    w.step()
    phi, th, psi = w.s[0], w.s[2], w.s[4]
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)
    R = np.array([[cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
                  [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
                  [-st, ct * sf, ct * cf]])
    assert np.allclose(R @ np.array(w.specific_force_estimate()), np.array(w.accel()) + [0.0, 0.0, w.g], atol=1e-12)


def test_velocity_bias_wanders_with_its_stationary_std_and_correlation_time():
    vs = VelocitySensor(np.random.default_rng(4), noise=0.0, bias=0.02, bias_tau_s=30.0)
    b = np.array([vs.measure(k * 0.1, (0.0, 0.0, 0.0)) for k in range(200000)])
    assert np.allclose(b.std(axis=0), 0.02, rtol=0.2)
    lag = 300                                               # 30 s = one correlation time
    r = np.mean([np.corrcoef(b[:-lag, i], b[lag:, i])[0, 1] for i in range(3)])
    assert abs(r - math.exp(-1.0)) < 0.15
    # one reading per instant: two consumers of one time see the same value
    assert np.array_equal(vs.measure(1e6, (1.0, 0, 0)), vs.measure(1e6, (1.0, 0, 0)))


def test_attitude_noise_is_white_with_its_std():
    s = AttitudeSensor(np.random.default_rng(5), 0.003, 0.01)
    a = np.array([np.concatenate(s.measure(k * 0.01, np.zeros(3), np.zeros(3))) for k in range(20000)])
    assert np.allclose(a[:, :3].std(axis=0), 0.003, rtol=0.05)
    assert np.allclose(a[:, 3:].std(axis=0), 0.01, rtol=0.05)


def test_normals_drawn_in_blocks_are_the_generators_draws_call_by_call():
    from mavctl.sim.sensors import Normals
    blocks, calls, scaled = Normals(np.random.default_rng(5)), np.random.default_rng(5), np.random.default_rng(5)
    got = [blocks.take3() for _ in range(Normals.BLOCK)]           # across several blocks
    assert got == [tuple(calls.normal(0.0, 1.0, 3).tolist()) for _ in range(Normals.BLOCK)]
    # and as the sensors scale them: 0 + s z is numpy's normal(0, s), bit for bit
    assert [0.0 + 0.05 * z for g in got for z in g] == scaled.normal(0.0, 0.05, 3 * Normals.BLOCK).tolist()


def test_motor_lag_is_first_order_with_its_time_constant():
    r = Rotors(PAPER.vehicle, tau_s=0.03)
    w2 = PAPER.vehicle.omega2_max / 2
    U = [r.step([w2] * 4, 0.001) for _ in range(30)]        # 30 ms = one time constant
    assert U[-1][3] == pytest.approx((1 - math.exp(-1.0)) * 4 * PAPER.vehicle.k_thrust * w2, rel=1e-9)
    r0 = Rotors(PAPER.vehicle, tau_s=0.0)
    assert r0.step([w2] * 4, 0.001)[3] == pytest.approx(4 * PAPER.vehicle.k_thrust * w2)   # eq. 2
    # rotor limits: commands above omega_max^2 give the limit
    assert r0.step([1e12] * 4, 0.001)[3] == pytest.approx(PAPER.vehicle.thrust_max_n)


def test_plant_errors_come_from_the_plant_section_only():
    v, p = SITL.vehicle, SITL.plant.vehicle
    assert (v.mass_kg, p.mass_kg) == (2.0, pytest.approx(2.2))
    assert p.inertia_kg_m2 == pytest.approx(tuple(1.15 * np.asarray(v.inertia_kg_m2)))
    assert p.drag_lin == pytest.approx(tuple(2 * np.asarray(v.drag_lin)))
    assert SITL.plant.motor_tau == 0.03
    assert PAPER.plant.vehicle == PAPER.vehicle and PAPER.plant.motor_tau == 0.0   # no [plant]: the model


def test_a_heavier_plant_falls_where_the_model_would_hover():
    # the firmware's mixer hovers the model; the plant, 10 % heavier, sinks at g/11
    w = World(SITL.plant, SITL.vehicle, SITL.sensors, 1, 1000.0)
    w.place((0.0, 0.0, 10.0))
    w.rotors.tau = 0.0
    m, g = SITL.vehicle.mass_kg, SITL.vehicle.gravity_m_s2
    for _ in range(1000):
        w.command((0.0, 0.0, 0.0, m * g))
        w.step()
    drag = SITL.plant.vehicle.drag_lin[2] / SITL.plant.vehicle.mass_kg
    a = g * (1 / 1.1 - 1)
    v_expected = a / drag * (1 - math.exp(-drag * 1.0))
    assert w.vel[2] == pytest.approx(v_expected, rel=1e-3)


def test_delay_line_delays_with_jitter_and_never_reorders():
    d = DelayLine(0.025, 0.005, np.random.default_rng(6))
    outs = [d.push(k * 0.001, k) for k in range(2000)]
    assert np.all(np.diff(outs) >= 0)
    lat = np.array(outs) - np.arange(2000) * 0.001
    assert lat.min() >= 0.02 - 1e-9 and lat.max() <= 0.03 + 0.005
    got = d.pop_due(1.0)
    assert got == sorted(got) and len(got) == np.sum(np.array(outs) <= 1.0 + 1e-9)
    assert not DelayLine().active and DelayLine(0.01).active


def test_delay_line_block_draws_are_one_draw_per_item():
    """The jitter drawn JITTER_BLOCK at a time is, item for item, what one
    draw per item gives (a lockstep flight does not depend on the block)."""
    d, rng = DelayLine(0.025, 0.005, np.random.default_rng(4)), np.random.default_rng(4)
    last, want = -1.0, []
    for k in range(600):                     # more than two blocks
        last = max(k * 0.001 + max(0.0, 0.025 + float(rng.uniform(-0.005, 0.005))), last)
        want.append(last)
    assert [d.push(k * 0.001, k) for k in range(600)] == want


def test_extends_takes_the_base_and_overrides_keys(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text(f'extends = "{(P.Path("params/paper.toml")).resolve()}"\n[sensors]\nvel_noise = 0.01\n')
    p = P.load(f)
    assert p.sensors.vel_noise == 0.01 and p.vehicle == PAPER.vehicle and p.scenario == PAPER.scenario
    loop = tmp_path / "loop.toml"
    loop.write_text('extends = "loop.toml"\n')
    with pytest.raises(P.ParamError, match="extends"):
        P.load(loop)

"""Eq. 1 (RK4) against closed forms, and eq. 2 (mixer)."""

import math

import numpy as np
import pytest

from mavctl.control.mixer import Mixer
from mavctl.params import load
from mavctl.sim.model import DZ, DPHI, PHI, Z, Quadrotor, initial_state, paper_disturbance

VEH = load("params/paper.toml").vehicle


def _fly(quad, s, U, T, dt=1e-3):
    t = 0.0
    for _ in range(int(round(T / dt))):
        s = quad.step(t, s, U, dt)
        t += dt
    return s


def test_hover_thrust_holds_the_vehicle_still():
    quad = Quadrotor(VEH)
    s0 = initial_state((1.0, -2.0, 3.0), yaw=0.7)
    s = _fly(quad, s0, (0.0, 0.0, 0.0, VEH.mass_kg * VEH.gravity_m_s2), 5.0)
    np.testing.assert_allclose(s, s0, atol=1e-12)


def test_free_fall_with_linear_drag_matches_the_closed_form():
    # z'' = -g - (k6/m) z'  ->  z(t) = z0 - (g/c) t + (g/c^2)(1 - e^(-c t))
    quad = Quadrotor(VEH)
    c, g, T = VEH.drag_lin[2] / VEH.mass_kg, VEH.gravity_m_s2, 3.0
    s = _fly(quad, initial_state((0, 0, 100.0)), (0.0, 0.0, 0.0, 0.0), T)
    z = 100.0 - g / c * T + g / c ** 2 * (1 - math.exp(-c * T))
    vz = -g / c * (1 - math.exp(-c * T))
    assert s[Z] == pytest.approx(z, abs=1e-9)
    assert s[DZ] == pytest.approx(vz, abs=1e-9)


def test_constant_roll_torque_matches_the_closed_form():
    # phi'' = U1/I1 - (k1 l/I1) phi'  ->  phi'(t) = (U1/(k1 l))(1 - e^(-c t))
    quad = Quadrotor(VEH)
    I1, c = VEH.inertia_kg_m2[0], VEH.drag_rot[0] * VEH.arm_m / VEH.inertia_kg_m2[0]
    U1, T = 0.05, 2.0
    s = _fly(quad, initial_state((0, 0, 10.0)), (U1, 0.0, 0.0, VEH.mass_kg * VEH.gravity_m_s2), T)
    w = U1 / I1 / c * (1 - math.exp(-c * T))
    phi = U1 / I1 / c * (T - (1 - math.exp(-c * T)) / c)
    assert s[DPHI] == pytest.approx(w, rel=1e-9)
    assert s[PHI] == pytest.approx(phi, rel=1e-9)


def test_disturbances_are_those_of_section_4():
    d = paper_disturbance(0.1, 0.1)
    np.testing.assert_allclose(d(1.3), [0.1 * math.sin(1.3)] * 3 + [0.1 * math.cos(1.3)] * 3)
    quad = Quadrotor(VEH, d)
    dx = quad.derivative(0.0, initial_state(), (0, 0, 0, VEH.mass_kg * VEH.gravity_m_s2))
    assert dx[11] == pytest.approx(0.1)        # z'' = d6(0) at hover


def test_mixer_and_its_inverse_round_trip():
    m = Mixer(VEH)
    rng = np.random.default_rng(1)
    for _ in range(200):
        w2 = rng.uniform(0, VEH.omega2_max, 4)
        np.testing.assert_allclose(m.inverse(m.forward(w2)), w2, rtol=1e-9, atol=1e-6)
    # eq. 2 signs: rotors 1 and 4 roll positive, 1 and 2 pitch positive, 1 and 3 yaw positive
    np.testing.assert_array_less(0, m.forward([1, 0, 0, 0]) * [1, 1, 1, 1])
    assert m.forward([0, 0, 0, 1])[0] > 0 and m.forward([0, 1, 0, 0])[1] > 0 and m.forward([0, 0, 1, 0])[2] > 0


def test_allocation_keeps_rotors_in_range_and_gives_up_yaw_first():
    m = Mixer(VEH)
    hover = VEH.mass_kg * VEH.gravity_m_s2
    tmax = VEH.torque_max_nm
    # feasible demands pass unchanged
    U = np.array([0.3, -0.2, 0.1, hover])
    np.testing.assert_allclose(m.feasible(U), U, rtol=1e-9)
    # too much yaw with some roll: roll and thrust are kept, yaw is cut
    U = np.array([0.5 * tmax[0], 0.0, 10.0, hover])
    w2 = m.allocate(U)
    assert np.all(w2 >= 0) and np.all(w2 <= VEH.omega2_max * (1 + 1e-12))
    got = m.forward(w2)
    np.testing.assert_allclose(got[[0, 3]], U[[0, 3]], rtol=1e-9)
    assert 0 < got[2] < U[2]
    # impossible roll: thrust kept, roll scaled down, yaw dropped
    got = m.feasible([100.0, 0.0, 1.0, hover])
    assert got[3] == pytest.approx(hover) and 0 < got[0] < 100.0 and got[2] == pytest.approx(0.0, abs=1e-9)


def test_vehicle_limits_follow_from_eq2():
    assert VEH.thrust_max_n == pytest.approx(39.2)              # thrust-to-weight 2
    m = Mixer(VEH)
    w = VEH.omega2_max
    assert m.forward([w, 0, 0, w])[0] == pytest.approx(VEH.torque_max_nm[0])
    assert m.forward([w, 0, w, 0])[2] == pytest.approx(VEH.torque_max_nm[2])

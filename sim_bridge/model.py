"""The quadrotor model of eq. 1 with the rotor mixing of eq. 2, integrated by
fixed-step RK4 with the inputs held over each step.

State (paper frame, eq. 5/6 order):
    x = [phi, phi', theta, theta', psi, psi', x, x', y, y', z, z']
rad, rad/s, m, m/s; x north, y west, z up.  This module is the truth: a
controller never reads it, it gets measurements from the sensor models.

Plain floats and `math` keep one RK4 step at a few microseconds, so a 60 s
flight at 1 kHz costs well under a second of wall time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from mavctl.control.mixer import Mixer  # noqa: F401  (eq. 2; re-exported: the vehicle's mixer)
from mavctl.control.vehicle import VehicleParams

N_STATE = 12
PHI, DPHI, THETA, DTHETA, PSI, DPSI, X, DX, Y, DY, Z, DZ = range(12)


DisturbanceFn = Callable[[float], tuple]


def paper_disturbance(att_amp: float = 0.1, pos_amp: float = 0.1) -> DisturbanceFn:
    """Section 4: d1..d3 = A sin t (rad/s^2), d4..d6 = B cos t (m/s^2)."""
    def d(t: float):
        s, c = att_amp * math.sin(t), pos_amp * math.cos(t)
        return (s, s, s, c, c, c)
    return d


def no_disturbance(t: float):
    return (0.0,) * 6


@dataclass
class Quadrotor:
    """Eq. 1, driven by U = (U1, U2, U3, U4)."""
    v: VehicleParams
    disturbance: DisturbanceFn = no_disturbance

    def __post_init__(self):
        v = self.v
        I1, I2, I3 = v.inertia_kg_m2
        self._b = (1.0 / I1, 1.0 / I2, 1.0 / I3)
        self._cr = tuple(k * v.arm_m / I for k, I in zip(v.drag_rot, v.inertia_kg_m2))
        self._cl = tuple(k / v.mass_kg for k in v.drag_lin)
        self._m, self._g = v.mass_kg, v.gravity_m_s2

    def derivative(self, t: float, s, U) -> list:
        """x' of eq. 1 at time t, state s, inputs U."""
        b1, b2, b3 = self._b
        c1, c2, c3 = self._cr
        c4, c5, c6 = self._cl
        d1, d2, d3, d4, d5, d6 = self.disturbance(t)
        U1, U2, U3, U4 = U
        sf, cf = math.sin(s[0]), math.cos(s[0])
        st, ct = math.sin(s[2]), math.cos(s[2])
        sp, cp = math.sin(s[4]), math.cos(s[4])
        a = U4 / self._m
        return [
            s[1], U1 * b1 - c1 * s[1] + d1,                                   # eq. 1, phi
            s[3], U2 * b2 - c2 * s[3] + d2,                                   # eq. 1, theta
            s[5], U3 * b3 - c3 * s[5] + d3,                                   # eq. 1, psi
            s[7], a * (cf * st * cp + sf * sp) - c4 * s[7] + d4,              # eq. 1, x
            s[9], a * (cf * st * sp - sf * cp) - c5 * s[9] + d5,              # eq. 1, y
            s[11], a * (cf * ct) - self._g - c6 * s[11] + d6,                 # eq. 1, z
        ]

    def step(self, t: float, s, U, dt: float) -> list:
        """One RK4 step of length dt with U held."""
        f = self.derivative
        k1 = f(t, s, U)
        k2 = f(t + dt / 2, [a + dt / 2 * b for a, b in zip(s, k1)], U)
        k3 = f(t + dt / 2, [a + dt / 2 * b for a, b in zip(s, k2)], U)
        k4 = f(t + dt, [a + dt * b for a, b in zip(s, k3)], U)
        return [a + dt / 6 * (p + 2 * q + 2 * r + w) for a, p, q, r, w in zip(s, k1, k2, k3, k4)]

    def accel(self, t: float, s, U) -> list:
        """Linear acceleration (x'', y'', z''), for an accelerometer model."""
        d = self.derivative(t, s, U)
        return [d[DX], d[DY], d[DZ]]


def initial_state(pos=(0.0, 0.0, 0.0), yaw: float = 0.0) -> list:
    s = [0.0] * N_STATE
    s[PSI] = yaw
    s[X], s[Y], s[Z] = (float(p) for p in pos)
    return s


def rk4_step_unrolled(quad: Quadrotor, t: float, s, U, dt: float) -> list:
    """The RK4 step of Quadrotor.step (eq. 1, inputs held) with the
    derivative inlined, for the real-time vehicle: same arithmetic, about
    twice as fast.  tests/test_sim_vehicle.py checks it against step()."""
    b1, b2, b3 = quad._b
    c1, c2, c3 = quad._cr
    c4, c5, c6 = quad._cl
    g = quad._g
    U1, U2, U3, U4 = U
    a = U4 / quad._m
    sin, cos = math.sin, math.cos
    dist = quad.disturbance
    h2 = dt / 2

    def f(s, d):
        sf, cf = sin(s[0]), cos(s[0])
        st, ct = sin(s[2]), cos(s[2])
        sp, cp = sin(s[4]), cos(s[4])
        return (s[1], U1 * b1 - c1 * s[1] + d[0],                                # eq. 1, phi
                s[3], U2 * b2 - c2 * s[3] + d[1],                                # eq. 1, theta
                s[5], U3 * b3 - c3 * s[5] + d[2],                                # eq. 1, psi
                s[7], a * (cf * st * cp + sf * sp) - c4 * s[7] + d[3],           # eq. 1, x
                s[9], a * (cf * st * sp - sf * cp) - c5 * s[9] + d[4],           # eq. 1, y
                s[11], a * (cf * ct) - g - c6 * s[11] + d[5])                    # eq. 1, z

    d0, dm, d1 = dist(t), dist(t + h2), dist(t + dt)
    k1 = f(s, d0)
    k2 = f([x + h2 * k for x, k in zip(s, k1)], dm)
    k3 = f([x + h2 * k for x, k in zip(s, k2)], dm)
    k4 = f([x + dt * k for x, k in zip(s, k3)], d1)
    return [x + dt / 6 * (p + 2 * q + 2 * r + w) for x, p, q, r, w in zip(s, k1, k2, k3, k4)]

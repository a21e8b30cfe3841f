"""The quadrotor model of eq. 1 with the rotor mixing of eq. 2, integrated by
fixed-step RK4 with the inputs held over each step.

State (paper frame, eq. 5/6 order):
    x = [phi, phi', theta, theta', psi, psi', x, x', y, y', z, z']
rad, rad/s, m, m/s; x north, y west, z up.  This module is the truth: a
controller never reads it, it gets measurements from the sensor models.

Plain floats and `math` keep one RK4 step at about ten microseconds.

Rotors: the rotor speeds follow their commands with a first-order lag (the
motor time constant) and are limited to [0, omega_max]; U of eq. 1 is eq. 2
of the speeds the rotors really have.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from ..control.mixer import Mixer
from ..control.vehicle import VehicleParams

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

    def _acc(self, a, F, T, P, VX, VY, VZ, d):
        """Translational part of eq. 1: (x'', y'', z'')."""
        sf, cf = math.sin(F), math.cos(F)
        st, ct = math.sin(T), math.cos(T)
        sp, cp = math.sin(P), math.cos(P)
        c4, c5, c6 = self._cl
        return (a * (cf * st * cp + sf * sp) - c4 * VX + d[3],          # eq. 1, x
                a * (cf * st * sp - sf * cp) - c5 * VY + d[4],          # eq. 1, y
                a * (cf * ct) - self._g - c6 * VZ + d[5])               # eq. 1, z

    def step(self, t: float, s, U, dt: float) -> list:
        """One classic RK4 step of eq. 1 with U held, written out stage by
        stage (the same arithmetic as a generic RK4 over derivative(), which
        the tests check, at about a third of the cost)."""
        b1, b2, b3 = self._b
        c1, c2, c3 = self._cr
        U1, U2, U3, U4 = U
        a = U4 / self._m
        A1, A2, A3 = U1 * b1, U2 * b2, U3 * b3             # eq. 1, attitude channels
        h2, h6 = dt / 2, dt / 6
        d1 = self.disturbance(t)
        dm = self.disturbance(t + h2)
        d4 = self.disturbance(t + dt)
        acc = self._acc
        F1, W1, T1, V1, P1, R1, x, X1, y, Y1, z, Z1 = s
        # stage 1
        ax1, ay1, az1 = acc(a, F1, T1, P1, X1, Y1, Z1, d1)
        af1, at1, ap1 = A1 - c1 * W1 + d1[0], A2 - c2 * V1 + d1[1], A3 - c3 * R1 + d1[2]
        # stage 2
        F2, W2, T2, V2, P2, R2 = F1 + h2 * W1, W1 + h2 * af1, T1 + h2 * V1, V1 + h2 * at1, P1 + h2 * R1, R1 + h2 * ap1
        X2, Y2, Z2 = X1 + h2 * ax1, Y1 + h2 * ay1, Z1 + h2 * az1
        ax2, ay2, az2 = acc(a, F2, T2, P2, X2, Y2, Z2, dm)
        af2, at2, ap2 = A1 - c1 * W2 + dm[0], A2 - c2 * V2 + dm[1], A3 - c3 * R2 + dm[2]
        # stage 3
        F3, W3, T3, V3, P3, R3 = F1 + h2 * W2, W1 + h2 * af2, T1 + h2 * V2, V1 + h2 * at2, P1 + h2 * R2, R1 + h2 * ap2
        X3, Y3, Z3 = X1 + h2 * ax2, Y1 + h2 * ay2, Z1 + h2 * az2
        ax3, ay3, az3 = acc(a, F3, T3, P3, X3, Y3, Z3, dm)
        af3, at3, ap3 = A1 - c1 * W3 + dm[0], A2 - c2 * V3 + dm[1], A3 - c3 * R3 + dm[2]
        # stage 4
        F4, W4, T4, V4, P4, R4 = F1 + dt * W3, W1 + dt * af3, T1 + dt * V3, V1 + dt * at3, P1 + dt * R3, R1 + dt * ap3
        X4, Y4, Z4 = X1 + dt * ax3, Y1 + dt * ay3, Z1 + dt * az3
        ax4, ay4, az4 = acc(a, F4, T4, P4, X4, Y4, Z4, d4)
        af4, at4, ap4 = A1 - c1 * W4 + d4[0], A2 - c2 * V4 + d4[1], A3 - c3 * R4 + d4[2]
        return [F1 + h6 * (W1 + 2 * W2 + 2 * W3 + W4), W1 + h6 * (af1 + 2 * af2 + 2 * af3 + af4),
                T1 + h6 * (V1 + 2 * V2 + 2 * V3 + V4), V1 + h6 * (at1 + 2 * at2 + 2 * at3 + at4),
                P1 + h6 * (R1 + 2 * R2 + 2 * R3 + R4), R1 + h6 * (ap1 + 2 * ap2 + 2 * ap3 + ap4),
                x + h6 * (X1 + 2 * X2 + 2 * X3 + X4), X1 + h6 * (ax1 + 2 * ax2 + 2 * ax3 + ax4),
                y + h6 * (Y1 + 2 * Y2 + 2 * Y3 + Y4), Y1 + h6 * (ay1 + 2 * ay2 + 2 * ay3 + ay4),
                z + h6 * (Z1 + 2 * Z2 + 2 * Z3 + Z4), Z1 + h6 * (az1 + 2 * az2 + 2 * az3 + az4)]

    def accel(self, t: float, s, U) -> list:
        """Linear acceleration (x'', y'', z''), for an accelerometer model."""
        d = self.derivative(t, s, U)
        return [d[DX], d[DY], d[DZ]]


def initial_state(pos=(0.0, 0.0, 0.0), yaw: float = 0.0) -> list:
    s = [0.0] * N_STATE
    s[PSI] = yaw
    s[X], s[Y], s[Z] = (float(p) for p in pos)
    return s


class Rotors:
    """Four rotors of the *plant*: speeds squared follow their commands with a
    first-order lag of time constant tau_s (0: none), within [0, omega_max^2];
    U = eq. 2 of the plant's constants at the speeds reached."""

    def __init__(self, plant: VehicleParams, tau_s: float = 0.0):
        self.mixer = Mixer(plant)
        self.tau = float(tau_s)
        self.w2_max = plant.omega2_max
        self.w2 = [0.0] * 4
        self._A = self.mixer.A.tolist()
        self._h = None
        self._a = 1.0

    def reset(self, w2=None) -> None:
        self.w2 = [0.0] * 4 if w2 is None else [float(w) for w in w2]

    def step(self, w2_cmd, h: float) -> tuple:
        """Advance by h toward the commanded speeds squared; returns U1..U4 (eq. 2)."""
        if self._h != h:
            self._h = h
            self._a = 1.0 - math.exp(-h / self.tau) if self.tau > 0.0 else 1.0
        a, hi = self._a, self.w2_max
        w = self.w2
        for i in range(4):
            c = min(max(float(w2_cmd[i]), 0.0), hi)
            w[i] += a * (c - w[i])                     # exact first-order step for a held command
        return tuple(r[0] * w[0] + r[1] * w[1] + r[2] * w[2] + r[3] * w[3] for r in self._A)   # eq. 2

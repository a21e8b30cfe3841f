"""The quadrotor model of eq. 1 with the rotor mixing of eq. 2, integrated by
fixed-step RK4 with the inputs held over each step.

State (paper frame, eq. 5/6 order):
    x = [phi, phi', theta, theta', psi, psi', x, x', y, y', z, z']
rad, rad/s, m, m/s; x north, y west, z up.  This module is the truth: a
controller never reads it, it gets measurements from the sensor models.

Plain floats and `math` keep one RK4 step at about four microseconds.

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
        self._cr = tuple(float(k * v.arm_m / I) for k, I in zip(v.drag_rot, v.inertia_kg_m2))
        self._cl = tuple(float(k / v.mass_kg) for k in v.drag_lin)
        self._m, self._g = float(v.mass_kg), float(v.gravity_m_s2)
        self._d_next = None          # (t, disturbance fn, its value): the end of the last step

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
        """One classic RK4 step of eq. 1 with U held (rk4_step).  The disturbance at the end of a step is
        kept for the start of the next one when the two times are the same
        float."""
        h2 = dt / 2
        dist = self.disturbance
        if self._d_next is not None and self._d_next[0] == t and self._d_next[1] is dist:
            d1 = self._d_next[2]
        else:
            d1 = tuple(dist(t))
        dm = tuple(dist(t + h2))
        t4 = t + dt
        d4 = tuple(dist(t4))
        self._d_next = (t4, dist, d4)
        U1, U2, U3, U4 = U
        return list(rk4_step(s, float(U1), float(U2), float(U3), float(U4), dt,
                             self._b, self._cr, self._cl, self._m, self._g, d1, dm, d4))

    def accel(self, t: float, s, U) -> list:
        """Linear acceleration (x'', y'', z''), for an accelerometer model."""
        d = self.derivative(t, s, U)
        return [d[DX], d[DY], d[DZ]]


def rk4_step(s, U1, U2, U3, U4, dt, b, cr, cl, m, g, d1, dm, d4):
    """One classic RK4 step of eq. 1 with U held, written out stage by stage
    with the derivative inlined (the same arithmetic, operation for
    operation, as a generic RK4 over Quadrotor.derivative(), which the tests
    check, at about a sixth of the cost).  s: the 12 states; b, cr, cl: the
    input gains 1/I, the rotational and the linear drag over inertia/mass;
    d1, dm, d4: the disturbance at t, t + dt/2 and t + dt.  Returns the 12
    states at t + dt.  Plain floats and tuples."""
    b1, b2, b3 = b
    c1, c2, c3 = cr
    c4, c5, c6 = cl
    a = U4 / m
    A1, A2, A3 = U1 * b1, U2 * b2, U3 * b3             # eq. 1, attitude channels
    h2, h6 = dt / 2, dt / 6
    F1, W1, T1, V1, P1, R1, x, X1, y, Y1, z, Z1 = s
    # stage 1 (eq. 1; _acc's arithmetic)
    sf, cf, st, ct, sp, cp = (
        math.sin(F1), math.cos(F1), math.sin(T1), math.cos(T1), math.sin(P1), math.cos(P1))
    ax1 = a * (cf * st * cp + sf * sp) - c4 * X1 + d1[3]
    ay1 = a * (cf * st * sp - sf * cp) - c5 * Y1 + d1[4]
    az1 = a * (cf * ct) - g - c6 * Z1 + d1[5]
    af1, at1, ap1 = A1 - c1 * W1 + d1[0], A2 - c2 * V1 + d1[1], A3 - c3 * R1 + d1[2]
    # stage 2
    F2, W2, T2, V2, P2, R2 = F1 + h2 * W1, W1 + h2 * af1, T1 + h2 * V1, V1 + h2 * at1, P1 + h2 * R1, R1 + h2 * ap1
    X2, Y2, Z2 = X1 + h2 * ax1, Y1 + h2 * ay1, Z1 + h2 * az1
    sf, cf, st, ct, sp, cp = (
        math.sin(F2), math.cos(F2), math.sin(T2), math.cos(T2), math.sin(P2), math.cos(P2))
    ax2 = a * (cf * st * cp + sf * sp) - c4 * X2 + dm[3]
    ay2 = a * (cf * st * sp - sf * cp) - c5 * Y2 + dm[4]
    az2 = a * (cf * ct) - g - c6 * Z2 + dm[5]
    af2, at2, ap2 = A1 - c1 * W2 + dm[0], A2 - c2 * V2 + dm[1], A3 - c3 * R2 + dm[2]
    # stage 3
    F3, W3, T3, V3, P3, R3 = F1 + h2 * W2, W1 + h2 * af2, T1 + h2 * V2, V1 + h2 * at2, P1 + h2 * R2, R1 + h2 * ap2
    X3, Y3, Z3 = X1 + h2 * ax2, Y1 + h2 * ay2, Z1 + h2 * az2
    sf, cf, st, ct, sp, cp = (
        math.sin(F3), math.cos(F3), math.sin(T3), math.cos(T3), math.sin(P3), math.cos(P3))
    ax3 = a * (cf * st * cp + sf * sp) - c4 * X3 + dm[3]
    ay3 = a * (cf * st * sp - sf * cp) - c5 * Y3 + dm[4]
    az3 = a * (cf * ct) - g - c6 * Z3 + dm[5]
    af3, at3, ap3 = A1 - c1 * W3 + dm[0], A2 - c2 * V3 + dm[1], A3 - c3 * R3 + dm[2]
    # stage 4
    F4, W4, T4, V4, P4, R4 = F1 + dt * W3, W1 + dt * af3, T1 + dt * V3, V1 + dt * at3, P1 + dt * R3, R1 + dt * ap3
    X4, Y4, Z4 = X1 + dt * ax3, Y1 + dt * ay3, Z1 + dt * az3
    sf, cf, st, ct, sp, cp = (
        math.sin(F4), math.cos(F4), math.sin(T4), math.cos(T4), math.sin(P4), math.cos(P4))
    ax4 = a * (cf * st * cp + sf * sp) - c4 * X4 + d4[3]
    ay4 = a * (cf * st * sp - sf * cp) - c5 * Y4 + d4[4]
    az4 = a * (cf * ct) - g - c6 * Z4 + d4[5]
    af4, at4, ap4 = A1 - c1 * W4 + d4[0], A2 - c2 * V4 + d4[1], A3 - c3 * R4 + d4[2]
    return (F1 + h6 * (W1 + 2 * W2 + 2 * W3 + W4), W1 + h6 * (af1 + 2 * af2 + 2 * af3 + af4),
            T1 + h6 * (V1 + 2 * V2 + 2 * V3 + V4), V1 + h6 * (at1 + 2 * at2 + 2 * at3 + at4),
            P1 + h6 * (R1 + 2 * R2 + 2 * R3 + R4), R1 + h6 * (ap1 + 2 * ap2 + 2 * ap3 + ap4),
            x + h6 * (X1 + 2 * X2 + 2 * X3 + X4), X1 + h6 * (ax1 + 2 * ax2 + 2 * ax3 + ax4),
            y + h6 * (Y1 + 2 * Y2 + 2 * Y3 + Y4), Y1 + h6 * (ay1 + 2 * ay2 + 2 * ay3 + ay4),
            z + h6 * (Z1 + 2 * Z2 + 2 * Z3 + Z4), Z1 + h6 * (az1 + 2 * az2 + 2 * az3 + az4))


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
        self._cmd_raw = None         # the last command (a list), and it clipped to the limits
        self._cmd = None

    def reset(self, w2=None) -> None:
        self.w2 = [0.0] * 4 if w2 is None else [float(w) for w in w2]

    def step(self, w2_cmd, h: float) -> tuple:
        """Advance by h toward the commanded speeds squared; returns U1..U4 (eq. 2)."""
        if self._h != h:
            self._h = h
            self._a = 1.0 - math.exp(-h / self.tau) if self.tau > 0.0 else 1.0
        a = self._a
        w = self.w2
        if type(w2_cmd) is not list or w2_cmd != self._cmd_raw:
            # each command within [0, w2_max], kept while the command is held
            hi = self.w2_max
            self._cmd = [min(max(float(c), 0.0), hi) for c in w2_cmd]
            self._cmd_raw = list(w2_cmd) if type(w2_cmd) is list else None
        c0, c1, c2, c3 = self._cmd
        # exact first-order step for a held command
        w0 = w[0] + a * (c0 - w[0])
        w1 = w[1] + a * (c1 - w[1])
        w2 = w[2] + a * (c2 - w[2])
        w3 = w[3] + a * (c3 - w[3])
        w[0], w[1], w[2], w[3] = w0, w1, w2, w3
        r0, r1, r2, r3 = self._A
        return (r0[0] * w0 + r0[1] * w1 + r0[2] * w2 + r0[3] * w3,          # eq. 2
                r1[0] * w0 + r1[1] * w1 + r1[2] * w2 + r1[3] * w3,
                r2[0] * w0 + r2[1] * w1 + r2[2] * w2 + r2[3] * w3,
                r3[0] * w0 + r3[1] * w1 + r3[2] * w2 + r3[3] * w3)

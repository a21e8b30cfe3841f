"""The quadrotor model of eq. 1 with the rotor mixing of eq. 2, integrated by
fixed-step RK4 with the inputs held over each step.

State (paper frame, eq. 5/6 order):
    x = [phi, phi', theta, theta', psi, psi', x, x', y, y', z, z']
rad, rad/s, m, m/s; x north, y west, z up.  This module is the truth: a
controller never reads it, it gets measurements from the sensor models.

The RK4 step (rk4_step) and a world's run of physics steps (world_steps:
rotor lag, eq. 2, the section 4 disturbances, RK4, ground contact) are
kernels (mavctl.jit): compiled by numba when it is there, else the same
source as plain Python.  They are loaded (from numba's on-disk cache, or
compiled once) when the first Quadrotor is made, not at the first step of a
flight.

Rotors: the rotor speeds follow their commands with a first-order lag (the
motor time constant) and are limited to [0, omega_max]; U of eq. 1 is eq. 2
of the speeds the rotors really have.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from .. import jit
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
        load_kernels()

    def derivative(self, t: float, s, U) -> list:
        """x' of eq. 1 at time t, state s, inputs U."""
        b1, b2, b3 = self._b
        c1, c2, c3 = self._cr
        c4, c5, c6 = self._cl
        U1, U2, U3, U4 = (float(u) for u in U)
        s = [float(v) for v in s]
        af, at, ap, ax, ay, az = eq1_accel(s[0], s[1], s[2], s[3], s[4], s[5], s[7], s[9], s[11],
                                           U1 * b1, U2 * b2, U3 * b3, U4 / self._m,
                                           c1, c2, c3, c4, c5, c6, self._g, _f6(self.disturbance(t)))
        return [s[1], af, s[3], at, s[5], ap, s[7], ax, s[9], ay, s[11], az]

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
        return list(rk4_step(tuple(map(float, s)), float(U1), float(U2), float(U3), float(U4), float(dt),
                             self._b, self._cr, self._cl, self._m, self._g, _f6(d1), _f6(dm), _f6(d4)))

    def constants(self) -> list:
        """The constants world_steps reads (K_* offsets), disturbance and mixing aside."""
        return [*self._b, *self._cr, *self._cl, self._m, self._g]

    def accel(self, t: float, s, U) -> list:
        """Linear acceleration (x'', y'', z''), for an accelerometer model."""
        d = self.derivative(t, s, U)
        return [d[DX], d[DY], d[DZ]]


def _f6(d) -> tuple:
    d1, d2, d3, d4, d5, d6 = d
    return (float(d1), float(d2), float(d3), float(d4), float(d5), float(d6))


@jit.kernel
def eq1_accel(F, W, T, V, P, R, X, Y, Z, A1, A2, A3, a, c1, c2, c3, c4, c5, c6, g, d):
    """The second derivatives of eq. 1 (phi'', theta'', psi'', x'', y'', z'')
    at angles F, T, P, rates W, V, R and velocity X, Y, Z, with the attitude
    inputs A1..A3 = U1..U3 / I, the thrust acceleration a = U4 / m, the drag
    gains c1..c6 and the disturbance d (6 floats)."""
    sf, cf, st, ct, sp, cp = math.sin(F), math.cos(F), math.sin(T), math.cos(T), math.sin(P), math.cos(P)
    return (A1 - c1 * W + d[0], A2 - c2 * V + d[1], A3 - c3 * R + d[2],      # eq. 1, phi, theta, psi
            a * (cf * st * cp + sf * sp) - c4 * X + d[3],                    # eq. 1, x
            a * (cf * st * sp - sf * cp) - c5 * Y + d[4],                    # eq. 1, y
            a * (cf * ct) - g - c6 * Z + d[5])                               # eq. 1, z


@jit.kernel
def rk4_step(s, U1, U2, U3, U4, dt, b, cr, cl, m, g, d1, dm, d4):
    """One classic RK4 step of eq. 1 with U held, written out stage by stage
    on eq1_accel (the same arithmetic, operation for operation, as a generic
    RK4 over Quadrotor.derivative(), which the tests check).  s: the 12 states; b, cr, cl: the
    input gains 1/I, the rotational and the linear drag over inertia/mass;
    d1, dm, d4: the disturbance at t, t + dt/2 and t + dt.  Returns the 12
    states at t + dt.  Plain floats and tuples (s: a tuple or an array)."""
    b1, b2, b3 = b
    c1, c2, c3 = cr
    c4, c5, c6 = cl
    a = U4 / m
    A1, A2, A3 = U1 * b1, U2 * b2, U3 * b3             # eq. 1, attitude channels
    h2, h6 = dt / 2, dt / 6
    F1, W1, T1, V1, P1, R1, x, X1, y, Y1, z, Z1 = s
    af1, at1, ap1, ax1, ay1, az1 = eq1_accel(F1, W1, T1, V1, P1, R1, X1, Y1, Z1, A1, A2, A3, a,
                                             c1, c2, c3, c4, c5, c6, g, d1)
    F2, W2, T2, V2, P2, R2 = F1 + h2 * W1, W1 + h2 * af1, T1 + h2 * V1, V1 + h2 * at1, P1 + h2 * R1, R1 + h2 * ap1
    X2, Y2, Z2 = X1 + h2 * ax1, Y1 + h2 * ay1, Z1 + h2 * az1
    af2, at2, ap2, ax2, ay2, az2 = eq1_accel(F2, W2, T2, V2, P2, R2, X2, Y2, Z2, A1, A2, A3, a,
                                             c1, c2, c3, c4, c5, c6, g, dm)
    F3, W3, T3, V3, P3, R3 = F1 + h2 * W2, W1 + h2 * af2, T1 + h2 * V2, V1 + h2 * at2, P1 + h2 * R2, R1 + h2 * ap2
    X3, Y3, Z3 = X1 + h2 * ax2, Y1 + h2 * ay2, Z1 + h2 * az2
    af3, at3, ap3, ax3, ay3, az3 = eq1_accel(F3, W3, T3, V3, P3, R3, X3, Y3, Z3, A1, A2, A3, a,
                                             c1, c2, c3, c4, c5, c6, g, dm)
    F4, W4, T4, V4, P4, R4 = F1 + dt * W3, W1 + dt * af3, T1 + dt * V3, V1 + dt * at3, P1 + dt * R3, R1 + dt * ap3
    X4, Y4, Z4 = X1 + dt * ax3, Y1 + dt * ay3, Z1 + dt * az3
    af4, at4, ap4, ax4, ay4, az4 = eq1_accel(F4, W4, T4, V4, P4, R4, X4, Y4, Z4, A1, A2, A3, a,
                                             c1, c2, c3, c4, c5, c6, g, d4)
    return (F1 + h6 * (W1 + 2 * W2 + 2 * W3 + W4), W1 + h6 * (af1 + 2 * af2 + 2 * af3 + af4),
            T1 + h6 * (V1 + 2 * V2 + 2 * V3 + V4), V1 + h6 * (at1 + 2 * at2 + 2 * at3 + at4),
            P1 + h6 * (R1 + 2 * R2 + 2 * R3 + R4), R1 + h6 * (ap1 + 2 * ap2 + 2 * ap3 + ap4),
            x + h6 * (X1 + 2 * X2 + 2 * X3 + X4), X1 + h6 * (ax1 + 2 * ax2 + 2 * ax3 + ax4),
            y + h6 * (Y1 + 2 * Y2 + 2 * Y3 + Y4), Y1 + h6 * (ay1 + 2 * ay2 + 2 * ay3 + ay4),
            z + h6 * (Z1 + 2 * Z2 + 2 * Z3 + Z4), Z1 + h6 * (az1 + 2 * az2 + 2 * az3 + az4))


# world_steps' buffer (B_*) and constants (K_*): offsets into two float arrays
B_STATE, B_W2, B_U, B_CMD, B_LEN = 0, 12, 16, 20, 24
K_B, K_CR, K_CL, K_M, K_G, K_ATT, K_POS, K_DIST, K_A, K_LEN = 0, 3, 6, 9, 10, 11, 12, 13, 14, 30


@jit.kernel
def world_steps(buf, k, a_lag, t_us, h_us, n, ground, contact, p1a, p1b, p1t, p2a, p2b, p2t):
    """Up to n physics steps of a world (World.step without its sensors):
    the rotor lag toward the held commands and eq. 2 (Rotors.step), the
    section 4 disturbances (paper_disturbance), RK4 of eq. 1 (rk4_step) and
    ground contact (World._integrate), on buf (B_* offsets: state, rotor
    speeds squared, applied U, clipped commands) in place, with the
    constants k (K_* offsets).  A step is not begun if at its time t
    (t + p1a) + p1b >= p1t or (t + p2a) + p2b >= p2t (the sensors have
    something to do then: DelayedGps.quiet).  Returns (steps done, contact)."""
    b = (k[0], k[1], k[2])
    cr = (k[3], k[4], k[5])
    cl = (k[6], k[7], k[8])
    m, g = k[9], k[10]
    att, pos, dist = k[11], k[12], k[13] != 0.0
    h = h_us * 1e-6
    h2 = h / 2
    done = 0
    while done < n:
        t = t_us * 1e-6
        if (t + p1a) + p1b >= p1t or (t + p2a) + p2b >= p2t:
            break
        # Rotors.step: exact first-order step toward the held command, then eq. 2
        w0 = buf[12] + a_lag * (buf[20] - buf[12])
        w1 = buf[13] + a_lag * (buf[21] - buf[13])
        w2 = buf[14] + a_lag * (buf[22] - buf[14])
        w3 = buf[15] + a_lag * (buf[23] - buf[15])
        buf[12], buf[13], buf[14], buf[15] = w0, w1, w2, w3
        U1 = k[14] * w0 + k[15] * w1 + k[16] * w2 + k[17] * w3
        U2 = k[18] * w0 + k[19] * w1 + k[20] * w2 + k[21] * w3
        U3 = k[22] * w0 + k[23] * w1 + k[24] * w2 + k[25] * w3
        U4 = k[26] * w0 + k[27] * w1 + k[28] * w2 + k[29] * w3
        buf[16], buf[17], buf[18], buf[19] = U1, U2, U3, U4
        # paper_disturbance at t, t + h/2, t + h
        if dist:
            sa, ca = att * math.sin(t), pos * math.cos(t)
            d1 = (sa, sa, sa, ca, ca, ca)
            sa, ca = att * math.sin(t + h2), pos * math.cos(t + h2)
            dm = (sa, sa, sa, ca, ca, ca)
            sa, ca = att * math.sin(t + h), pos * math.cos(t + h)
            d4 = (sa, sa, sa, ca, ca, ca)
        else:
            d1 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            dm = d1
            d4 = d1
        integrate = True
        if contact:
            # World._integrate: resting until eq. 1 would lift the vehicle
            if U4 == 0.0 and pos < g:
                integrate = False
            else:
                ct = math.cos(buf[2])
                if (U4 / m) * (math.cos(buf[0]) * ct) - g - cl[2] * buf[11] + d1[5] <= 0.0:
                    integrate = False
                else:
                    contact = False
        if integrate:
            s = rk4_step((buf[0], buf[1], buf[2], buf[3], buf[4], buf[5],
                          buf[6], buf[7], buf[8], buf[9], buf[10], buf[11]),
                         U1, U2, U3, U4, h, b, cr, cl, m, g, d1, dm, d4)
            if ground and s[10] < 0.0:
                # touchdown: initial_state((x, y, 0), yaw=psi)
                for i in range(12):
                    buf[i] = 0.0
                buf[4], buf[6], buf[8] = s[4], s[6], s[8]
                contact = True
            else:
                for i in range(12):
                    buf[i] = s[i]
        t_us += h_us
        done += 1
    return done, contact


_loaded = False


def load_kernels() -> None:
    """Load (or compile, once: numba caches it on disk) the kernels now, with
    the argument types the simulator calls them with, so that no call in the
    middle of a flight waits for the compiler."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    if not jit.ENABLED:
        return
    import numpy as np
    z6 = (0.0,) * 6
    rk4_step((0.0,) * 12, 0.0, 0.0, 0.0, 0.0, 0.001, (1.0,) * 3, (0.0,) * 3, (0.0,) * 3, 1.0, 9.8, z6, z6, z6)
    buf, k = np.zeros(B_LEN), np.zeros(K_LEN)
    k[K_M] = 1.0
    world_steps(buf, k, 1.0, 0, 1000, 1, False, False, 0.0, 0.0, math.inf, 0.0, 0.0, math.inf)


def initial_state(pos=(0.0, 0.0, 0.0), yaw: float = 0.0) -> list:
    s = [0.0] * N_STATE
    s[PSI] = yaw
    s[X], s[Y], s[Z] = (float(p) for p in pos)
    return s


class Rotors:
    """Four rotors of the *plant*: speeds squared follow their commands with a
    first-order lag of time constant tau_s (0: none), within [0, omega_max^2];
    U = eq. 2 of the plant's constants at the speeds reached.

    The speeds live in a store (a list of their own, or four places of a
    world's buffer: bind()), which world_steps advances in a world."""

    def __init__(self, plant: VehicleParams, tau_s: float = 0.0):
        self.mixer = Mixer(plant)
        self.tau = float(tau_s)
        self.w2_max = plant.omega2_max
        self._store, self._o = [0.0] * 4, 0
        self._A = self.mixer.A.tolist()
        self._h = None
        self._a = 1.0
        self._lag_key = None
        self._cmd_raw = None         # the last command (a list), and it clipped to the limits
        self._cmd = None

    def bind(self, store, offset: int) -> None:
        """Keep the speeds in store[offset:offset + 4] from now on."""
        w = self.w2
        self._store, self._o = store, offset
        self.w2 = w

    @property
    def w2(self) -> list:
        o = self._o
        return [float(w) for w in self._store[o:o + 4]]

    @w2.setter
    def w2(self, w2) -> None:
        o, st = self._o, self._store
        for i, w in enumerate(w2):
            st[o + i] = float(w)

    def reset(self, w2=None) -> None:
        self.w2 = [0.0] * 4 if w2 is None else [float(w) for w in w2]

    def lag(self, h: float) -> float:
        """The fraction of the way to the command covered in one step of h."""
        key = (h, self.tau)
        if key != self._lag_key:
            self._lag_key = key
            self._a = 1.0 - math.exp(-h / self.tau) if self.tau > 0.0 else 1.0
        return self._a

    def clip(self, w2_cmd) -> list:
        """Each command within [0, w2_max]."""
        hi = self.w2_max
        c0, c1, c2, c3 = w2_cmd
        return [min(max(float(c0), 0.0), hi), min(max(float(c1), 0.0), hi), min(max(float(c2), 0.0), hi),
                min(max(float(c3), 0.0), hi)]

    def step(self, w2_cmd, h: float) -> tuple:
        """Advance by h toward the commanded speeds squared; returns U1..U4 (eq. 2)."""
        a = self.lag(h)
        w, o = self._store, self._o
        if type(w2_cmd) is not list or w2_cmd != self._cmd_raw:
            # each command within [0, w2_max], kept while the command is held
            self._cmd = self.clip(w2_cmd)
            self._cmd_raw = list(w2_cmd) if type(w2_cmd) is list else None
        c0, c1, c2, c3 = self._cmd
        # exact first-order step for a held command (world_steps does the same)
        w0 = w[o] + a * (c0 - w[o])
        w1 = w[o + 1] + a * (c1 - w[o + 1])
        w2 = w[o + 2] + a * (c2 - w[o + 2])
        w3 = w[o + 3] + a * (c3 - w[o + 3])
        w[o], w[o + 1], w[o + 2], w[o + 3] = w0, w1, w2, w3
        r0, r1, r2, r3 = self._A
        return (r0[0] * w0 + r0[1] * w1 + r0[2] * w2 + r0[3] * w3,          # eq. 2
                r1[0] * w0 + r1[1] * w1 + r1[2] * w2 + r1[3] * w3,
                r2[0] * w0 + r2[1] * w1 + r2[2] * w2 + r2[3] * w3,
                r3[0] * w0 + r3[1] * w1 + r3[2] * w2 + r3[3] * w3)

"""Second-order command filter giving a reference and its two derivatives.

Eq. 31 needs the first and second derivatives of the desired angles, which
eq. 4 produces only as values (SPEC 5).  The filter
    r'' = w^2 (u - r) - 2 zeta w r'
is discretised exactly for a held input (zero-order hold), so it is stable at
any step; r'' is the mean acceleration over the step.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from .. import jit
from .util import LazyVector, check_dt


def _warm() -> None:
    _zoh3(jit.consts([0.5] * 18), *[0.1] * 10)


class CommandFilter:
    def __init__(self, omega_rad_s, zeta: float = 1.0):
        jit.warm(__name__, _warm)
        self.w = np.asarray(omega_rad_s, dtype=float) * np.ones(3)
        self.zeta = float(zeta)
        self.r = np.zeros(3)
        self.rd = np.zeros(3)
        self._dt_in = self._w_of = None   # the step and bandwidths of the last _matrices
        self._phi = None
        self._cache = {}             # (dt, w) -> the step's coefficients (a schedule revisits a few w)
        self._axes_of = None         # the _phi that _axes was made from

    # r and r': one vehicle's update keeps them as floats, a batch as (3, N) arrays
    r = LazyVector()
    rd = LazyVector()

    def reset(self, value, rate=None) -> None:
        self.r = np.asarray(value, dtype=float).copy()
        self.rd = np.zeros(3) if rate is None else np.asarray(rate, dtype=float).copy()

    def set_gains(self, omega_rad_s, zeta: float) -> None:
        """New bandwidths and damping (live tuning); the state carries over."""
        self.w = np.asarray(omega_rad_s, dtype=float) * np.ones(3)
        self.zeta = float(zeta)
        self._cache, self._phi = {}, None      # (the cache's key has w, not zeta)

    def set_roll_pitch_omega(self, w: float) -> None:
        """A new bandwidth for roll and pitch (BandwidthSchedule); the state carries over."""
        self.w = np.array([w, w, self.w[2]])

    def _matrices(self, dt: float):
        w, dt9 = self.w, round(dt, 9)          # steps of one rate compare equal
        if dt9 == self._dt_in and w is self._w_of and self._phi is not None:   # the step of last time
            return self._phi
        self._dt_in, self._w_of = dt9, w
        key = (dt9, w.tobytes())
        phi = self._cache.get(key)
        if phi is None:
            if len(self._cache) >= 64:         # steps of a jittery link are all different: keep it small
                self._cache.clear()
            mats = []
            for wi in w:
                a = np.array([[0.0, 1.0, 0.0], [-wi * wi, -2.0 * self.zeta * wi, wi * wi], [0.0, 0.0, 0.0]])
                mats.append(expm(a * key[0]))
            phi = np.array(mats)                # (3 axes, 3, 3) on [r, r', u]
            # the six coefficient vectors of the two rows used, one entry per axis
            phi = self._cache[key] = tuple(phi[:, i, j].copy() for i in (0, 1) for j in (0, 1, 2))
        self._phi = phi
        return phi

    def r_floats(self) -> list:
        """r as Python floats (one vehicle)."""
        return CommandFilter.r.floats(self)

    def update(self, dt: float, u):
        """Advance by dt toward the held input u; returns (r, r', r'')."""
        if type(self._r) is np.ndarray and self._r.ndim != 1:       # a batch: (3, N) (mavctl.batch)
            check_dt(dt)
            r, rd, rdd = _zoh_step.py_func(*self._matrices(dt), self.r, self.rd, u, dt)   # arrays: not the kernel
            self.r, self.rd = r, rd
            return r, rd, rdd
        rdd = self.update_floats(dt, u.tolist() if type(u) is np.ndarray else [float(x) for x in u])[2]
        return self.r, self.rd, np.array(rdd)

    def update_floats(self, dt: float, u) -> tuple:
        """update() for one vehicle on 3 Python floats: (r, r', r'') as lists
        of floats (each axis on floats: numpy's overhead is most of a
        3-vector's cost)."""
        r0, rd0 = CommandFilter.r.floats(self), CommandFilter.rd.floats(self)
        r, rd, rdd = _zoh3(self.step_consts(dt), *r0, *rd0, *u, dt)
        self.r, self.rd = r, rd
        return r, rd, rdd

    def step_consts(self, dt: float):
        """_zoh3's constants for a step of dt (one vehicle)."""
        check_dt(dt)
        phi = self._matrices(dt)
        if self._axes_of is not phi:
            self._consts = jit.consts([c for i in range(3) for c in (np.broadcast_to(a, (3,))[i] for a in phi)])
            self._axes_of = phi
        return self._consts


@jit.kernel
def _zoh3(k, r0, r1, r2, rd0, rd1, rd2, u0, u1, u2, dt):
    """_zoh_step on each axis (k: the six coefficients of each axis in
    turn): (r, r', r'') as 3 floats each."""
    x0, v0, c0 = _zoh_step(k[0], k[1], k[2], k[3], k[4], k[5], r0, rd0, u0, dt)
    x1, v1, c1 = _zoh_step(k[6], k[7], k[8], k[9], k[10], k[11], r1, rd1, u1, dt)
    x2, v2, c2 = _zoh_step(k[12], k[13], k[14], k[15], k[16], k[17], r2, rd2, u2, dt)
    return (x0, x1, x2), (v0, v1, v2), (c0, c1, c2)


class BandwidthSchedule:
    """Departure: the command filter's roll/pitch bandwidth chosen from the
    noise on the desired angles it is given.

    The filter's r'' (the angular acceleration eq. 31 asks for) carries
    about w^2 times the noise on its input, and the rotors' torque is what it
    spends: at a fixed w the filter must be slow enough for the worst noise
    it will see (sitl.toml: 5 rad/s, for 0.1 m/s of velocity noise), and its
    lag is then most of the x/y error in a quieter world.  The schedule
    measures the noise as q, the mean over TAU_S of the squared change of
    the roll and pitch setpoints per second (rad^2/s; it is the same at any
    setpoint rate, and a smooth setpoint contributes almost nothing), and
    sets w = (budget / q)^(1/4) within [omega_min, omega_max], on a grid of
    STEP rad/s: the r'' noise w^2 sqrt(q) then stays near sqrt(budget).  It
    starts at omega_min and rises by at most RISE rad/s per second (it falls
    at once): the paper's pi/3 yaw step saturates the yaw torque for about
    6 s, and while the vehicle turns, a bandwidth that had risen to 6-7 rad/s
    let the x/y loop oscillate and diverge (c2, seed 10; c4 over MAVLink,
    circle, seed 2); the oscillation's large, smooth setpoints then read as
    little noise and raised it further.
    Measured (sitl.toml, budget 18): w about 7 at 0.05 m/s of velocity
    noise, 5 at 0.1 m/s (README, "The realistic world").
    Floats for one vehicle; (N,) arrays for a batch (mavctl.batch).
    """

    TAU_S = 2.0
    STEP = 0.25
    RISE = 0.25                  # rad/s per s

    def __init__(self, budget: float, omega_min: float, omega_max: float):
        # floats for one vehicle, (N,) arrays for a batch
        self.budget, self.omega_min, self.omega_max = (
            float(v) if np.ndim(v) == 0 else np.asarray(v, dtype=float) for v in (budget, omega_min, omega_max))

    def reset(self, roll, pitch):
        """Start at omega_min with the setpoints (roll, pitch) of now; returns omega_min."""
        self._last = (roll, pitch)
        self.q = self.budget / self.omega_min ** 4 + 0.0 * roll
        self.omega = self._cap = self.omega_min + 0.0 * roll
        return self.omega

    def set_bounds(self, budget: float, omega_min: float, omega_max: float) -> float:
        """A new budget and range (live tuning, one vehicle): the bandwidth in
        use and the rise's cap are brought within it; returns the bandwidth."""
        self.budget, self.omega_min, self.omega_max = float(budget), float(omega_min), float(omega_max)
        self._cap = min(max(self._cap, self.omega_min), self.omega_max)
        self.omega = min(max(self.omega, self.omega_min), self.omega_max)
        return self.omega

    def update(self, dt: float, roll, pitch):
        """Take the setpoints held from now on; returns the bandwidth (rad/s) to use."""
        r0, p0 = self._last
        self._last = (roll, pitch)
        k = min(1.0, dt / self.TAU_S)
        if type(roll) is float:                  # one vehicle: floats (numpy's per-call cost is most of it)
            q = self.q = self.q + k * (max((roll - r0) ** 2, (pitch - p0) ** 2) / dt - self.q)
            w = (self.budget / q) ** 0.25 if q > 0.0 else self.omega_max
            cap = self._cap = min(w, self._cap + self.RISE * dt, self.omega_max)
            self.omega = max(self.omega_min, math.floor(cap / self.STEP) * self.STEP)
        else:
            self.q = self.q + k * (np.maximum((roll - r0) ** 2, (pitch - p0) ** 2) / dt - self.q)
            w = (self.budget / np.maximum(self.q, 1e-300)) ** 0.25
            cap = self._cap = np.minimum(np.minimum(w, self._cap + self.RISE * dt), self.omega_max)
            self.omega = np.maximum(self.omega_min, np.floor(cap / self.STEP) * self.STEP)
        return self.omega


@jit.kernel
def _zoh_step(a00, a01, a02, a10, a11, a12, r, rd, u, dt):
    """The filter's exact step for a held input (one axis's floats or arrays)."""
    r1 = a00 * r + a01 * rd + a02 * u
    rd1 = a10 * r + a11 * rd + a12 * u
    # r'' as the mean over the step: the instantaneous w^2 (u - r) would
    # turn every small step of a held input into a spike of w^2 times it
    rdd = (rd1 - rd) / dt
    return r1, rd1, rdd


class LowPass:
    """First-order low-pass y' = w (u - y), exact for a held input; w = 0
    passes the input through."""

    def __init__(self, omega_rad_s: float):
        self.w = float(omega_rad_s)
        self.y = np.zeros(3)
        self._k_of = None

    y = LazyVector()             # kept as floats by update_floats

    def y_floats(self) -> list:
        return LowPass.y.floats(self)

    def reset(self, y) -> None:
        self.y = np.asarray(y, dtype=float).copy()

    def _gain(self, dt: float) -> float:
        key = (self.w, dt)
        if self._k_of != key:        # the gain of a step, kept while w and dt stay the same
            self._k = 1.0 - math.exp(-self.w * check_dt(dt))
            self._k_of = key
        return self._k

    def update(self, dt: float, u) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if self.w <= 0.0:
            self.y = u.copy()
        else:
            self.y = self.y + self._gain(dt) * (u - self.y)
        return self.y

    def update_floats(self, dt: float, u) -> list:
        """update() for one vehicle (y of 3 entries) on 3 Python floats; returns y as floats."""
        if self.w <= 0.0:
            y = list(map(float, u))
        else:
            k, y0 = self._gain(dt), self.y_floats()
            y = [y0[i] + k * (u[i] - y0[i]) for i in (0, 1, 2)]
        self.y = y
        return y

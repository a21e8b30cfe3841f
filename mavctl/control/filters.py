"""Second-order command filter giving a reference and its two derivatives.

Eq. 31 needs the first and second derivatives of the desired angles, which
eq. 4 produces only as values (SPEC 5).  The filter
    r'' = w^2 (u - r) - 2 zeta w r'
is discretised exactly for a held input (zero-order hold), so it is stable at
any step; r'' is the mean acceleration over the step.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from .util import check_dt


class CommandFilter:
    def __init__(self, omega_rad_s, zeta: float = 1.0):
        self.w = np.asarray(omega_rad_s, dtype=float) * np.ones(3)
        self.zeta = float(zeta)
        self.r = np.zeros(3)
        self.rd = np.zeros(3)
        self._dt = None
        self._phi = None
        self._axes_of = None         # the _phi that _axes was made from

    def reset(self, value, rate=None) -> None:
        self.r = np.asarray(value, dtype=float).copy()
        self.rd = np.zeros(3) if rate is None else np.asarray(rate, dtype=float).copy()

    def _matrices(self, dt: float):
        dt = round(dt, 9)                      # steps of one rate compare equal
        if self._dt != dt:
            mats = []
            for w in self.w:
                a = np.array([[0.0, 1.0, 0.0], [-w * w, -2.0 * self.zeta * w, w * w], [0.0, 0.0, 0.0]])
                mats.append(expm(a * dt))
            phi = np.array(mats)                # (3 axes, 3, 3) on [r, r', u]
            # the six coefficient vectors of the two rows used, one entry per axis
            self._phi = tuple(phi[:, i, j].copy() for i in (0, 1) for j in (0, 1, 2))
            self._dt = dt
        return self._phi

    def update(self, dt: float, u):
        """Advance by dt toward the held input u; returns (r, r', r'')."""
        check_dt(dt)
        phi = self._matrices(dt)
        if type(self.r) is not np.ndarray or self.r.ndim != 1:      # a batch: (3, N) (mavctl.batch)
            r, rd, rdd = _zoh_step(*phi, self.r, self.rd, u, dt)
        else:                     # one vehicle: each axis on floats (numpy's overhead is most of a 3-vector's cost)
            if self._axes_of is not phi:
                self._axes = tuple(zip(*(np.broadcast_to(a, (3,)).tolist() for a in phi)))
                self._axes_of = phi
            uu = u.tolist() if type(u) is np.ndarray else [float(x) for x in u]
            r0, rd0 = self.r.tolist(), self.rd.tolist()
            cols = [_zoh_step(*self._axes[i], r0[i], rd0[i], uu[i], dt) for i in range(3)]
            (r0, rd0, rdd0), (r1, rd1, rdd1), (r2, rd2, rdd2) = cols
            r, rd, rdd = np.array((r0, r1, r2)), np.array((rd0, rd1, rd2)), np.array((rdd0, rdd1, rdd2))
        self.r, self.rd = r, rd
        return r, rd, rdd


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

    def reset(self, y) -> None:
        self.y = np.asarray(y, dtype=float).copy()

    def update(self, dt: float, u) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if self.w <= 0.0:
            self.y = u.copy()
        else:
            key = (self.w, dt)
            if self._k_of != key:        # the gain of a step, kept while w and dt stay the same
                self._k = 1.0 - np.exp(-self.w * check_dt(dt))
                self._k_of = key
            self.y = self.y + self._k * (u - self.y)
        return self.y

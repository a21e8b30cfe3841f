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
        a00, a01, a02, a10, a11, a12 = self._matrices(dt)
        r = a00 * self.r + a01 * self.rd + a02 * u
        rd = a10 * self.r + a11 * self.rd + a12 * u
        # r'' as the mean over the step: the instantaneous w^2 (u - r) would
        # turn every small step of a held input into a spike of w^2 times it
        rdd = (rd - self.rd) / dt
        self.r, self.rd = r, rd
        return r, rd, rdd


class LowPass:
    """First-order low-pass y' = w (u - y), exact for a held input; w = 0
    passes the input through."""

    def __init__(self, omega_rad_s: float):
        self.w = float(omega_rad_s)
        self.y = np.zeros(3)

    def reset(self, y) -> None:
        self.y = np.asarray(y, dtype=float).copy()

    def update(self, dt: float, u) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if self.w <= 0.0:
            self.y = u.copy()
        else:
            self.y = self.y + (1.0 - np.exp(-self.w * check_dt(dt))) * (u - self.y)
        return self.y

"""Eq. 2, the rotor mixing, with its inverse and the rotor speed limit.

It is vehicle geometry, so the vehicle (sim_bridge) mixes with it; a
controller that knows the vehicle uses the same allocation to know which
torques it can really get (PX4's control allocator plays this part onboard),
so that its disturbance observer is fed with what was applied.
"""

from __future__ import annotations

import math

import numpy as np

from .. import jit
from .vehicle import VehicleParams


class Mixer:
    """Eq. 2: U = A w^2 for rotors 1..4, its inverse and the rotor limits.

    U1 = kT l/sqrt2 (w1^2 - w2^2 - w3^2 + w4^2), U2 = kT l/sqrt2 (w1^2 + w2^2 - w3^2 - w4^2),
    U3 = kM (w1^2 - w2^2 + w3^2 - w4^2),        U4 = kT (w1^2 + w2^2 + w3^2 + w4^2).
    """

    def __init__(self, v: VehicleParams):
        jit.warm(__name__, _warm)
        a = v.k_thrust * v.arm_m / math.sqrt(2.0)
        self.A = np.array([[a, -a, -a, a],
                           [a, a, -a, -a],
                           [v.k_torque, -v.k_torque, v.k_torque, -v.k_torque],
                           [v.k_thrust] * 4])
        self.A_inv = np.linalg.inv(self.A)
        self.w2_max = v.omega2_max
        self._consts_of = None

    def _consts(self):
        """The kernels' constants: A and A_inv row by row, then w2_max;
        rebuilt if any of them is replaced."""
        of = self._consts_of
        if of is None or of[0] is not self.A or of[1] is not self.A_inv or of[2] != self.w2_max:
            self._consts_c = jit.consts(self.A.ravel().tolist() + self.A_inv.ravel().tolist() + [self.w2_max])
            self._consts_of = (self.A, self.A_inv, self.w2_max)
        return self._consts_c

    def forward(self, omega2) -> np.ndarray:
        """Rotor speeds squared -> U1..U4 (eq. 2)."""
        w = np.asarray(omega2, dtype=float)
        if w.ndim == 1:
            return np.array(self.forward_floats(w.tolist()))
        return self.A @ w                                                    # eq. 2

    def forward_floats(self, omega2) -> list:
        """forward() on 4 Python floats (one vehicle): U1..U4 as floats."""
        return list(_forward(self._consts(), *omega2))

    def inverse(self, U) -> np.ndarray:
        """U1..U4 -> rotor speeds squared, unbounded (eq. 2 inverted)."""
        return self.A_inv @ np.asarray(U, dtype=float)

    def allocate(self, U) -> np.ndarray:
        """U1..U4 -> feasible rotor speeds squared.  When the demand exceeds the
        rotor limits, yaw torque is given up first, then roll and pitch torque
        together; thrust is kept as long as it is feasible; what remains
        infeasible is clipped.  Returns omega^2 in [0, w2_max]."""
        return np.array(self.allocate_floats(U.tolist() if type(U) is np.ndarray else [float(u) for u in U]))

    def allocate_floats(self, U) -> list:
        """allocate() on 4 Python floats: omega^2 as 4 floats."""
        return list(_allocate(self._consts(), *U))

    def feasible(self, U) -> np.ndarray:
        """The U1..U4 that the rotors really deliver for the demand U."""
        return np.array(self.feasible_floats(U.tolist() if type(U) is np.ndarray else [float(u) for u in U]))

    def feasible_floats(self, U) -> list:
        """feasible() on 4 Python floats."""
        k = self._consts()
        return list(_forward(k, *_allocate(k, *U)))


def _warm() -> None:
    k = jit.consts([1.0] * 33)
    _forward(k, *_allocate(k, 0.1, 0.1, 0.1, 0.1))


@jit.kernel
def _forward(k, w0, w1, w2, w3):
    """Eq. 2: U1..U4 from the rotor speeds squared; k: Mixer._consts."""
    return (k[0] * w0 + k[1] * w1 + k[2] * w2 + k[3] * w3,           # eq. 2
            k[4] * w0 + k[5] * w1 + k[6] * w2 + k[7] * w3,
            k[8] * w0 + k[9] * w1 + k[10] * w2 + k[11] * w3,
            k[12] * w0 + k[13] * w1 + k[14] * w2 + k[15] * w3)


@jit.kernel
def _ok(a, b, c, d, hi):
    return 0.0 <= a <= hi and 0.0 <= b <= hi and 0.0 <= c <= hi and 0.0 <= d <= hi   # (not NaN)


@jit.kernel
def _allocate(k, u0, u1, u2, u3):
    """Mixer.allocate on floats: yaw given up first, then roll and pitch; k: Mixer._consts."""
    hi = k[32]
    w2 = (k[16] * u0 + k[17] * u1 + k[18] * u2 + k[19] * u3,             # eq. 2 inverted
          k[20] * u0 + k[21] * u1 + k[22] * u2 + k[23] * u3,
          k[24] * u0 + k[25] * u1 + k[26] * u2 + k[27] * u3,
          k[28] * u0 + k[29] * u1 + k[30] * u2 + k[31] * u3)
    if _ok(w2[0], w2[1], w2[2], w2[3], hi):
        return w2
    # yaw given up: the demand (U1, U2, 0, U4) (its zero terms dropped: they add nothing)
    w_base = (k[16] * u0 + k[17] * u1 + k[19] * u3, k[20] * u0 + k[21] * u1 + k[23] * u3,
              k[24] * u0 + k[25] * u1 + k[27] * u3, k[28] * u0 + k[29] * u1 + k[31] * u3)
    if _ok(w_base[0], w_base[1], w_base[2], w_base[3], hi):
        return _toward(w_base, w2, hi)
    # roll and pitch given up too: (0, 0, 0, U4)
    w_thr = (k[19] * u3, k[23] * u3, k[27] * u3, k[31] * u3)
    if _ok(w_thr[0], w_thr[1], w_thr[2], w_thr[3], hi):
        return _toward(w_thr, w_base, hi)
    return (_clip(w_thr[0], hi), _clip(w_thr[1], hi), _clip(w_thr[2], hi), _clip(w_thr[3], hi))


@jit.kernel
def _clip(w, hi):
    """min(max(w, 0), hi) as Python's min and max do it."""
    lo = 0.0 if 0.0 > w else w
    return hi if hi < lo else lo


@jit.kernel
def _toward(w_base, w_full, hi):
    """w_base + k (w_full - w_base) for the largest k in [0, 1] that keeps
    every rotor within [0, hi] (w_base is feasible), clipped."""
    k = 1.0
    for i in range(4):
        wb = w_base[i]
        wd = w_full[i] - wb
        if wd > 0.0:
            c = (hi - wb) / wd
            k = c if c < k else k
        elif wd < 0.0:
            c = -wb / wd
            k = c if c < k else k
    k = 0.0 if 0.0 > k else k
    return (_clip(w_base[0] + k * (w_full[0] - w_base[0]), hi), _clip(w_base[1] + k * (w_full[1] - w_base[1]), hi),
            _clip(w_base[2] + k * (w_full[2] - w_base[2]), hi), _clip(w_base[3] + k * (w_full[3] - w_base[3]), hi))

"""Eq. 2, the rotor mixing, with its inverse and the rotor speed limit.

It is vehicle geometry, so the vehicle (sim_bridge) mixes with it; a
controller that knows the vehicle uses the same allocation to know which
torques it can really get (PX4's control allocator plays this part onboard),
so that its disturbance observer is fed with what was applied.
"""

from __future__ import annotations

import math

import numpy as np

from .vehicle import VehicleParams


class Mixer:
    """Eq. 2: U = A w^2 for rotors 1..4, its inverse and the rotor limits.

    U1 = kT l/sqrt2 (w1^2 - w2^2 - w3^2 + w4^2), U2 = kT l/sqrt2 (w1^2 + w2^2 - w3^2 - w4^2),
    U3 = kM (w1^2 - w2^2 + w3^2 - w4^2),        U4 = kT (w1^2 + w2^2 + w3^2 + w4^2).
    """

    def __init__(self, v: VehicleParams):
        a = v.k_thrust * v.arm_m / math.sqrt(2.0)
        self.A = np.array([[a, -a, -a, a],
                           [a, a, -a, -a],
                           [v.k_torque, -v.k_torque, v.k_torque, -v.k_torque],
                           [v.k_thrust] * 4])
        self.A_inv = np.linalg.inv(self.A)
        self.w2_max = v.omega2_max
        self._rows_of = self._rows_inv_of = None

    def _rows(self):
        """A and A_inv as lists of row tuples (Python floats), rebuilt if replaced."""
        if self._rows_of is not self.A or self._rows_inv_of is not self.A_inv:
            self._rows_c = (tuple(map(tuple, self.A.tolist())), tuple(map(tuple, self.A_inv.tolist())))
            self._rows_of, self._rows_inv_of = self.A, self.A_inv
        return self._rows_c

    def forward(self, omega2) -> np.ndarray:
        """Rotor speeds squared -> U1..U4 (eq. 2)."""
        w = np.asarray(omega2, dtype=float)
        if w.ndim == 1:
            return np.array(self.forward_floats(w.tolist()))
        return self.A @ w                                                    # eq. 2

    def forward_floats(self, omega2) -> list:
        """forward() on 4 Python floats (one vehicle): U1..U4 as floats."""
        w0, w1, w2, w3 = omega2
        r0, r1, r2, r3 = self._rows()[0]
        return [r0[0] * w0 + r0[1] * w1 + r0[2] * w2 + r0[3] * w3,           # eq. 2
                r1[0] * w0 + r1[1] * w1 + r1[2] * w2 + r1[3] * w3,
                r2[0] * w0 + r2[1] * w1 + r2[2] * w2 + r2[3] * w3,
                r3[0] * w0 + r3[1] * w1 + r3[2] * w2 + r3[3] * w3]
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
        r0, r1, r2, r3 = self._rows()[1]
        u0, u1, u2, u3 = U
        w2 = [r0[0] * u0 + r0[1] * u1 + r0[2] * u2 + r0[3] * u3,            # eq. 2 inverted
              r1[0] * u0 + r1[1] * u1 + r1[2] * u2 + r1[3] * u3,
              r2[0] * u0 + r2[1] * u1 + r2[2] * u2 + r2[3] * u3,
              r3[0] * u0 + r3[1] * u1 + r3[2] * u2 + r3[3] * u3]
        a, b, c, d = w2
        hi = self.w2_max
        if 0.0 <= a <= hi and 0.0 <= b <= hi and 0.0 <= c <= hi and 0.0 <= d <= hi:   # feasible (not NaN)
            return w2
        # yaw given up: the demand (U1, U2, 0, U4) (its zero terms dropped: they add nothing)
        w_base = [r0[0] * u0 + r0[1] * u1 + r0[3] * u3, r1[0] * u0 + r1[1] * u1 + r1[3] * u3,
                  r2[0] * u0 + r2[1] * u1 + r2[3] * u3, r3[0] * u0 + r3[1] * u1 + r3[3] * u3]
        a, b, c, d = w_base
        if 0.0 <= a <= hi and 0.0 <= b <= hi and 0.0 <= c <= hi and 0.0 <= d <= hi:
            return _toward(w_base, w2, hi)
        # roll and pitch given up too: (0, 0, 0, U4)
        w_thr = [r0[3] * u3, r1[3] * u3, r2[3] * u3, r3[3] * u3]
        a, b, c, d = w_thr
        if 0.0 <= a <= hi and 0.0 <= b <= hi and 0.0 <= c <= hi and 0.0 <= d <= hi:
            return _toward(w_thr, w_base, hi)
        return [min(max(w, 0.0), hi) for w in w_thr]

    def feasible(self, U) -> np.ndarray:
        """The U1..U4 that the rotors really deliver for the demand U."""
        return np.array(self.feasible_floats(U.tolist() if type(U) is np.ndarray else [float(u) for u in U]))

    def feasible_floats(self, U) -> list:
        """feasible() on 4 Python floats."""
        return self.forward_floats(self.allocate_floats(U))


def _toward(w_base: list, w_full: list, hi: float) -> list:
    """w_base + k (w_full - w_base) for the largest k in [0, 1] that keeps
    every rotor within [0, hi] (w_base is feasible), clipped."""
    k = 1.0
    for wb, w in zip(w_base, w_full):
        wd = w - wb
        if wd > 0.0:
            k = min(k, (hi - wb) / wd)
        elif wd < 0.0:
            k = min(k, -wb / wd)
    k = max(k, 0.0)
    return [min(max(wb + k * (w - wb), 0.0), hi) for wb, w in zip(w_base, w_full)]

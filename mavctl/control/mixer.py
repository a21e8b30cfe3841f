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

    def forward(self, omega2) -> np.ndarray:
        """Rotor speeds squared -> U1..U4 (eq. 2)."""
        return self.A @ np.asarray(omega2, dtype=float)

    def inverse(self, U) -> np.ndarray:
        """U1..U4 -> rotor speeds squared, unbounded (eq. 2 inverted)."""
        return self.A_inv @ np.asarray(U, dtype=float)

    def allocate(self, U) -> np.ndarray:
        """U1..U4 -> feasible rotor speeds squared.  When the demand exceeds the
        rotor limits, yaw torque is given up first, then roll and pitch torque
        together; thrust is kept as long as it is feasible; what remains
        infeasible is clipped.  Returns omega^2 in [0, w2_max]."""
        U = np.array(U, dtype=float)
        w2 = self.A_inv @ U
        a, b, c, d = w2.tolist()
        hi = self.w2_max
        if 0.0 <= a <= hi and 0.0 <= b <= hi and 0.0 <= c <= hi and 0.0 <= d <= hi:   # feasible (not NaN)
            return w2
        for axes in ((2,), (0, 1)):
            base = U.copy()
            base[list(axes)] = 0.0
            w_base = self.A_inv @ base
            w_dir = w2 - w_base
            if np.all((w_base >= 0.0) & (w_base <= self.w2_max)):
                # largest k in [0, 1] keeping w_base + k w_dir feasible
                k = 1.0
                for wb, wd in zip(w_base, w_dir):
                    if wd > 0.0:
                        k = min(k, (self.w2_max - wb) / wd)
                    elif wd < 0.0:
                        k = min(k, -wb / wd)
                return np.clip(w_base + max(k, 0.0) * w_dir, 0.0, self.w2_max)
            U = base
            w2 = w_base
        return np.clip(w2, 0.0, self.w2_max)

    def feasible(self, U) -> np.ndarray:
        """The U1..U4 that the rotors really deliver for the demand U."""
        return self.forward(self.allocate(U))

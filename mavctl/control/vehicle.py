"""Vehicle constants a controller may know, and the limits derived from them.

The constants are those of eq. 1 and eq. 2.  The limits are what the rotors
can deliver: they set the normalisation of thrust and torque setpoints on the
MAVLink link (normalised 1.0 == the value here), and they bound the control
laws' outputs so that the observers are fed with what can really be applied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VehicleParams:
    mass_kg: float
    gravity_m_s2: float
    arm_m: float                        # l, rotor-to-centre distance
    inertia_kg_m2: tuple[float, float, float]   # I1, I2, I3
    drag_rot: tuple[float, float, float]        # k1..k3, N*s/rad (eq. 1 uses k*l)
    drag_lin: tuple[float, float, float]        # k4..k6, N*s/m
    k_thrust: float                     # kT, N/(rad/s)^2
    k_torque: float                     # kM, N*m/(rad/s)^2
    omega_max_rad_s: float              # rotor speed limit

    @property
    def inertia(self) -> np.ndarray:
        return np.asarray(self.inertia_kg_m2, dtype=float)

    @property
    def omega2_max(self) -> float:
        return self.omega_max_rad_s ** 2

    @property
    def thrust_max_n(self) -> float:
        """U4 with every rotor at its speed limit (eq. 2)."""
        return 4.0 * self.k_thrust * self.omega2_max

    @property
    def torque_max_nm(self) -> np.ndarray:
        """Largest |U1|, |U2|, |U3| of eq. 2: two rotors at the limit, two stopped."""
        rp = self.k_thrust * self.arm_m / math.sqrt(2.0) * 2.0 * self.omega2_max
        yaw = self.k_torque * 2.0 * self.omega2_max
        return np.array([rp, rp, yaw])

    @property
    def hover_thrust_norm(self) -> float:
        return self.mass_kg * self.gravity_m_s2 / self.thrust_max_n

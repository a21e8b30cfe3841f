"""Reference trajectories with analytic first and second derivatives.

Paper frame, SI units.  The scenario of section 4: circle and infinity, with
psi_d = pi/3; also hover, step and tabulated (CSV) references for users.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RefPoint:
    pos: np.ndarray     # m
    vel: np.ndarray     # m/s
    acc: np.ndarray     # m/s^2
    yaw: float          # rad


class Reference:
    name = "reference"

    def __init__(self, yaw: float = math.pi / 3):
        self.yaw = float(yaw)

    def at(self, t: float) -> RefPoint:
        raise NotImplementedError


class Circle(Reference):
    """x_d = r cos(w t), y_d = r sin(w t), z_d = h (paper: r 0.5, w 0.5, h 1)."""
    name = "circle"

    def __init__(self, yaw=math.pi / 3, radius=0.5, omega=0.5, height=1.0):
        super().__init__(yaw)
        self.r, self.w, self.h = radius, omega, height

    def at(self, t):
        r, w = self.r, self.w
        c, s = math.cos(w * t), math.sin(w * t)
        return RefPoint(np.array((r * c, r * s, self.h)),
                        np.array((-r * w * s, r * w * c, 0.0)),
                        np.array((-r * w * w * c, -r * w * w * s, 0.0)), self.yaw)


class Infinity(Reference):
    """x_d = a sin(t/4), y_d = a sin(t/2), z_d = h - sin(t/4) (paper: a 0.5, h 3)."""
    name = "infinity"

    def __init__(self, yaw=math.pi / 3, amplitude=0.5, height=3.0):
        super().__init__(yaw)
        self.a, self.h = amplitude, height

    def at(self, t):
        a = self.a
        s4, c4 = math.sin(t / 4), math.cos(t / 4)
        s2, c2 = math.sin(t / 2), math.cos(t / 2)
        return RefPoint(np.array((a * s4, a * s2, self.h - s4)),
                        np.array((a / 4 * c4, a / 2 * c2, -c4 / 4)),
                        np.array((-a / 16 * s4, -a / 4 * s2, s4 / 16)), self.yaw)


class Hover(Reference):
    name = "hover"

    def __init__(self, yaw=math.pi / 3, pos=(0.0, 0.0, 1.0)):
        super().__init__(yaw)
        self.p = np.asarray(pos, dtype=float)

    def at(self, t):
        return RefPoint(self.p.copy(), np.zeros(3), np.zeros(3), self.yaw)


class Step(Reference):
    """Hover at `start`, then a step to `end` at t_step (derivatives zero)."""
    name = "step"

    def __init__(self, yaw=math.pi / 3, start=(0.0, 0.0, 1.0), end=(1.0, 0.0, 1.0), t_step=2.0):
        super().__init__(yaw)
        self.a, self.b, self.ts = np.asarray(start, float), np.asarray(end, float), t_step

    def at(self, t):
        return RefPoint((self.a if t < self.ts else self.b).copy(), np.zeros(3), np.zeros(3), self.yaw)


class Table(Reference):
    """Samples of t, x, y, z, psi (paper frame), interpolated linearly;
    velocity and acceleration by central differences of the interpolant."""
    name = "table"

    def __init__(self, t, xyz, yaw):
        super().__init__(0.0)
        self.t = np.asarray(t, float)
        self.p = np.asarray(xyz, float)
        self.psi = np.asarray(yaw, float)
        if len(self.t) < 2 or np.any(np.diff(self.t) <= 0):
            raise ValueError("trajectory table needs at least two rows with increasing time")

    def _pos(self, t):
        return np.array([np.interp(t, self.t, self.p[:, k]) for k in range(3)])

    def at(self, t):
        h = 0.02
        p0, pm, pp = self._pos(t), self._pos(t - h), self._pos(t + h)
        return RefPoint(p0, (pp - pm) / (2 * h), (pp - 2 * p0 + pm) / (h * h),
                        float(np.interp(t, self.t, self.psi)))


BUILTIN = {"circle": Circle, "infinity": Infinity, "hover": Hover, "step": Step}


def make(name: str, yaw: float = math.pi / 3) -> Reference:
    try:
        return BUILTIN[name](yaw=yaw)
    except KeyError:
        raise ValueError(f"unknown trajectory {name!r}; choose one of {', '.join(BUILTIN)} or a CSV file") from None

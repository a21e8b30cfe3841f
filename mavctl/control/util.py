"""Small numeric helpers shared by every law."""

from __future__ import annotations

import math

import numpy as np


def sig(x, a):
    """sign(x) * |x|**a, the fractional power of every terminal surface.

    Defined for negative x (never NaN) and equal to 0 at x = 0.
    """
    return np.sign(x) * np.abs(x) ** a


def wrap_pi(a):
    """Wrap an angle (or array of angles) to [-pi, pi)."""
    if isinstance(a, float):           # float or numpy float64: the same remainder, without an array
        return (a + math.pi) % (2.0 * math.pi) - math.pi
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi


def check_dt(dt: float) -> float:
    """A control step must move time forward by a finite amount."""
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f"dt must be positive and finite, got {dt!r}")
    return dt

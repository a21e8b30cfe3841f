"""Small numeric helpers shared by every law."""

from __future__ import annotations

import math

import numpy as np


def sig(x, a):
    """sign(x) * |x|**a, the fractional power of every terminal surface.

    Defined for negative x (never NaN) and equal to 0 at x = 0.  A Python
    float x (one axis of one vehicle) is computed on floats.
    """
    if type(x) is float:
        return ((x > 0.0) - (x < 0.0)) * abs(x) ** a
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


def floats3(v) -> list:
    """A vector's entries as Python floats (exactly)."""
    return v.tolist() if type(v) is np.ndarray else [float(x) for x in v]


class LazyVector:
    """An attribute held as given (Python floats, or an array) and read as a
    float array, made on the first read and kept; floats(obj) reads it as
    floats without making one.  One vehicle's laws keep their vectors as
    floats (numpy's overhead is most of a 3-vector's cost); a batch keeps
    (3, N) arrays."""

    def __set_name__(self, owner, name):
        self.slot = "_" + name

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        v = getattr(obj, self.slot)
        if type(v) is not np.ndarray:
            v = np.array(v, dtype=float)
            setattr(obj, self.slot, v)
        return v

    def __set__(self, obj, value):
        setattr(obj, self.slot, value)

    def floats(self, obj) -> list:
        """The value as Python floats (the list held, if it is one: read it, do not change it)."""
        v = getattr(obj, self.slot)
        return v if type(v) is list else (v.tolist() if type(v) is np.ndarray else list(v))


class ArrayField(LazyVector):
    """A read-only LazyVector: a field of a Lazy record."""

    def __set__(self, obj, value):
        raise AttributeError(f"cannot assign to field {self.slot[1:]!r}")


class Lazy:
    """An immutable record whose vector fields (ArrayField) are kept as the
    Python floats they were computed on and made arrays only when read: one
    vehicle's controller step builds several records per step, and most of
    their arrays are never read.  Subclasses list their fields in _fields."""

    __slots__ = ()
    _fields: tuple = ()

    def floats(self, name: str) -> list:
        """Field `name` as a list of Python floats, without making an array."""
        v = getattr(self, "_" + name)
        return v.tolist() if type(v) is np.ndarray else list(v)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{f}={getattr(self, f)!r}' for f in self._fields)})"

"""Compiled kernels with a plain-Python fallback from the same source.

    @kernel
    def f(...): ...          # numba-compiled (cache=True) when numba is there

`kernel` compiles a function with numba's @njit(cache=True) when numba can be
imported and MAVCTL_JIT is not 0; otherwise the function is returned as it
is, so the same source runs as plain Python.  Every compiled kernel keeps its
Python original as `.py_func` (numba's own attribute; set here on the
fallback too), so tests can hold the two together.

Only arithmetic, `math`, indexing and tuples go into a kernel, so that its
plain-Python run and its compiled run are the same operations in the same
order (no fastmath: IEEE results, libm's sin and cos in both).
"""

from __future__ import annotations

import os

_OFF = ("0", "false", "no", "off")


def _numba():
    if os.environ.get("MAVCTL_JIT", "1").strip().lower() in _OFF:
        return None
    try:
        import numba
    except Exception:            # not installed, or its llvmlite does not load
        return None
    return numba


_nb = _numba()
ENABLED = _nb is not None


def kernel(fn):
    """fn compiled (nopython, cached on disk) if the JIT is on, else fn."""
    if _nb is None:
        fn.py_func = fn
        return fn
    return _nb.njit(cache=True, nogil=True)(fn)


def consts(values):
    """Constants for a kernel, indexed k[i]: a float array when kernels are
    compiled (numba types an array at once, a tuple element by element), a
    tuple of Python floats when they run as Python (an array's items would be
    numpy scalars, slower than floats)."""
    vals = tuple(float(v) for v in values)
    if _nb is None:
        return vals
    import numpy as np
    return np.array(vals)


_warmed = set()


def warm(key: str, fn) -> None:
    """Run fn() once per process when kernels are compiled.  fn calls the
    kernels of one module with the argument types a flight uses, so that
    they are loaded (or compiled, once per machine: numba caches them on
    disk, about 3 s for the control laws) when a law is built, not in the
    first step of a flight that has to keep a setpoint rate."""
    if _nb is None or key in _warmed:
        return
    _warmed.add(key)
    fn()


def status() -> str:
    return f"numba {_nb.__version__}" if _nb is not None else "off (plain Python)"

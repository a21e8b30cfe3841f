"""Inner loop: sliding-mode attitude laws (eq. 26-31) for the three angles.

One law, three surfaces (SPEC 1, section 4 of the paper):
  SMC     S = e' + lam e                                  (Controller 1)
  FTSMC   S = e' + lam sig(e, p/q) for every e            (Controller 2)
  NFTSMC  S = e' + lam sig(e, gamma), gamma of eq. 30     (Controllers 3, 4)
and the control of eq. 31 with tanh(S/Delta) in place of sign(S):
  u = b^-1 (x_d'' - f(X) - dS_de e' - d_hat - K S - eta tanh(S/Delta))
where dS_de e' is the e-part of S' (eq. 29).  Controller 2 is thus eq. 28
without the exponent switch of eq. 30: the terminal surface everywhere.  Its
dS/de is singular at e = 0, the problem the switch solves; it is evaluated
with |e| floored at varsigma, so that Controller 2 stays finite.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from .. import jit
from .util import ArrayField, Lazy, floats3, sig


class Surface(enum.Enum):
    SMC = "smc"
    FTSMC = "ftsmc"
    NFTSMC = "nftsmc"


@dataclass(frozen=True)
class AttitudeGains:
    lam: np.ndarray       # lambda_i > 0
    K: np.ndarray         # K_i > 0
    eta: np.ndarray       # eta_i > 0
    p: int                # positive odd, p < q
    q: int
    varsigma: float       # 0 < varsigma < 1 (eq. 30)
    delta: float          # tanh boundary layer Delta > 0


def nftsmc_gamma(e, p: int, q: int, varsigma: float):
    """Eq. 30: gamma = p/q where varsigma < |e| < 1, else 1."""
    a = np.abs(e)
    return np.where((a > varsigma) & (a < 1.0), p / q, 1.0)


def surface(kind: Surface, e, e_dot, g: AttitudeGains):
    """Returns (S, dS/de) for the chosen surface.

    sig(e, gamma) is written e |e|^(gamma - 1), and |e|^(gamma - 1) is shared
    with dS/de; where gamma = 1 it is 1 (also at e = 0)."""
    lam = g.lam
    if kind is Surface.SMC:
        return e_dot + lam * e, lam
    r = g.p / g.q
    a = np.abs(e)
    if kind is Surface.FTSMC:
        a_r = np.maximum(a, g.varsigma) ** (r - 1.0)       # |e| floored at varsigma: finite
        return e_dot + lam * sig(e, r), lam * r * a_r
    gam = 1.0 + (r - 1.0) * ((a > g.varsigma) & (a < 1.0))    # eq. 30: p/q inside (varsigma, 1), else 1
    pw = a ** (gam - 1.0)                                 # finite: a > varsigma wherever gam < 1
    return e_dot + lam * e * pw, lam * gam * pw           # eq. 28 and the e-part of eq. 29


SURFACE_CODE = {Surface.SMC: 0, Surface.FTSMC: 1, Surface.NFTSMC: 2}    # the kernels' surface codes


@jit.kernel
def _surface_axis(code: int, e: float, e_dot: float, lam: float, r: float, varsigma: float):
    """surface() on one axis's Python floats (one vehicle); code: SURFACE_CODE; r = p/q."""
    if code == 0:
        return e_dot + lam * e, lam
    a = abs(e)
    if code == 1:
        fl = varsigma if varsigma > a else a
        a_r = fl ** (r - 1.0)                               # |e| floored at varsigma: finite
        sg = 1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)
        return e_dot + lam * (sg * a ** r), lam * r * a_r    # sig(e, r)
    gam = 1.0 + (r - 1.0) if varsigma < a < 1.0 else 1.0   # eq. 30: p/q inside (varsigma, 1), else 1
    pw = a ** (gam - 1.0)                                   # finite: a > varsigma wherever gam < 1
    return e_dot + lam * e * pw, lam * gam * pw             # eq. 28 and the e-part of eq. 29


@jit.kernel
def _law_axis(code: int, k, j: int, e: float, rate: float, rf_d: float, rf_dd: float, d: float):
    """Eq. 27-31 on axis j; k: AttitudeLaw._consts.  Returns (u within the
    box, u, e, e', S, eta tanh(S/Delta))."""
    b = 6 * j
    I, c, lam, K, eta, tmax = k[b], k[b + 1], k[b + 2], k[b + 3], k[b + 4], k[b + 5]
    e_dot = rate - rf_d                                          # eq. 27
    S, dS_de = _surface_axis(code, e, e_dot, lam, k[18], k[19])  # eq. 28 (or its kin)
    sw = eta * math.tanh(S / k[20])
    # eq. 31 with b_i^-1 = I_i and f(X) = -c x2
    u = I * (rf_dd + c * rate - dS_de * e_dot - d - K * S - sw)
    lo = -tmax if -tmax > u else u                               # max(u, -tmax), min(.., tmax) as Python's
    return (tmax if tmax < lo else lo), u, e, e_dot, S, sw


@jit.kernel
def _law3(code: int, k, a0, a1, a2, w0, w1, w2, r0, r1, r2, rd0, rd1, rd2, rdd0, rdd1, rdd2, d0, d1, d2):
    """AttitudeLaw.update_floats on the angles a, rates w, the filtered
    reference r, r', r'' and d_hat: the fields of AttitudeOutput, 3 floats each."""
    e_yaw = a2 - r2
    x = _law_axis(code, k, 0, a0 - r0, w0, rd0, rdd0, d0)                      # eq. 26
    y = _law_axis(code, k, 1, a1 - r1, w1, rd1, rdd1, d1)
    z = _law_axis(code, k, 2, (e_yaw + math.pi) % (2.0 * math.pi) - math.pi,    # yaw error wrapped to [-pi, pi)
                  w2, rd2, rdd2, d2)
    return ((x[0], y[0], z[0]), (x[1], y[1], z[1]), (x[2], y[2], z[2]), (x[3], y[3], z[3]),
            (x[4], y[4], z[4]), (x[5], y[5], z[5]))


class AttitudeOutput(Lazy):
    """torque_nm: U1..U3 after limits; torque_raw_nm; e (eq. 26, rad);
    e_dot (eq. 27, rad/s); S, the sliding variable; switching, eta
    tanh(S/Delta) in rad/s^2.  Each a 3-vector (or (3, N) for a batch)."""

    __slots__ = ("_S", "_e", "_e_dot", "_switching", "_torque_nm", "_torque_raw_nm")
    _fields = ("torque_nm", "torque_raw_nm", "e", "e_dot", "S", "switching")
    torque_nm = ArrayField()
    torque_raw_nm = ArrayField()
    e = ArrayField()
    e_dot = ArrayField()
    S = ArrayField()
    switching = ArrayField()

    def __init__(self, torque_nm, torque_raw_nm, e, e_dot, S, switching):
        self._torque_nm, self._torque_raw_nm, self._e = torque_nm, torque_raw_nm, e
        self._e_dot, self._S, self._switching = e_dot, S, switching


def _warm() -> None:
    _law3(2, jit.consts([1.0] * 21), *[0.1] * 18)


class AttitudeLaw:
    """Eq. 31 for the three axes; stateless apart from its gains."""

    def __init__(self, kind: Surface, gains: AttitudeGains, inertia, drag_rot, arm_m: float,
                 torque_max):
        jit.warm(__name__, _warm)
        self.kind = kind
        self.g = gains
        self.I = np.asarray(inertia, dtype=float)
        self.c = np.asarray(drag_rot, dtype=float) * arm_m / self.I   # f(X) = -c x2
        self.torque_max = np.asarray(torque_max, dtype=float)
        self._axes_of = None

    def _consts(self):
        """One vehicle: the kernels' constants (I, c, lam, K, eta, torque_max
        of each axis, then p/q, varsigma, Delta), rebuilt when the gains (live
        tuning) or the constants are replaced.  None for a batch ((3, N) arrays)."""
        g, of = self.g, self._axes_of
        if of is None or of[0] is not g or of[1] is not self.I or of[2] is not self.c or of[3] is not self.torque_max:
            if self.I.ndim != 1 or np.ndim(g.lam) > 1 or np.ndim(g.p) > 0 or np.ndim(g.varsigma) > 0:
                self._consts_c = None
            else:
                n3 = lambda v: np.broadcast_to(np.asarray(v, dtype=float), (3,)).tolist()
                axes = zip(n3(self.I), n3(self.c), n3(g.lam), n3(g.K), n3(g.eta), n3(self.torque_max))
                self._consts_c = jit.consts([x for a in axes for x in a] + [g.p / g.q, g.varsigma, g.delta])
            self._axes_of = (g, self.I, self.c, self.torque_max)
        return self._consts_c

    def update(self, angles, rates, ref, ref_dot, ref_ddot, d_hat) -> AttitudeOutput:
        if self._consts() is not None:        # one vehicle: each axis on Python floats
            return AttitudeOutput(*self.update_floats(floats3(angles), floats3(rates), floats3(ref),
                                                      floats3(ref_dot), floats3(ref_ddot), floats3(d_hat)))
        e = angles - ref                                          # eq. 26
        e[2] = (e[2] + math.pi) % (2.0 * math.pi) - math.pi       # yaw error wrapped to [-pi, pi)
        e_dot = rates - ref_dot                                   # eq. 27
        S, dS_de = surface(self.kind, e, e_dot, self.g)           # eq. 28 (or its kin)
        sw = self.g.eta * np.tanh(S / self.g.delta)
        # eq. 31 with b_i^-1 = I_i and f(X) = -c x2
        u = self.I * (ref_ddot + self.c * rates - dS_de * e_dot - d_hat - self.g.K * S - sw)
        u_lim = np.minimum(np.maximum(u, -self.torque_max), self.torque_max)
        return AttitudeOutput(u_lim, u, e, e_dot, S, sw)

    def update_floats(self, angles, rates, ref, ref_dot, ref_ddot, d_hat) -> tuple:
        """update() for one vehicle on 3 Python floats each; returns the
        fields of AttitudeOutput as tuples of 3 floats (eq. 26-31: _law3)."""
        return _law3(SURFACE_CODE[self.kind], self._consts(), *angles, *rates, *ref, *ref_dot, *ref_ddot, *d_hat)

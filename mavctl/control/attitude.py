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


_SMC, _FTSMC = Surface.SMC, Surface.FTSMC      # (an enum member's lookup costs more than the arithmetic)


def _surface_axis(kind: Surface, e: float, e_dot: float, lam: float, r: float, varsigma: float):
    """surface() on one axis's Python floats (one vehicle); r = p/q."""
    if kind is _SMC:
        return e_dot + lam * e, lam
    a = abs(e)
    if kind is _FTSMC:
        a_r = max(a, varsigma) ** (r - 1.0)                 # |e| floored at varsigma: finite
        return e_dot + lam * sig(e, r), lam * r * a_r
    gam = 1.0 + (r - 1.0) if varsigma < a < 1.0 else 1.0   # eq. 30: p/q inside (varsigma, 1), else 1
    pw = a ** (gam - 1.0)                                   # finite: a > varsigma wherever gam < 1
    return e_dot + lam * e * pw, lam * gam * pw             # eq. 28 and the e-part of eq. 29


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


class AttitudeLaw:
    """Eq. 31 for the three axes; stateless apart from its gains."""

    def __init__(self, kind: Surface, gains: AttitudeGains, inertia, drag_rot, arm_m: float,
                 torque_max):
        self.kind = kind
        self.g = gains
        self.I = np.asarray(inertia, dtype=float)
        self.c = np.asarray(drag_rot, dtype=float) * arm_m / self.I   # f(X) = -c x2
        self.torque_max = np.asarray(torque_max, dtype=float)
        self._axes_of = None

    def _axes(self):
        """One vehicle: per-axis floats (I, c, lam, K, eta, torque_max) and
        (p/q, varsigma, Delta), rebuilt when the gains (live tuning) or the
        constants are replaced.  None for a batch ((3, N) arrays)."""
        g, of = self.g, self._axes_of
        if of is None or of[0] is not g or of[1] is not self.I or of[2] is not self.c or of[3] is not self.torque_max:
            if self.I.ndim != 1 or np.ndim(g.lam) > 1 or np.ndim(g.p) > 0 or np.ndim(g.varsigma) > 0:
                self._axes_c = None
            else:
                n3 = lambda v: np.broadcast_to(np.asarray(v, dtype=float), (3,)).tolist()
                self._axes_c = (tuple(zip(n3(self.I), n3(self.c), n3(g.lam), n3(g.K), n3(g.eta),
                                          n3(self.torque_max))),
                                (g.p / g.q, float(g.varsigma), float(g.delta)))
            self._axes_of = (g, self.I, self.c, self.torque_max)
        return self._axes_c

    def update(self, angles, rates, ref, ref_dot, ref_ddot, d_hat) -> AttitudeOutput:
        if self._axes() is not None:          # one vehicle: each axis on Python floats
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
        fields of AttitudeOutput as tuples of 3 floats."""
        axes, (r, varsigma, delta) = self._axes()
        kind = self.kind
        e_yaw = angles[2] - ref[2]
        e_all = (angles[0] - ref[0], angles[1] - ref[1],                 # eq. 26
                 (e_yaw + math.pi) % (2.0 * math.pi) - math.pi)          # yaw error wrapped to [-pi, pi)
        out = []
        for (I, c, lam, K, eta, tmax), e, rate, rf_d, rf_dd, d in zip(axes, e_all, rates, ref_dot, ref_ddot, d_hat):
            e_dot = rate - rf_d                                          # eq. 27
            S, dS_de = _surface_axis(kind, e, e_dot, lam, r, varsigma)   # eq. 28 (or its kin)
            sw = eta * math.tanh(S / delta)
            # eq. 31 with b_i^-1 = I_i and f(X) = -c x2
            u = I * (rf_dd + c * rate - dS_de * e_dot - d - K * S - sw)
            out.append((min(max(u, -tmax), tmax), u, e, e_dot, S, sw))
        return tuple(zip(*out))

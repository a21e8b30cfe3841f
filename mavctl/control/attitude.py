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

from .util import sig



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


@dataclass(frozen=True)
class AttitudeOutput:
    torque_nm: np.ndarray     # U1..U3 after limits
    torque_raw_nm: np.ndarray
    e: np.ndarray             # eq. 26, rad
    e_dot: np.ndarray         # eq. 27, rad/s
    S: np.ndarray             # sliding variable
    switching: np.ndarray     # eta tanh(S/Delta), rad/s^2


class AttitudeLaw:
    """Eq. 31 for the three axes; stateless apart from its gains."""

    def __init__(self, kind: Surface, gains: AttitudeGains, inertia, drag_rot, arm_m: float,
                 torque_max):
        self.kind = kind
        self.g = gains
        self.I = np.asarray(inertia, dtype=float)
        self.c = np.asarray(drag_rot, dtype=float) * arm_m / self.I   # f(X) = -c x2
        self.torque_max = np.asarray(torque_max, dtype=float)

    def update(self, angles, rates, ref, ref_dot, ref_ddot, d_hat) -> AttitudeOutput:
        e = angles - ref                                          # eq. 26
        e[2] = (e[2] + math.pi) % (2.0 * math.pi) - math.pi       # yaw error wrapped to [-pi, pi)
        e_dot = rates - ref_dot                                   # eq. 27
        S, dS_de = surface(self.kind, e, e_dot, self.g)           # eq. 28 (or its kin)
        sw = self.g.eta * np.tanh(S / self.g.delta)
        # eq. 31 with b_i^-1 = I_i and f(X) = -c x2
        u = self.I * (ref_ddot + self.c * rates - dS_de * e_dot - d_hat - self.g.K * S - sw)
        u_lim = np.minimum(np.maximum(u, -self.torque_max), self.torque_max)
        return AttitudeOutput(u_lim, u, e, e_dot, S, sw)

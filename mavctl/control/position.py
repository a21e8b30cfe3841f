"""Outer loop: sliding-mode position law (eq. 37-41) and the attitude
extraction of eq. 4.

Eq. 41 names eta_j but has no switching term; we follow the equation as
printed (no switching term).  Eq. 4 is written with psi_d; we use the
measured yaw instead, so that the thrust direction is right while the yaw is
still converging (the two agree once it has).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import jit
from .util import ArrayField, Lazy, floats3


@dataclass(frozen=True)
class PositionGains:
    lam: np.ndarray    # lambda_j > 0
    K: np.ndarray      # K_j > 0
    max_error: float = 0.0   # m: the surface's position error saturated here (0: eq. 39 as printed)


@dataclass(frozen=True)
class LightPlantGains:
    """Departure (sitl.toml; README, "The realistic world"): the outer poles
    for a plant lighter than the model, and until its thrust is known.

    A plant lighter than the model gets more acceleration from a tilt and
    hovers nearer the rotors' low end, so the x/y loop, whose 3-4 rad/s mode
    is poorly damped, diverged once the torques saturated (sitl.toml: 2
    seeds of 3 at -10 % of mass, 3 of 3 at -20 %).  z's disturbance estimate
    says how much thrust the plant really gets (thrust_effectiveness); the
    law's lambda and K go from PositionGains to these as that effectiveness
    goes from 1 to 1 + margin, and start here.  Over a slow link the same
    mode went unstable (sitl.toml, 100 ms each way: 2 seeds of 3): they also
    apply as the link's lead (the round trip that TIMESYNC measures) goes
    from 2/3 of `lead` to `lead`."""
    lam: np.ndarray      # lambda_j, 1/s
    K: np.ndarray        # K_j, 1/s
    margin: float        # effectiveness above 1 at which these apply fully
    omega: float         # rad/s, the effectiveness estimate's bandwidth
    lead: float = 0.0    # s: the link's lead at which these apply fully, from 2/3 of it (0: not on the lead)


def thrust_effectiveness(k: float, h: float, omega: float, thrust_acc: float, d_z: float) -> float:
    """One step of length h of the estimate k of the plant's vertical thrust
    acceleration over the model's: a first-order low-pass (exact for a held
    input) of 1 + d_z / thrust_acc, eq. 6's z row read as v_z' = k U_z - g
    (held while U_z is under 1 m/s^2)."""
    if not thrust_acc > 1.0:
        return k
    return k + (1.0 - math.exp(-omega * h)) * (1.0 + d_z / thrust_acc - k)


def light_share(k: float, margin: float, lead_s: float = 0.0, light_lead: float = 0.0) -> float:
    """How far the gains are toward LightPlantGains: 0 at effectiveness k <=
    1, 1 at k >= 1 + margin; or, if more, 0 at a lead of 2/3 light_lead and
    1 at light_lead; in steps of 1/20 (the law's constants are rebuilt only
    when it changes)."""
    f = (k - 1.0) / margin
    if light_lead > 0.0:
        fl = 3.0 * lead_s / light_lead - 2.0
        f = fl if fl > f else f
    return round(20.0 * (0.0 if f < 0.0 else (1.0 if f > 1.0 else f))) / 20.0


def blend_gains(g: PositionGains, light: LightPlantGains, f: float) -> PositionGains:
    """g's lambda and K moved the share f toward light's."""
    lam, K = np.asarray(g.lam, dtype=float), np.asarray(g.K, dtype=float)
    return PositionGains(lam + f * (np.asarray(light.lam, dtype=float) - lam),
                         K + f * (np.asarray(light.K, dtype=float) - K), g.max_error)


def virtual_to_attitude(u_xyz, psi: float, mass_kg: float):
    """Eq. 4: (U_x, U_y, U_z) and yaw -> (phi_d, theta_d, U4).  Needs U_z > 0."""
    ux, uy, uz = map(float, u_xyz)
    if not uz > 0.0:
        raise ValueError(f"eq. 4 needs U_z > 0, got {uz}")
    return _eq4(ux, uy, uz, float(psi), float(mass_kg))


def attitude_to_virtual(phi: float, theta: float, psi: float, u4: float, mass_kg: float):
    """Eq. 3: the accelerations U_x, U_y, U_z that thrust U4 at this attitude gives."""
    return np.array(eq3(phi, theta, psi, u4, mass_kg))


@jit.kernel
def eq3(phi: float, theta: float, psi: float, u4: float, mass_kg: float) -> tuple:
    """attitude_to_virtual as a tuple of floats."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    a = u4 / mass_kg
    return (a * (cf * st * cp + sf * sp),          # eq. 3
            a * (cf * st * sp - sf * cp),
            a * (cf * ct))


class PositionOutput(Lazy):
    """u_virtual: U_x, U_y, U_z after limits (eq. 3 of the command); u_raw:
    eq. 41 before limits; phi_d, theta_d (rad); thrust_n: U4; e_hat, e_hat_dot,
    S_hat (per axis).  The vectors may be given as floats: they are made arrays
    when read (util.Lazy)."""

    __slots__ = ("_S_hat", "_e_hat", "_e_hat_dot", "_u_raw", "_u_virtual", "phi_d", "theta_d", "thrust_n")
    _fields = ("u_virtual", "u_raw", "phi_d", "theta_d", "thrust_n", "e_hat", "e_hat_dot", "S_hat")
    u_virtual = ArrayField()
    u_raw = ArrayField()
    e_hat = ArrayField()
    e_hat_dot = ArrayField()
    S_hat = ArrayField()

    def __init__(self, u_virtual, u_raw, phi_d: float, theta_d: float, thrust_n: float, e_hat, e_hat_dot, S_hat):
        self._u_virtual, self._u_raw, self.phi_d, self.theta_d, self.thrust_n = \
            u_virtual, u_raw, phi_d, theta_d, thrust_n
        self._e_hat, self._e_hat_dot, self._S_hat = e_hat, e_hat_dot, S_hat


def _warm() -> None:
    _law(jit.consts([1.0] * 19), *[0.1] * 19)
    eq3(0.1, 0.1, 0.1, 1.0, 1.0)
    _eq4(0.1, 0.1, 1.0, 0.1, 1.0)


class PositionLaw:
    """Eq. 41 with output limits: U_z >= uz_min, tilt <= max_tilt, U4 <= thrust_max."""

    def __init__(self, gains: PositionGains, mass_kg: float, gravity: float, drag_lin,
                 thrust_max_n: float, max_tilt_rad: float, uz_min: float):
        jit.warm(__name__, _warm)
        self.g = gains
        self.m = mass_kg
        self.gvec = np.array([0.0, 0.0, gravity])
        self.c = np.asarray(drag_lin, dtype=float) / mass_kg     # f(X_hat) = -c x_hat_2j
        self.thrust_max = thrust_max_n
        self.max_tilt = max_tilt_rad
        self.uz_min = uz_min
        self._axes_g = self._axes_cg = self._key = None

    def _consts(self):
        """The kernel's constants (lam, K, c, g, e_max of each axis, then m,
        uz_min, max_tilt, thrust_max), rebuilt when the gains are replaced
        (live tuning assigns a new PositionGains) or the limits change."""
        g = self.g
        key = (self.m, self.uz_min, self.max_tilt, self.thrust_max)
        if self._axes_g is not g or self._axes_cg is not self.c or self._key != key:
            n3 = lambda v: np.broadcast_to(np.asarray(v, dtype=float), (3,)).tolist()   # noqa: E731
            e_max = float(g.max_error) if g.max_error > 0.0 else math.inf
            axes = zip(n3(g.lam), n3(g.K), n3(self.c), n3(self.gvec))
            self._consts_c = jit.consts([x for a in axes for x in (*a, e_max)] + list(key))
            self._axes_g, self._axes_cg, self._key = g, self.c, key
        return self._consts_c

    def update(self, pos_hat, vel_hat, p_d, v_d, a_d, d_hat, psi: float) -> PositionOutput:
        # each axis on floats: numpy's per-call overhead is most of the cost of 3-vectors
        return self.update_floats(floats3(pos_hat), floats3(vel_hat), floats3(p_d), floats3(v_d), floats3(a_d),
                                  floats3(d_hat), psi)

    def update_floats(self, p, v, pd, vd, ad, dh, psi: float) -> PositionOutput:
        """update() on 3 Python floats each (lists or tuples)."""
        f = _law(self._consts(), *p, *v, *pd, *vd, *ad, *dh, psi)
        if not f[0] > 0.0:
            raise ValueError(f"eq. 4 needs U_z > 0, got {f[0]}")
        return PositionOutput(*f[1:])


@jit.kernel
def _eq4(ux, uy, uz, psi, m):
    """virtual_to_attitude on floats, U_z > 0 (eq. 4)."""
    c, s = math.cos(psi), math.sin(psi)
    theta = math.atan((ux * c + uy * s) / uz)                       # eq. 4, theta_d
    phi = math.atan(math.cos(theta) * (ux * s - uy * c) / uz)       # eq. 4, phi_d
    return phi, theta, uz * m / (math.cos(theta) * math.cos(phi))   # eq. 4, U4


@jit.kernel
def _law(k, p0, p1, p2, v0, v1, v2, pd0, pd1, pd2, vd0, vd1, vd2, ad0, ad1, ad2, dh0, dh1, dh2, psi):
    """PositionLaw.update on floats; k: PositionLaw._consts.  Returns U_z,
    then the fields of PositionOutput (NaN where eq. 4 cannot be applied:
    U_z not > 0)."""
    e0, ed0, S0, u0 = _eq41(p0, v0, pd0, vd0, ad0, dh0, k[0], k[1], k[2], k[3], k[4])
    e1, ed1, S1, u1 = _eq41(p1, v1, pd1, vd1, ad1, dh1, k[5], k[6], k[7], k[8], k[9])
    e2, ed2, S2, u2 = _eq41(p2, v2, pd2, vd2, ad2, dh2, k[10], k[11], k[12], k[13], k[14])
    m, uz_min, max_tilt, thrust_max = k[15], k[16], k[17], k[18]
    uz = uz_min if uz_min > u2 else u2                  # max(u2, uz_min)
    nan = math.nan
    if not uz > 0.0:
        return (uz, (nan, nan, nan), (u0, u1, u2), nan, nan, nan, (e0, e1, e2), (ed0, ed1, ed2), (S0, S1, S2))
    phi, theta, u4 = _eq4(u0, u1, uz, psi, m)
    # tilt limit on the thrust axis, then the thrust limit
    ct = math.cos(phi) * math.cos(theta)
    tilt = math.acos(ct if ct < 1.0 else 1.0)          # min(1, ct)
    if tilt > max_tilt:
        r = math.tan(max_tilt) / math.tan(tilt)
        phi, theta, u4 = _eq4(u0 * r, u1 * r, uz, psi, m)
    u4 = thrust_max if thrust_max < u4 else u4          # min(u4, thrust_max)
    return (uz, eq3(phi, theta, psi, u4, m), (u0, u1, u2), phi, theta, u4, (e0, e1, e2), (ed0, ed1, ed2),
            (S0, S1, S2))


@jit.kernel
def _eq41(pos_hat, vel_hat, p_d, v_d, a_d, d_hat, lam, K, c, g, e_max):
    """Eq. 39 and eq. 41 on one axis: returns (e_hat, e_hat', S_hat, u).

    Departure (e_max finite, position.max_error): the surface takes the
    position error saturated at e_max, S = e' + lambda sat(e), and eq. 41
    its derivative (lambda e' inside, 0 outside).  On S = 0 the vehicle then
    closes a large error at lambda e_max at most instead of asking for
    lambda K e: in sitl.toml's world a 1 m step diverged (the tilt limit and
    the torque-limited attitude loop let the overshoot grow), with e_max =
    0.3 m it settles; below e_max it is eq. 39-41 unchanged.
    """
    e = pos_hat - p_d                             # e_hat_j
    e_dot = vel_hat - v_d                         # e_hat_j'
    inside = not (e > e_max or e < -e_max)        # (a NaN stays a NaN)
    S = e_dot + lam * (e if inside else math.copysign(e_max, e))   # eq. 39 on the estimates
    f = -c * vel_hat                              # f(X_hat) = -c x_hat_2j
    u = a_d - f - (lam * e_dot if inside else 0.0) + g - d_hat - K * S   # eq. 41
    return e, e_dot, S, u



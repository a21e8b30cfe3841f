"""The dual observers: disturbance observers (eq. 7, 8) and the time-varying
delay state observer (eq. 17/18).

Each observer is advanced from the previous update time to the current one
with the input that was held over that interval (zero-order hold), so the
caller passes the input it applied last time.
"""

from __future__ import annotations

import math
from bisect import bisect_left

import numpy as np

from .. import jit
from .util import ArrayField, Lazy, LazyVector, check_dt, floats3


class DisturbanceObserver:
    """Eq. 7 (attitude, i = 1..3) and eq. 8 (position, j = 4..6), three axes at once.

    Both have the form  Z' = L (-a_known(x2, u)) - L d_hat,  d_hat = Z + L x2,
    where a_known is the modelled part of x2' (eq. 5/6 without d).  The error
    d - d_hat then obeys d~' = -L d~ (eq. 11-14): it decays like e^(-L (t - t0)).
    (Eq. 13 prints e^(-L t); the t0 is needed for t0 != 0.)

    One vehicle (L of 3 entries) runs each axis on Python floats (numpy's
    per-call overhead is most of the cost of a 3-vector); a batch
    (mavctl.batch: L and the states (3, N)) runs the same expressions on arrays.
    """

    d_hat = LazyVector()         # one vehicle's update_floats keeps it as floats

    def __init__(self, gain_L):
        jit.warm(__name__, _warm)
        self.L = np.asarray(gain_L, dtype=float)
        self._Z = np.zeros(3)
        self.d_hat = np.zeros(3)
        self._L_of = None            # the L that _Lf was made from (live tuning replaces L)

    @property
    def Z(self) -> np.ndarray:
        return self._Z if type(self._Z) is np.ndarray else np.array(self._Z)

    @Z.setter
    def Z(self, value) -> None:
        self._Z = np.asarray(value, dtype=float)

    def _single(self) -> bool:
        return self.L.ndim <= 1 and self.d_hat.ndim == 1

    def reset(self, x2, d0=None) -> None:
        """Start with estimate d0 (default 0) at the measured rates x2."""
        d0 = np.zeros(3) if d0 is None else np.asarray(d0, dtype=float)
        self.d_hat = d0.copy()
        self._Z = d0 - self.L * np.asarray(x2, dtype=float)
        if self._single():
            self._Z = self._Z.tolist()

    def update(self, dt: float, x2, a_known_prev) -> np.ndarray:
        """Advance over dt with the modelled acceleration a_known_prev that held
        over it (f(X) + b u for eq. 7, f(X) + u - g for eq. 8), then read d_hat
        at the new measured rates x2."""
        check_dt(dt)
        if type(self._Z) is np.ndarray:        # a batch (or Z assigned as an array)
            if not self._single():
                # eq. 7/8: Z' = L(-f - b u) - L d_hat  (resp. L(g - f - u) - L d_hat)
                self._Z = self._Z + dt * self.L * (-np.asarray(a_known_prev) - self.d_hat)
                self.d_hat = self._Z + self.L * np.asarray(x2, dtype=float)
                return self.d_hat
            self._Z = self._Z.tolist()
        self.d_hat = np.array(self._update_floats(dt, floats3(x2), floats3(a_known_prev)))
        return self.d_hat

    def _update_floats(self, dt: float, x2, a_known_prev) -> list:
        """update() on one vehicle's floats (x2, a_known_prev: 3 floats each;
        dt already checked); returns d_hat as 3 floats."""
        self._Z, d = _dob3(self.kernel_consts(), dt, *x2, *a_known_prev, *self._Z,
                           *DisturbanceObserver.d_hat.floats(self))
        return list(d)

    def kernel_consts(self):
        """_dob3's L (one vehicle), rebuilt when L is replaced (live tuning)."""
        if self._L_of is not self.L:
            self._Lf = jit.consts(np.broadcast_to(self.L, (3,)).tolist())
            self._L_of = self.L
        return self._Lf


    def update_floats(self, dt: float, x2: list, a_known_prev: list) -> list:
        """update() for one vehicle on 3 Python floats each; returns d_hat as floats."""
        if type(self._Z) is np.ndarray:
            return self.update(dt, x2, a_known_prev).tolist()
        check_dt(dt)
        d = self.d_hat = self._update_floats(dt, x2, a_known_prev)
        return d


class RampDisturbanceObserver:
    """Departure from eq. 8 (position_dob.omega > 0): a disturbance observer
    whose model is a ramp (d' constant) instead of a constant, three axes at once.

    It observes the measured velocity x2 with the modelled acceleration:

        v_hat'  = a_known + d_hat + l1 (x2 - v_hat)
        d_hat'  = dd_hat + l2 (x2 - v_hat)
        dd_hat' = l3 (x2 - v_hat)

    with l1, l2, l3 = 3 w, 3 w^2, w^3: the error (v~, d~, dd~) has the
    characteristic polynomial (s + w)^3, so it decays like t^2 e^(-w t) and a
    disturbance ramp is followed with no steady error (eq. 8 leaves d'/L).
    Why: eq. 8 is a derivative of the measured velocity at gain L, so its
    estimate carries L times the velocity's noise; with 0.05 m/s of noise
    (sitl.toml) L = 15 and a 12 rad/s low-pass put 0.12 m/s^2 above 5 rad/s
    on U, which the command filter turned into torque, so the filter had to
    stay at 5 rad/s and its lag was most of the x/y error.  With w = 5 the
    high-frequency gain from the velocity's noise to d_hat is l2 = 75 1/s^2
    falling as 1/s (eq. 8 with the low-pass: 180 1/s^2 falling as 1/s),
    and the lag on d4..d6 = 0.1 cos t is about the same (README, "The
    realistic world").  Stepped by Euler like eq. 8 (3 w dt < 2).

    One vehicle keeps its states as Python floats (update_floats), a batch
    (mavctl.batch) as (3, N) arrays (update).
    """

    d_hat = LazyVector()         # one vehicle's update_floats keeps it as floats

    def __init__(self, omega):
        jit.warm(__name__, _warm)
        self.omega = np.asarray(omega, dtype=float)
        self.d_hat = np.zeros(3)
        self._v = self._dd = None

    def _gains(self):
        w = self.omega
        return 3.0 * w, 3.0 * w * w, w * w * w

    def reset(self, x2, d0=None) -> None:
        """Start with estimate d0 (default 0) at the measured velocity x2."""
        x2 = np.asarray(x2, dtype=float)
        d0 = np.zeros_like(x2) if d0 is None else np.asarray(d0, dtype=float)
        self.d_hat = d0.copy()
        if x2.ndim == 1 and self.omega.ndim <= 1:
            self._v, self._d, self._dd = x2.tolist(), d0.tolist(), [0.0, 0.0, 0.0]
        else:
            self._v, self._d, self._dd = x2.copy(), d0.copy(), np.zeros_like(x2)

    def update(self, dt: float, x2, a_known_prev) -> np.ndarray:
        """Advance over dt with the modelled acceleration that held over it;
        returns d_hat (arrays of one vehicle or of a batch)."""
        if type(self._v) is not np.ndarray:
            return np.array(self.update_floats(dt, floats3(x2), floats3(a_known_prev)))
        check_dt(dt)
        l1, l2, l3 = self._gains()
        e = np.asarray(x2, dtype=float) - self._v
        self._v = self._v + dt * (np.asarray(a_known_prev) + self._d + l1 * e)
        self._d, self._dd = self._d + dt * (self._dd + l2 * e), self._dd + dt * l3 * e
        self.d_hat = self._d
        return self.d_hat

    def update_floats(self, dt: float, x2: list, a_known_prev: list) -> list:
        """update() for one vehicle on 3 Python floats each; returns d_hat as floats."""
        check_dt(dt)
        if self._gains_of is not self.omega:
            g = [np.broadcast_to(x, (3,)).tolist() for x in self._gains()]
            self._lf = jit.consts([g[j][i] for i in range(3) for j in range(3)])
            self._gains_of = self.omega
        self._v, self._d, self._dd = _ramp3(self._lf, dt, *x2, *a_known_prev, *self._v, *self._d, *self._dd)
        d = self.d_hat = list(self._d)
        return d

    _gains_of = None                 # the omega that _lf was made from (live tuning replaces omega)


@jit.kernel
def _dob3(L, dt, x0, x1, x2, a0, a1, a2, Z0, Z1, Z2, d0, d1, d2):
    """DisturbanceObserver's step on floats (eq. 7/8): the new Z and d_hat."""
    # eq. 7/8: Z' = L(-f - b u) - L d_hat  (resp. L(g - f - u) - L d_hat)
    Z0 = Z0 + dt * L[0] * (-a0 - d0)
    Z1 = Z1 + dt * L[1] * (-a1 - d1)
    Z2 = Z2 + dt * L[2] * (-a2 - d2)
    return (Z0, Z1, Z2), (Z0 + L[0] * x0, Z1 + L[1] * x1, Z2 + L[2] * x2)


@jit.kernel
def _ramp3(k, dt, x0, x1, x2, a0, a1, a2, v0, v1, v2, d0, d1, d2, dd0, dd1, dd2):
    """RampDisturbanceObserver's step on floats; k: (l1, l2, l3) of each
    axis.  Returns the new (v_hat, d_hat, dd_hat)."""
    x = _ramp_axis(k[0], k[1], k[2], dt, x0, a0, v0, d0, dd0)
    y = _ramp_axis(k[3], k[4], k[5], dt, x1, a1, v1, d1, dd1)
    z = _ramp_axis(k[6], k[7], k[8], dt, x2, a2, v2, d2, dd2)
    return (x[0], y[0], z[0]), (x[1], y[1], z[1]), (x[2], y[2], z[2])


@jit.kernel
def _ramp_axis(l1, l2, l3, dt, x, a, v, d, dd):
    """The ramp observer's three rows on one axis, stepped by Euler (RampDisturbanceObserver)."""
    e = x - v
    return v + dt * (a + d + l1 * e), d + dt * (dd + l2 * e), dd + dt * l3 * e


_NO_RECORD = (0.0,) * 9


def _warm() -> None:
    _eq18(jit.consts([1.0] * 18), 0.01, True, True, *[0.1] * 34)
    _dob3(jit.consts([1.0] * 3), 0.01, *[0.1] * 12)
    _ramp3(jit.consts([1.0] * 9), 0.01, *[0.1] * 15)


@jit.kernel
def _eq18(k, dt, comp, has_v, i0, i1, i2, tC0, tC1, tC2, tB0, tB1, tB2, sigma, C0, C1, C2, B0, B1, B2,
          b0, b1, b2, p0, p1, p2, v0, v1, v2, u0, u1, u2, d0, d1, d2, m0, m1, m2):
    """DelayObserver's step on floats: eq. 18 on each axis from the
    innovation i, the history's C and B at the sample's time (tC, tB) when
    comp (carried to the present), the state (C, B, b_hat, p_hat, v_hat),
    u, d_hat and, when has_v, the measured velocity m; k: _consts.  Returns
    the new (p_hat, v_hat, b_hat, C, B), 3 floats each."""
    if comp:
        # departure: the innovation carried to the present (DelayObserver's docstring)
        i0 = i0 - (C0 - tC0) + (B0 - tB0) - b0 * sigma
        i1 = i1 - (C1 - tC1) + (B1 - tB1) - b1 * sigma
        i2 = i2 - (C2 - tC2) + (B2 - tB2) - b2 * sigma
    x = _eq18_axis(k, 0, dt, has_v, i0, C0, B0, b0, p0, v0, u0, d0, m0)
    y = _eq18_axis(k, 6, dt, has_v, i1, C1, B1, b1, p1, v1, u1, d1, m1)
    z = _eq18_axis(k, 12, dt, has_v, i2, C2, B2, b2, p2, v2, u2, d2, m2)
    return ((x[0], y[0], z[0]), (x[1], y[1], z[1]), (x[2], y[2], z[2]), (x[3], y[3], z[3]),
            (x[4], y[4], z[4]))


@jit.kernel
def _eq18_axis(k, j, dt, has_v, ci, Ci, Bi, bi, pi, vi, ui, di, mi):
    k1, k2, kv, kb, c, g = k[j], k[j + 1], k[j + 2], k[j + 3], k[j + 4], k[j + 5]
    chi = ui - g - c * vi                               # eq. 6 model
    pos_dot = vi + k1 * ci                              # eq. 18, first row
    vel_dot = chi + k2 * ci + di                        # eq. 18, second row
    if has_v:
        vel_dot = vel_dot + kv * (mi - bi - vi)         # departure: current velocity
        bi = bi - dt * kb * ci
    return pi + dt * pos_dot, vi + dt * vel_dot, bi, Ci + dt * k1 * ci, Bi + dt * bi


def make_position_dob(L, omega):
    """Eq. 8 with gain L, or the ramp-model observer with poles at omega
    where omega > 0 (a departure; RampDisturbanceObserver)."""
    return RampDisturbanceObserver(omega) if np.any(np.asarray(omega) > 0.0) else DisturbanceObserver(L)



def delay_margin_s(k1: float, k2: float, kv: float = 0.0) -> float:
    """Largest constant measurement delay for which eq. 18's error dynamics
    stay stable.

    kv = 0 (eq. 18 as printed): p~'' + (k1 p~' + k2 p~)(t - tau) = 0.  The loop
    (k1 s + k2)/s^2 crosses unit gain at w^2 = (k1^2 + sqrt(k1^4 + 4 k2^2))/2,
    with phase margin atan2(k1 w, k2); the delay margin is that margin over w.
    For k1 = 2kn, k2 = kn^2 it is 0.6475/kn.
    kv > 0 (the current-velocity innovation): p~' = v~ - k1 p~(t - tau),
    v~' = -kv v~ - k2 p~(t - tau); the loop (k1 s + k1 kv + k2)/(s (s + kv)),
    whose crossover is found by bisection.  (The slow bias estimate kb is
    left out.)
    """
    if k1 <= 0.0 or k2 <= 0.0:
        return 0.0
    if kv <= 0.0:
        w = math.sqrt((k1 * k1 + math.sqrt(k1 ** 4 + 4.0 * k2 * k2)) / 2.0)
        return math.atan2(k1 * w, k2) / w
    c = k1 * kv + k2
    gain = lambda w: math.hypot(k1 * w, c) / (w * math.hypot(w, kv))   # noqa: E731
    lo, hi = 1e-6, 1e6
    for _ in range(200):                       # |L| falls monotonically with w
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if gain(mid) > 1.0 else (lo, mid)
    w = math.sqrt(lo * hi)
    pm = math.pi / 2 + math.atan2(k1 * w, c) - math.atan2(w, kv)
    return pm / w


class DelayObserverState(Lazy):
    """pos: x_hat_{2j-1} (m); vel: x_hat_{2j} (m/s); innovation:
    y(t - sigma) - x_hat(t - sigma) (m); sigma_s: the age of the sample in
    use (s, nan before the first).  The vectors may be given as floats: they
    are made arrays when read (util.Lazy)."""

    __slots__ = ("_innovation", "_pos", "_vel", "sigma_s")
    _fields = ("pos", "vel", "innovation", "sigma_s")
    pos = ArrayField()
    vel = ArrayField()
    innovation = ArrayField()

    def __init__(self, pos, vel, innovation, sigma_s: float):
        self._pos, self._vel, self._innovation, self.sigma_s = pos, vel, innovation, sigma_s


class DelayObserver:
    """Eq. 17/18 for the three position axes, with per-sample delays.

    Each measurement comes with the time it was taken, so sigma is known per
    sample.  The observer keeps the history of its own position estimate, so
    x_hat(t - sigma) can be read for any sigma up to `history_s`; it uses the
    newest sample (by sample time) that has arrived, so samples may arrive
    late or out of order:

        p_hat' = v_hat + k1 (y(t-s) - p_hat(t-s))                         (eq. 18)
        v_hat' = chi(x_hat, u) + k2 (y(t-s) - p_hat(t-s)) + d_hat         (eq. 18)

    with chi = u - g - k v_hat / m (eq. 6) and k1 = 2 kn, k2 = kn^2 (eq. 19-20).

    Departure (kv > 0): where the vehicle publishes its current velocity v_m
    (an estimator's output), the second row also gets kv (v_m - v_hat).  That
    innovation is not delayed (it widens eq. 18's delay margin: delay_margin_s
    with kv); it makes v_hat
    follow the measured velocity at bandwidth kv instead of relying on
    d_hat being exact: with velocity noise 0.05 m/s, eq. 8 can only be run at
    a low L, and its lag error over k2 = kn^2 was 0.08-0.12 m of position error
    (README, "the realistic world").  kv = 0 is eq. 18 as printed.
    A published velocity carries a slowly wandering bias b, which would leave
    v_hat off by b and p_hat off by about b/k1; with kb > 0 the delayed
    position innovation estimates it (b_hat' = -kb innovation) and kv acts on
    v_m - b_hat.

    Departure (compensate = True, needs kv > 0): eq. 18 applies the same
    delayed innovation for as long as the sample is the newest, on top of the
    corrections it has already caused since t - sigma; that is what limits
    k1, k2 and kb to the delay margin.  With compensate, the innovation is
    first carried to the present with the observer's own corrections since
    the sample was taken:

        i~ = (y(t-s) - p_hat(t-s)) - (C(t) - C(t-s)) + int_{t-s}^{t} (b_hat(r) - b_hat(t)) dr

    where C is the integral of the k1 corrections and the last term is what
    the present bias estimate says the velocity was off by since (v_hat
    follows v_m - b_hat).  i~ estimates p - p_hat *now*, so eq. 18 acts on a
    current error: with b the bias error, e' = -b~ - k1 i~, b~' = kb i~,
    i~ = e + b~ s, which is stable for every delay s < k1 / kb (the
    characteristic polynomial is s^2 + (k1 - kb s) s + kb; test_observers).
    In sitl.toml it let kn go from 0.5 to 1 and kb from 0.35 to 1 (README,
    "The realistic world").
    """

    innovation = LazyVector()    # the last step's y(t - s) - p_hat(t - s), m (floats until read)

    def __init__(self, k1, k2, drag_over_mass, gravity_vec, history_s: float,
                 max_rate_hz: float = 1000.0, kv=0.0, kb=0.0, compensate: bool = False):
        jit.warm(__name__, _warm)
        self.compensate = bool(compensate)
        self.kv = np.asarray(kv, dtype=float) * np.ones(3)
        self.kb = np.asarray(kb, dtype=float) * np.ones(3)
        self.k1 = np.asarray(k1, dtype=float)
        self.k2 = np.asarray(k2, dtype=float)
        self.c = np.asarray(drag_over_mass, dtype=float)
        self.g = np.asarray(gravity_vec, dtype=float)
        self.history_s = float(history_s)
        n = int(math.ceil(self.history_s * max_rate_hz)) + 8
        # the history, a ring of n records in time order mod n (Python floats:
        # one record is written and at most one bracket read per step)
        self._n = n
        self._t = [-math.inf] * n
        self._p = [None] * n     # per record: 9 floats, p_hat, C (integral of k1 i), integral of b_hat
        self._head = 0           # next write slot
        self._count = 0
        self._then = None        # (t_query, t of the later record, record): the newest sample's bracket
        self._gains_of = None    # the gain arrays _axes was made from (live tuning replaces them)
        # the state, one float per axis
        self._pos = [0.0] * 3
        self._vel = [0.0] * 3
        self._bias = [0.0] * 3    # estimate of the measured velocity's bias (m/s)
        self._corr = [0.0] * 3    # C(t)
        self._bias_int = [0.0] * 3  # integral of b_hat
        self.t = 0.0
        self._y = None           # newest sample (t_sample, pos as 3 floats)
        self.rejected_old = 0    # samples older than the history
        self.superseded = 0      # samples arriving after a newer one
        self.innovation = np.zeros(3)

    pos = property(lambda self: np.array(self._pos),
                   lambda self, v: setattr(self, "_pos", floats3(np.asarray(v, dtype=float))),
                   doc="x_hat_{2j-1}, m")
    vel = property(lambda self: np.array(self._vel),
                   lambda self, v: setattr(self, "_vel", floats3(np.asarray(v, dtype=float))),
                   doc="x_hat_{2j}, m/s")
    bias = property(lambda self: np.array(self._bias),
                    lambda self, v: setattr(self, "_bias", floats3(np.asarray(v, dtype=float))),
                    doc="estimate of the measured velocity's bias, m/s")

    def _consts(self):
        """The kernel's constants (k1, k2, kv, kb, c, g of each axis), rebuilt
        when a gain array is replaced (live tuning)."""
        of = self._gains_of
        if (of is None or of[0] is not self.k1 or of[1] is not self.k2 or of[2] is not self.kv
                or of[3] is not self.kb or of[4] is not self.c or of[5] is not self.g):
            arrs = (self.k1, self.k2, self.kv, self.kb, self.c, self.g)
            axes = zip(*(np.broadcast_to(a, (3,)).tolist() for a in arrs))
            self._consts_c = jit.consts([x for a in axes for x in a])
            self._gains_of = arrs
        return self._consts_c

    def reset(self, t: float, pos, vel=None) -> None:
        self.t = float(t)
        self.pos = pos
        self.vel = np.zeros(3) if vel is None else vel
        self._t = [-math.inf] * self._n
        self._p = [None] * self._n
        self._head = 0
        self._count = 0
        self._then = None
        self._y = None
        self.innovation = np.zeros(3)
        self._bias = [0.0] * 3
        self._corr = [0.0] * 3
        self._bias_int = [0.0] * 3
        self._record()

    def _record(self) -> None:
        h = self._head
        self._t[h] = self.t
        self._p[h] = (*self._pos, *self._corr, *self._bias_int)
        self._head = h + 1 if h + 1 < self._n else 0
        if self._count < self._n:
            self._count += 1

    def estimate_at(self, t_query: float) -> np.ndarray | None:
        """x_hat position at an earlier time, linearly interpolated from the
        history; None if t_query is older than the history or in the future."""
        rec = self._record_at(t_query)
        return None if rec is None else np.array(rec[:3])

    def _record_at(self, t_query: float):
        """(p_hat, C, integral of b_hat) at t_query, interpolated: 9 floats."""
        cnt = self._count
        if cnt == 0:
            return None
        ts, n, h = self._t, self._n, self._head
        lo = h - cnt                      # the oldest record (negative: the ring has wrapped)
        t_old = ts[lo]
        if t_query < t_old or t_query > ts[h - 1] + 1e-9:
            return None
        c = self._then
        if c is not None and c[0] == t_query and t_old < c[1]:
            return c[2]                   # the same bracket, still held (records never change)
        # bisect on the times: k is the first record at or after t_query
        if lo >= 0:
            first, k = lo, bisect_left(ts, t_query, lo, h)
            beyond = k == h
        else:
            first = n + lo
            if t_query <= ts[n - 1]:
                k, beyond = bisect_left(ts, t_query, first, n), False
            else:
                k = bisect_left(ts, t_query, 0, h)
                beyond = k == h
        if beyond:
            return self._p[h - 1]
        if k == first:
            return self._p[first]
        t0, t1 = ts[k - 1], ts[k]        # k - 1 = -1 is the ring's last slot
        w = 0.0 if t1 <= t0 else (t_query - t0) / (t1 - t0)
        rec = tuple((1.0 - w) * a + w * b for a, b in zip(self._p[k - 1], self._p[k]))
        self._then = (t_query, t1, rec)
        return rec

    def add_sample(self, t_sample: float, pos) -> bool:
        """Take a position measured at t_sample.  Returns False if it is not
        used (older than the newest sample already held, or than the history)."""
        if self._y is not None and t_sample <= self._y[0]:
            self.superseded += 1
            return False
        if t_sample < self.t - self.history_s or t_sample > self.t + 1e-6:
            self.rejected_old += 1
            return False
        self._y = (float(t_sample), floats3(np.asarray(pos, dtype=float)))
        return True

    def update(self, dt: float, u_prev, d_hat, v_meas=None) -> DelayObserverState:
        """Advance from self.t to self.t + dt with the virtual input u_prev
        (U_x, U_y, U_z of eq. 3) held over the interval, the disturbance
        estimate d_hat (zeros when there is no disturbance observer) and the
        measured current velocity (None: not used)."""
        check_dt(dt)
        return self._update_floats(dt, floats3(u_prev), floats3(d_hat),
                                   None if v_meas is None else floats3(v_meas))

    def _update_floats(self, dt: float, u_prev, d_hat, v_meas) -> DelayObserverState:
        """update() on 3 floats each (dt already checked); each axis on floats."""
        sigma = math.nan
        innov = (0.0, 0.0, 0.0)
        then = None
        if self._y is not None:
            ts, y = self._y
            then = self._record_at(ts)
            if then is not None:
                innov = (y[0] - then[0], y[1] - then[1], y[2] - then[2])   # y(t - s) - x_hat(t - s)
                sigma = self.t - ts
        comp = self.compensate and then is not None
        if then is None:
            then = _NO_RECORD
        self._pos, self._vel, self._bias, self._corr, self._bias_int = _eq18(
            self._consts(), dt, comp, v_meas is not None, *innov, *then[3:], sigma, *self._corr, *self._bias_int,
            *self._bias, *self._pos, *self._vel, *u_prev, *d_hat, *(v_meas or _NO_RECORD[:3]))
        self.t += dt
        self.innovation = innov
        self._record()
        return DelayObserverState(self._pos, self._vel, innov, sigma)

"""The dual observers: disturbance observers (eq. 7, 8) and the time-varying
delay state observer (eq. 17/18).

Each observer is advanced from the previous update time to the current one
with the input that was held over that interval (zero-order hold), so the
caller passes the input it applied last time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .util import check_dt


class DisturbanceObserver:
    """Eq. 7 (attitude, i = 1..3) and eq. 8 (position, j = 4..6), three axes at once.

    Both have the form  Z' = L (-a_known(x2, u)) - L d_hat,  d_hat = Z + L x2,
    where a_known is the modelled part of x2' (eq. 5/6 without d).  The error
    d - d_hat then obeys d~' = -L d~ (eq. 11-14): it decays like e^(-L (t - t0)).
    (Eq. 13 prints e^(-L t); the t0 is needed for t0 != 0.)
    """

    def __init__(self, gain_L):
        self.L = np.asarray(gain_L, dtype=float)
        self.Z = np.zeros(3)
        self.d_hat = np.zeros(3)

    def reset(self, x2, d0=None) -> None:
        """Start with estimate d0 (default 0) at the measured rates x2."""
        d0 = np.zeros(3) if d0 is None else np.asarray(d0, dtype=float)
        self.Z = d0 - self.L * np.asarray(x2, dtype=float)
        self.d_hat = d0.copy()

    def update(self, dt: float, x2, a_known_prev) -> np.ndarray:
        """Advance over dt with the modelled acceleration a_known_prev that held
        over it (f(X) + b u for eq. 7, f(X) + u - g for eq. 8), then read d_hat
        at the new measured rates x2."""
        check_dt(dt)
        # eq. 7/8: Z' = L(-f - b u) - L d_hat  (resp. L(g - f - u) - L d_hat)
        self.Z = self.Z + dt * self.L * (-np.asarray(a_known_prev) - self.d_hat)
        self.d_hat = self.Z + self.L * np.asarray(x2, dtype=float)
        return self.d_hat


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


@dataclass(frozen=True)
class DelayObserverState:
    pos: np.ndarray          # x_hat_{2j-1}, m
    vel: np.ndarray          # x_hat_{2j}, m/s
    innovation: np.ndarray   # y(t - sigma) - x_hat(t - sigma), m
    sigma_s: float           # age of the sample in use, s (nan before the first)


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

    def __init__(self, k1, k2, drag_over_mass, gravity_vec, history_s: float,
                 max_rate_hz: float = 1000.0, kv=0.0, kb=0.0, compensate: bool = False):
        self.compensate = bool(compensate)
        self.kv = np.asarray(kv, dtype=float) * np.ones(3)
        self.kb = np.asarray(kb, dtype=float) * np.ones(3)
        self.bias = np.zeros(3)      # estimate of the measured velocity's bias (m/s)
        self.k1 = np.asarray(k1, dtype=float)
        self.k2 = np.asarray(k2, dtype=float)
        self.c = np.asarray(drag_over_mass, dtype=float)
        self.g = np.asarray(gravity_vec, dtype=float)
        self.history_s = float(history_s)
        n = int(math.ceil(self.history_s * max_rate_hz)) + 8
        self._t = np.full(n, -np.inf)
        self._p = np.zeros((n, 9))   # per record: p_hat, C (integral of k1 i), integral of b_hat
        self._head = 0           # next write slot; entries are in time order mod n
        self._count = 0
        self.pos = np.zeros(3)
        self.vel = np.zeros(3)
        self.t = 0.0
        self._y = None           # newest sample (t_sample, pos)
        self.rejected_old = 0    # samples older than the history
        self.superseded = 0      # samples arriving after a newer one
        self.innovation = np.zeros(3)
        self._corr = np.zeros(3)     # C(t)
        self._bias_int = np.zeros(3)  # integral of b_hat

    def reset(self, t: float, pos, vel=None) -> None:
        self.t = float(t)
        self.pos = np.asarray(pos, dtype=float).copy()
        self.vel = np.zeros(3) if vel is None else np.asarray(vel, dtype=float).copy()
        self._t[:] = -np.inf
        self._head = 0
        self._count = 0
        self._y = None
        self.innovation = np.zeros(3)
        self.bias = np.zeros(3)
        self._corr = np.zeros(3)
        self._bias_int = np.zeros(3)
        self._record()

    def _record(self) -> None:
        self._t[self._head] = self.t
        self._p[self._head, :3] = self.pos
        self._p[self._head, 3:6] = self._corr
        self._p[self._head, 6:] = self._bias_int
        self._head = (self._head + 1) % len(self._t)
        self._count = min(self._count + 1, len(self._t))

    def estimate_at(self, t_query: float) -> np.ndarray | None:
        """x_hat position at an earlier time, linearly interpolated from the
        history; None if t_query is older than the history or in the future."""
        rec = self._record_at(t_query)
        return None if rec is None else rec[:3]

    def _record_at(self, t_query: float) -> np.ndarray | None:
        """(p_hat, C, integral of b_hat) at t_query, interpolated."""
        n = len(self._t)
        if self._count == 0:
            return None
        order = (np.arange(self._count) + self._head - self._count) % n
        ts = self._t[order]
        if t_query < ts[0] or t_query > ts[-1] + 1e-9:
            return None
        k = int(np.searchsorted(ts, t_query))
        if k == 0:
            return self._p[order[0]].copy()
        if k >= len(ts):
            return self._p[order[-1]].copy()
        t0, t1 = ts[k - 1], ts[k]
        w = 0.0 if t1 <= t0 else (t_query - t0) / (t1 - t0)
        return (1.0 - w) * self._p[order[k - 1]] + w * self._p[order[k]]

    def add_sample(self, t_sample: float, pos) -> bool:
        """Take a position measured at t_sample.  Returns False if it is not
        used (older than the newest sample already held, or than the history)."""
        if self._y is not None and t_sample <= self._y[0]:
            self.superseded += 1
            return False
        if t_sample < self.t - self.history_s or t_sample > self.t + 1e-6:
            self.rejected_old += 1
            return False
        self._y = (float(t_sample), np.asarray(pos, dtype=float).copy())
        return True

    def update(self, dt: float, u_prev, d_hat, v_meas=None) -> DelayObserverState:
        """Advance from self.t to self.t + dt with the virtual input u_prev
        (U_x, U_y, U_z of eq. 3) held over the interval, the disturbance
        estimate d_hat (zeros when there is no disturbance observer) and the
        measured current velocity (None: not used)."""
        check_dt(dt)
        sigma = math.nan
        innov = np.zeros(3)
        then = None
        if self._y is not None:
            ts, y = self._y
            then = self._record_at(ts)
            if then is not None:
                innov = y - then[:3]            # y(t - s) - x_hat(t - s)
                sigma = self.t - ts
        corr = innov
        if self.compensate and then is not None and self._y is not None:
            # departure: the innovation carried to the present (class docstring)
            corr = (innov - (self._corr - then[3:6])
                    + (self._bias_int - then[6:]) - self.bias * sigma)
        chi = np.asarray(u_prev) - self.g - self.c * self.vel       # eq. 6 model
        pos_dot = self.vel + self.k1 * corr                         # eq. 18, first row
        vel_dot = chi + self.k2 * corr + np.asarray(d_hat)          # eq. 18, second row
        if v_meas is not None:
            vel_dot = vel_dot + self.kv * (np.asarray(v_meas) - self.bias - self.vel)   # departure: current velocity
            self.bias = self.bias - dt * self.kb * corr
        self._corr = self._corr + dt * self.k1 * corr
        self._bias_int = self._bias_int + dt * self.bias
        self.pos = self.pos + dt * pos_dot
        self.vel = self.vel + dt * vel_dot
        self.t += dt
        self.innovation = innov
        self._record()
        return DelayObserverState(self.pos.copy(), self.vel.copy(), innov, sigma)

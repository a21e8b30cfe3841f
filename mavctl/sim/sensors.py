"""Sensors of the simulated vehicle, one class each, seeded by the generator
passed in (every noise source is written here once).

- DelayedGps: position samples stamped with the time they were true and
  released late (eq. 16), with noise and dropouts; each carries the
  velocity of its time, with a noise of its own.
- VelocitySensor: the current velocity as an estimator publishes it: white
  noise plus a slowly wandering (first-order Gauss-Markov) bias.
- AttitudeSensor: Euler angles and Euler rates with white noise.
- Accelerometer: the IMU's specific force with white noise.

Two delay kinds matter (docs/link.md):
- `paper`: eq. 16 as printed, y(t) = x(t - sigma(t)).  The position in use at
  time t is sigma(t) old, sigma(t) wanders over [min, max] (mean about the
  middle), and samples arrive in order (sigma changes slower than time).
- `uniform`: a network's case.  Each sample gets its own independent delay in
  [min, max] and the newest sample that has arrived is used, so the age of
  what is used is much smaller than sigma (mean about 0.2 s for [0, 1] s at
  30 Hz).
Also `none`, `constant` (sigma = max) and `random_walk` (per-sample delays of a
bounded random walk, released as they fall due).
"""

from __future__ import annotations

import enum
import heapq
import math
from dataclasses import dataclass, field

import numpy as np


class DelayKind(enum.IntEnum):     # values are those of the SIM_GPS_DLY_MODE parameter
    NONE = 0
    UNIFORM = 1        # network: sigma ~ U[min, max] per sample, newest used
    CONSTANT = 2       # sigma = max
    RANDOM_WALK = 3    # per-sample sigma from a bounded random walk in [min, max]
    PAPER = 4          # eq. 16: the sample in use is sigma(t) old, in order

    @property
    def label(self) -> str:
        """The name params files and command lines use: none, uniform, ..."""
        return self.name.lower()

    @classmethod
    def from_label(cls, label: str) -> "DelayKind":
        return cls[label.upper()]


# sigma(t) of the `paper` kind changes at a rate drawn in [-PAPER_RATE, PAPER_RATE]
# (s/s), redrawn on average every PAPER_HOLD_S: below 1 s/s, so sample times
# never go back and samples arrive in order; fast enough that a 60 s flight
# sees sigma sweep [min, max] several times.
PAPER_RATE = 0.9
PAPER_HOLD_S = 1.0


_PAPER = DelayKind.PAPER        # (looked up once: sample_due runs every physics step)


@dataclass
class DelayModel:
    kind: DelayKind = DelayKind.UNIFORM
    min_s: float = 0.0
    max_s: float = 1.0
    walk_step_s: float = 0.02      # std of one random-walk step
    _walk: float = field(default=0.0, repr=False)

    def draw(self, rng: np.random.Generator) -> float:
        """sigma of one sample (kinds other than `paper`)."""
        if self.kind is DelayKind.NONE:
            return 0.0
        if self.kind is DelayKind.CONSTANT:
            return self.max_s
        if self.kind is DelayKind.UNIFORM:
            return float(rng.uniform(self.min_s, self.max_s))
        w = self._walk + float(rng.normal(0.0, self.walk_step_s))
        self._walk = _reflect(w, self.min_s, self.max_s)
        return self._walk


def _reflect(w: float, lo: float, hi: float) -> float:
    if hi <= lo:
        return lo
    while w < lo or w > hi:
        w = 2 * lo - w if w < lo else 2 * hi - w
    return w


class PaperSigma:
    """sigma(t) of eq. 16 on a release grid: piecewise linear, slope in
    [-PAPER_RATE, PAPER_RATE] redrawn at exponential intervals, reflected at
    [min, max].  Its stationary distribution is uniform on [min, max]."""

    def __init__(self, min_s: float, max_s: float, rng: np.random.Generator):
        self.lo, self.hi, self.rng = min_s, max_s, rng
        self.sigma = float(rng.uniform(min_s, max_s)) if max_s > min_s else min_s
        self.rate = float(rng.uniform(-PAPER_RATE, PAPER_RATE))
        self.hold = float(rng.exponential(PAPER_HOLD_S))

    def advance(self, dt: float) -> float:
        self.hold -= dt
        if self.hold <= 0.0:
            self.rate = float(self.rng.uniform(-PAPER_RATE, PAPER_RATE))
            self.hold = float(self.rng.exponential(PAPER_HOLD_S))
        s = self.sigma + self.rate * dt
        if s < self.lo or s > self.hi:
            self.rate = -self.rate
            s = _reflect(s, self.lo, self.hi)
        self.sigma = s
        return s


@dataclass(frozen=True)
class GpsSample:
    t_sample: float           # when the position was true (s, vehicle time)
    t_release: float          # when it becomes available (s)
    pos: tuple                # measured position, paper frame (m)
    true_pos: tuple           # truth at t_sample, for logs
    sigma_s: float            # t_release - t_sample
    vel: tuple = (float("nan"),) * 3     # velocity at t_sample, with the fix's velocity noise (its velocity fields)


class DelayedGps:
    """Samples the true position at `rate_hz` and releases each sample late.

    Call sample_due(t) / take(t, pos) every physics step and release(t) when
    you want what has arrived.  Kinds other than `paper`: a sample is taken
    on the rate grid and released sigma later.  `paper`: releases are on the
    rate grid and each release carries the position of sigma(t_release)
    earlier; the sample instants are scheduled max_s ahead so no history of
    the truth is needed.  A dropped sample (probability `dropout`) is taken
    and never released."""

    def __init__(self, rate_hz: float, delay: DelayModel, rng: np.random.Generator,
                 noise_std_m: float = 0.0, dropout: float = 0.0, vel_noise: float = 0.0,
                 vel_rng: np.random.Generator | None = None):
        self.period = 1.0 / rate_hz
        self.delay = delay
        self.rng = rng
        self.noise = noise_std_m
        self.dropout = dropout
        # the velocity of a fix: its own generator, so that it leaves the positions' draws as they were
        self.vel_noise = vel_noise
        self._vel_z = Normals(vel_rng if vel_rng is not None else np.random.default_rng(0))
        self._next = 0.0
        self._queue: list = []
        self._n = 0
        self._paper: PaperSigma | None = None
        self._plan: list = []         # paper: (t_sample, t_release) planned, in order
        self.dropped = 0

    def reset(self, t: float) -> None:
        self._next = t
        self._queue.clear()
        self._plan.clear()
        self._paper = None

    def _plan_paper(self, t: float) -> None:
        """Plan releases up to max_s ahead of t, each sigma(t_release) late."""
        d = self.delay
        if self._paper is None:
            self._paper = PaperSigma(d.min_s, d.max_s, self.rng)
            self._release_next = t + d.max_s
        while self._release_next <= t + d.max_s + 1e-9:
            r = self._release_next
            sig = self._paper.advance(self.period)
            self._plan.append((r - sig, r))
            self._release_next = r + self.period

    def sample_due(self, t: float) -> bool:
        if self.delay.kind is _PAPER:
            self._plan_paper(t)
            return bool(self._plan) and t + 1e-9 >= self._plan[0][0]
        return t + 1e-9 >= self._next

    def quiet(self):
        """(a1, b1, c1, a2, b2, c2) such that sample_due(t) does nothing and
        returns False at every t with (t + a1) + b1 < c1 and (t + a2) + b2 < c2
        (the same comparisons sample_due makes, so a kernel can skip the
        steps in between); None when sample_due must be called."""
        d = self.delay
        if d.kind is _PAPER:
            if self._paper is None:
                return None
            return (1e-9, 0.0, float(self._plan[0][0]) if self._plan else math.inf,
                    float(d.max_s), 1e-9, float(self._release_next))
        return (1e-9, 0.0, float(self._next), 0.0, 0.0, math.inf)

    def take(self, t: float, true_pos, true_vel=None) -> None:
        """Sample the truth at time t (call when sample_due(t))."""
        if self.delay.kind is DelayKind.PAPER:
            _, t_release = self._plan.pop(0)
            sigma = max(t_release - t, 0.0)
        else:
            sigma = self.delay.draw(self.rng)
            self._next += self.period
            if self._next <= t:                       # fell behind: resynchronise
                self._next = t + self.period
        p = tuple(float(v) for v in true_pos)
        if self.noise > 0.0:
            meas = tuple(v + float(self.rng.normal(0.0, self.noise)) for v in p)
        else:
            meas = p
        if self.dropout > 0.0 and float(self.rng.random()) < self.dropout:
            self.dropped += 1
            return
        if true_vel is None:
            vel = (float("nan"),) * 3
        elif self.vel_noise > 0.0:
            n, (z0, z1, z2) = self.vel_noise, self._vel_z.take3()
            v0, v1, v2 = (float(v) for v in true_vel)
            vel = (v0 + n * z0, v1 + n * z1, v2 + n * z2)
        else:
            vel = tuple(float(v) for v in true_vel)
        heapq.heappush(self._queue, (t + sigma, self._n, GpsSample(t, t + sigma, meas, p, sigma, vel)))
        self._n += 1

    def release(self, t: float) -> list[GpsSample]:
        """Samples whose delay has elapsed by time t, in release order."""
        out = []
        while self._queue and self._queue[0][0] <= t + 1e-9:
            out.append(heapq.heappop(self._queue)[2])
        return out


class Normals:
    """A generator's standard normals, drawn in blocks and handed out in
    order.  They are the numbers that drawing them call by call would give
    (numpy's normal(loc, scale) is loc + scale * standard_normal, one value
    after the other), for a fraction of numpy's per-call cost; the generator
    must have no other user."""

    BLOCK = 600

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self._z: list = []
        self._i = 0

    def take3(self) -> tuple:
        i, z = self._i, self._z
        if i + 3 > len(z):
            z = self._z = z[i:] + self.rng.standard_normal(self.BLOCK).tolist()
            i = 0
        self._i = i + 3
        return z[i], z[i + 1], z[i + 2]


class VelocitySensor:
    """v_meas = v + b + n: n white (std `noise`), b a first-order Gauss-Markov
    bias with stationary std `bias` (bias_z times that on z) and correlation
    time `bias_tau_s`."""

    def __init__(self, rng: np.random.Generator, noise: float = 0.0, bias: float = 0.0,
                 bias_tau_s: float = 30.0, bias_z: float = 1.0):
        self.rng, self.noise, self.bias_std, self.tau, self.bias_z = rng, noise, bias, bias_tau_s, bias_z
        self._b = (rng.normal(0.0, bias, 3) * [1.0, 1.0, bias_z]).tolist() if bias > 0.0 else [0.0] * 3
        self._z = Normals(rng)                 # every later draw
        self.t: float | None = None
        self._last = None

    b = property(lambda self: np.array(self._b), doc="the bias now (m/s)")

    def measure(self, t: float, vel) -> np.ndarray:
        """One reading per time: consumers of one instant see the same one."""
        if self.t == t and self._last is not None:
            return self._last
        v0, v1, v2 = vel.tolist() if type(vel) is np.ndarray else (float(x) for x in vel)
        b = self._b
        if self.bias_std > 0.0 and self.t is not None and t > self.t:
            a = math.exp(-(t - self.t) / self.tau)
            q = math.sqrt(1.0 - a * a) * self.bias_std
            z0, z1, z2 = self._z.take3()
            b = self._b = [a * b[0] + q * z0, a * b[1] + q * z1, a * b[2] + q * self.bias_z * z2]
        self.t = t
        if self.noise > 0.0:
            n = self.noise
            z0, z1, z2 = self._z.take3()
            v = np.array([v0 + b[0] + (0.0 + n * z0), v1 + b[1] + (0.0 + n * z1), v2 + b[2] + (0.0 + n * z2)])
        else:
            v = np.array([v0 + b[0], v1 + b[1], v2 + b[2]])
        self._last = v
        return v


class Accelerometer:
    """The IMU's specific force (body frame) with white noise of std `noise`
    per axis; one reading per time, so every consumer of one instant sees
    the same one."""

    def __init__(self, rng: np.random.Generator, noise: float = 0.0):
        self.noise = noise
        self._z = Normals(rng)
        self._memo = (None, None)

    def measure(self, t: float, force) -> tuple:
        if self._memo[0] == t:
            return self._memo[1]
        f0, f1, f2 = (float(x) for x in force)
        if self.noise > 0.0:
            n, (z0, z1, z2) = self.noise, self._z.take3()
            f = (f0 + n * z0, f1 + n * z1, f2 + n * z2)
        else:
            f = (f0, f1, f2)
        self._memo = (t, f)
        return f


class AttitudeSensor:
    """Euler angles and Euler rates (paper frame) with white noise; one
    reading per time, so every consumer of one instant sees the same one."""

    def __init__(self, rng: np.random.Generator, angle_noise: float = 0.0, rate_noise: float = 0.0):
        self.rng, self.angle_noise, self.rate_noise = rng, angle_noise, rate_noise
        self._z = Normals(rng)
        self._memo = (None, None, None)

    def measure(self, t: float, angles, rates) -> tuple[np.ndarray, np.ndarray]:
        if self._memo[0] == t:
            return self._memo[1], self._memo[2]
        if self.angle_noise > 0.0:
            n, (z0, z1, z2) = self.angle_noise, self._z.take3()
            a0, a1, a2 = angles.tolist() if type(angles) is np.ndarray else (float(x) for x in angles)
            a = np.array([a0 + (0.0 + n * z0), a1 + (0.0 + n * z1), a2 + (0.0 + n * z2)])
        else:
            a = np.array(angles, dtype=float)
        if self.rate_noise > 0.0:
            n, (z0, z1, z2) = self.rate_noise, self._z.take3()
            r0, r1, r2 = rates.tolist() if type(rates) is np.ndarray else (float(x) for x in rates)
            r = np.array([r0 + (0.0 + n * z0), r1 + (0.0 + n * z1), r2 + (0.0 + n * z2)])
        else:
            r = np.array(rates, dtype=float)
        self._memo = (t, a, r)
        return a, r


class EstimatorKind(enum.IntEnum):     # values are those of the SIM_EST_MODE parameter
    PAPER = 0      # the paper's world: LOCAL_POSITION_NED carries the late GPS samples (eq. 16)
    PX4 = 1        # PX4's: LOCAL_POSITION_NED / ODOMETRY the EKF's current estimate, GPS_RAW_INT the late fixes

    @property
    def label(self) -> str:
        return self.name.lower()


class PositionEstimate:
    """What an EKF2-like estimator publishes as the *current* position
    (PX4's LOCAL_POSITION_NED / ODOMETRY): the GPS latency is compensated
    inside it (fusion horizon and output predictor), so what is left is

        p_hat(t) = p(t - lag) + b(t) + n(t)

    - lag: what is left behind of the output predictor (a few ms; 0 = none),
      taken to second order, p(t - lag) ~ p - lag v + lag^2 a / 2 (exact for
      a constant acceleration; lag is bounded by 0.1 s, over which the
      vehicle's acceleration hardly changes);
    - b: the slow wander of a GPS-aided estimate, a first-order Gauss-Markov
      process with stationary std `wander` and correlation time `tau_s`
      (g_k+1 = a g_k + sqrt(1 - a^2) wander w, a = exp(-dt / tau)); on z
      its std is z_scale times wander and its time tau_z_scale times tau_s
      (EKF2's height wanders more, and slower, than its horizontal
      position: params/px4_sih.toml); tau_z_scale scales z's smoothing too;
    - smooth_s > 0: b is g through a first-order low-pass of that time
      constant (g driven harder so that b's stationary std stays `wander`),
      so the spectrum falls as f^-4 above 1 / (2 pi smooth_s), as EKF2's
      error does (it is the integral of velocity errors, not a jump per
      sample); 0: b = g;
    - n: white noise, std `noise` per axis.
    One reading per time, so every message of one instant carries the same
    one; pure (the generator is passed in)."""

    LAG_MAX_S = 0.1

    def __init__(self, rng: np.random.Generator, noise: float = 0.0, wander: float = 0.0,
                 tau_s: float = 10.0, lag_s: float = 0.0, z_scale: float = 1.0, tau_z_scale: float = 1.0,
                 smooth_s: float = 0.0):
        self.rng, self.noise, self.wander, self.tau, self.lag = rng, noise, wander, tau_s, lag_s
        self.z_scale, self.tau_z_scale, self.smooth = z_scale, tau_z_scale, smooth_s
        self.g = rng.normal(0.0, 1.0, 3) * self._sigma_g() if wander > 0.0 else np.zeros(3)
        self.b = self._b0()
        self.t: float | None = None
        self._last = None

    def _taus(self) -> np.ndarray:
        return np.array([self.tau, self.tau, self.tau * self.tau_z_scale])

    def _sigmas(self) -> np.ndarray:
        """b's stationary std per axis."""
        return self.wander * np.array([1.0, 1.0, self.z_scale])

    def _smooths(self) -> np.ndarray:
        s = max(self.smooth, 0.0)
        return np.array([s, s, s * self.tau_z_scale])

    def _sigma_g(self) -> np.ndarray:
        """g's stationary std per axis: through the low-pass, var b = var g tau / (tau + smooth)."""
        return self._sigmas() * np.sqrt((self._taus() + self._smooths()) / self._taus())

    def _b0(self) -> np.ndarray:
        """b at the start: g itself, or with smoothing b's stationary draw
        given g (cov(b, g) = var b, so b = c g + the rest, c = tau / (tau + smooth))."""
        if self.smooth <= 0.0 or self.wander <= 0.0:
            return self.g.copy()
        taus = self._taus()
        c = taus / (taus + self._smooths())
        rest = np.sqrt(np.maximum(self._sigmas() ** 2 * (1.0 - c), 0.0))
        return c * self.g + rest * self.rng.normal(0.0, 1.0, 3)

    def measure(self, t: float, pos, vel, acc=(0.0, 0.0, 0.0)) -> np.ndarray:
        if self.t == t and self._last is not None:
            return self._last
        lag = min(max(self.lag, 0.0), self.LAG_MAX_S)
        p = np.asarray(pos, dtype=float) - lag * np.asarray(vel, dtype=float) \
            + 0.5 * lag * lag * np.asarray(acc, dtype=float)          # p(t - lag), second order
        if self.wander > 0.0 and self.t is not None and t > self.t:
            dt = t - self.t
            a = np.exp(-dt / self._taus())
            self.g = a * self.g + np.sqrt(1.0 - a * a) * self._sigma_g() * self.rng.normal(0.0, 1.0, 3)
            if self.smooth > 0.0:
                self.b = self.b + (1.0 - np.exp(-dt / self._smooths())) * (self.g - self.b)
            else:
                self.b = self.g
        elif self.wander <= 0.0:
            self.g = self.b = np.zeros(3)
        self.t = t
        p = p + self.b
        if self.noise > 0.0:
            p = p + self.rng.normal(0.0, self.noise, 3)
        self._last = p
        return p

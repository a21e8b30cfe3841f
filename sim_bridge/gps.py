"""A GPS-like position sensor whose samples arrive late.

Samples of the true position are taken at a fixed rate; each is stamped with
the time it was taken and released sigma later, sigma drawn from the delay
model.  Samples may therefore be released out of order, as in eq. 16 with a
time-varying sigma(t).  Every draw comes from the generator passed in, so one
seed fixes a whole run.
"""

from __future__ import annotations

import enum
import heapq
from dataclasses import dataclass, field

import numpy as np


class DelayKind(enum.IntEnum):     # values are those of the SIM_GPS_DLY_MODE parameter
    NONE = 0
    UNIFORM = 1        # paper: sigma ~ U[min, max] per sample
    CONSTANT = 2       # sigma = max
    RANDOM_WALK = 3    # bounded random walk in [min, max]

    @property
    def label(self) -> str:
        """The name params files and command lines use: none, uniform, ..."""
        return self.name.lower()

    @classmethod
    def from_label(cls, label: str) -> "DelayKind":
        return cls[label.upper()]


@dataclass
class DelayModel:
    kind: DelayKind = DelayKind.UNIFORM
    min_s: float = 0.0
    max_s: float = 1.0
    walk_step_s: float = 0.02      # std of one random-walk step
    _walk: float = field(default=0.0, repr=False)

    def draw(self, rng: np.random.Generator) -> float:
        if self.kind is DelayKind.NONE:
            return 0.0
        if self.kind is DelayKind.CONSTANT:
            return self.max_s
        if self.kind is DelayKind.UNIFORM:
            return float(rng.uniform(self.min_s, self.max_s))
        w = self._walk + float(rng.normal(0.0, self.walk_step_s))
        lo, hi = self.min_s, self.max_s
        while w < lo or w > hi:                # reflect at the bounds
            w = 2 * lo - w if w < lo else 2 * hi - w
        self._walk = w
        return w


@dataclass(frozen=True)
class GpsSample:
    t_sample: float           # when the position was true (s, vehicle time)
    t_release: float          # when it becomes available (s)
    pos: tuple                # measured position, paper frame (m)
    true_pos: tuple           # truth at t_sample, for logs
    sigma_s: float


class DelayedGps:
    def __init__(self, rate_hz: float, delay: DelayModel, rng: np.random.Generator,
                 noise_std_m: float = 0.0):
        self.period = 1.0 / rate_hz
        self.delay = delay
        self.rng = rng
        self.noise = noise_std_m
        self._next = 0.0
        self._queue: list = []
        self._n = 0

    def reset(self, t: float) -> None:
        self._next = t
        self._queue.clear()

    def sample_due(self, t: float) -> bool:
        return t + 1e-9 >= self._next

    def take(self, t: float, true_pos) -> None:
        """Sample the truth at time t (call when sample_due(t))."""
        sigma = self.delay.draw(self.rng)
        p = tuple(float(v) for v in true_pos)
        if self.noise > 0.0:
            meas = tuple(v + float(self.rng.normal(0.0, self.noise)) for v in p)
        else:
            meas = p
        heapq.heappush(self._queue, (t + sigma, self._n, GpsSample(t, t + sigma, meas, p, sigma)))
        self._n += 1
        self._next += self.period
        if self._next <= t:                       # fell behind: resynchronise
            self._next = t + self.period

    def release(self, t: float) -> list[GpsSample]:
        """Samples whose delay has elapsed by time t, in release order."""
        out = []
        while self._queue and self._queue[0][0] <= t + 1e-9:
            out.append(heapq.heappop(self._queue)[2])
        return out

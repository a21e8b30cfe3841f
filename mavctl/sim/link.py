"""A link's delay line: each item leaves `latency` +- `jitter` after it went
in, in simulated time, never before an item that went in earlier (a serial
link or one socket does not reorder).  Seeded by the generator passed in, so
a lockstep run is reproducible.  Pure."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


JITTER_BLOCK = 256               # jitter draws per call of the generator (numpy's per-call cost)


class DelayLine:
    def __init__(self, latency_s: float = 0.0, jitter_s: float = 0.0, rng: np.random.Generator | None = None):
        if latency_s < 0.0 or jitter_s < 0.0:
            raise ValueError("latency and jitter must be >= 0")
        self.latency, self.jitter = float(latency_s), float(jitter_s)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._q: deque = deque()
        self._last = -1.0
        self._jit: list = []          # jitter drawn ahead, in blocks (the same numbers as one draw each)

    @property
    def active(self) -> bool:
        return self.latency > 0.0 or self.jitter > 0.0

    def __len__(self) -> int:
        return len(self._q)

    def push(self, t: float, item) -> float:
        """Put item in at time t; returns when it comes out."""
        d = self.latency
        if self.jitter > 0.0:
            if not self._jit:        # a block of the generator's next draws, last one first
                self._jit = self.rng.uniform(-self.jitter, self.jitter, JITTER_BLOCK).tolist()[::-1]
            d = max(0.0, d + self._jit.pop())
        out = max(t + d, self._last)
        self._last = out
        self._q.append((out, item))
        return out

    def pop_due(self, t: float) -> list:
        """Items whose time has come by t, in order."""
        q, out = self._q, []
        while q and q[0][0] <= t + 1e-9:
            out.append(q.popleft()[1])
        return out

    def pop_one_due(self, t: float):
        """(True, item) for the first item whose time has come by t, else (False, None)."""
        q = self._q
        if q and q[0][0] <= t + 1e-9:
            return True, q.popleft()[1]
        return False, None

    def next_due(self) -> float | None:
        return self._q[0][0] if self._q else None


@dataclass(frozen=True)
class LinkConfig:
    """[link]: one-way latency and jitter of each direction (s)."""
    latency: float = 0.0
    jitter: float = 0.0

"""Statistics of a flight kept in constant memory, however long it flies.

A flight of ten minutes at 100 Hz takes 60 000 steps; one of an hour,
360 000.  What a flight keeps of each step goes to its logs (flight.csv);
what it keeps in memory is this: a count, a sum, a sum of squares, the
extremes and a histogram for the percentiles.  Pure: no clock, no I/O.
"""

from __future__ import annotations

import math

import numpy as np


class RunningStats:
    """Mean, standard deviation, min, max and percentiles of a stream of
    numbers.  Percentiles come from a histogram of fixed bins over [lo, hi]
    (values outside land in the end bins, the extremes stay exact), so they
    are good to one bin width."""

    def __init__(self, lo: float, hi: float, bins: int = 2000):
        if not hi > lo or bins < 1:
            raise ValueError(f"RunningStats: need hi > lo and bins >= 1, got [{lo}, {hi}], {bins}")
        self.lo, self.hi, self.bins = float(lo), float(hi), int(bins)
        self.width = (self.hi - self.lo) / self.bins
        self.hist = np.zeros(self.bins, dtype=np.int64)
        self.n = 0
        self._mean = 0.0
        self._m2 = 0.0                 # Welford's sum of squared deviations
        self.min = math.inf
        self.max = -math.inf
        self.last = math.nan

    def add(self, v: float) -> None:
        v = float(v)
        self.last = v
        if not math.isfinite(v):
            return
        self.n += 1
        d = v - self._mean
        self._mean += d / self.n
        self._m2 += d * (v - self._mean)
        if v < self.min:
            self.min = v
        if v > self.max:
            self.max = v
        k = int((v - self.lo) / self.width)
        self.hist[min(max(k, 0), self.bins - 1)] += 1

    @property
    def mean(self) -> float:
        return self._mean if self.n else math.nan

    @property
    def std(self) -> float:
        return math.sqrt(self._m2 / self.n) if self.n else math.nan

    def percentile(self, p: float) -> float:
        """The p-th percentile (0-100), to one bin width, within [min, max]."""
        if not self.n:
            return math.nan
        rank = p / 100.0 * self.n
        c = np.cumsum(self.hist)
        k = int(np.searchsorted(c, rank, side="left"))
        k = min(k, self.bins - 1)
        v = self.lo + (k + 1) * self.width           # the bin's upper edge
        return float(min(max(v, self.min), self.max))

    def count_above(self, x: float) -> int:
        """How many values exceeded x (to one bin width)."""
        k = int(math.floor((x - self.lo) / self.width)) + 1
        return int(self.hist[max(k, 0):].sum()) if k < self.bins else 0

    def summary(self, percentiles=(50, 99)) -> dict:
        out = {"mean": self.mean, "max": self.max if self.n else math.nan}
        for p in percentiles:
            out[f"p{p:g}"] = self.percentile(p)
        return out

    def histogram(self, edges) -> list:
        """Counts between the given edges (each to one bin width): the
        distribution a report prints."""
        c = np.concatenate([[0], np.cumsum(self.hist)])
        idx = [min(max(int(round((e - self.lo) / self.width)), 0), self.bins) for e in edges]
        return [int(c[b] - c[a]) for a, b in zip(idx[:-1], idx[1:])]


class TrackingErrors:
    """A flight's errors against the truth and against the estimate, per
    axis, in constant memory; rows may be added one at a time or many at once
    (arrays of shape (n, 3)).

    With a real autopilot the estimate (EKF2's) is off the truth by a slowly
    varying offset: its mean c = mean(truth - estimate) over the window is
    taken out of the true error, e = truth - c - ref.  With a = truth - ref,
    max |e| = max(max a - c, c - min a) and mean e^2 = mean a^2 - 2 c mean a
    + c^2, so running sums give both exactly, in one pass."""

    def __init__(self):
        z = np.zeros(3)
        self.n = 0
        self.sum_a, self.sum_a2, self.min_a, self.max_a = z.copy(), z.copy(), np.full(3, np.inf), np.full(3, -np.inf)
        self.sum_e, self.sum_e2, self.max_e = z.copy(), z.copy(), z.copy()      # estimate - ref
        self.sum_d, self.sum_d2 = z.copy(), z.copy()                            # truth - estimate

    def add(self, truth, est, ref) -> None:
        t, e, r = (np.atleast_2d(np.asarray(v, dtype=float)) for v in (truth, est, ref))
        ok = np.isfinite(t).all(axis=1) & np.isfinite(e).all(axis=1) & np.isfinite(r).all(axis=1)
        if not ok.any():
            return
        t, e, r = t[ok], e[ok], r[ok]
        a, ee, d = t - r, e - r, t - e
        self.n += len(a)
        self.sum_a += a.sum(axis=0)
        self.sum_a2 += (a * a).sum(axis=0)
        self.min_a = np.minimum(self.min_a, a.min(axis=0))
        self.max_a = np.maximum(self.max_a, a.max(axis=0))
        self.sum_e += ee.sum(axis=0)
        self.sum_e2 += (ee * ee).sum(axis=0)
        self.max_e = np.maximum(self.max_e, np.abs(ee).max(axis=0))
        self.sum_d += d.sum(axis=0)
        self.sum_d2 += (d * d).sum(axis=0)

    def summary(self) -> dict:
        """Per axis (lists x, y, z), m: max and RMS against the estimate, against
        the truth with the estimate's mean offset removed, and raw against the
        truth; the estimator's own error (truth - estimate): its mean and RMS,
        and its standard deviation (the RMS once the mean is taken out)."""
        if not self.n:
            nan = [math.nan] * 3
            return {"samples": 0, "estimate": {"max": nan, "rms": nan}, "true": {"max": nan, "rms": nan},
                    "true_raw": {"max": nan, "rms": nan}, "estimator": {"mean": nan, "rms": nan, "std": nan}}
        n = self.n
        c = self.sum_d / n
        mean_a, mean_a2 = self.sum_a / n, self.sum_a2 / n
        true_max = np.maximum(self.max_a - c, c - self.min_a)
        true_rms = np.sqrt(np.maximum(mean_a2 - 2 * c * mean_a + c * c, 0.0))
        raw_max = np.maximum(np.abs(self.max_a), np.abs(self.min_a))
        d_rms = np.sqrt(self.sum_d2 / n)
        return {"samples": n,
                "estimate": {"max": self.max_e.tolist(), "rms": np.sqrt(self.sum_e2 / n).tolist()},
                "true": {"max": true_max.tolist(), "rms": true_rms.tolist()},
                "true_raw": {"max": raw_max.tolist(), "rms": np.sqrt(mean_a2).tolist()},
                "estimator": {"mean": c.tolist(), "rms": d_rms.tolist(),
                              "std": np.sqrt(np.maximum(d_rms ** 2 - c * c, 0.0)).tolist()}}

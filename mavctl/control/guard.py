"""The client's watch on its own flight: bounds on the estimated tracking
error, the tilt and the delay observer's innovation, each of which must be
exceeded for `persist` seconds before it counts (one noisy sample does not).

Pure: time is an argument.  The bounds come from the params file's [guard].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .util import floats3


@dataclass(frozen=True)
class Breach:
    what: str            # "tracking error", "tilt", "innovation", "non-finite estimate"
    detail: str          # one line: value, bound, since when
    t: float             # when the bound was first crossed (s)

    def __str__(self) -> str:
        return f"{self.what}: {self.detail}"


class Guard:
    def __init__(self, max_error: float, max_tilt: float, max_innovation: float, persist: float,
                 grace: float = 0.0):
        self.max_error, self.max_tilt, self.max_innovation = max_error, max_tilt, max_innovation
        self.persist, self.grace = persist, grace
        self._since: dict[str, float] = {}
        self.t_start: float | None = None
        self.worst = {"error": 0.0, "tilt": 0.0, "innovation": 0.0}

    @classmethod
    def from_config(cls, g) -> "Guard":
        return cls(g.max_error, g.max_tilt, g.max_innovation, g.persist, g.grace)

    def start(self, t: float) -> None:
        """The trajectory begins: the error bound applies after the grace time."""
        self.t_start = t

    def _check(self, key: str, t: float, over: bool, detail: str) -> Breach | None:
        if not over:
            self._since.pop(key, None)
            return None
        t0 = self._since.setdefault(key, t)
        if t - t0 >= self.persist - 1e-9:
            return Breach(key, f"{detail} for {t - t0:.2f} s (since t = {t0:.2f} s)", t0)
        return None

    def update(self, t: float, err_est, tilt_rad: float, innovation) -> Breach | None:
        """err_est: estimated position minus reference (m, per axis), or None
        when no trajectory is flown; tilt: measured (rad); innovation: the
        delay observer's y(t - s) - x_hat(t - s) (m)."""
        # on Python floats: it runs every control step, and numpy's per-call
        # cost on 3-vectors was most of it
        inn = None if innovation is None else floats3(innovation)
        err = None if err_est is None else floats3(err_est)
        tilt = float(tilt_rad)
        if not (math.isfinite(tilt) and (inn is None or all(map(math.isfinite, inn)))
                and (err is None or all(map(math.isfinite, err)))):
            return Breach("non-finite estimate", "NaN or inf in the estimates", t)
        tilt = abs(tilt)
        self.worst["tilt"] = max(self.worst["tilt"], tilt)
        b = self._check("tilt", t, tilt > self.max_tilt, f"{tilt:.2f} rad > {self.max_tilt:g} rad")
        if b:
            return b
        if inn is not None:
            k, v = _abs_argmax(inn)
            self.worst["innovation"] = max(self.worst["innovation"], v)
            b = self._check("innovation", t, v > self.max_innovation,
                            f"{'xyz'[k]} {v:.2f} m > {self.max_innovation:g} m")
            if b:
                return b
        if err is not None and self.t_start is not None and t - self.t_start >= self.grace:
            k, v = _abs_argmax(err)
            self.worst["error"] = max(self.worst["error"], v)
            return self._check("tracking error", t, v > self.max_error,
                               f"{'xyz'[k]} {v:.2f} m > {self.max_error:g} m")
        return None



def _abs_argmax(v: list) -> tuple[int, float]:
    """(k, |v[k]|) of the largest |v[k]|, the first of equals (numpy's argmax)."""
    a = [abs(x) for x in v]
    m = max(a)
    return a.index(m), m


def tilt_of(phi: float, theta: float) -> float:
    """Angle between the body z axis and the vertical."""
    return math.acos(max(-1.0, min(1.0, math.cos(phi) * math.cos(theta))))

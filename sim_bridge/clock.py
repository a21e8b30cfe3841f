"""The vehicle's boot clock against the wall clock.

Real time (the default) keeps simulated time = speed x wall time since a
base point; lockstep advances simulated time one quantum per tick and falls
back to real time when no tick came for `timeout` wall seconds
(docs/link.md).  Before its first tick a lockstep vehicle stays at t = 0, so
that a run depends on the ticks alone, not on how long its client took to
connect.  Pure: the wall time is always passed in.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class Clock:
    lockstep: bool = False
    speed: float = 1.0
    timeout_s: float = 0.5
    max_lag_s: float = 0.25        # real time: further behind than this, stop catching up

    def __post_init__(self):
        if not self.speed > 0.0:
            raise ValueError(f"speed must be positive, got {self.speed}")
        self.wall0 = 0.0
        self.sim0_us = 0
        self.last_tick_wall: float | None = None
        self.fallback = False           # lockstep: running in real time since ticks stopped
        self.lag_events = 0

    def rebase(self, wall: float, sim_us: int) -> None:
        self.wall0, self.sim0_us = wall, sim_us

    def realtime(self) -> bool:
        """True while simulated time follows the wall clock."""
        return not self.lockstep or self.fallback

    def target_us(self, wall: float, sim_us: int) -> int:
        """Real time: where simulated time should be now.  If the simulation
        fell more than max_lag_s behind, the base moves (time is not caught up)."""
        target = self.sim0_us + int((wall - self.wall0) * self.speed * 1e6)
        if (target - sim_us) * 1e-6 > self.max_lag_s * self.speed:
            self.lag_events += 1
            self.rebase(wall, sim_us)
            target = sim_us
        return target

    def wall_until(self, sim_us: int) -> float:
        """Real time: wall time at which simulated time reaches sim_us."""
        return self.wall0 + (sim_us - self.sim0_us) * 1e-6 / self.speed

    def tick(self, wall: float) -> None:
        """A lockstep tick arrived."""
        self.last_tick_wall = wall
        self.fallback = False

    def check_timeout(self, wall: float, sim_us: int) -> bool:
        """Lockstep: returns True when it has just fallen back to real time."""
        if self.lockstep and not self.fallback and self.last_tick_wall is not None \
                and wall - self.last_tick_wall >= self.timeout_s:
            self.fallback = True
            self.rebase(wall, sim_us)
            return True
        return False

    def waiting_for_first_tick(self) -> bool:
        return self.lockstep and self.last_tick_wall is None

    def tick_wait_s(self, wall: float) -> float:
        """Lockstep: how long to wait for the next tick before falling back
        (before the first tick: wait, at most a tenth of a second at a time)."""
        if self.last_tick_wall is None:
            return 0.1
        return max(0.0, self.last_tick_wall + self.timeout_s - wall)

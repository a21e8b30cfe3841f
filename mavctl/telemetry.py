"""The telemetry store of a flight: the newest attitude, the velocity at any
step's time, the position samples waiting for the observer, the ground truth
the simulator publishes, and the link's lead (mavlink.timesync.LeadEstimator).

It takes decoded messages and knows nothing of control laws; frames are
already converted (codec).  Vehicle timestamps map onto the control clock
through SampleClock.
"""

from __future__ import annotations

import logging
import math
from collections import deque

import numpy as np

from .mavlink import codec
from .mavlink.errors import DecodeError
from .mavlink.timesync import LeadEstimator, SampleClock, TimeBase

log = logging.getLogger("mavctl.telemetry")
_NAN3 = (math.nan,) * 3


class VelocityTrack:
    """The vehicle's current velocity at the control step's time.

    Eq. 8 differentiates the velocity (d_hat = Z + L v), so a sample a few
    milliseconds older than the step looks like a disturbance of L a dt.
    sim-bridge sends ODOMETRY at the ATTITUDE instants; a vehicle that does not
    (a real PX4) gets its newest sample carried to the step's time along the
    slope of the last two, at most `max_gap_s` ahead."""

    def __init__(self, max_gap_s: float = 0.05):
        self.max_gap_s = max_gap_s
        self.prev = None           # (t, v) before the newest
        self.last = None           # newest (t, v)

    def add(self, t_s: float, vel) -> None:
        v = np.asarray(vel, dtype=float)
        if self.last is not None and t_s <= self.last[0]:
            return                 # older than the newest: not used
        self.prev, self.last = self.last, (float(t_s), v)

    def at(self, t_s: float):
        if self.last is None:
            return None
        t1, v1 = self.last
        gap = t_s - t1
        if abs(gap) < 1e-4 or self.prev is None or gap < 0:
            return v1
        t0, v0 = self.prev
        return v1 + min(gap, self.max_gap_s) * (v1 - v0) / (t1 - t0)


# Where the late positions come from (mavctl fly --position-source; docs/link.md):
POSITION_SOURCES = {
    "local": "LOCAL_POSITION_NED (time_boot_ms = the sample's time)",
    "gps_raw": "GPS_RAW_INT (time_usec = reception; the fix's time = time_usec - EKF2_GPS_DELAY)",
    "external": "VISION_POSITION_ESTIMATE or another component's ODOMETRY (stamped with its own time)",
}


class Telemetry:
    def __init__(self, target_fn, position_source: str = "local", gps_delay_s: float = 0.0):
        if position_source not in POSITION_SOURCES:
            raise ValueError(f"position source {position_source!r}: use one of {', '.join(POSITION_SOURCES)}")
        self.position_source = position_source
        self.gps_delay_s = gps_delay_s               # gps_raw: the vehicle's EKF2_GPS_DELAY (s)
        self.home: codec.Home | None = None          # gps_raw: HOME_POSITION, the origin of lat/lon ...
        self.origin: codec.Home | None = None        # ... or the local frame's own (GPS_GLOBAL_ORIGIN)
        self.local_z = deque(maxlen=64)              # gps_raw: (t, z up) of LOCAL_POSITION_NED, for the height
        self.local: codec.PositionSample | None = None   # the newest LOCAL_POSITION_NED (control time)
        self.target_fn = target_fn                   # () -> (system, component) or None
        self.clock = SampleClock(TimeBase.VEHICLE)   # control runs on vehicle time
        self.att: codec.Attitude | None = None
        self.vel: np.ndarray | None = None           # newest measured velocity (paper frame)
        self.vel_track = VelocityTrack()
        self.truth: dict = {}                        # GT_* name -> (x, y, z) paper frame, floats
        self.sigma_true: dict = {}                   # sample time (ms) -> true delay (s)
        self.pending: list = []                      # position samples not yet given to the observer
        self.latest_sample: codec.PositionSample | None = None
        self.lead = LeadEstimator()
        self.counts = {"position_samples": 0, "superseded": 0, "bad_messages": 0}

    def handle(self, m) -> bool:
        """Take one message; True if it is the target's ATTITUDE."""
        t = m.get_type()
        try:
            if t == "ATTITUDE":
                tgt = self.target_fn()
                if tgt and (m.get_srcSystem(), m.get_srcComponent()) != tgt:
                    return False
                self.att = codec.decode_attitude(m)
                return True
            src = self.position_source
            if t == "LOCAL_POSITION_NED":
                if src == "local":
                    self._add_sample(codec.decode_local_position(m))
                elif src == "gps_raw" and self._from_target(m):
                    lp = codec.decode_local_position(m)
                    self.local = codec.PositionSample(self.clock.to_control(lp.t_s), lp.pos, lp.vel)
                    self.local_z.append((self.local.t_s, float(lp.pos[2])))
            elif t == "GPS_RAW_INT":
                ref = self.origin or self.home
                if src == "gps_raw" and ref is not None and self._from_target(m):
                    self._add_sample(self._with_local_height(codec.decode_gps_raw(m, ref, self.gps_delay_s)))
            elif t == "HOME_POSITION":
                if self._from_target(m):
                    self.home = codec.decode_home_position(m)
            elif t == "VISION_POSITION_ESTIMATE":
                if src == "external":
                    self._add_sample(codec.decode_external_position(m))
            elif t == "ODOMETRY" and src == "external" and not self._from_target(m):
                self._add_sample(codec.decode_external_position(m))     # a mocap's, not the autopilot's
            elif t == "ODOMETRY":
                od = codec.decode_odometry(m)
                self.vel = od.vel
                self.vel_track.add(self.clock.to_control(od.t_s), od.vel)
            elif t == "TIMESYNC":
                self.lead.on_reply(m.tc1, m.ts1)
            elif t in ("DEBUG_FLOAT_ARRAY", "NAMED_VALUE_FLOAT"):
                for name, t_s, value in codec.truth_floats(m):
                    if name == "GT_SIGMA":
                        self.sigma_true[int(round(t_s * 1000))] = value[0]
                        if len(self.sigma_true) > 500:
                            for k in sorted(self.sigma_true)[:250]:
                                del self.sigma_true[k]
                    else:
                        self.truth[name] = value
        except DecodeError as e:
            self.counts["bad_messages"] += 1
            if self.counts["bad_messages"] <= 5:
                log.warning("ignored a message: %s", e)
        return False

    def local_at(self, t: float):
        """The vehicle's own estimate (LOCAL_POSITION_NED: EKF2's on PX4) carried
        to time t along its velocity, or None."""
        s = self.local
        if s is None:
            return None
        vel = s.vel if np.all(np.isfinite(s.vel)) else (self.vel if self.vel is not None else np.zeros(3))
        return s.pos + vel * min(max(t - s.t_s, 0.0), 0.1)

    def set_origin(self, origin: codec.Home) -> None:
        self.origin = origin

    def _with_local_height(self, s):
        """gps_raw: a fix's north and east, with the vehicle's own local
        height at the fix's time (EKF2's height reference, not the fix's
        altitude: on PX4 SIH they differ by up to a metre).  A vehicle that
        sends no LOCAL_POSITION_NED keeps the fix's altitude; one that does,
        gets no sample until its local height covers the fix's time."""
        if s is None or not self.local_z:
            return s
        t = self.clock.to_control(s.t_s)
        ts = [a for a, _ in self.local_z]
        if t < ts[0] or t > ts[-1] + 0.1:
            return None
        z = float(np.interp(t, ts, [b for _, b in self.local_z]))
        return codec.PositionSample(s.t_s, np.array([s.pos[0], s.pos[1], z]), s.vel)

    def _from_target(self, m) -> bool:
        tgt = self.target_fn()
        return tgt is None or (m.get_srcSystem(), m.get_srcComponent()) == tuple(tgt)

    def _add_sample(self, s) -> None:
        """A late position sample (vehicle time) for the observer."""
        if s is None:
            return
        s = codec.PositionSample(self.clock.to_control(s.t_s), s.pos, s.vel)
        if self.position_source == "local":
            self.local = s
        self.counts["position_samples"] += 1
        if self.latest_sample is None or s.t_s > self.latest_sample.t_s:
            self.latest_sample = s
        self.pending.append(s)
        if len(self.pending) > 200:            # samples far older than any use
            self.pending = self.pending[-200:]

    def ready_samples(self, t_obs: float) -> list:
        """The waiting samples taken at or before t_obs, oldest first; the rest wait."""
        ready = sorted((s for s in self.pending if s.t_s <= t_obs + 1e-9), key=lambda s: s.t_s)
        self.pending = [s for s in self.pending if s.t_s > t_obs + 1e-9]
        return ready

    def true_sigma(self, t_sample: float) -> float:
        return self.sigma_true.get(int(round(t_sample * 1000)), math.nan)

    def truth3(self, name: str) -> tuple:
        return self.truth.get(name, _NAN3)

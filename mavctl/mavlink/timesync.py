"""TIMESYNC clock mapping (nanoseconds on the wire, seconds here).

Request: tc1 = 0, ts1 = requester's time.  Reply: tc1 = responder's time,
ts1 mirrored.  With the reply received at `now` (requester's clock):

    round trip = now - ts1
    offset     = (ts1 + now - 2 tc1) / 2        (client time - vehicle time)

so that client_time = vehicle_time + offset.  Samples with a long round trip
are ignored; the rest are averaged, then followed by an exponential filter.

TimeBase says which clock the controller runs on.  `mavctl fly` runs it on
the vehicle's clock (ATTITUDE timestamps), so vehicle timestamps map onto it
by the identity; a client that ran its control on its own clock would use
the TIMESYNC offset.  The choice is explicit, so is the mapping.
"""

from __future__ import annotations

import enum
import math
from collections import deque


class TimeBase(enum.Enum):
    VEHICLE = "vehicle"      # the control loop's clock is the vehicle's boot clock
    CLIENT = "client"        # the control loop's clock is the client's monotonic clock


class TimeSync:
    def __init__(self, max_rtt_s: float = 0.1, alpha: float = 0.05, warmup: int = 5):
        self.max_rtt_ns = int(max_rtt_s * 1e9)
        self.alpha = alpha
        self.warmup = warmup
        self.offset_ns: float | None = None
        self.rtt_ns: float | None = None
        self.samples = 0
        self.rejected = 0
        self._pending: deque = deque(maxlen=32)    # ts1 of our recent requests
        self._warm: list = []

    def request(self, now_ns: int) -> tuple[int, int]:
        """(tc1, ts1) of a new request."""
        now_ns = int(now_ns)
        self._pending.append(now_ns)
        return 0, now_ns

    @staticmethod
    def reply_to(tc1: int, ts1: int, now_ns: int) -> tuple[int, int] | None:
        """(tc1, ts1) answering the peer's request, or None if it is not a request."""
        if tc1 != 0:
            return None
        return int(now_ns), int(ts1)

    def on_reply(self, tc1: int, ts1: int, now_ns: int) -> bool:
        """Take a reply to one of our requests.  Returns True if it was used."""
        if tc1 == 0 or ts1 not in self._pending:
            return False
        self._pending.remove(ts1)
        rtt = now_ns - ts1
        if rtt < 0 or rtt > self.max_rtt_ns:
            self.rejected += 1
            return False
        offset = (ts1 + now_ns - 2 * tc1) / 2.0
        self.samples += 1
        self.rtt_ns = rtt if self.rtt_ns is None else self.rtt_ns + self.alpha * (rtt - self.rtt_ns)
        if len(self._warm) < self.warmup:
            self._warm.append(offset)
            self.offset_ns = sum(self._warm) / len(self._warm)
        else:
            self.offset_ns += self.alpha * (offset - self.offset_ns)
        return True

    @property
    def synced(self) -> bool:
        return self.offset_ns is not None

    @property
    def offset_s(self) -> float:
        return math.nan if self.offset_ns is None else self.offset_ns * 1e-9

    def vehicle_to_client_s(self, t_vehicle_s: float) -> float:
        if self.offset_ns is None:
            raise RuntimeError("TIMESYNC has no estimate yet")
        return t_vehicle_s + self.offset_ns * 1e-9

    def client_to_vehicle_s(self, t_client_s: float) -> float:
        if self.offset_ns is None:
            raise RuntimeError("TIMESYNC has no estimate yet")
        return t_client_s - self.offset_ns * 1e-9


class SampleClock:
    """Maps a vehicle timestamp (s) onto the controller's time base."""

    def __init__(self, base: TimeBase, sync: TimeSync | None = None):
        if base is TimeBase.CLIENT and sync is None:
            raise ValueError("TimeBase.CLIENT needs a TimeSync")
        self.base, self.sync = base, sync

    def to_control(self, t_vehicle_s: float) -> float:
        if self.base is TimeBase.VEHICLE:
            return t_vehicle_s                    # one clock: the identity
        return self.sync.vehicle_to_client_s(t_vehicle_s)


class LeadEstimator:
    """The link's round trip as the controller needs it: from the stamp of
    the newest telemetry to the moment a setpoint sent in answer takes effect.

    A TIMESYNC request whose ts1 is the vehicle stamp (ns) of the telemetry
    the setpoint was computed from, sent with that setpoint, is answered with
    tc1 = the vehicle's time when the request arrived; tc1 - ts1 is then the
    downlink latency plus our compute time plus the uplink latency, in the
    vehicle's own clock: the same in real time and in lockstep.  The estimate
    is the median of the last `window` samples."""

    def __init__(self, window: int = 9, max_s: float = 1.0):
        self.window, self.max_ns = window, int(max_s * 1e9)
        self._pending: deque = deque(maxlen=64)
        self._samples: deque = deque(maxlen=window)
        self.rejected = 0

    def request(self, stamp_ns: int) -> tuple[int, int]:
        ts1 = max(int(stamp_ns), 1)
        self._pending.append(ts1)
        return 0, ts1

    def on_reply(self, tc1: int, ts1: int) -> bool:
        if tc1 == 0 or ts1 not in self._pending:
            return False
        self._pending.remove(ts1)
        d = int(tc1) - int(ts1)
        if d < 0 or d > self.max_ns:
            self.rejected += 1
            return False
        self._samples.append(d)
        return True

    @property
    def samples(self) -> int:
        return len(self._samples)

    @property
    def lead_s(self) -> float:
        """0 until the first sample."""
        if not self._samples:
            return 0.0
        return sorted(self._samples)[len(self._samples) // 2] * 1e-9

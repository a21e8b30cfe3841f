"""A simulator's ground-truth link, read beside the vehicle's own.

PX4 SIH sends its true state as HIL_STATE_QUATERNION from udp 19450+N to
19410+N at 25 Hz (SPEC.md section 7), with time_usec 0.  TruthLink listens
there and hands each sample on stamped with the vehicle time the caller
gives (the newest ATTITUDE's: both come over loopback within a millisecond).
Knows nothing of control laws.
"""

from __future__ import annotations

import logging

from pymavlink import mavutil

from . import codec, connstr
from .errors import DecodeError, LinkError

log = logging.getLogger("mavctl.truth")


class TruthLink:
    def __init__(self, connect: str):
        self.endpoint = connstr.parse(connect)
        self.conn = None
        self.samples = 0
        self.bad = 0
        self.last: tuple | None = None        # (vehicle time, codec.TrueState)

    def open(self) -> "TruthLink":
        try:
            self.conn = mavutil.mavlink_connection(self.endpoint.pymavlink, dialect="common",
                                                   source_system=codec.CLIENT_SYSID,
                                                   source_component=codec.CLIENT_COMPID)
        except Exception as e:            # OSError, socket.gaierror
            raise LinkError(f"--truth: cannot open {self.endpoint}: {e}") from None
        return self

    def poll(self, t_vehicle: float, origin: codec.Home | None) -> int:
        """Take every HIL_STATE_QUATERNION waiting, stamp the newest with
        t_vehicle; returns how many came.  Without an origin they are dropped."""
        n = 0
        while self.conn is not None:
            m = self.conn.recv_msg()
            if m is None:
                break
            if m.get_type() != "HIL_STATE_QUATERNION" or origin is None:
                continue
            try:
                st = codec.decode_hil_state(m, origin)
            except DecodeError as e:
                self.bad += 1
                if self.bad <= 3:
                    log.warning("ignored a truth message: %s", e)
                continue
            self.last = (t_vehicle, st)
            self.samples += 1
            n += 1
        return n

    def at(self, t_vehicle: float) -> tuple | None:
        """(pos, vel, euler) at t_vehicle, paper frame: the newest sample carried
        along its own velocity (25 Hz: up to 40 ms, 4 cm at 1 m/s otherwise)."""
        if self.last is None:
            return None
        t, st = self.last
        dt = min(max(t_vehicle - t, 0.0), 0.1)
        return st.pos + st.vel * dt, st.vel, st.euler

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except OSError:
                pass
            self.conn = None

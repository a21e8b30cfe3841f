"""Test helpers for a real PX4 SITL (tests marked px4): SIH's ground truth
and a plain pymavlink client of the offboard link.

Px4Truth listens where PX4 sends SIH's true state (HIL_STATE_QUATERNION,
19410+N, 25 Hz; its time_usec is 0, so each sample is stamped on arrival) and
keeps it as local NED with mavctl.frames.geodetic_to_ned (lat/lon in 1e7 deg,
alt in mm, velocity in cm/s), beside the heartbeat's mode and armed state.
Its frame is PX4's own local frame, that of LOCAL_POSITION_NED and of the
setpoints, as sim-bridge's ground truth is its vehicle's: north and east about
EKF2's origin (GPS_GLOBAL_ORIGIN, asked for on the same link; EKF2 puts it
where its first GPS fixes were, 0.29 m north of SIH's home in one run), and
down from EKF2's height on the ground before arming (LOCAL_POSITION_NED,
streamed on the same link at 50 Hz: PX4's local z is barometric, its origin's
altitude a GPS fix, and the two differed by 0.3-1.1 m between runs).  Without
that alignment these offsets would count as position error.  sih_pos() is the
truth about SIH's home (47.397742, 8.545594, 489.4 m), z = 0 on the ground;
now_s() is PX4's clock (LOCAL_POSITION_NED's stamps).
It has the interface of test_sim_px4_fidelity.Truth (sim-bridge's "GT"):
gt = (t_s, pos, vel, att), pos(), vel(), yaw(), mode, armed, start_track(),
end_track(), close().
"""

from __future__ import annotations

import os
import socket
import threading
import time

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from mavctl.frames import geodetic_to_ned, quat_to_euler  # noqa: E402
from mavctl.px4sitl import HOME_ALT_M, HOME_LAT_DEG, HOME_LON_DEG  # noqa: E402


class Px4Truth:
    def __init__(self, port: int, px4_port: int | None = None, home=(HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M)):
        self.home = home
        self.origin = None              # PX4's local origin (lat, lon, alt), once GPS_GLOBAL_ORIGIN came
        self.px4_port = port + 40 if px4_port is None else px4_port      # 19450+N sends to 19410+N
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.port = port
        self.mav = M.MAVLink(None)
        self.mav.robust_parsing = True
        self.gt = None                  # (t_s on arrival, pos NED about the origin, vel NED, (roll, pitch, yaw))
        self.gt_sih = None              # the position about SIH's home
        self.est = None                 # PX4's LOCAL_POSITION_NED (x, y, z)
        self.vt = None                  # its time_boot_ms, s: PX4's clock
        self.z0 = None                  # EKF2's z on the ground minus the truth's, before arming
        self._z0 = []
        self.samples = 0
        self.track = None
        self.mode = None
        self.armed = None
        self.sysid = None
        self.stop = False
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _command(self, command: int, *params):
        if self.sysid is not None:
            p = list(params) + [0.0] * (7 - len(params))
            msg = self.mav.command_long_encode(self.sysid, 1, command, 0, *p)
            self.sock.sendto(msg.pack(self.mav), ("127.0.0.1", self.px4_port))

    def _ask(self):
        if self.origin is None:
            self._command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        if self.est is None:
            self._command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20000)

    def _loop(self):
        t_ask = 0.0
        while not self.stop:
            if (self.origin is None or self.est is None) and time.monotonic() - t_ask > 0.5:
                t_ask = time.monotonic()
                self._ask()
            try:
                data = self.sock.recv(65536)
            except OSError:
                continue
            now = time.monotonic()
            for m in self.mav.parse_buffer(data) or []:
                kind = m.get_type()
                if kind == "GPS_GLOBAL_ORIGIN" and self.origin is None:
                    self.origin = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
                elif kind == "LOCAL_POSITION_NED":
                    self.est = np.array([m.x, m.y, m.z])
                    self.vt = m.time_boot_ms * 1e-3
                    if self.z0 is None and self.armed is False and self.gt_sih is not None:
                        self._z0.append(m.z - self.gt_sih[2])
                        if len(self._z0) >= 10:
                            self.z0 = float(np.mean(self._z0))
                elif kind == "HIL_STATE_QUATERNION":
                    geo = (m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
                    self.gt_sih = geodetic_to_ned(*geo, *self.home)
                    pos = geodetic_to_ned(*geo, *(self.origin or self.home))
                    pos[2] = self.gt_sih[2] + (self.z0 or 0.0)
                    vel = np.array([m.vx, m.vy, m.vz], float) * 0.01
                    att = np.array(quat_to_euler(m.attitude_quaternion))
                    self.gt = (now, pos, vel, att)
                    self.samples += 1
                    if self.track is not None:
                        self.track.append(pos)
                elif kind == "HEARTBEAT" and m.autopilot == M.MAV_AUTOPILOT_PX4:
                    self.mode, self.armed = m.custom_mode, bool(m.base_mode & 128)
                    self.sysid = m.get_srcSystem()

    def wait(self, timeout_s: float = 10.0) -> "Px4Truth":
        end = time.monotonic() + timeout_s
        while self.gt is None or self.mode is None or self.origin is None or self.z0 is None:
            if time.monotonic() > end:
                raise AssertionError(f"no ground truth (or no GPS_GLOBAL_ORIGIN, no LOCAL_POSITION_NED on the "
                                     f"ground) from PX4 on {self.port} within {timeout_s} s")
            time.sleep(0.02)
        return self

    def now_s(self) -> float:
        """PX4's own clock (LOCAL_POSITION_NED's time_boot_ms, 50 Hz of it on
        this link), s: vehicle-time waits that hold however fast the lockstep
        really runs."""
        return self.vt

    def pos(self):
        return self.gt[1].copy()

    def sih_pos(self):
        return self.gt_sih.copy()

    def vel(self):
        return self.gt[2].copy()

    def yaw(self):
        return float(self.gt[3][2])

    def start_track(self):
        self.track = []

    def end_track(self) -> np.ndarray:
        track, self.track = self.track, None
        return np.array(track)

    def close(self):
        self.stop = True
        self.thread.join(timeout=2)
        self.sock.close()


class Px4Client:
    """pymavlink on PX4's offboard link, talking first (udpout to 14580+N)."""

    def __init__(self, url: str, sysid: int = 246, compid: int = 190):
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid,
                                               dialect="common")
        self.mav = M.MAVLink(self.conn, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self._t_hb = 0.0

    def heartbeat(self, force: bool = False):
        now = time.monotonic()
        if force or now - self._t_hb > 0.5:
            self._t_hb = now
            self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)

    def messages(self, seconds: float):
        """Every message for `seconds` of wall time (our heartbeat going on)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.heartbeat()
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is not None and m.get_type() != "BAD_DATA":
                yield time.monotonic(), m

    def first(self, kind: str, timeout_s: float = 10.0, pred=lambda m: True):
        for _, m in self.messages(timeout_s):
            if m.get_type() == kind and pred(m):
                return m
        return None

    def param(self, name: str, sysid: int, timeout_s: float = 5.0):
        """PARAM_VALUE of `name` (PARAM_REQUEST_READ by name, asked again each second)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.heartbeat()
            self.mav.param_request_read_send(sysid, 1, name.encode(), -1)
            m = self.first("PARAM_VALUE", 1.0, lambda m: m.param_id == name)
            if m is not None:
                return m
        return None

    def close(self):
        self.conn.close()

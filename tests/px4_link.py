"""Test helpers for a real PX4 SITL (tests marked px4): SIH's ground truth
and a plain pymavlink client of the offboard link.

Px4Truth listens where PX4 sends SIH's true state (HIL_STATE_QUATERNION,
19410+N, 25 Hz; its time_usec is 0, so each sample is stamped on arrival) and
keeps it as local NED about SIH's home with mavctl.frames.geodetic_to_ned
(lat/lon in 1e7 deg, alt in mm, velocity in cm/s), beside the heartbeat's
mode and armed state.  It has the interface of test_sim_px4_fidelity.Truth
(sim-bridge's "GT"): gt = (t_s, pos, vel, att), pos(), vel(), yaw(), mode,
armed, start_track(), end_track(), close().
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
    def __init__(self, port: int, home=(HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M)):
        self.home = home
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.port = port
        self.mav = M.MAVLink(None)
        self.mav.robust_parsing = True
        self.gt = None                  # (t_s on arrival, pos NED, vel NED, (roll, pitch, yaw))
        self.samples = 0
        self.track = None
        self.mode = None
        self.armed = None
        self.sysid = None
        self.stop = False
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self):
        while not self.stop:
            try:
                data = self.sock.recv(65536)
            except OSError:
                continue
            now = time.monotonic()
            for m in self.mav.parse_buffer(data) or []:
                kind = m.get_type()
                if kind == "HIL_STATE_QUATERNION":
                    pos = geodetic_to_ned(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, *self.home)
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
        while self.gt is None or self.mode is None:
            if time.monotonic() > end:
                raise AssertionError(f"no ground truth from PX4 on {self.port} within {timeout_s} s")
            time.sleep(0.02)
        return self

    def pos(self):
        return self.gt[1].copy()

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

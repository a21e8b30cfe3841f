"""A small real-UDP MAVLink peer for the client's command/ack paths (tests only).

It is not a simulator: the vehicle never moves.  It speaks as PX4 does on the
points the session relies on: HEARTBEAT from system 1 component 1 with PX4
custom modes, COMMAND_ACK to the sender (optionally refusing a command with a
STATUSTEXT), TIMESYNC replies, and, lockstep-like, one 10 ms step per setpoint
received, ending with an ATTITUDE (and a LOCAL_POSITION_NED every third step).
"""

from __future__ import annotations

import os
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402


from mavctl.mavlink.simulator import free_udp_port as free_port  # noqa: E402,F401  (one helper for all)


class Peer(threading.Thread):
    def __init__(self, client_port: int, refuse: dict | None = None, heartbeat: bool = True,
                 silent_after_s: float | None = None, no_attitude_after_s: float | None = None,
                 no_position_after_s: float | None = None, refuse_for_s: float | None = None):
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{client_port}", source_system=1,
                                               source_component=1, dialect="common")
        self.mav = mav.MAVLink(self.conn, srcSystem=1, srcComponent=1)
        self.refuse = refuse or {}          # command id or (id, param2) -> (result, statustext)
        self.refuse_for_s = refuse_for_s    # vehicle time: refuse only before it (None: always)
        self.was_armed = False
        self.heartbeat = heartbeat
        self.silent_after_s = silent_after_s
        self.no_attitude_after_s = no_attitude_after_s   # heartbeats go on, ATTITUDE stops
        self.no_position_after_s = no_position_after_s   # vehicle time: LOCAL_POSITION_NED stops
        self.custom_mode = 0
        self.armed = False
        self.t_us = 0
        self.commands = []                  # (command, params...) received
        self.setpoints = 0
        self.stop_flag = threading.Event()

    def _hb(self):
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, self.custom_mode,
                                mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY)

    def run(self):
        t_hb = 0.0
        t_start = time.monotonic()
        while not self.stop_flag.is_set():
            now = time.monotonic()
            silent = self.silent_after_s is not None and now - t_start > self.silent_after_s
            if self.heartbeat and not silent and now - t_hb > 0.2:
                t_hb = now
                self._hb()
            m = self.conn.recv_match(blocking=True, timeout=0.02)
            if m is None or silent:
                continue
            t = m.get_type()
            if t == "COMMAND_LONG":
                self.commands.append((m.command, m.param1, m.param2, m.param3))
                result, text = self.refuse.get((m.command, int(m.param2)), self.refuse.get(m.command, (0, "")))
                if self.refuse_for_s is not None and self.t_us * 1e-6 >= self.refuse_for_s:
                    result, text = 0, ""
                if result == 0 and m.command == mav.MAV_CMD_DO_SET_MODE:
                    self.custom_mode = (int(m.param2) << 16) | (int(m.param3) << 24)
                if result == 0 and m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                    self.armed = m.param1 > 0.5
                    self.was_armed |= self.armed
                self.mav.command_ack_send(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())
                if text:
                    self.mav.statustext_send(mav.MAV_SEVERITY_CRITICAL, text.encode())
                self._hb()
            elif t == "TIMESYNC" and m.tc1 == 0:
                self.mav.timesync_send(int(self.t_us * 1000), m.ts1)
            elif t in ("SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET"):
                self.setpoints += 1
                self.t_us += 10_000
                ms = self.t_us // 1000
                if self.setpoints % 3 == 0 and (self.no_position_after_s is None
                                                or self.t_us * 1e-6 < self.no_position_after_s):
                    self.mav.local_position_ned_send(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                if self.no_attitude_after_s is None or now - t_start < self.no_attitude_after_s:
                    self.mav.attitude_send(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def stop(self):
        self.stop_flag.set()
        self.join(2)
        self.conn.close()


class Lines:
    """The lines a child process prints, read in a thread; wait() for one."""

    def __init__(self, stream):
        import queue
        self.q, self.all = queue.Queue(), []
        threading.Thread(target=self._pump, args=(stream,), daemon=True).start()

    def _pump(self, stream):
        for line in stream:
            self.q.put(line)

    def wait(self, needle: str, timeout: float = 20.0) -> str:
        import queue
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.q.get(timeout=0.2)
            except queue.Empty:
                continue
            self.all.append(line)
            if needle in line:
                return line
        raise AssertionError(f"never printed {needle!r}; got:\n{''.join(self.all[-30:])}")

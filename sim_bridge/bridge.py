"""The vehicle on the network: the Vehicle, its links, its streams and its
clock in one loop.

Incoming messages are dispatched here: setpoints to the vehicle (and, in
lockstep, one quantum of simulated time per setpoint), commands to the
commander with a COMMAND_ACK to the sender, the PARAM protocol to the PARAM
table, TIMESYNC answered as PX4 answers it, and MAVLink FTP refused with a
NAK so that a ground station falls back to the PARAM protocol at once.
"""

from __future__ import annotations

import logging
import math
import selectors
import socket
import struct
import time

import numpy as np

from . import streams as S
from .clock import Clock
from .params import MAV_PARAM_TYPE_INT32, ParamRefused, ParamTable
from .vehicle import (ACCEPTED, SEV_WARNING, UNSUPPORTED, SetpointError, Vehicle,
                      decode_actuator_target, decode_attitude_target)

log = logging.getLogger("sim_bridge.bridge")

M = S.mavlink
CMD_SET_MESSAGE_INTERVAL, CMD_REQUEST_MESSAGE, CMD_REQUEST_CAPABILITIES = 511, 512, 520
TICKS = ("SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET", "SET_POSITION_TARGET_LOCAL_NED")
# MAVLink FTP (opcodes and errors of the FTP microservice)
FTP_ACK, FTP_NAK = 128, 129
FTP_TERMINATE, FTP_RESET = 1, 2
FTP_ERR_FAIL, FTP_ERR_INVALID_SESSION, FTP_ERR_NOT_FOUND = 1, 4, 10


def for_me(target_system: int, target_component: int) -> bool:
    """Addressed to system 1 component 1; 0 means any (SPEC.md 3)."""
    return target_system in (0, 1) and target_component in (0, 1)


def ftp_reply(payload) -> list[int] | None:
    """The reply to a MAVLink FTP request: every file is missing."""
    p = list(payload)
    if len(p) < 12:
        return None
    seq = (p[0] | p[1] << 8) + 1
    session, opcode = p[2], p[3]
    if opcode in (FTP_TERMINATE, FTP_RESET):
        op, data = FTP_ACK, []
    elif opcode in (5, 15):               # ReadFile / BurstReadFile: no session was ever opened
        op, data = FTP_NAK, [FTP_ERR_INVALID_SESSION]
    elif opcode in (3, 4, 6, 11, 14):      # list, open, create, open write-only, CRC: not found
        op, data = FTP_NAK, [FTP_ERR_NOT_FOUND]
    else:
        op, data = FTP_NAK, [FTP_ERR_FAIL]
    out = [seq & 0xFF, seq >> 8 & 0xFF, session, op, len(data), opcode, 0, 0, 0, 0, 0, 0] + data
    return out + [0] * (251 - len(out))


def decode_param_value(value: float, param_type: int) -> float:
    """PARAM_SET value: C-cast encoding (what we advertise), or PX4's bytewise
    int32 encoding as MAVSDK sends it for PX4 (recognised by its not being an
    integer while the bytes are a small one)."""
    if param_type == MAV_PARAM_TYPE_INT32 and math.isfinite(value) and value != round(value):
        as_int = struct.unpack("<i", struct.pack("<f", value))[0]
        if abs(as_int) < 1 << 20:
            return float(as_int)
    return float(value)


SPIN_S = 0.0005          # lockstep: how long to poll before a blocking wait


class Bridge:
    def __init__(self, params, links: list, clock: Clock, seed: int = 1,
                 table: ParamTable | None = None, duration_s: float | None = None):
        self.table = table or ParamTable()
        self.v = Vehicle(params, self.table, seed)
        self.seed = seed
        self.links = links
        self.clock = clock
        self.unix0_us = int(time.time() * 1e6)
        self.stop = False
        self.duration_us = None if duration_s is None else int(round(duration_s * 1e6))
        self.ticks = 0
        self._next_due = 0
        self._warned: dict[str, int] = {}
        self.wall_start = time.monotonic()
        # a signal handler writes here (signal.set_wakeup_fd) so that select() returns at once
        self.wake_r, self.wake_w = socket.socketpair()
        self.wake_r.setblocking(False)
        self.wake_w.setblocking(False)
        self._set_latency()
        self.table.on_change(lambda name, value: self._set_latency() if name.startswith("SIM_LINK_") else None)

    def _set_latency(self) -> None:
        for k, link in enumerate(self.links):
            link.set_latency(self.table["SIM_LINK_LAT"], self.table["SIM_LINK_JIT"], self.seed * 1000 + k)

    # ------------------------------------------------------------ simulation
    def run_until(self, t_end_us: int) -> None:
        """Advance simulated time to t_end_us, sending what falls due."""
        v = self.v
        if self.duration_us is not None:
            t_end_us = min(t_end_us, self.duration_us)
        delayed = [lk for lk in self.links if lk.delayed]
        while v.t_us < t_end_us:
            released = v.step()
            if delayed:
                self._deliver(delayed)
            if released:
                self._send_positions(released)
            if v.events:
                self._flush_events()
            if v.t_us >= self._next_due:
                self._send_due()
        if self.duration_us is not None and v.t_us >= self.duration_us:
            self.stop = True
        self.flush()

    def flush(self) -> None:
        for link in self.links:
            link.flush()

    def _deliver(self, links) -> None:
        """Links with latency: what they carry arrives when its time comes."""
        t = self.v.t
        for link in links:
            link.now_s = t
            for msg in link.delay_in.pop_due(t):
                self.dispatch(link, msg)
            link.release(t)

    def _send_due(self) -> None:
        v = self.v
        now = v.t_us
        for link in self.links:
            for mid in link.streams.due(now):
                if mid == S.ATTITUDE and link.streams.enabled_events[S.DEBUG_FLOAT_ARRAY]:
                    for m in S.ground_truth(v):        # ground truth of the quantum, before its ATTITUDE
                        link.send(m)
                for m in S.build(mid, v, self):
                    link.send(m)
        self._next_due = min(link.streams.next_due_us() for link in self.links)

    def _send_positions(self, samples) -> None:
        v = self.v
        for smp in samples:
            msgs = {S.LOCAL_POSITION_NED: S.local_position_ned(smp, smp.vel),
                    S.GPS_RAW_INT: S.gps_raw_int(smp, smp.vel, v.home_alt_amsl),
                    S.NAMED_VALUE_FLOAT: S.gt_sigma(smp)}
            for link in self.links:
                for mid, m in msgs.items():
                    if link.streams.enabled_events[mid]:
                        link.send(m)

    def _flush_events(self) -> None:
        for sev, text in self.v.events:
            m = S.statustext(sev, text)
            for link in self.links:
                link.send(m)
        self.v.events.clear()

    def _say(self, sev: int, text: str, key: str | None = None) -> None:
        """A STATUSTEXT, at most one per key every 5 s of vehicle time."""
        key = key or text
        last = self._warned.get(key)
        if last is not None and self.v.t_us - last < 5_000_000:
            return
        self._warned[key] = self.v.t_us
        log.warning("%s", text)
        self.v.events.append((sev, text))
        self._flush_events()

    def quantum_end_us(self, link) -> int:
        """Lockstep: the tick runs to the next ATTITUDE of the ticking link
        (one ATTITUDE interval; 10 ms if ATTITUDE is off)."""
        v = self.v
        iv = link.streams.attitude_interval_us()
        if iv <= 0:
            return v.t_us + 10_000
        return max(link.streams.next_us[S.ATTITUDE], v.t_us + v.h_us)

    # ------------------------------------------------------------ messages
    def handle(self, link, msg, wall: float) -> None:
        """A message has arrived on a link.  In lockstep a setpoint is a tick:
        it advances one quantum.  On a link with latency it takes effect
        when its delivery time comes, during the stepping."""
        tick = self.clock.lockstep and msg.get_type() in TICKS and \
            for_me(getattr(msg, "target_system", 0), getattr(msg, "target_component", 0))
        if link.delayed:
            link.delay_in.push(self.v.t, msg)
        else:
            self.dispatch(link, msg)
        if tick:
            self.ticks += 1
            self.clock.tick(wall)
            n0 = link.attitudes_out
            self.run_until(self.quantum_end_us(link))
            if link.delayed:
                # the tick runs on until an ATTITUDE has come out of the delay
                # line, so that the client always has one to answer (docs/link.md)
                limit = self.v.t_us + 1_000_000
                while link.attitudes_out == n0 and self.v.t_us < limit and not self.stop:
                    self.run_until(min(self.quantum_end_us(link), limit))

    def dispatch(self, link, msg) -> None:
        """A message takes effect."""
        kind = msg.get_type()
        try:
            if kind in TICKS:
                if not for_me(msg.target_system, msg.target_component):
                    return
                self._setpoint(kind, msg)
            elif kind in ("COMMAND_LONG", "COMMAND_INT"):
                self._command(link, msg)
            elif kind == "TIMESYNC":
                if msg.tc1 == 0:              # a request: tc1 = our time, ts1 mirrored (SPEC.md 3)
                    # tc1 = 0 would read as a request: at boot time 0 answer 1 ns
                    link.send(M.MAVLink_timesync_message(max(self.v.t_us * 1000, 1), msg.ts1))
            elif kind.startswith("PARAM_"):
                self._param(link, msg, kind)
            elif kind == "FILE_TRANSFER_PROTOCOL":
                if msg.target_system in (0, 1):
                    reply = ftp_reply(msg.payload)
                    if reply is not None:
                        link.send(M.MAVLink_file_transfer_protocol_message(
                            0, msg.get_srcSystem(), msg.get_srcComponent(), reply))
        except (ValueError, TypeError, OverflowError, IndexError) as e:
            self._say(SEV_WARNING, f"bad {kind}: {e}"[:50], key="bad " + kind)

    def _setpoint(self, kind: str, msg) -> None:
        v = self.v
        try:
            if kind == "SET_ATTITUDE_TARGET":
                tb = getattr(msg, "thrust_body", None)
                sp = decode_attitude_target(msg.type_mask, msg.q,
                                            (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
                                            msg.thrust, tb, v.setpoint.thrust)
            elif kind == "SET_ACTUATOR_CONTROL_TARGET":
                sp = decode_actuator_target(msg.group_mlx, msg.controls, v.torque_max)
            else:
                self._say(SEV_WARNING, "position setpoints not supported here", key="pos sp")
                return
        except SetpointError as e:
            self._say(SEV_WARNING, str(e)[:50], key=kind)
            return
        v.offer_setpoint(sp)

    def _command(self, link, msg) -> None:
        if not for_me(msg.target_system, msg.target_component):
            return
        v = self.v
        cmd = msg.command
        if msg.get_type() == "COMMAND_INT":
            p = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
        else:
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        then = []
        if cmd == CMD_SET_MESSAGE_INTERVAL:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if link.streams.known(mid) and math.isfinite(p[1]):
                iv = link.streams.set_interval(mid, p[1], v.t_us)
                if mid == S.ATTITUDE and iv > 0 and link.streams.next_us[mid] <= v.t_us:
                    link.streams.next_us[mid] += iv     # this instant's ATTITUDE is out already
                if mid == S.LOCAL_POSITION_NED and iv > 0:
                    v.set_gps_rate(1e6 / iv)
                self._next_due = min(l.streams.next_due_us() for l in self.links)
                res = ACCEPTED
            else:
                res = UNSUPPORTED
        elif cmd in (CMD_REQUEST_MESSAGE, CMD_REQUEST_CAPABILITIES):
            mid = S.AUTOPILOT_VERSION if cmd == CMD_REQUEST_CAPABILITIES else \
                (int(p[0]) if math.isfinite(p[0]) else -1)
            if mid in S.REQUESTABLE:
                res, then = ACCEPTED, S.build(mid, v, self)
            else:
                res = UNSUPPORTED
        else:
            res = v.command(cmd, p)
        link.send(M.MAVLink_command_ack_message(cmd, res, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
        for m in then:
            link.send(m)
        if v.events:
            self._flush_events()

    def _param_value(self, name: str):
        t = self.table
        d = t.defs[name]
        return M.MAVLink_param_value_message(name.encode(), float(t[name]), d.mav_type, len(t), t.index(name))

    def _param(self, link, msg, kind: str) -> None:
        if not for_me(msg.target_system, msg.target_component):
            return
        t = self.table
        if kind == "PARAM_REQUEST_LIST":
            for name in t.names:
                link.send(self._param_value(name))
        elif kind == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                name = t.names[msg.param_index] if msg.param_index < len(t) else None
            else:
                name = msg.param_id if msg.param_id in t.defs else None
            if name is None:
                self._say(SEV_WARNING, f"no parameter {msg.param_id or msg.param_index}"[:50])
                return
            link.send(self._param_value(name))
        elif kind == "PARAM_SET":
            name = msg.param_id
            if name not in t.defs:
                self._say(SEV_WARNING, f"no parameter {name}"[:50])
                return
            try:
                t.set(name, decode_param_value(msg.param_value, msg.param_type))
                log.info("parameter %s = %g", name, t[name])
            except ParamRefused as e:
                self._say(SEV_WARNING, f"{e}; kept {t[name]:g}"[:50], key="param " + name)
            m = self._param_value(name)
            for lk in self.links:
                lk.send(m)

    # ------------------------------------------------------------ main loop
    def run(self) -> None:
        sel = selectors.DefaultSelector()
        for link in self.links:
            sel.register(link.sock, selectors.EVENT_READ, link)
        sel.register(self.wake_r, selectors.EVENT_READ, None)
        clock, v = self.clock, self.v
        clock.rebase(time.monotonic(), v.t_us)
        self.wall_start = time.monotonic()
        idle_hb = self.wall_start
        if clock.waiting_for_first_tick():
            self._send_due()                     # every stream once, at t = 0
            self.flush()
        try:
            while not self.stop:
                wall = time.monotonic()
                if clock.waiting_for_first_tick() and wall - idle_hb >= 1.0:
                    idle_hb = wall                   # frozen at t = 0: still say we are here
                    for link in self.links:
                        link.send_now(S.heartbeat(v))
                    self.flush()
                if clock.check_timeout(wall, v.t_us):
                    log.warning("lockstep: no tick for %.2f s, running in real time", clock.timeout_s)
                if clock.realtime():
                    target = clock.target_us(wall, v.t_us)
                    self.run_until(target - target % v.h_us)
                    timeout = max(0.0, min(0.002, clock.wall_until(v.t_us + v.h_us) - time.monotonic()))
                else:
                    timeout = clock.tick_wait_s(wall)
                if self.stop:
                    break
                events = sel.select(0)
                if not events and not clock.realtime():
                    # lockstep: the next tick is usually a fraction of a millisecond
                    # away; spinning briefly saves the wake-up of a blocking wait
                    spin_end = time.perf_counter() + SPIN_S
                    while not events and time.perf_counter() < spin_end:
                        events = sel.select(0)
                for key, _ in events or sel.select(timeout):
                    link = key.data
                    if link is None:
                        try:
                            self.wake_r.recv(4096)
                        except BlockingIOError:
                            pass
                        continue
                    for msg in link.receive():
                        self.handle(link, msg, time.monotonic())
                        if self.stop:
                            break
                self.flush()
        finally:
            self.flush()
            sel.close()
            self.wake_r.close()
            self.wake_w.close()

    def summary(self) -> str:
        v = self.v
        wall = time.monotonic() - self.wall_start
        clk = "lockstep" if self.clock.lockstep else f"real time x{self.clock.speed:g}"
        n_in = sum(l.received for l in self.links)
        n_out = sum(l.sent for l in self.links)
        return (f"sim-bridge: stopped at t = {v.t:.3f} s simulated after {wall:.1f} s wall ({clk}, "
                f"{self.ticks} ticks); {n_in} messages in, {n_out} out; "
                f"{'armed' if v.armed else 'disarmed'}, {v.mode.label}")

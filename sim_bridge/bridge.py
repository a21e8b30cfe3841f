"""The vehicle on the network: the Vehicle, its links, its streams and its
clock in one loop.

Incoming messages are dispatched here: setpoints to the vehicle (and, in
lockstep, one quantum of simulated time per setpoint), commands to the
commander with a COMMAND_ACK to the sender, the PARAM protocol to the PARAM
table, TIMESYNC answered as PX4 answers it, and MAVLink FTP refused with a
NAK so that a ground station falls back to the PARAM protocol at once.

Bad input is judged when it arrives (Bridge.handle, Link.receive): an
unparsable datagram, a message for another system or component, a
non-finite or out-of-range setpoint, command or parameter value.  Each is
counted (Bridge.bad_counts, in the summary) and announced by a STATUSTEXT at
most every 5 s of vehicle time per kind; a bad setpoint is dropped, a bad
command DENIED (or FAILED, as PX4 answers SET_MESSAGE_INTERVAL), a bad
PARAM_SET answered with the value kept.

With MAVLink 2 signing on (`--signing-key`, sim_bridge.link.Signing), a
message that is not correctly signed with the key (unsigned, a wrong
signature, or a replay: a timestamp not newer than its stream's last) is
ignored on arrival, before anything else: no effect, no answer, and in
lockstep no tick.  Only HEARTBEAT and RADIO_STATUS may come unsigned (the
spec's allow-unsigned rule), and they change nothing here.  Each kind is
counted (Bridge.sig_rejects, in the summary) and announced as bad input is.
"""

from __future__ import annotations

import logging
import math
import selectors
import socket
import time


from . import streams as S
from mavctl.mavlink.codec import ftp_reply, param_number  # one of each for both sides

from mavctl.sim.sensors import EstimatorKind

from .clock import Clock
from .params import ParamRefused, ParamTable
from .vehicle import (ACCEPTED, CMD_DO_REPOSITION, CMD_DO_SET_HOME, CMD_NAV_LAND, CMD_NAV_TAKEOFF, DENIED, FAILED,
                      SEV_NOTICE, SEV_WARNING, TM_THRUST, UNSUPPORTED, SetpointError, Vehicle, command_problem,
                      decode_actuator_target, decode_attitude_target)

log = logging.getLogger("sim_bridge.bridge")

M = S.mavlink
CMD_SET_MESSAGE_INTERVAL, CMD_REQUEST_MESSAGE, CMD_REQUEST_CAPABILITIES = 511, 512, 520
TICKS = ("SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET", "SET_POSITION_TARGET_LOCAL_NED",
         "SET_POSITION_TARGET_GLOBAL_INT")
BAD_KINDS = ("datagram", "target", "setpoint", "command", "param")
SIG_KINDS = ("unsigned", "badsig", "replay")       # sim_bridge.link verdicts on a message not signed right
ALLOW_UNSIGNED = ("HEARTBEAT", "RADIO_STATUS")     # may come unsigned when signing is on (they change nothing)
QUANTUM_MAX_US = 100_000     # lockstep: one tick runs at most this long, whatever the ATTITUDE interval
SAY_EVERY_US = 5_000_000     # a STATUSTEXT of one key at most this often (vehicle time)
# COMMAND_INT frames whose z is above home rather than AMSL (MAV_FRAME_GLOBAL_RELATIVE_ALT[_INT])
FRAMES_RELATIVE_ALT = (3, 6)


def for_me(target_system: int, target_component: int) -> bool:
    """Addressed to system 1 component 1; 0 means any (SPEC.md 3)."""
    return target_system in (0, 1) and target_component in (0, 1)


def command_params(msg, home_alt_amsl: float) -> list[float]:
    """param1..7 of a COMMAND_LONG or COMMAND_INT.  COMMAND_INT carries
    latitude and longitude in degE7 (INT32_MAX: unset) and z in its frame:
    returned in degrees and, for NAV_TAKEOFF / NAV_LAND, AMSL."""
    if msg.get_type() != "COMMAND_INT":
        return [float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                float(msg.param5), float(msg.param6), float(msg.param7)]
    x, y = (math.nan if v == 0x7FFFFFFF else v / 1e7 for v in (msg.x, msg.y))
    z = float(msg.z)
    if msg.command in (CMD_NAV_TAKEOFF, CMD_NAV_LAND, CMD_DO_SET_HOME, CMD_DO_REPOSITION) and \
            msg.frame in FRAMES_RELATIVE_ALT:
        z += home_alt_amsl          # above home
    return [float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4), x, y, z]


def decode_param_value(value: float, param_type: int) -> float:
    """PARAM_SET value: C-cast encoding (what we advertise), or PX4's bytewise
    int32 encoding as MAVSDK sends it for PX4 (codec.param_number)."""
    return param_number(value, param_type)


def position_target(msg, v):
    """SET_POSITION_TARGET_LOCAL_NED or SET_POSITION_TARGET_GLOBAL_INT -> a
    TRAJECTORY setpoint for vehicle v (vehicle.decode_position_target), read
    as PX4's mavlink receiver reads them (src/modules/mavlink/
    mavlink_receiver.cpp).  GLOBAL_INT: the position counts only with none of
    its x, y, z bits set; lat/lon are projected about home (flat earth,
    streams.global_to_ned; the local origin is home), alt is AMSL in
    MAV_FRAME_GLOBAL_INT and above home in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT;
    MAV_FRAME_GLOBAL_TERRAIN_ALT_INT needs a terrain estimate this vehicle
    has not (PX4 drops it, here it is refused with a reason); velocity and
    acceleration are NED.  Raises SetpointError."""
    from mavctl import frames
    from .vehicle import FRAME_LOCAL_NED, PT_POS, decode_position_target
    ned_att = frames.flip(v.attitude_estimate()[0])
    vel, acc = (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz)
    if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
        return decode_position_target(msg.coordinate_frame, msg.type_mask, (msg.x, msg.y, msg.z), vel, acc,
                                      msg.yaw, msg.yaw_rate, ned_att)
    name = "SET_POSITION_TARGET_GLOBAL_INT"
    tm, frame = int(msg.type_mask), int(msg.coordinate_frame)
    pos = (math.nan, math.nan, math.nan)
    if tm & PT_POS:
        tm |= PT_POS
    else:
        if frame == 5:                                # MAV_FRAME_GLOBAL_INT: AMSL
            z = v.home_alt_amsl - float(msg.alt)
        elif frame == 6:                              # MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: above home
            z = -(float(msg.alt) + v.home.alt - v.home_alt_amsl)    # home may not be the origin (DO_SET_HOME)
        elif frame == 11:                             # MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
            raise SetpointError(f"{name}: no terrain alt")
        else:
            raise SetpointError(f"{name}: frame {frame} invalid")
        lat, lon = msg.lat_int / 1e7, msg.lon_int / 1e7
        if abs(lat) > 90.0 or abs(lon) > 180.0:
            raise SetpointError(f"{name}: bad lat/lon")
        pos = (*S.global_to_ned(lat, lon, v.origin[:2]), z)
    return decode_position_target(FRAME_LOCAL_NED, tm, pos, vel, acc, msg.yaw, msg.yaw_rate, ned_att, name=name)


class Bridge:
    def __init__(self, params, links: list, clock: Clock, seed: int = 1,
                 table: ParamTable | None = None, duration_s: float | None = None, lookahead: bool = True,
                 spin_s: float = 0.0):
        self.table = table or ParamTable()
        self.v = Vehicle(params, self.table, seed)
        self.seed = seed
        self.links = links
        self.clock = clock
        self.unix0_us = int(time.time() * 1e6)
        self.stop = False
        self.duration_us = None if duration_s is None else int(round(duration_s * 1e6))
        self.ticks = 0
        self.lookahead = lookahead
        self._ahead = None                   # (t_us, t_s, {link: attitudes_out}) while running ahead
        self.steps_ahead = 0                 # physics steps run ahead of their tick
        self.spin_s = spin_s                 # run ahead: look for the tick this long before sleeping
        self._next_due = 0
        self._warned: dict[str, int] = {}
        self._mission_link = None            # the link of the mission transfer under way
        self.bad = dict.fromkeys(BAD_KINDS, 0)      # setpoint, command, param (the links count the rest)
        self.sig_rejects = dict.fromkeys(SIG_KINDS, 0)   # messages ignored for their signature (signing on)
        self.signing = any(getattr(lk, "signing", None) is not None for lk in links)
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
        self._delayed = [lk for lk in self.links if lk.delayed]     # a new list: a run keeps the one it began with

    # ------------------------------------------------------------ simulation
    def run_until(self, t_end_us: int, flush: bool = True) -> None:
        """Advance simulated time to t_end_us, sending what falls due (put
        on the wire at the end unless flush is False: the caller flushes)."""
        v = self.v
        if self.duration_us is not None:
            t_end_us = min(t_end_us, self.duration_us)
        delayed = self._delayed
        while v.t_us < t_end_us and not self.stop:      # a signal sets stop: a long run ends at once
            self._step(delayed)
        if self.duration_us is not None and v.t_us >= self.duration_us:
            self.stop = True
        if flush:
            self.flush()

    def _step(self, delayed) -> None:
        """One physics step and what falls due by its end (delayed: the links with latency)."""
        v = self.v
        released = v.step()
        if delayed:
            self._deliver(delayed)
        if released:
            self._send_positions(released)
        if v.events:
            self._flush_events()
        if v.mission_out:
            self._flush_mission()
        if v.world.t_us >= self._next_due:
            self._send_due()

    def _step_one(self) -> None:
        """run_until(one physics step on), without flushing."""
        v, end = self.v, self.duration_us
        if end is None or v.world.t_us < end:
            self._step(self._delayed)
        if end is not None and v.world.t_us >= end:
            self.stop = True

    def flush(self) -> None:
        for link in self.links:
            link.flush()

    def _look_ahead(self) -> None:
        """Lockstep with latency: run the next tick's steps before it comes.
        What arrives now takes effect no sooner than Link.lookahead_s later,
        so the steps that end before then, up to the next ATTITUDE of any
        link, are steps the next tick would run whatever it carries.  They
        run while the client computes (without this the two sides take
        turns, each waiting for the other), and what they send is held
        until the tick comes (Link.holding).  What arrives meanwhile goes
        into its delay line at the time it arrived (handle: _ahead), so a
        flight is the one without look-ahead, bit for bit
        (tests/test_realistic.py).  Judged on arrival against the state
        run ahead, by at most one quantum: a setpoint without thrust (it
        keeps the thrust in force) and the rate limit of the STATUSTEXT
        that announces bad input.  Conservative parallel simulation with
        the link's latency as the look-ahead."""
        v, clock, links = self.v, self.clock, self.links
        if not (self.lookahead and clock.lockstep and not clock.realtime() and self.ticks and self._ahead is None
                and not self.stop and len(self._delayed) == len(links)):
            return
        end = v.t_us + int(min(lk.lookahead_s() for lk in links) * 1e6)
        if self.duration_us is not None:
            end = min(end, self.duration_us)             # the last step is the tick's: it ends the run
        attitudes = {lk: lk.attitudes_out for lk in links}
        self._ahead = (v.t_us, v.t, attitudes)
        for lk in links:
            lk.holding = True
        n0, delayed, w = sum(attitudes.values()), self._delayed, v.world
        last = end - v.h_us                  # the last step that starts before it ends before end
        out = (lambda: links[0].attitudes_out) if len(links) == 1 else \
            (lambda: sum(lk.attitudes_out for lk in links))
        # (a new latency: stop here)
        while w.t_us < last and out() == n0 and delayed is self._delayed and not self.stop:
            self._step(delayed)
            self.steps_ahead += 1

    def _end_ahead(self) -> None:
        """The tick came (or the clock fell back to real time): what was held goes out."""
        self._ahead = None
        for lk in self.links:
            lk.unhold()

    def _deliver(self, links) -> None:
        """Links with latency: what they carry arrives when its time comes."""
        t = self.v.t
        for link in links:
            link.now_s = t
            if link.next_due_s > t + 1e-9:      # nothing of its lines due (DelayLine's test): most steps
                continue
            for msg in link.deliver_due(t):
                self.dispatch(link, msg)
            link.release(t)
            link.update_next_due()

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
        px4 = v.estimator is EstimatorKind.PX4
        for smp in samples:
            # PX4: the raw fix alone, stamped when it arrived; LOCAL_POSITION_NED is the
            # EKF's current estimate, a periodic stream (streams.local_position_estimate)
            msgs = {} if px4 else {S.LOCAL_POSITION_NED: S.local_position_ned(smp, smp.vel)}
            msgs[S.GPS_RAW_INT] = S.gps_raw_int(smp, smp.vel, v.origin, stamp_on_reception=px4)
            msgs[S.NAMED_VALUE_FLOAT] = S.gt_sigma(smp)
            for link in self.links:
                for mid, m in msgs.items():
                    if link.streams.enabled_events[mid]:
                        link.send(m)

    def _flush_events(self) -> None:
        for sev, text in self.v.events:
            for m in S.statustexts(sev, text):
                for link in self.links:
                    link.send(m)
        self.v.events.clear()

    def _say(self, sev: int, text: str, key: str | None = None) -> None:
        """A STATUSTEXT, at most one per key every 5 s of vehicle time."""
        key = key or text
        last = self._warned.get(key)
        if last is not None and self.v.t_us - last < SAY_EVERY_US:
            return
        self._warned[key] = self.v.t_us
        log.warning("%s", text)
        self.v.events.append((sev, text))
        self._flush_events()

    def _reject(self, kind: str, text: str, key: str | None = None) -> None:
        """Count one bad input of a kind (BAD_KINDS) and say so (rate-limited)."""
        self.bad[kind] += 1
        counted = f"{text} [{self.bad_counts()[kind]}]"
        self._say(SEV_WARNING, counted if len(counted) <= 50 else text[:50], key=key or "bad " + kind)

    def _reject_signature(self, sig: str, kind: str) -> None:
        """Count one message ignored for its signature (SIG_KINDS) and say so (rate-limited)."""
        self.sig_rejects[sig] += 1
        what = {"unsigned": "unsigned", "badsig": "badly signed", "replay": "replayed"}[sig]
        self._say(SEV_WARNING, f"{what} {kind} ignored [{self.sig_rejects[sig]}]"[:50], key="signing " + sig)

    def bad_counts(self) -> dict:
        """Every bad input so far, by kind (BAD_KINDS)."""
        out = dict(self.bad)
        out["datagram"] = sum(lk.bad_datagrams for lk in self.links)
        out["target"] = sum(lk.wrong_target for lk in self.links)
        return out

    def quantum_end_us(self, link) -> int:
        """Lockstep: the tick runs to the next ATTITUDE of the ticking link
        (one ATTITUDE interval; 10 ms if ATTITUDE is off), at most
        QUANTUM_MAX_US: a tick never runs for ages."""
        v = self.v
        iv = link.streams.attitude_interval_us()
        if iv <= 0:
            return v.t_us + 10_000
        return min(max(link.streams.next_us[S.ATTITUDE], v.t_us + v.h_us), v.t_us + QUANTUM_MAX_US)

    # ------------------------------------------------------------ messages
    def handle(self, link, msg, wall: float) -> None:
        """A message has arrived on a link.  It is judged here (bad input is
        counted on arrival, _judge); in lockstep a setpoint is a tick, good
        or bad: it advances one quantum.  On a link with latency it takes
        effect when its delivery time comes, during the stepping."""
        kind = msg.get_type()
        sig = getattr(msg, "_sim_sig", None)
        if sig is not None and kind not in ALLOW_UNSIGNED:
            self._reject_signature(sig, kind)
            return                        # not signed with our key: as if it never came
        target = for_me(getattr(msg, "target_system", 0), getattr(msg, "target_component", 0))
        tick = self.clock.lockstep and kind in TICKS and target
        ahead = self._ahead
        if tick and ahead is not None:
            self._end_ahead()             # the steps run ahead were this tick's
            if link.attitudes_out != ahead[2][link]:
                self.flush()              # ... all of them: its output goes out first (the client waits)
        ok = self._judge(link, msg, kind) if target else True
        if not ok and kind in TICKS:
            pass                          # a bad setpoint is dropped (still a tick)
        elif link.delayed:
            # (Link.aux_in) at the time it arrived, whether or not the vehicle ran ahead since
            link.hold(kind in TICKS, self.v.t if ahead is None else ahead[1], msg)
        else:
            self.dispatch(link, msg)
        if tick:
            self.ticks += 1
            self.clock.tick(wall)
            if link.delayed:
                # with latency a tick runs until the next ATTITUDE comes out of
                # the delay line (not to the ATTITUDE grid), so that the client
                # gets one ATTITUDE per setpoint, each as late as the link makes it
                # one datagram per tick (what the steps release is sent together at
                # the end): the client reads up to the ATTITUDE either way
                v = self.v
                if ahead is None:
                    n0, limit = link.attitudes_out, v.t_us + 1_000_000
                else:                     # the steps run ahead were this tick's first
                    n0, limit = ahead[2][link], ahead[0] + 1_000_000
                while link.attitudes_out == n0 and v.t_us < limit and not self.stop:
                    self._step_one()
                self.flush()
            else:
                self.run_until(self.quantum_end_us(link))

    def _judge(self, link, msg, kind: str) -> bool:
        """Is a message addressed to us good?  A bad one is counted and
        announced; what dispatch needs is left on the message (_sim_sp: the
        decoded setpoint, _sim_refusal: (MAV_RESULT, why) of a bad command,
        _sim_bad: a bad PARAM_SET)."""
        msg._sim_judged = True
        try:
            if kind in ("SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET"):
                try:
                    msg._sim_sp = self._decode_setpoint(kind, msg)
                except SetpointError as e:
                    self._reject("setpoint", str(e))
                    return False
            elif kind in ("COMMAND_LONG", "COMMAND_INT"):
                refusal = self._command_refusal(link, msg)
                if refusal is not None:
                    msg._sim_refusal = refusal
                    self._reject("command", refusal[1], key=f"bad command {msg.command}")
                    return False
            elif kind == "PARAM_SET":
                name = msg.param_id
                try:
                    if name not in self.table.defs:
                        raise ParamRefused(f"no parameter {name}")
                    self.table.check(name, decode_param_value(msg.param_value, msg.param_type))
                except ParamRefused as e:
                    kept = f"; kept {self.table[name]:g}" if name in self.table.defs else ""
                    msg._sim_bad = True
                    self._reject("param", f"{e}{kept}", key="param " + name)
                    return False
        except (ValueError, TypeError, OverflowError, IndexError) as e:
            msg._sim_refusal = (DENIED, f"bad {kind}: {e}")
            self._reject("command" if kind.startswith("COMMAND") else "setpoint", f"bad {kind}: {e}")
            return False
        return True

    def _decode_setpoint(self, kind: str, msg):
        v = self.v
        if kind == "SET_ATTITUDE_TARGET":
            tb = getattr(msg, "thrust_body", None)
            return decode_attitude_target(msg.type_mask, msg.q,
                                          (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
                                          msg.thrust, tb, v.setpoint.thrust)
        return decode_actuator_target(msg.group_mlx, msg.controls, v.torque_max)

    def _command_refusal(self, link, msg):
        """(MAV_RESULT, why) for a command whose parameters are garbage, or None."""
        v = self.v
        p = command_params(msg, v.home.alt)
        cmd = msg.command
        if cmd == CMD_SET_MESSAGE_INTERVAL:
            # PX4 answers FAILED to every SET_MESSAGE_INTERVAL it does not carry out
            if not (math.isfinite(p[0]) and p[0] == round(p[0]) and 0 <= p[0] < 1 << 24):
                return FAILED, f"SET_MESSAGE_INTERVAL: message id {p[0]:g}"
            why = link.streams.interval_problem(int(p[0]), p[1])
            if why is not None:
                return FAILED, f"SET_MESSAGE_INTERVAL: {why}"
            return None
        why = command_problem(cmd, p, v.home_alt_amsl)
        return None if why is None else (DENIED, why)

    def dispatch(self, link, msg) -> None:
        """A message takes effect."""
        kind = msg.get_type()
        link.replying = kind not in TICKS          # its answers go by the link's answer line
        try:
            if kind in TICKS:
                if not for_me(msg.target_system, msg.target_component) or getattr(msg, "_sim_bad", False):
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
            elif kind.startswith("MISSION_"):
                self._mission(link, msg)
            elif kind == "MANUAL_CONTROL":
                self._manual_control(msg)
            elif kind == "FILE_TRANSFER_PROTOCOL":
                if msg.target_system in (0, 1):
                    reply = ftp_reply(msg.payload)
                    if reply is not None:
                        link.send(M.MAVLink_file_transfer_protocol_message(
                            0, msg.get_srcSystem(), msg.get_srcComponent(), reply))
        except (ValueError, TypeError, OverflowError, IndexError) as e:
            self._say(SEV_WARNING, f"bad {kind}: {e}"[:50], key="bad " + kind)
        finally:
            link.replying = False

    def _mission(self, link, msg) -> None:
        """The mission protocol (sim_bridge.mission, PX4's mavlink_mission.cpp)."""
        if not for_me(msg.target_system, msg.target_component):
            return
        v = self.v
        self._mission_link = link
        for m in v.missions.handle(msg, v.t_us):
            link.send(m)
        self._mission_after()

    def _mission_after(self) -> None:
        v = self.v
        mp = v.missions
        for sev, text in mp.say:
            self._say(sev, text, key="mission " + text)
        mp.say.clear()
        if mp.changed:
            v.mission_changed()
        if mp.current_set:
            v.mission_set_current(mp.current)
        if v.mission_out:
            self._flush_mission()

    def _mission_poll(self) -> None:
        """Retries and timeouts of a mission transfer (in vehicle time)."""
        link = self._mission_link
        if link is None or self.v.missions.transfer is None:
            return
        for m in self.v.missions.poll(self.v.t_us):
            link.send(m)
        self._mission_after()

    def _flush_mission(self) -> None:
        """MISSION_ITEM_REACHED and MISSION_CURRENT as the navigator produced them, to every link."""
        v = self.v
        for what, seq in v.mission_out:
            m = M.MAVLink_mission_item_reached_message(seq) if what == "reached" else S.mission_current(v)
            for link in self.links:
                link.send(m)
        v.mission_out.clear()

    def _manual_control(self, msg) -> None:
        """MANUAL_CONTROL (a joystick script): sticks for the manual modes (sim_bridge.manual)."""
        from .manual import StickError, decode_manual_control
        if msg.target not in (0, 1):
            return
        try:
            st = decode_manual_control(msg.x, msg.y, msg.z, msg.r)
        except StickError as e:
            self._reject("setpoint", str(e), key="bad manual control")
            return
        if not self.v.offer_sticks(st):
            self._say(SEV_NOTICE, "MANUAL_CONTROL ignored (COM_RC_IN_MODE)", key="rc in mode")

    def _setpoint(self, kind: str, msg) -> None:
        v = self.v
        if kind.startswith("SET_POSITION_TARGET_"):
            # decoded when it takes effect: a body-frame one turns with the attitude of then (PX4)
            try:
                sp = position_target(msg, v)
            except SetpointError as e:
                self._reject("setpoint", str(e))
                return
            v.offer_setpoint(sp)
            return
        sp = getattr(msg, "_sim_sp", None)
        if sp is None or (kind == "SET_ATTITUDE_TARGET" and msg.type_mask & TM_THRUST):
            # not judged on arrival, or it keeps the thrust in force when it takes effect
            try:
                sp = self._decode_setpoint(kind, msg)
            except SetpointError as e:
                self._reject("setpoint", str(e))
                return
        v.offer_setpoint(sp)

    def _command(self, link, msg) -> None:
        if not for_me(msg.target_system, msg.target_component):
            return
        v = self.v
        cmd = msg.command
        refusal = getattr(msg, "_sim_refusal", None)
        if not getattr(msg, "_sim_judged", False):       # not through handle: judge it now
            refusal = self._command_refusal(link, msg)
            if refusal is not None:
                self._reject("command", refusal[1], key=f"bad command {cmd}")
        p = command_params(msg, v.home.alt)
        then = []
        if refusal is not None:
            res = refusal[0]                 # counted and announced on arrival
        elif cmd == CMD_SET_MESSAGE_INTERVAL:
            mid = int(p[0])
            if link.streams.known(mid):
                asked = p[1]
                iv = link.streams.set_interval(mid, asked, v.t_us)
                if mid in link.streams.stalled:
                    # PX4 accepts it and stops the stream (streams.STALL_US); it says nothing, we do
                    self._say(SEV_NOTICE, f"{S.stream_name(mid)} at {asked:g} us: stopped, as PX4 does"[:50],
                              key=f"rate limit {mid}")
                elif 0 < asked < iv:
                    self._say(SEV_NOTICE, f"{S.stream_name(mid)} limited to {1e6 / iv:g} Hz",
                              key=f"rate limit {mid}")
                if mid == S.ATTITUDE and iv > 0 and link.streams.next_us[mid] <= v.t_us:
                    link.streams.next_us[mid] += iv     # this instant's ATTITUDE is out already
                if mid == S.LOCAL_POSITION_NED and iv > 0 and v.estimator is EstimatorKind.PAPER:
                    v.set_gps_rate(1e6 / iv)          # px4 mode: the receiver keeps its rate (sensors.gps_rate)
                self._next_due = min(l.streams.next_due_us() for l in self.links)
                res = ACCEPTED
            else:
                res = FAILED                     # PX4: no such stream
        elif cmd in (CMD_REQUEST_MESSAGE, CMD_REQUEST_CAPABILITIES):
            mid = S.AUTOPILOT_VERSION if cmd == CMD_REQUEST_CAPABILITIES else \
                (int(p[0]) if math.isfinite(p[0]) else -1)
            if mid in S.REQUESTABLE:
                res, then = ACCEPTED, S.build(mid, v, self)
            else:
                res = UNSUPPORTED
        else:
            res = v.command(cmd, p)
            if cmd == 179 and res == ACCEPTED:
                then = [S.home_position(v)]         # PX4 publishes the new home at once
        link.send(M.MAVLink_command_ack_message(cmd, res, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
        for m in then:
            link.send(m)
        if v.events:
            self._flush_events()
        if v.mission_out:
            self._flush_mission()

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
                if not getattr(msg, "_sim_bad", False):
                    self._say(SEV_WARNING, f"no parameter {name}"[:50])
                return
            if getattr(msg, "_sim_bad", False):        # refused on arrival: the value kept
                m = self._param_value(name)
                for lk in self.links:
                    lk.send(m)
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
        self._send_due()                         # every stream once, at t = 0 (then on its grid)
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
                    if self._ahead is not None:
                        self._end_ahead()
                    target = clock.target_us(wall, v.t_us)
                    self.run_until(target - target % v.h_us)
                    timeout = max(0.0, min(0.002, clock.wall_until(v.t_us + v.h_us) - time.monotonic()))
                else:
                    timeout = clock.tick_wait_s(wall)
                if self.stop:
                    break
                self._mission_poll()
                self._look_ahead()
                if self._ahead is not None and self.spin_s > 0.0:
                    # run ahead, the vehicle waits for the client, which computes on
                    # the other core: look for its tick a little before sleeping, so
                    # that neither side pays for the other's wake-up (60 s lockstep
                    # flight: 16.5-23.7x without, 21.6-27.4x with 0.5-2 ms)
                    t_end = time.perf_counter() + self.spin_s
                    while not sel.select(0) and time.perf_counter() < t_end:
                        pass
                # then a blocking wait (a vehicle that spun on would take the
                # client's CPU on a machine with few cores)
                for key, _ in sel.select(timeout):
                    link = key.data
                    if link is None:
                        try:
                            self.wake_r.recv(4096)
                        except BlockingIOError:
                            pass
                        continue
                    n_bad = link.bad_datagrams
                    msgs = link.receive()
                    if link.bad_datagrams != n_bad:
                        self._say(SEV_WARNING, f"bad datagram ({link.last_bad}) "
                                               f"[{self.bad_counts()['datagram']}]"[:50], key="bad datagram")
                    for msg in msgs:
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
        bad = ", ".join(f"{k} {n}" for k, n in self.bad_counts().items())
        signing = ("signing: ignored " + ", ".join(f"{k} {n}" for k, n in self.sig_rejects.items())
                   if self.signing else "signing off")
        return (f"sim-bridge: stopped at t = {v.t:.3f} s simulated after {wall:.1f} s wall ({clk}, "
                f"{self.ticks} ticks, {self.steps_ahead} steps run ahead); {n_in} messages in, {n_out} out; "
                f"{'armed' if v.armed else 'disarmed'}, {v.mode.label}; {signing}; bad input: {bad}")

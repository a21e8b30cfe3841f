"""A MAVLink session with one autopilot, as MAVSDK users know it.

The session owns the transport, the .tlog, our HEARTBEAT, TIMESYNC, command
retries and acknowledgements, and what the vehicle last said about itself
(mode, armed, landed state, STATUSTEXT).  It never blocks for long: the flight
calls poll() between control steps, so commands can be in flight while
setpoints keep streaming.  Deadlines (acks, heartbeats, link loss) are on the
wall clock; the control loop's time is the vehicle's and lives in fly.py.

MAVLink 2 signing (signing_key, a 32-byte key): everything we send is signed
(link id 0, timestamps from the wall clock, 10 us since 2015), and every
message that is not correctly signed with the key, or is not newer than the
last one of its (link id, system, component) stream, is dropped on arrival
and counted (unsigned_rejected; by kind in signing_rejects).  HEARTBEAT and
RADIO_STATUS may come unsigned (the spec's allow-unsigned rule), but an
unsigned HEARTBEAT only tells us that something is there (the error when no
signed one comes says so): the target, its mode, armed state and link
liveness come from signed heartbeats only.
"""

from __future__ import annotations

import hashlib
import errno
import logging
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from . import codec
from .connstr import Endpoint
from .errors import CommandRefused, LinkError, NoHeartbeat

from .timesync import TimeSync
from .tlog import TlogWriter

log = logging.getLogger("mavctl.session")

SIGN_EPOCH_S = 1420070400             # signing timestamps: 10 us units since 1 Jan 2015 GMT
NEW_STREAM_MAX_BEHIND = 6_000_000     # a new stream may start at most a minute behind our timestamp
ALLOW_UNSIGNED = (mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_RADIO_STATUS)
SIGNING_LINK_ID = 0


def signing_time_now() -> int:
    return int((time.time() - SIGN_EPOCH_S) * 100_000)


class SigningMAVLink(codec.FastMAVLink):
    """pymavlink's MAVLink 2 codec with the incoming signature checked in the
    spec's order: pymavlink records a stream's timestamp before it checks the
    signature, so one forged packet with a huge timestamp would lock the
    vehicle out; here only a correctly signed message moves its stream on.
    Counts what it refuses by kind (unsigned, badsig, replay)."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.sig_rejects = {"unsigned": 0, "badsig": 0, "replay": 0}
        self._sig_verdict = "unsigned"

    def check_signature(self, msgbuf, srcSystem: int, srcComponent: int) -> bool:
        sg = self.signing
        if hashlib.sha256(sg.secret_key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            self._sig_verdict = "badsig"
            return False
        ts = int.from_bytes(msgbuf[-12:-6], "little")
        stream = (msgbuf[-13], srcSystem, srcComponent)
        last = sg.stream_timestamps.get(stream)
        if (ts <= last) if last is not None else (ts + NEW_STREAM_MAX_BEHIND < sg.timestamp):
            self._sig_verdict = "replay"
            return False
        sg.stream_timestamps[stream] = ts
        sg.timestamp = max(sg.timestamp, ts)
        return True

    def decode(self, msgbuf):
        self._sig_verdict = "unsigned"
        try:
            return super().decode(msgbuf)
        except mav.MAVError as e:
            if self.signing.secret_key is not None and e.message == "Invalid signature":
                self.sig_rejects[self._sig_verdict] += 1
            raise


def _allow_unsigned(mavobj, msg_id: int) -> bool:
    return msg_id in ALLOW_UNSIGNED


@dataclass
class Command:
    """One COMMAND_LONG in flight: resent with confirmation + 1 until acked."""
    command: int
    params: tuple
    label: str
    timeout_s: float = 0.5
    retries: int = 3
    sent: int = 0
    t_sent: float = -1.0
    result: int | None = None        # COMMAND_ACK result, once known
    reason: str = ""                 # the vehicle's STATUSTEXT near the refusal
    done: bool = False

    @property
    def accepted(self) -> bool:
        return self.result == 0

    def refusal(self) -> CommandRefused:
        res = "no answer" if self.result is None else codec.ack_result_name(self.result)
        return CommandRefused(self.label, res, self.reason)


@dataclass
class VehicleState:
    status: codec.VehicleStatus | None = None
    t_heartbeat: float = -1.0          # wall time of the last autopilot HEARTBEAT
    landed_state: int | None = None    # EXTENDED_SYS_STATE
    sensors_present: int | None = None
    sensors_health: int | None = None
    statustexts: deque = field(default_factory=lambda: deque(maxlen=50))   # (wall, severity, text)


class Session:
    def __init__(self, endpoint: Endpoint, target: tuple[int, int] | None = None,
                 tlog: TlogWriter | None = None, wall=time.monotonic,
                 heartbeat_period_s: float = 1.0, timesync_period_s: float = 0.5,
                 signing_key: bytes | None = None, spin_s: float = 0.0):
        self.signing_key = signing_key          # MAVLink 2 signing (set up in open())
        self.spin_s = float(spin_s)             # wall s recv() polls a UDP link before it sleeps
        self.endpoint = endpoint
        self.want_target = target
        self.target: tuple[int, int] | None = None
        self.tlog = tlog
        self.wall = wall
        self.hb_period = heartbeat_period_s
        self.ts_period = timesync_period_s
        self.conn = None
        self.mav = None
        self.state = VehicleState()
        self.sync = TimeSync()
        self.commands: list[Command] = []
        self._t_hb = -1e9
        self._t_ts = -1e9
        self.rx = 0
        self.tx = 0
        self.bad = 0
        self.foreign = 0                       # datagrams from others than the autopilot (dropped)
        self.peer = None                       # the autopilot's address, once found
        self.unsigned_rejected = 0           # signing on: messages dropped for their signature
        self.unsigned_heartbeats = {}        # signing on: (system, component) -> unsigned HEARTBEATs seen
        self._batch: bytearray | None = None  # sends queued by batch()

    # ------------------------------------------------------------ transport
    def open(self) -> None:
        try:
            kw = {"baud": self.endpoint.baud} if self.endpoint.baud else {}
            self.conn = mavutil.mavlink_connection(
                self.endpoint.pymavlink, source_system=codec.CLIENT_SYSID,
                source_component=codec.CLIENT_COMPID, dialect="common", **kw)
        except Exception as e:            # OSError, serial.SerialException, socket.gaierror
            raise LinkError(f"cannot open {self.endpoint}: {e}") from None
        # our own MAVLink 2 parser/packer, whatever pymavlink's global dialect is
        self.mav = SigningMAVLink(self.conn, srcSystem=codec.CLIENT_SYSID, srcComponent=codec.CLIENT_COMPID)
        self.mav.robust_parsing = True
        if self.signing_key is not None:
            key = bytes(self.signing_key)
            if len(key) != 32:
                raise LinkError(f"a MAVLink signing key is 32 bytes, not {len(key)}")
            sg = self.mav.signing
            sg.secret_key = key
            sg.link_id = SIGNING_LINK_ID
            sg.sign_outgoing = True
            sg.allow_unsigned_callback = _allow_unsigned
            sg.timestamp = signing_time_now()
        log.info("opened %s%s", self.endpoint, " (MAVLink 2 signing on)" if self.signing_key is not None else "")

    @property
    def signing(self) -> bool:
        return self.signing_key is not None

    @property
    def signing_rejects(self) -> dict:
        """Messages dropped for their signature, by kind (unsigned, badsig, replay)."""
        return dict(self.mav.sig_rejects) if self.mav is not None else {}

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except OSError:
                pass
            self.conn = None

    def send(self, msg) -> None:
        if self.signing_key is not None:
            sg = self.mav.signing            # at least the wall clock's timestamp (+1 per message)
            sg.timestamp = max(sg.timestamp, signing_time_now())
        self.mav.send(msg)
        self.tx += 1
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())

    @contextmanager
    def batch(self):
        """What is sent within goes out together, in order, as one write (one
        UDP datagram): a control step's setpoint and what goes with it."""
        if self._batch is not None:
            yield
            return
        self._batch = bytearray()
        self.mav.file = self
        try:
            yield
        finally:
            self.mav.file = self.conn
            data, self._batch = bytes(self._batch), None
            if data:
                self.conn.write(data)

    def write(self, buf) -> None:
        """(The codec's file while a batch is open.)"""
        self._batch += buf

    def recv(self, timeout_s: float) -> list:
        """Messages that arrived within timeout_s (all of them, once data is there)."""
        out = []
        conn = self.conn
        udp = isinstance(conn, mavutil.mavudp)
        # what is there already; then a poll of at most spin_s (set only for a
        # lockstep simulator the client started itself: simulator.py says why;
        # against a vehicle it would only burn the companion computer's CPU);
        # then a blocking wait
        data = self._read(udp) if udp else b""
        if not data and udp and timeout_s > 0.0 and self.spin_s > 0.0:
            t_end = time.perf_counter() + min(self.spin_s, timeout_s)
            while not data and time.perf_counter() < t_end:
                data = self._read(udp)
        if not data:
            if (udp and timeout_s <= 0.0) or not conn.select(max(timeout_s, 0.0)):
                return out             # (UDP: the read above was the look at what is there)
            data = self._read(udp)
        while data:
            # a datagram of plain packets (the common case) without pymavlink's
            # byte-wise parser; anything else (signed, odd, bad) through it
            msgs = codec.parse_datagram_fast(self.mav, data) if udp else None
            if msgs is None:
                if udp:
                    codec.reset_parser(self.mav)          # each datagram on its own
                try:
                    msgs = self.mav.parse_buffer(data)
                except Exception:                         # pymavlink raises more than MAVError on garbage
                    msgs = None
                    self.bad += 1
                if udp:
                    codec.reset_parser(self.mav)
            if msgs:
                for m in msgs:
                    if m.get_type() == "BAD_DATA":
                        if m.reason == "Invalid signature" and self.signing_key is not None:
                            self.unsigned_rejected += 1
                        else:
                            self.bad += 1
                        continue
                    self.rx += 1
                    if self.signing_key is not None and not m.get_signed():
                        # HEARTBEAT / RADIO_STATUS let through unsigned: for discovery only
                        # (counted; kept out of the tlog, whose readers would take it for the vehicle)
                        if m.get_type() == "HEARTBEAT":
                            src = (m.get_srcSystem(), m.get_srcComponent())
                            self.unsigned_heartbeats[src] = self.unsigned_heartbeats.get(src, 0) + 1
                        continue
                    if self.tlog is not None:
                        self.tlog.write(m.get_msgbuf())
                    self._on_message(m)
                    out.append(m)
            if not udp:
                break                  # a stream transport: one read per call is enough
            data = self._read(udp)
        return out

    def _read(self, udp: bool) -> bytes:
        """One datagram (or stream chunk).  Once the autopilot is found, a
        listening UDP link talks to it alone: a datagram from anyone else is
        dropped and counted, and its sender is not added to the addresses
        pymavlink sends to (it would otherwise get a copy of our setpoints)."""
        conn = self.conn
        if not (udp and getattr(conn, "udp_server", False) and hasattr(conn, "clients")):
            return conn.recv()
        try:
            data, addr = conn.port.recvfrom(65535)
        except BlockingIOError:
            return b""
        except OSError as e:
            if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return b""
            raise
        if self.peer is not None and addr != self.peer:
            self.foreign += 1
            return b""
        conn.clients.add(addr)
        conn.clients_last_alive[addr] = time.time()
        self._last_addr = addr
        return data

    # ------------------------------------------------------------ bookkeeping
    def _from_target(self, m) -> bool:
        return self.target is not None and (m.get_srcSystem(), m.get_srcComponent()) == self.target

    def _on_message(self, m) -> None:
        t = m.get_type()
        if t == "HEARTBEAT":
            if self.target is None and codec.is_autopilot_heartbeat(m):
                src = (m.get_srcSystem(), m.get_srcComponent())
                if self.want_target is None or self.want_target == src:
                    self.target = src
                    self.peer = getattr(self, "_last_addr", None)
                    if self.peer is not None:           # from now on, it alone
                        self.conn.clients.intersection_update({self.peer})
                    log.info("autopilot is system %d component %d", *src)
            if self._from_target(m):
                st = codec.decode_heartbeat(m)
                old = self.state.status
                if old is None or (old.main_mode, old.sub_mode, old.armed) != (st.main_mode, st.sub_mode, st.armed):
                    log.info("vehicle: %s, %s", st.mode_name, "armed" if st.armed else "disarmed")
                self.state.status = st
                self.state.t_heartbeat = self.wall()
        elif t == "TIMESYNC":
            now = time.monotonic_ns()
            reply = TimeSync.reply_to(m.tc1, m.ts1, now)
            if reply is not None:
                self.send(codec.timesync(*reply))
            else:
                self.sync.on_reply(m.tc1, m.ts1, now)
        elif t == "COMMAND_ACK":
            if m.target_system not in (0, codec.CLIENT_SYSID):
                return
            for c in self.commands:
                if not c.done and c.command == m.command:
                    if m.result == 5:                 # IN_PROGRESS: wait for the final answer
                        c.t_sent = self.wall()
                        continue
                    c.result = int(m.result)
                    c.done = True
                    if c.result != 0:
                        c.reason = self.recent_statustext()
                        log.warning("%s refused: %s%s", c.label, codec.ack_result_name(c.result),
                                    f" ({c.reason})" if c.reason else "")
                    break
        elif t == "STATUSTEXT":
            text = codec.statustext(m)
            self.state.statustexts.append((self.wall(), int(m.severity), text))
            (log.warning if m.severity <= 4 else log.info)("vehicle says: %s", text)
            # a STATUSTEXT right after a refusal is its reason
            for c in self.commands:
                if c.done and c.result not in (None, 0) and not c.reason:
                    c.reason = text
        elif t == "EXTENDED_SYS_STATE":
            self.state.landed_state = int(m.landed_state)
        elif t == "SYS_STATUS":
            self.state.sensors_present = int(m.onboard_control_sensors_present)
            self.state.sensors_health = int(m.onboard_control_sensors_health)

    def recent_statustext(self, within_s: float = 1.0) -> str:
        now = self.wall()
        texts = [txt for (tw, sev, txt) in self.state.statustexts if now - tw <= within_s and sev <= 4]
        return texts[-1] if texts else ""

    # ------------------------------------------------------------ periodic
    def service(self) -> None:
        """Our HEARTBEAT (1 Hz) and TIMESYNC requests; resend unanswered commands."""
        now = self.wall()
        if now - self._t_hb >= self.hb_period:
            self._t_hb = now
            self.send(codec.heartbeat_onboard())
        if now - self._t_ts >= self.ts_period and self.target is not None:
            self._t_ts = now
            self.send(codec.timesync(*self.sync.request(time.monotonic_ns())))
        for c in self.commands:
            if not c.done and now - c.t_sent >= c.timeout_s:
                if c.sent > c.retries:
                    c.done = True
                    c.reason = c.reason or f"no COMMAND_ACK after {c.sent} tries"
                    log.warning("%s: no answer from the vehicle", c.label)
                else:
                    self._send_command(c, now)
        self.commands = [c for c in self.commands if not c.done or now - c.t_sent < 5.0]

    def _send_command(self, c: Command, now: float) -> None:
        tgt = self.target or (1, 1)
        self.send(codec.command_long(tgt[0], tgt[1], c.command, c.params, confirmation=c.sent))
        c.sent += 1
        c.t_sent = now

    def start_command(self, command: int, params, label: str | None = None,
                      timeout_s: float = 0.5, retries: int = 3) -> Command:
        c = Command(int(command), tuple(params), label or codec.command_name(command), timeout_s, retries)
        self.commands.append(c)
        self._send_command(c, self.wall())
        return c

    def command(self, command: int, params, label: str | None = None, timeout_s: float = 0.5,
                retries: int = 3) -> Command:
        """Send and wait for the answer (use only where no setpoints must flow).
        Raises CommandRefused."""
        c = self.start_command(command, params, label, timeout_s, retries)
        while not c.done:
            self.recv(0.05)
            self.service()
        if not c.accepted:
            raise self.refusal(c)
        return c

    def refusal(self, c: Command, within_s: float = 0.3) -> CommandRefused:
        """The refusal of a finished command, with the vehicle's reason: the
        STATUSTEXT that says why may come just after the COMMAND_ACK, so wait
        for it a little if it has not come yet."""
        end = self.wall() + within_s
        while not c.reason and c.result not in (None, 0) and self.wall() < end:
            self.recv(0.02)
        return c.refusal()

    def set_mode_command(self, mode: str) -> Command:
        main, sub = codec.MODES[mode]
        return self.start_command(mav.MAV_CMD_DO_SET_MODE,
                                  (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub),
                                  f"switch to {codec.mode_name(main, sub)}")

    def arm_command(self, armed: bool, force: bool = False) -> Command:
        return self.start_command(mav.MAV_CMD_COMPONENT_ARM_DISARM,
                                  (1.0 if armed else 0.0, codec.FORCE_ARM_MAGIC if force else 0.0),
                                  "arm" if armed else "disarm")

    # ------------------------------------------------------------ connect
    def wait_heartbeat(self, timeout_s: float) -> tuple[int, int]:
        t0 = self.wall()
        while self.target is None or self.state.status is None:
            left = timeout_s - (self.wall() - t0)
            if left <= 0:
                who = (f"system {self.want_target[0]} component {self.want_target[1]}"
                       if self.want_target else "an autopilot")
                if self.signing_key is not None and self.unsigned_heartbeats:
                    srcs = ", ".join(f"{s}/{c}" for s, c in sorted(self.unsigned_heartbeats))
                    raise NoHeartbeat(f"no HEARTBEAT signed with our key from {who} on {self.endpoint} within "
                                      f"{timeout_s:g} s (unsigned or wrongly signed ones from {srcs}: "
                                      f"the vehicle has no key or another one)")
                raise NoHeartbeat(f"no HEARTBEAT from {who} on {self.endpoint} within {timeout_s:g} s")
            self.recv(min(left, 0.1))
            self.service()
        return self.target

    def link_age_s(self) -> float:
        return self.wall() - self.state.t_heartbeat

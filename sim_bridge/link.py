"""UDP endpoints as PX4 SITL has them: bind a local port, send to a default
peer port until someone talks, then reply to whoever talked last
(SPEC.md 3).  One MAVLink 2 codec per link, system 1, component 1.

Every datagram is parsed on its own (a truncated one cannot swallow the
next), and only a datagram that is MAVLink from end to end and carries a
message addressed to this vehicle can make its sender the peer: garbage
from another port is counted, never answered.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import socket
import time

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mavctl.mavlink.codec import FastMAVLink, parse_datagram_fast, reset_parser  # noqa: E402
from mavctl.sim.link import DelayLine  # noqa: E402

from .streams import StreamSet  # noqa: E402

log = logging.getLogger("sim_bridge.link")

SYSTEM_ID, COMPONENT_ID = 1, 1      # MAV_COMP_ID_AUTOPILOT1
DATAGRAM_MAX = 1400                 # bytes of MAVLink packets in one UDP datagram
RECV_BATCH = 256                    # datagrams read per receive(): a flood cannot starve the loop
RCVBUF_BYTES = 1 << 22              # a burst of datagrams waits in the kernel rather than being dropped


SIGN_EPOCH_S = 1420070400          # signing timestamps: 10 us units since 1 Jan 2015 GMT
NEW_STREAM_MAX_BEHIND = 6_000_000   # a new stream may start at most one minute behind our timestamp
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13                  # link id (1), timestamp (6), signature (6)
LINK_ID_NOW = 0x80                  # added to a link's id for what send_now puts past the delay line
LINK_ID_AUX = 0x40                  # ... and for what goes by the answers' line (Link.aux_out)
# verdicts of Signing.check on a message that is not correctly signed
UNSIGNED, BAD_SIGNATURE, REPLAY = "unsigned", "badsig", "replay"


def signing_time_now() -> int:
    """The signing timestamp the wall clock implies (10 us units since 2015)."""
    return int((time.time() - SIGN_EPOCH_S) * 100_000)


class Signing:
    """MAVLink 2 signing on one link: outgoing messages signed by the link's
    codec (pymavlink signs at pack time), incoming ones checked here.  The
    replay table (last accepted timestamp per (link id, system, component))
    lives here, across datagrams.  The check is ours rather than pymavlink's
    parser: pymavlink records a stream's timestamp before it checks the
    signature, so one forged packet with a huge timestamp would lock the real
    sender out; here only a correctly signed message moves a stream on."""

    def __init__(self, key: bytes, link_id: int = 0):
        key = bytes(key)
        if len(key) != 32:
            raise ValueError(f"a MAVLink signing key is 32 bytes, not {len(key)}")
        self.key = key
        self.link_id = int(link_id) & 0x7F
        self.streams: dict = {}             # (link id, system, component) -> last accepted timestamp
        self.codec = None

    def attach(self, codec) -> None:
        """Sign what `codec` sends, from the wall clock's timestamp on."""
        self.codec = codec
        sg = codec.signing
        sg.secret_key = self.key
        sg.link_id = self.link_id
        sg.sign_outgoing = True
        sg.timestamp = max(sg.timestamp, signing_time_now())

    @property
    def timestamp(self) -> int:
        return self.codec.signing.timestamp

    def stamp(self) -> None:
        """Before a send: our timestamp is at least the wall clock's (it also
        goes up by one per message, and to any newer one accepted)."""
        sg = self.codec.signing
        now = signing_time_now()
        if now > sg.timestamp:
            sg.timestamp = now

    def check(self, msg) -> str | None:
        """None if msg is correctly signed with our key and newer than the last
        message of its stream; else UNSIGNED, BAD_SIGNATURE or REPLAY."""
        buf = msg.get_msgbuf()
        if len(buf) < 12 + SIGNATURE_LEN or buf[0] != 0xFD or not buf[2] & IFLAG_SIGNED:
            return UNSIGNED
        if hashlib.sha256(self.key + bytes(buf[:-6])).digest()[:6] != bytes(buf[-6:]):
            return BAD_SIGNATURE
        ts = int.from_bytes(buf[-12:-6], "little")
        stream = (buf[-13], msg.get_srcSystem(), msg.get_srcComponent())
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                return REPLAY                  # not newer than what this stream already sent
        elif ts + NEW_STREAM_MAX_BEHIND < self.timestamp:
            return REPLAY                      # a new stream more than a minute old
        self.streams[stream] = ts
        if ts > self.codec.signing.timestamp:
            self.codec.signing.timestamp = ts
        return None


def addressed_to_us(msg) -> bool:
    """Addressed to system 1 component 1; 0 (or no target field) means any (SPEC.md 3)."""
    return getattr(msg, "target_system", 0) in (0, SYSTEM_ID) and \
        getattr(msg, "target_component", 0) in (0, COMPONENT_ID)


def parse_datagram(parser, data: bytes) -> tuple[list, str | None]:
    """The messages of one datagram, parsed on its own: nothing of it is left
    in the parser for the next one.  Returns (messages, None) for a datagram
    that is whole MAVLink packets with good checksums, else (the good
    messages in it, why it is bad).  An unknown message id is bad: its
    checksum cannot be checked (PX4's parser refuses it on the checksum)."""
    fast = parse_datagram_fast(parser, data)        # plain packets: without the byte-wise parser
    if fast is not None:
        return fast, None
    msgs, why = [], None
    reset_parser(parser)
    parser.buf.extend(data)
    try:
        while parser.buf_len() > 0:
            m = parser.parse_char(b"")
            if m is None:
                why = why or f"truncated packet ({parser.buf_len()} bytes)"
                break
            if m.get_type() == "BAD_DATA":
                why = why or ("bad prefix" if m.reason == "Bad prefix" else "bad packet")
            elif isinstance(m, mavlink.MAVLink_unknown):
                why = why or f"unknown message id {m.get_type()[8:]}"
            else:
                msgs.append(m)
    except Exception as e:          # pymavlink raises more than MAVError on some garbage
        why = why or f"unparsable ({type(e).__name__})"
    finally:
        reset_parser(parser)
    if not data:
        why = "empty datagram"
    return msgs, why


class LinkError(OSError):
    """A link cannot be opened; str() is one line."""


class Link:
    def __init__(self, name: str, bind: tuple[str, int], default_peer: tuple[str, int],
                 signing_key: bytes | None = None, link_id: int = 0):
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(bind)
        except OSError as e:
            self.sock.close()
            raise LinkError(f"{name} link: cannot bind {bind[0]}:{bind[1]}: {e.strerror}") from None
        self.sock.setblocking(False)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        except OSError:
            pass
        self.local = self.sock.getsockname()
        self.peer = default_peer
        self.talked = False
        self.mav = FastMAVLink(self, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)   # signed: as pymavlink packs
        self.parser = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self.parser.robust_parsing = True
        # signing: the codec signs; the parser has no key (pymavlink would check
        # and drop before we could count what it was), Signing.check judges
        self.signing = Signing(signing_key, link_id) if signing_key is not None else None
        if self.signing is not None:
            self.signing.attach(self.mav)
        self.streams = StreamSet()
        self._out = bytearray()
        self.sent = 0
        self.received = 0               # good messages addressed to us
        self.datagrams = 0
        self.bad_datagrams = 0          # not MAVLink from end to end (parse_datagram)
        self.wrong_target = 0           # good messages addressed to another system or component
        self.last_bad = ""              # what the last bad datagram was, for a STATUSTEXT
        # latency of each direction, in vehicle time (params [link]); the bridge
        # sets the time and releases what is due (mavctl.sim.link.DelayLine)
        self.delay_out = DelayLine()
        self.delay_in = DelayLine()
        # what is not a setpoint or a stream (commands, TIMESYNC, PARAM_*,
        # HEARTBEAT and the answers to them) goes by a line of its own with
        # the latency and no jitter: a client sends some of it by its wall
        # clock, and on the setpoints' and streams' lines it would shift their
        # jitter draws and their order, so a lockstep flight would not repeat
        self.aux_out = DelayLine()
        self.aux_in = DelayLine()
        self.replying = False           # set by the bridge while it answers such a message
        self._now = False               # send_now: past the delay lines
        self.now_s = 0.0
        self.attitudes_out = 0          # ATTITUDE messages that have left (lockstep with latency)
        self._is_att = False
        # lockstep look-ahead (Bridge._look_ahead): what the steps run ahead of
        # a tick emit waits here, cut into datagrams as it would have been, and
        # goes on the wire when the tick comes (Link.unhold)
        self.holding = False
        self._held: list[bytes] = []
        # at most the earliest time an item of the four lines comes out (-inf: look):
        # most physics steps have nothing due, and the bridge skips them on it
        self.next_due_s = -math.inf

    def set_latency(self, latency_s: float, jitter_s: float, seed: int) -> None:
        rng_out, rng_in = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
        self.delay_out = DelayLine(latency_s, jitter_s, rng_out)
        self.delay_in = DelayLine(latency_s, jitter_s, rng_in)
        self.aux_out = DelayLine(latency_s)
        self.aux_in = DelayLine(latency_s)
        self.next_due_s = -math.inf

    def hold(self, tick: bool, t: float, msg) -> None:
        """An incoming message into its delay line (setpoints', or the others': aux_in)."""
        out = (self.delay_in if tick else self.aux_in).push(t, msg)
        if out < self.next_due_s:
            self.next_due_s = out

    def deliver_due(self, t: float) -> list:
        """What the incoming lines let out by t (the answers' line first)."""
        return self.aux_in.pop_due(t) + self.delay_in.pop_due(t)

    def update_next_due(self) -> None:
        """next_due_s exactly, after the lines were emptied of what was due."""
        heads = [d for d in (self.aux_in.next_due(), self.delay_in.next_due(), self.aux_out.next_due(),
                             self.delay_out.next_due()) if d is not None]
        self.next_due_s = min(heads) if heads else math.inf

    @property
    def delayed(self) -> bool:
        return self.delay_out.active

    def lookahead_s(self) -> float:
        """The least time from a message's arrival to its taking effect (both incoming lines)."""
        return min(max(0.0, ln.latency - ln.jitter) for ln in (self.delay_in, self.aux_in))
    # file-like for pymavlink: MAVLink.send() writes the packed bytes here.
    # Messages are queued and sent several to a datagram, as PX4 does; the
    # bridge flushes at the end of every quantum and after every command.
    def write(self, buf: bytes) -> None:
        if self.delay_out.active and not self._now:
            out = (self.aux_out if self.replying else self.delay_out).push(self.now_s, (bytes(buf), self._is_att))
            if out < self.next_due_s:
                self.next_due_s = out
            return
        self._emit(buf, self._is_att)

    def _emit(self, buf: bytes, is_att: bool) -> None:
        if len(self._out) + len(buf) > DATAGRAM_MAX:
            if self.holding:
                self._held.append(bytes(self._out))
                self._out = bytearray()
            else:
                self.flush()
        self._out += buf
        self.sent += 1
        self.attitudes_out += is_att

    def release(self, now_s: float) -> None:
        """Put what the delay line lets out by now_s on the wire.  An
        ATTITUDE ends a release (what is due after it leaves at the next
        step): a lockstep tick runs until an ATTITUDE is out, so it is the
        last message of the tick and a client that reads up to it has read
        everything the tick sent.  Otherwise a message due in the same step
        after it was read with this tick or the next as the scheduler had
        it, and the flight was not reproducible.  The answers' line goes
        first, so that they too are out before the tick's ATTITUDE."""
        for item in self.aux_out.pop_due(now_s):
            self._emit(*item)
        line = self.delay_out
        while True:
            due, item = line.pop_one_due(now_s)
            if not due:
                return
            self._emit(*item)
            if item[1]:
                return

    def flush(self) -> None:
        """Send what is queued (while holding: keep it, the datagram is not full yet)."""
        if not self._out or self.holding:
            return
        self._sendto(self._out)
        self._out = bytearray()

    def unhold(self) -> None:
        """The tick came: the full datagrams held since it are sent; what is
        queued stays queued (the tick's steps go on filling it)."""
        self.holding = False
        for data in self._held:
            self._sendto(data)
        self._held.clear()

    def _sendto(self, data) -> None:
        try:
            self.sock.sendto(data, self.peer)
        except OSError as e:          # nobody listening yet (ICMP refused) or no route
            log.debug("%s: send to %s failed: %s", self.name, self.peer, e)

    def send(self, msg) -> None:
        """A message by the link's delay lines (the answers' line while the
        bridge answers a message: Link.replying)."""
        self._send(msg, LINK_ID_AUX if self.replying and self.delay_out.active else 0)

    def send_now(self, msg) -> None:
        """Past the delay lines: what a vehicle frozen in time still says."""
        self._now = True
        try:
            self._send(msg, LINK_ID_NOW)
        finally:
            self._now = False

    def _send(self, msg, link_bits: int) -> None:
        """What may overtake what waits in a delay line (link_bits) is signed
        on a link id of its own: a receiver keeps one timestamp order per
        link id, and would take it, or what it overtook, for a replay."""
        self._is_att = msg.get_msgId() == 30          # ATTITUDE
        sg, own_id = self.mav.signing, self.signing is not None and link_bits
        if self.signing is not None:
            self.signing.stamp()
        if own_id:
            link_id, sg.link_id = sg.link_id, self.signing.link_id | link_bits
        try:
            self.mav.send(msg)
        finally:
            self._is_att = False
            if own_id:
                sg.link_id = link_id

    def fileno(self) -> int:
        return self.sock.fileno()

    def receive(self, max_datagrams: int = RECV_BATCH) -> list:
        """The messages addressed to us in the datagrams waiting on the
        socket (at most max_datagrams of them), in arrival order."""
        out = []
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                continue                 # an earlier send got ICMP port unreachable
            self.datagrams += 1
            msgs, why = parse_datagram(self.parser, data)
            if why is not None:
                self.bad_datagrams += 1
                self.last_bad = why
            mine = signed = 0
            sg = self.signing
            for m in msgs:
                if addressed_to_us(m):
                    mine += 1
                    if sg is not None:
                        m._sim_sig = sg.check(m)
                        signed += m._sim_sig is None
                    out.append(m)
                else:
                    self.wrong_target += 1
            self.received += mine
            # with signing, only a correctly signed message can make its sender the peer
            if why is None and mine and (sg is None or signed):
                self._take_peer(addr)
        return out

    def _take_peer(self, addr) -> None:
        if addr != self.peer:
            log.info("%s link: peer is now %s:%d", self.name, addr[0], addr[1])
            self.peer = addr
        self.talked = True

    def close(self) -> None:
        self.unhold()
        self.flush()
        self.sock.close()

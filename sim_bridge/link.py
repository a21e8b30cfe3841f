"""UDP endpoints as PX4 SITL has them: bind a local port, send to a default
peer port until someone talks, then reply to whoever talked last
(SPEC.md 3).  One MAVLink 2 codec per link, system 1, component 1.
"""

from __future__ import annotations

import logging
import os
import socket

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mavctl.sim.link import DelayLine  # noqa: E402

from .streams import StreamSet  # noqa: E402

log = logging.getLogger("sim_bridge.link")

SYSTEM_ID, COMPONENT_ID = 1, 1      # MAV_COMP_ID_AUTOPILOT1
DATAGRAM_MAX = 1400                 # bytes of MAVLink packets in one UDP datagram


class LinkError(OSError):
    """A link cannot be opened; str() is one line."""


class Link:
    def __init__(self, name: str, bind: tuple[str, int], default_peer: tuple[str, int]):
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(bind)
        except OSError as e:
            self.sock.close()
            raise LinkError(f"{name} link: cannot bind {bind[0]}:{bind[1]}: {e.strerror}") from None
        self.sock.setblocking(False)
        self.local = self.sock.getsockname()
        self.peer = default_peer
        self.talked = False
        self.mav = mavlink.MAVLink(self, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self.mav.robust_parsing = True
        self.streams = StreamSet()
        self._out = bytearray()
        self.sent = 0
        self.received = 0
        self.bad = 0
        # latency of each direction, in vehicle time (params [link]); the bridge
        # sets the time and releases what is due (mavctl.sim.link.DelayLine)
        self.delay_out = DelayLine()
        self.delay_in = DelayLine()
        self.now_s = 0.0
        self.attitudes_out = 0          # ATTITUDE messages that have left (lockstep with latency)
        self._is_att = False

    def set_latency(self, latency_s: float, jitter_s: float, seed: int) -> None:
        rng_out, rng_in = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
        self.delay_out = DelayLine(latency_s, jitter_s, rng_out)
        self.delay_in = DelayLine(latency_s, jitter_s, rng_in)

    @property
    def delayed(self) -> bool:
        return self.delay_out.active
    # file-like for pymavlink: MAVLink.send() writes the packed bytes here.
    # Messages are queued and sent several to a datagram, as PX4 does; the
    # bridge flushes at the end of every quantum and after every command.
    def write(self, buf: bytes) -> None:
        if self.delay_out.active:
            self.delay_out.push(self.now_s, (bytes(buf), self._is_att))
            return
        self._emit(buf, self._is_att)

    def _emit(self, buf: bytes, is_att: bool) -> None:
        if len(self._out) + len(buf) > DATAGRAM_MAX:
            self.flush()
        self._out += buf
        self.sent += 1
        self.attitudes_out += is_att

    def release(self, now_s: float) -> None:
        """Put what the delay line lets out by now_s on the wire."""
        for buf, is_att in self.delay_out.pop_due(now_s):
            self._emit(buf, is_att)

    def flush(self) -> None:
        if not self._out:
            return
        try:
            self.sock.sendto(self._out, self.peer)
        except OSError as e:          # nobody listening yet (ICMP refused) or no route
            log.debug("%s: send to %s failed: %s", self.name, self.peer, e)
        self._out = bytearray()

    def send(self, msg) -> None:
        self._is_att = msg.get_msgId() == 30          # ATTITUDE
        self.mav.send(msg)
        self._is_att = False

    def send_now(self, msg) -> None:
        """Past the delay line: what a vehicle frozen in time still says."""
        line, self.delay_out = self.delay_out, DelayLine()
        try:
            self.send(msg)
        finally:
            self.delay_out = line

    def fileno(self) -> int:
        return self.sock.fileno()

    def receive(self) -> list:
        """Every message waiting on the socket, in arrival order."""
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                continue                 # an earlier send got ICMP port unreachable
            if addr != self.peer or not self.talked:
                if addr != self.peer:
                    log.info("%s link: peer is now %s:%d", self.name, addr[0], addr[1])
                self.peer = addr
                self.talked = True
            msgs = self.mav.parse_buffer(data) or []
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self.bad += 1
                    continue
                self.received += 1
                out.append(m)
        return out

    def close(self) -> None:
        self.flush()
        self.sock.close()

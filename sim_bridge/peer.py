"""A minimal MAVLink peer of the vehicle, for tests and benchmarks: it
listens on a UDP port of its own (as an offboard client does), starts
`sim-bridge` sending to that port, and offers the lockstep step of
docs/link.md: send one setpoint, read until the ATTITUDE of the next tick.

Identity as docs/link.md gives the client's: system 245, component 191.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections import defaultdict

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

M = mavlink
CLIENT_SYS, CLIENT_COMP = 245, 191


class PeerTimeout(TimeoutError):
    pass


class Peer:
    def __init__(self, host: str = "127.0.0.1", keep=("ATTITUDE",), sysid=CLIENT_SYS, compid=CLIENT_COMP):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind((host, 0))
        self.port = self.sock.getsockname()[1]
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.vehicle_addr = None
        self.proc = None
        self.keep = set(keep)          # message types whose every instance is kept in self.log
        self.log = defaultdict(list)
        self.last = {}
        self.pending = []

    # -------------------------------------------------------------- vehicle
    def start_vehicle(self, *args, params="params/paper.toml", cwd=None, timeout=10.0):
        """Start sim-bridge sending to this peer; returns once it has talked.  It is ready to
        arm at once (--ready-after 0; args may say otherwise)."""
        cmd = [sys.executable, "-m", "sim_bridge", "--params", params, "--bind", "127.0.0.1:0",
               "--gcs-port", str(self.port), "--api-port", "off", "-q", "--ready-after", "0", *args]
        self.proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.recv_until(lambda m: m.get_type() == "HEARTBEAT", timeout)
        return self.proc

    def stop_vehicle(self, timeout=10.0):
        """SIGTERM; returns (exit status, stdout, stderr)."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.terminate()
        out, err = self.proc.communicate(timeout=timeout)
        return self.proc.returncode, out, err

    def close(self):
        try:
            if self.proc is not None and self.proc.poll() is None:
                self.proc.kill()
                self.proc.communicate()
        finally:
            self.sock.close()

    # -------------------------------------------------------------- raw i/o
    def send(self, msg) -> None:
        if self.vehicle_addr is None:
            raise RuntimeError("the vehicle has not talked yet")
        self.sock.sendto(msg.pack(self.mav), self.vehicle_addr)
        self.mav.seq = (self.mav.seq + 1) % 256

    def _read(self, timeout: float) -> list:
        self.sock.settimeout(timeout)
        try:
            data, addr = self.sock.recvfrom(65536)
        except (socket.timeout, BlockingIOError):
            return []
        self.vehicle_addr = addr
        out = []
        for m in self.mav.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                continue
            t = m.get_type()
            self.last[t] = m
            if t in self.keep:
                self.log[t].append(m)
            out.append(m)
        return out

    def recv_until(self, pred, timeout: float = 5.0):
        """Read until pred(msg); returns that message.  Messages read before
        it are kept in self.pending for recv_until to look at first."""
        for i, m in enumerate(self.pending):
            if pred(m):
                del self.pending[: i + 1]
                return m
        self.pending.clear()
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise PeerTimeout("no matching message within %.1f s" % timeout)
            msgs = self._read(left)
            for i, m in enumerate(msgs):
                if pred(m):
                    self.pending.extend(msgs[i + 1:])
                    return m

    # -------------------------------------------------------------- helpers
    def command(self, cmd: int, *params, timeout=5.0, target=(1, 1)):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(M.MAVLink_command_long_message(target[0], target[1], cmd, 0, *p))
        return self.recv_until(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, timeout)

    def set_interval(self, msg_id: int, hz: float):
        return self.command(511, msg_id, -1 if hz < 0 else 1e6 / hz)

    def actuator(self, roll=0.0, pitch=0.0, yaw=0.0, thrust=0.0, target=(1, 1)):
        return M.MAVLink_set_actuator_control_target_message(0, 0, target[0], target[1],
                                                             [roll, pitch, yaw, thrust, 0, 0, 0, 0])

    def attitude_target(self, q=(1.0, 0.0, 0.0, 0.0), thrust=0.5, type_mask=7, rates=(0.0, 0.0, 0.0),
                        target=(1, 1)):
        return M.MAVLink_set_attitude_target_message(0, target[0], target[1], type_mask, list(q), *rates, thrust)

    def drain(self) -> None:
        """Read everything already waiting (kept in self.pending and self.log)."""
        while True:
            msgs = self._read(0.0)
            if not msgs:
                break
            self.pending.extend(msgs)

    def step(self, setpoint, timeout: float = 5.0):
        """Lockstep: send one setpoint (a tick), read until the ATTITUDE that
        ends its quantum: the first one newer than any seen before the tick."""
        self.drain()
        prev = self.last["ATTITUDE"].time_boot_ms if "ATTITUDE" in self.last else -1
        self.send(setpoint)
        return self.recv_until(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms > prev, timeout)


"""100 000 random and mutated datagrams sent to a flying vehicle from
another local port (real time, over UDP on 127.0.0.1), while its client
streams setpoints and has asked for every ATTITUDE at 1 us and for no
HEARTBEAT.  Afterwards the vehicle still flies and answers, its telemetry
never went to the fuzzer's port, it counted every bad datagram and every
message for another system, heartbeats came at 1 Hz throughout, and no
stream went faster than its bound."""

import math
import os
import random
import re
import socket
import time
from collections import Counter, defaultdict

import pytest

from sim_bridge import streams as S
from sim_bridge.peer import M, Peer

pytestmark = [pytest.mark.network, pytest.mark.slow]
ROOT = os.path.join(os.path.dirname(__file__), "..")
N_DATAGRAMS = 100_000
BATCH = 250                 # datagrams between two round trips (the vehicle drains its socket meanwhile)
SETPOINT_S = 0.02           # the client streams at 50 Hz
FUZZ_SYS = 200


class TimedPeer(Peer):
    """A Peer that notes when each message arrived (wall time, type)."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.arrivals = []

    def _read(self, timeout):
        msgs = super()._read(timeout)
        now = time.monotonic()
        self.arrivals.extend((now, self.kind(m)) for m in msgs)
        return msgs

    @staticmethod
    def kind(m) -> str:
        t = m.get_type()
        return "TIMESYNC reply" if t == "TIMESYNC" and m.tc1 != 0 else t      # the stream is its requests


def pack(msg) -> bytes:
    return msg.pack(M.MAVLink(None, srcSystem=FUZZ_SYS, srcComponent=1))


def base_packets():
    """Whole packets to mutate: harmless ones addressed to the vehicle, and
    harmful ones addressed to other systems or components (a forced disarm,
    a PARAM_SET, a zero thrust), which must never take effect."""
    ours = [M.MAVLink_param_request_read_message(1, 1, b"", 0),
            M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
            M.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5)]
    theirs = [M.MAVLink_command_long_message(7, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),
              M.MAVLink_command_long_message(1, 99, 400, 0, 0, 21196, 0, 0, 0, 0, 0),
              M.MAVLink_param_set_message(9, 1, b"COM_OF_LOSS_T", 0.01, 9),
              M.MAVLink_set_attitude_target_message(0, 3, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.0),
              M.MAVLink_set_actuator_control_target_message(0, 0, 1, 42, [0.0] * 8)]
    return [pack(m) for m in ours], [pack(m) for m in theirs]


def for_us(m) -> bool:
    return getattr(m, "target_system", 0) in (0, 1) and getattr(m, "target_component", 0) in (0, 1)


def classify(data: bytes):
    """(bad, good messages) by a fresh pymavlink parser: bad unless the
    datagram is whole packets with good checksums of known messages."""
    p = M.MAVLink(None)
    p.robust_parsing = True
    try:
        msgs = p.parse_buffer(data) or []
    except Exception:
        return True, []
    good = [m for m in msgs if m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN")]
    return (not data or p.buf_len() > 0 or len(good) != len(msgs)), good


class Fuzzer:
    KINDS = ("random", "mavlink-like", "bit flips", "truncated", "spliced", "for others", "empty/huge")
    WEIGHTS = (20, 15, 25, 15, 15, 8, 2)

    def __init__(self, seed: int):
        self.rng = random.Random(seed)
        self.ours, self.theirs = base_packets()
        self.every = self.ours + self.theirs
        self.huge = 0
        self.table = {k: Counter() for k in self.KINDS}
        self.bad = 0
        self.target = 0

    def _some(self, pool, n_max=3) -> bytes:
        return b"".join(self.rng.choice(pool) for _ in range(self.rng.randint(1, n_max)))

    def _make(self, kind: str) -> bytes:
        r = self.rng
        if kind == "random":
            return r.randbytes(r.randint(1, 280))
        if kind == "mavlink-like":
            n = r.randint(0, 255)
            return bytes([0xFD, n]) + r.randbytes(max(0, n + 10 + r.randint(-3, 3)))
        if kind == "bit flips":
            b = bytearray(self._some(self.every))
            for _ in range(r.randint(1, 8)):
                b[r.randrange(len(b))] ^= 1 << r.randrange(8)
            return bytes(b)
        if kind == "truncated":
            b = self._some(self.every)
            return b[:r.randint(1, len(b) - 1)]
        if kind == "spliced":
            a, c = r.choice(self.every), r.choice(self.every)
            return a[:r.randint(1, len(a) - 1)] + c[r.randint(0, len(c) - 1):] + \
                (r.choice(self.every) if r.random() < 0.3 else b"")
        if kind == "for others":
            return self._some(self.theirs)
        if self.huge < 40 and r.random() < 0.5:
            self.huge += 1
            return r.randbytes(r.randint(30_000, 65_000))
        return b""

    def next(self):
        """One datagram to send, never a whole good one addressed to the
        vehicle (that would rightly take the link); it is accounted for."""
        kind = self.rng.choices(self.KINDS, self.WEIGHTS)[0]
        while True:
            data = self._make(kind)
            bad, good = classify(data)
            if bad or not any(for_us(m) for m in good):
                break
            self.table[kind]["redrawn"] += 1
        others = sum(not for_us(m) for m in good)
        t = self.table[kind]
        t["sent"] += 1
        t["bad"] += bad
        t["good msgs for us"] += len(good) - others
        t["good msgs for others"] += others
        self.bad += bad
        self.target += others
        return data


def udp_drops(port: int) -> int:
    """The kernel's drop counter of the UDP socket bound to port (Linux)."""
    try:
        with open("/proc/net/udp") as f:
            for line in f.readlines()[1:]:
                cols = line.split()
                if int(cols[1].split(":")[1], 16) == port:
                    return int(cols[-1])
    except OSError:
        pass
    return 0


def max_per_second(times) -> int:
    """Most arrivals within any one second (a half-open window)."""
    best, j = 0, 0
    for i, t in enumerate(times):
        while times[j] <= t - 1.0 + 1e-9:
            j += 1
        best = max(best, i - j + 1)
    return best


def test_100k_bad_datagrams_during_a_flight():
    peer = TimedPeer(keep=("HEARTBEAT", "STATUSTEXT", "COMMAND_ACK", "LOCAL_POSITION_NED", "ATTITUDE",
                           "HIGHRES_IMU"))
    fuzz_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fuzz_sock.bind(("127.0.0.1", 0))
    fuzz_sock.setblocking(False)
    try:
        peer.start_vehicle(cwd=ROOT)                          # real time
        dest = peer.vehicle_addr
        # the client: ATTITUDE as fast as PX4 sends it (250 Hz: 1 us would stop it, as PX4 does),
        # HEARTBEAT off (refused)
        assert peer.command(511, S.ATTITUDE, S.MIN_INTERVAL_US).result == 0
        assert peer.command(511, S.HEARTBEAT, -1).result == 4
        # the flight: takeoff to MIS_TAKEOFF_ALT (NaN altitude), arm, then Hold
        assert peer.command(22, *[math.nan] * 7).result == 0
        assert peer.command(400, 1).result == 0
        sp = peer.attitude_target(thrust=0.5)
        fz = Fuzzer(seed=1)
        t_start = time.monotonic()
        last_sp = 0.0
        sent = 0
        k = 0
        while sent < N_DATAGRAMS:
            for _ in range(min(BATCH, N_DATAGRAMS - sent)):
                fuzz_sock.sendto(fz.next(), dest)
                sent += 1
            if time.monotonic() - last_sp >= SETPOINT_S:
                peer.send(sp)
                last_sp = time.monotonic()
            k += 1                                            # round trip: all sent so far was read
            peer.send(M.MAVLink_timesync_message(0, 10**12 + k))
            peer.recv_until(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 10**12 + k, timeout=5)
        t_fuzz = time.monotonic() - t_start
        drops = udp_drops(dest[1])

        # it still answers, and it still flies where the takeoff put it
        peer.send(M.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
        pv = peer.recv_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MIS_TAKEOFF_ALT")
        ack = peer.command(512, S.AUTOPILOT_VERSION)
        hb = peer.recv_until(lambda m: m.get_type() == "HEARTBEAT", timeout=2)
        peer.drain()
        t_end = time.monotonic()
        z = peer.log["LOCAL_POSITION_NED"][-1].z
        stray = 0
        while True:
            try:
                fuzz_sock.recvfrom(65536)
                stray += 1
            except BlockingIOError:
                break
        code, out, err = peer.stop_vehicle()
    finally:
        fuzz_sock.close()
        peer.close()

    counts = dict((k, int(n)) for k, n in (x.split() for x in re.search(r"bad input: (.*)$", out.strip())
                                           .group(1).split(", ")))
    by_type = defaultdict(list)
    for t, kind in peer.arrivals:
        if t >= t_start:
            by_type[kind].append(t)
    hb_t = by_type["HEARTBEAT"]
    gaps = [b - a for a, b in zip(hb_t, hb_t[1:])]
    rates = {kind: max_per_second(ts) for kind, ts in by_type.items()}
    total = max_per_second(sorted(t for ts in by_type.values() for t in ts))
    # in vehicle time (the stamps): what the vehicle's schedule sent
    t_v0 = peer.log["ATTITUDE"][0].time_boot_ms
    vrates = {"ATTITUDE": max_per_second([m.time_boot_ms / 1000 for m in peer.log["ATTITUDE"]]),
              "HIGHRES_IMU": max_per_second([m.time_usec / 1e6 for m in peer.log["HIGHRES_IMU"]
                                             if m.time_usec / 1000 >= t_v0])}

    print(f"\n{N_DATAGRAMS} datagrams in {t_fuzz:.1f} s ({N_DATAGRAMS / t_fuzz:.0f}/s), "
          f"{k} round trips, kernel drops {drops}")
    cols = ("sent", "bad", "good msgs for us", "good msgs for others", "redrawn")
    print(f"{'kind':14s}" + "".join(f"{c:>22s}" for c in cols))
    for kind, t in fz.table.items():
        print(f"{kind:14s}" + "".join(f"{t[c]:>22d}" for c in cols))
    print(f"expected: bad datagram {fz.bad}, target {fz.target}; vehicle counted: {counts}")
    print(f"heartbeats: {len(hb_t)} in {t_end - t_start:.1f} s, gaps {min(gaps):.2f}..{max(gaps):.2f} s")
    print("most messages received in one wall second:", {k: rates[k] for k in sorted(rates)}, "all:", total)
    print("most sent in one second of vehicle time:", vrates)
    print(f"after: {hb.custom_mode=}, armed {bool(hb.base_mode & 128)}, z {z:.2f} m, "
          f"datagrams to the fuzzer's port {stray}")
    print(out.strip())

    assert code == 0 and "Traceback" not in err, err
    assert drops == 0
    assert counts["datagram"] == fz.bad and counts["target"] == fz.target
    assert counts["setpoint"] == 0 and counts["param"] == 0
    assert counts["command"] == 1                                   # the client's HEARTBEAT -1
    assert stray == 0                                               # the peer never moved
    said = [m.text for m in peer.log["STATUSTEXT"] if m.text.startswith("bad datagram")]
    assert len(said) >= (t_end - t_start) // 5                      # announced, one per 5 s
    print("announced:", said)
    assert pv.param_value == pytest.approx(2.5) and ack.result == 0
    assert hb.base_mode & 128 and hb.custom_mode == 50593792       # armed, AUTO.LOITER (not disarmed)
    assert -2.8 < z < -2.2                                          # holding at 2.5 m
    assert abs(len(hb_t) - (t_end - t_start)) <= 1.5 and max(gaps) < 1.5 and min(gaps) > 0.5
    # every stream within its rate (the client's ATTITUDE: 250 Hz): exactly in vehicle time; in
    # wall time allow for the vehicle catching up (at most 0.25 s a second) and the client reading in bursts
    assert vrates == {"ATTITUDE": S.MAX_RATE_HZ, "HIGHRES_IMU": S.DEFAULT_RATES_HZ[S.HIGHRES_IMU]}
    wanted = {S.stream_name(mid): hz for mid, hz in S.DEFAULT_RATES_HZ.items()}
    wanted.update(ATTITUDE=S.MAX_RATE_HZ, DEBUG_FLOAT_ARRAY=S.MAX_RATE_HZ)
    for kind, hz in wanted.items():
        assert rates.get(kind, 0) <= 1.5 * hz + 2, (kind, rates.get(kind))

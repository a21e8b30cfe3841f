"""The vehicle against bad input, over real UDP on 127.0.0.1 (and its pure
parts without sockets): garbage cannot take the link, each datagram is
parsed on its own, message intervals have PX4's bounds, garbage setpoints,
commands and parameter values are refused and counted, and SIGTERM ends
the vehicle in every mode."""

import math
import os
import re
import signal
import socket
import time

import numpy as np
import pytest

from mavctl import params as mparams
from sim_bridge import streams as S
from sim_bridge.link import parse_datagram
from sim_bridge.params import ParamTable
from sim_bridge.peer import M, Peer
from sim_bridge.vehicle import (ACCEPTED, DENIED, SetpointError, Vehicle, command_problem,
                                decode_actuator_target, decode_attitude_target)

ROOT = os.path.join(os.path.dirname(__file__), "..")
KEEP = ("ATTITUDE", "HEARTBEAT", "STATUSTEXT", "COMMAND_ACK", "PARAM_VALUE")
FAILED = 4
LOITER, TAKEOFF, LAND = 50593792, 33816576, 100925440
HOME_AMSL = Vehicle.home_alt_amsl


@pytest.fixture
def peer():
    p = Peer(keep=KEEP)
    yield p
    p.close()


@pytest.fixture
def other():
    """A second local port: what a stray program (or a fuzzer) sends from."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.05)
    yield s
    s.close()


def packet(msg, sysid=245, compid=191) -> bytes:
    return msg.pack(M.MAVLink(None, srcSystem=sysid, srcComponent=compid))


def bad_counts(summary: str) -> dict:
    """{kind: n} from the summary line's 'bad input: datagram 3, target 1, ...'."""
    m = re.search(r"bad input: (.*)$", summary.strip())
    assert m, summary
    return {k: int(n) for k, n in (item.split() for item in m.group(1).split(", "))}


def stop(peer):
    code, out, err = peer.stop_vehicle()
    assert code == 0 and "Traceback" not in err, err
    return bad_counts(out)


def drain_for(sock, seconds: float) -> int:
    """Datagrams that arrive on sock within seconds."""
    n, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            sock.recvfrom(65536)
            n += 1
        except (socket.timeout, BlockingIOError):
            pass
    return n


def param_read(peer, index: int, timeout=2.0):
    peer.send(M.MAVLink_param_request_read_message(1, 1, b"", index))
    return peer.recv_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_index == index, timeout)


# ---------------------------------------------------------------- the link
def test_garbage_from_another_port_does_not_take_the_link(peer, other):
    peer.start_vehicle(cwd=ROOT)                       # real time: telemetry flows to the client
    dest = peer.vehicle_addr
    other.sendto(b"\x00\x01garbage, not MAVLink", dest)
    other.sendto(packet(M.MAVLink_param_request_read_message(1, 1, b"", 0))[:-4], dest)     # truncated
    other.sendto(packet(M.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)), dest)  # not for us
    flipped = bytearray(packet(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)))
    flipped[12] ^= 0x10                                                                     # bad checksum
    other.sendto(bytes(flipped), dest)
    assert drain_for(other, 0.5) == 0                  # nothing comes to the stray port
    peer.drain()
    n = len(peer.log["ATTITUDE"])
    time.sleep(0.3)
    peer.drain()
    assert len(peer.log["ATTITUDE"]) - n > 10          # telemetry still goes to the client
    # a whole datagram of good MAVLink addressed to us takes the link, as PX4 SITL does
    other.sendto(packet(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 255, 190), dest)
    assert drain_for(other, 0.3) > 0
    assert stop(peer) == {"datagram": 3, "target": 1, "setpoint": 0, "command": 0, "param": 0}


def test_a_truncated_datagram_does_not_swallow_the_next_ones(peer):
    peer.start_vehicle("--lockstep", cwd=ROOT)
    cut = packet(M.MAVLink_param_request_read_message(1, 1, b"", 3))[:9]
    peer.sock.sendto(cut, peer.vehicle_addr)
    answered = 0
    for k in range(60):
        try:
            param_read(peer, k % 20, timeout=1.0)
            answered += 1
        except TimeoutError:
            pass
    assert answered == 60
    assert stop(peer)["datagram"] == 1


def test_each_datagram_is_parsed_on_its_own():
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    hb = packet(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    sp = packet(M.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5))
    assert [m.get_type() for m in parse_datagram(parser, hb + sp)[0]] == ["HEARTBEAT", "SET_ATTITUDE_TARGET"]
    assert parse_datagram(parser, hb + sp)[1] is None
    msgs, why = parse_datagram(parser, hb + sp[:-3])
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"] and "truncated" in why
    # nothing of the cut packet is left over to eat the next datagram
    assert [m.get_type() for m in parse_datagram(parser, sp)[0]] == ["SET_ATTITUDE_TARGET"]
    assert parse_datagram(parser, b"")[1] == "empty datagram"
    assert parse_datagram(parser, b"\xfd" + bytes(range(40)))[1] is not None
    unknown = bytearray(hb)
    unknown[7] = 0xC8                          # msgid 200: not in the dialect, its checksum cannot be checked
    assert parse_datagram(parser, bytes(unknown)) == ([], "unknown message id 200")


def test_a_link_knows_when_nothing_of_its_delay_lines_is_due():
    """The bridge skips a physics step's delivery on Link.next_due_s: it is
    never later than the earliest item of the four lines, so the skipping
    delivers and sends what the lines would at every step, in order."""
    import numpy as np
    from sim_bridge.link import Link

    def run(skip: bool):
        link = Link("test", ("127.0.0.1", 0), ("127.0.0.1", 9))
        try:
            link.set_latency(0.025, 0.005, 7)
            rng = np.random.default_rng(3)
            got, skipped = [], 0
            for k in range(3000):
                t = k * 1e-3
                link.now_s = t
                if rng.random() < 0.3:
                    link.replying = bool(rng.random() < 0.3)
                    link.send(M.MAVLink_heartbeat_message(6, 8, 0, k % 256, 0, 3))
                    link.replying = False
                if rng.random() < 0.2:
                    link.hold(bool(rng.random() < 0.7), t, k)
                heads = [d for d in (link.aux_in.next_due(), link.delay_in.next_due(), link.aux_out.next_due(),
                                     link.delay_out.next_due()) if d is not None]
                assert link.next_due_s <= min(heads, default=math.inf)
                if skip and link.next_due_s > t + 1e-9:
                    skipped += 1
                    continue
                got.append((k, link.deliver_due(t)))
                link.release(t)
                link.update_next_due()
                got.append((k, bytes(link._out)))
                link._out = bytearray()
            return [g for g in got if g[1]], skipped
        finally:
            link.sock.close()
    fast, skipped = run(True)
    assert (fast, 0) == run(False) and skipped > 1000 and len(fast) > 500


# ---------------------------------------------------------------- message intervals
def test_message_interval_bounds_as_px4():
    """PX4's bounds (sim_bridge.streams): 250 Hz at most; a stream asked for below 450 us
    is stopped though accepted; a link's requested traffic above its data rate stretches every
    other stream (the rate multiplier, 0.05 at least); HEARTBEAT keeps its 1 Hz."""
    st = S.StreamSet()
    assert S.StreamSet.interval_problem(S.HEARTBEAT, -1) is not None      # PX4 refuses HEARTBEAT
    assert S.StreamSet.interval_problem(S.HEARTBEAT, 1e6) is not None
    for bad in (-2, -0.5, math.nan, math.inf, 3e9):
        assert S.StreamSet.interval_problem(S.ATTITUDE, bad) is not None
    assert S.StreamSet.interval_problem(S.ATTITUDE, -1) is None
    assert st.set_interval(S.ATTITUDE, 1000, 0) == S.MIN_INTERVAL_US == 4_000   # 1 kHz asked: 250 Hz
    assert st.set_interval(S.ATTITUDE, 450, 0) == S.MIN_INTERVAL_US and S.ATTITUDE not in st.stalled  # PX4: 224 Hz
    assert st.set_interval(S.ATTITUDE, 400, 0) == -1 and S.ATTITUDE in st.stalled   # PX4: stopped at 400 us
    assert st.rate_mult == 1.0                                            # 40 B x 2.5 kHz: within 4 MB/s
    assert st.set_interval(S.ATTITUDE, 0, 0) == 10_000                    # 0: the default
    assert st.set_interval(S.ATTITUDE, -1, 0) == -1
    assert st.set_interval(S.HEARTBEAT, -1, 0) == 1_000_000               # unchanged
    assert st.set_interval(S.LOCAL_POSITION_NED, 1, 0) == -1 and not st.enabled_events[S.LOCAL_POSITION_NED]
    # one stream at 1 us asks 40 MB/s of a 4 MB/s link: the others at a tenth of their rate (PX4: 10 -> 1 Hz)
    st = S.StreamSet()
    st.set_interval(S.ATTITUDE, 1, 0)
    assert st.rate_mult == pytest.approx(4e6 / (S.frame_size(S.ATTITUDE) * 1e6), rel=0.01)
    assert st.interval_us[S.TIMESYNC] == pytest.approx(100_000 / st.rate_mult, abs=1)
    assert st.interval_us[S.HEARTBEAT] == 1_000_000 and st.interval_us[S.MISSION_CURRENT] == 1_000_000
    for mid in (S.ATTITUDE_QUATERNION, S.HIGHRES_IMU):                    # three at 1 us: the floor, 0.05
        st.set_interval(mid, 1, 0)
    assert st.rate_mult == S.RATE_MULT_MIN and st.interval_us[S.TIMESYNC] == 2_000_000
    assert st.set_interval(S.ATTITUDE, 0, 0) == 10_000 / S.RATE_MULT_MIN   # its default, stretched too


def streams_per_second(peer, sp, seconds):
    """Lockstep: tick for `seconds` of vehicle time; messages of each type
    sent per second of vehicle time."""
    peer.keep = set(M.mavlink_map[i].msgname for i in S.DEFAULT_RATES_HZ) | {"LOCAL_POSITION_NED"}
    peer.log.clear()
    t0 = peer.step(sp).time_boot_ms
    peer.log.clear()
    t = t0
    while t - t0 < seconds * 1000:
        t = peer.step(sp).time_boot_ms
    return {k: len(v) / ((t - t0) / 1000) for k, v in peer.log.items()}


def wall_rates(peer, names, seconds):
    """Messages of each type received per wall second over `seconds` (a real-time vehicle)."""
    peer.keep = set(names) | {"STATUSTEXT"}
    peer.drain()
    for n in names:
        peer.log[n].clear()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        peer.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        peer._read(0.2)
    return {n: len(peer.log[n]) / seconds for n in names if peer.log[n]}


def test_1_us_for_every_stream_stops_them_as_px4_does_and_heartbeat_goes_on(peer):
    """PX4 (docs/px4-fidelity.md, one script on both): SET_MESSAGE_INTERVAL of 1 us for 15
    streams took the real PX4 from 408 to 5-14 msg/s (the streams asked for stop, the rest are
    stretched 20 times) and HEARTBEAT off is FAILED with the heartbeat going on.  sim-bridge
    before: 500 Hz for each, 6 348 msg/s."""
    peer.start_vehicle(cwd=ROOT)                          # real time: a stopped ATTITUDE ticks no lockstep
    names = set(M.mavlink_map[i].msgname for i in S.DEFAULT_RATES_HZ) | {"LOCAL_POSITION_NED", "GPS_RAW_INT"}
    before = wall_rates(peer, names, 1.0)
    peer.keep.add("STATUSTEXT")
    # the script's 15 (docs/px4-fidelity.md): VFR_HUD, ALTITUDE, BATTERY_STATUS and ATTITUDE_TARGET,
    # which sim-bridge does not send, get FAILED (PX4: ACCEPTED)
    ids = [S.ATTITUDE, S.ATTITUDE_QUATERNION, S.HIGHRES_IMU, S.LOCAL_POSITION_NED, S.ODOMETRY, S.SYS_STATUS,
           S.EXTENDED_SYS_STATE, S.SYSTEM_TIME, S.HOME_POSITION, S.GPS_RAW_INT, S.GLOBAL_POSITION_INT]
    for mid in ids + [74, 141, 147, 83, S.HEARTBEAT]:     # 1 us each (HEARTBEAT too)
        res = peer.command(511, mid, 1).result
        assert res == (ACCEPTED if mid in ids else FAILED), mid
    assert peer.command(511, S.HEARTBEAT, -1).result == FAILED
    for bad in (-5, math.nan, math.inf, 5e9):
        assert peer.command(511, S.ATTITUDE, bad).result == FAILED
    assert peer.command(511, 77777, 1000).result == FAILED              # no such stream: FAILED as PX4
    assert any("stopped, as PX4 does" in m.text for m in peer.log["STATUSTEXT"])
    rates = wall_rates(peer, names, 3.0)
    print("\nstream rates before, and with every interval at 1 us (Hz):",
          {k: round(v) for k, v in sorted(before.items())}, {k: round(v, 1) for k, v in sorted(rates.items())})
    assert sum(before.values()) > 250
    assert 0.5 <= rates["HEARTBEAT"] <= 1.5 and 0.5 <= rates["MISSION_CURRENT"] <= 1.5
    assert sum(rates.values()) < 15                                      # PX4: 5-14 msg/s
    for name in ("ATTITUDE", "ATTITUDE_QUATERNION", "HIGHRES_IMU", "ODOMETRY", "SYS_STATUS", "LOCAL_POSITION_NED",
                 "GPS_RAW_INT"):
        assert rates.get(name, 0.0) == 0.0, (name, rates[name])
    assert 0.2 <= rates["TIMESYNC"] <= 1.0                               # 10 Hz stretched 20 times (PX4: 0.4)
    # HEARTBEAT at 1 us and at -1, and the four garbage intervals (an unknown stream is no garbage)
    assert stop(peer)["command"] == 6


# ---------------------------------------------------------------- lockstep and signals
def test_a_huge_attitude_interval_cannot_hang_a_lockstep_tick(peer):
    peer.start_vehicle("--lockstep", "--lockstep-timeout", "30", cwd=ROOT)
    assert peer.command(511, S.ATTITUDE, 1e9).result == ACCEPTED          # 1000 s
    t0 = time.monotonic()
    peer.send(peer.actuator())                                            # one tick
    param_read(peer, 0, timeout=3.0)                                      # answered at once
    assert time.monotonic() - t0 < 3.0
    peer.send(M.MAVLink_timesync_message(0, 42))
    ts = peer.recv_until(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 42)
    assert ts.tc1 <= 100_000_000 + 1000                                   # the tick ran 100 ms, not 1000 s
    t0 = time.monotonic()
    code, out, _ = peer.stop_vehicle(timeout=5)
    assert code == 0 and time.monotonic() - t0 < 3.0
    assert "1 ticks" in out


def test_sigterm_right_after_a_tick_with_a_huge_attitude_interval(peer):
    peer.start_vehicle("--lockstep", "--lockstep-timeout", "30", cwd=ROOT)
    assert peer.command(511, S.ATTITUDE, 2e9).result == ACCEPTED
    peer.send(peer.actuator())
    time.sleep(0.2)
    t0 = time.monotonic()
    peer.proc.send_signal(signal.SIGTERM)
    out, err = peer.proc.communicate(timeout=10)
    assert peer.proc.returncode == 0 and time.monotonic() - t0 < 3.0, err


@pytest.mark.parametrize("args,ticks", [((), 0), (("--lockstep",), 0), (("--lockstep",), 5),
                                        (("--lockstep", "--lockstep-timeout", "0.1"), 5)])
def test_sigterm_ends_the_vehicle_in_every_mode(peer, args, ticks):
    peer.start_vehicle(*args, cwd=ROOT)
    for _ in range(ticks):
        peer.step(peer.actuator())
    time.sleep(0.3)                                          # lockstep: fallen back to real time
    t0 = time.monotonic()
    peer.proc.send_signal(signal.SIGTERM)
    out, err = peer.proc.communicate(timeout=5)
    assert peer.proc.returncode == 0 and time.monotonic() - t0 < 3.0, err
    assert out.startswith("sim-bridge: stopped at")


def test_sigterm_during_a_flood_of_datagrams(peer, other):
    peer.start_vehicle(cwd=ROOT)
    junk = bytes(range(256)) * 4
    for _ in range(3000):
        other.sendto(junk, peer.vehicle_addr)
    t0 = time.monotonic()
    peer.proc.send_signal(signal.SIGTERM)
    out, err = peer.proc.communicate(timeout=5)
    assert peer.proc.returncode == 0 and time.monotonic() - t0 < 3.0, err


# ---------------------------------------------------------------- commands
def test_command_problem_rules():
    nan, inf = math.nan, math.inf
    ok = [nan] * 7
    assert command_problem(22, ok, HOME_AMSL) is None                       # NaN: MIS_TAKEOFF_ALT
    assert command_problem(22, [0] * 7, HOME_AMSL) is None                  # 0 AMSL: below home, the default
    assert command_problem(22, [nan] * 6 + [HOME_AMSL + 20], HOME_AMSL) is None
    assert command_problem(22, [nan] * 6 + [inf], HOME_AMSL)
    assert command_problem(22, [nan] * 6 + [HOME_AMSL + 1001], HOME_AMSL)
    assert command_problem(22, [nan] * 6 + [-1e30], HOME_AMSL)
    assert command_problem(22, [nan] * 4 + [91, 0, nan], HOME_AMSL)
    assert command_problem(22, [nan] * 3 + [720, nan, nan, nan], HOME_AMSL)
    assert command_problem(22, [-inf] + [nan] * 6, HOME_AMSL)
    assert command_problem(21, ok, HOME_AMSL) is None
    assert command_problem(21, [0, 0, 0, nan, 47.4, 8.5, 0], HOME_AMSL) is None
    assert command_problem(21, [0, 0, 0, nan, inf, 8.5, 0], HOME_AMSL)
    assert command_problem(21, [0, 0, 0, nan, 47.4, -181, 0], HOME_AMSL)
    assert command_problem(400, [inf, 0, 0, 0, 0, 0, 0], HOME_AMSL)         # not "0": garbage
    assert command_problem(400, [nan, 0, 0, 0, 0, 0, 0], HOME_AMSL) is None  # NaN means 0 (SPEC.md 3)
    assert command_problem(176, [1, inf, 0, 0, 0, 0, 0], HOME_AMSL)
    assert command_problem(176, [1, 99, 0, 0, 0, 0, 0], HOME_AMSL)


def test_garbage_takeoff_and_land_are_denied_and_change_nothing(peer):
    peer.start_vehicle("--lockstep", cwd=ROOT)
    nan, inf = math.nan, math.inf
    for params in ([0] * 6 + [inf], [0] * 6 + [1e9], [0, 0, 0, 0, inf, 0, nan],
                   [0, 0, 0, 1e6, nan, nan, nan]):
        ack = peer.command(22, *params)
        assert ack.result == DENIED, params
    for params in ([0, 0, 0, nan, inf, nan, nan], [0, 0, 0, nan, 1000, 8.5, nan], [nan] * 6 + [-inf]):
        assert peer.command(21, *params).result == DENIED, params
    texts = [m.text for m in peer.log["STATUSTEXT"]]
    assert any("Takeoff denied" in t or "NAV_TAKEOFF denied" in t for t in texts), texts
    assert any("NAV_LAND denied" in t for t in texts), texts
    hb = peer.recv_until(lambda m: m.get_type() == "HEARTBEAT", timeout=3)
    assert hb.custom_mode == LOITER                                 # no mode was changed
    # COMMAND_INT: z above home in a relative frame
    peer.send(M.MAVLink_command_int_message(1, 1, 6, 22, 0, 0, 0, 0, 0, nan, 0x7FFFFFFF, 0x7FFFFFFF, 2000.0))
    assert peer.recv_until(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 22).result == DENIED
    # NaN altitude: MIS_TAKEOFF_ALT, accepted
    assert peer.command(22, *[nan] * 7).result == ACCEPTED
    hb = peer.recv_until(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == TAKEOFF, timeout=3)
    assert peer.command(21, *[nan] * 7).result == ACCEPTED
    assert stop(peer)["command"] == 8


def test_vehicle_alone_denies_garbage_commands():
    v = Vehicle(mparams.load(os.path.join(ROOT, "params/paper.toml")), ParamTable(), 1)
    assert v.command(22, [0] * 6 + [math.inf]) == DENIED
    assert v.command(21, [0, 0, 0, 0, math.inf, 0, 0]) == DENIED
    assert v.mode.custom_mode == LOITER
    assert v.command(22, [math.nan] * 7) == ACCEPTED
    assert v.takeoff_alt == v.p["MIS_TAKEOFF_ALT"]


# ---------------------------------------------------------------- setpoints and parameters
def test_setpoint_range_rules():
    q = (1.0, 0.0, 0.0, 0.0)
    for args in [(7, q, (0, 0, 0), 1.5), (7, q, (0, 0, 0), -0.1), (7, (2.0, 0, 0, 0), (0, 0, 0), 0.5),
                 (7, q, (0, 0, 0), math.inf), (128, q, (1e6, 0, 0), 0.5), (128, q, (0, math.nan, 0), 0.5),
                 (0, q, (math.inf, 0, 0), 0.5)]:
        with pytest.raises(SetpointError):
            decode_attitude_target(*args)
    assert decode_attitude_target(7, q, (math.nan, math.nan, math.nan), 1.0).thrust == 1.0   # rates ignored
    tmax = np.ones(3)
    for controls in ([1.5, 0, 0, 0.5], [0, 0, 0, 1.2], [0, 0, 0, -0.1], [math.nan, 0, 0, 0.5]):
        with pytest.raises(SetpointError):
            decode_actuator_target(0, controls, tmax)
    assert decode_actuator_target(0, [1, -1, 1, 1], tmax).thrust == 1.0


def test_bad_setpoints_are_dropped_counted_and_still_tick(peer):
    peer.start_vehicle("--lockstep", cwd=ROOT)
    good = peer.step(peer.actuator(thrust=0.0)).time_boot_ms
    bad = [peer.attitude_target(thrust=1.5), peer.attitude_target(q=(math.nan, 0, 0, 0)),
           peer.attitude_target(type_mask=128, rates=(1e6, 0, 0)), peer.actuator(roll=5.0),
           peer.actuator(thrust=math.inf),
           M.MAVLink_set_actuator_control_target_message(0, 3, 1, 1, [0] * 8)]          # group 3
    for sp in bad:
        t = peer.step(sp).time_boot_ms                       # a tick all the same
        assert t > good
        good = t
    texts = " ".join(m.text for m in peer.log["STATUSTEXT"])
    assert "SET_ATTITUDE_TARGET" in texts and "[1]" in texts
    assert stop(peer)["setpoint"] == len(bad)


def test_the_inner_loops_gains_are_set_over_the_param_protocol(peer):
    """PARAM_SET of SIM_ATT_K_R (the vehicle's NFTSMC inner loop, params/paper.toml's
    attitude.K) echoes the new value; one that breaks a params file rule (eq. 7's
    Euler step) echoes the old one, with a STATUSTEXT that names the rule."""
    peer.start_vehicle("--lockstep", cwd=ROOT)

    def value(name):
        peer.send(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
        return peer.recv_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name).param_value
    assert value("SIM_ATT_K_R") == 10.0 and value("SIM_ADOB_L_R") == 20.0
    peer.send(M.MAVLink_param_set_message(1, 1, b"SIM_ATT_K_R", 7.5, 9))
    assert peer.recv_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "SIM_ATT_K_R").param_value == 7.5
    peer.send(M.MAVLink_param_set_message(1, 1, b"SIM_ADOB_L_R", 500.0, 9))
    assert peer.recv_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "SIM_ADOB_L_R").param_value == 20.0
    assert any("SIM_ADOB_L_R" in m.text and "attitude_dob.L" in m.text for m in peer.log["STATUSTEXT"])
    assert value("SIM_ATT_K_R") == 7.5
    assert stop(peer)["param"] == 1


def test_bad_parameter_values_are_refused_and_counted(peer):
    peer.start_vehicle("--lockstep", cwd=ROOT)
    for value in (math.nan, math.inf, -math.inf, 99.0):
        peer.send(M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", value, 9))
        pv = peer.recv_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "COM_OF_LOSS_T")
        assert pv.param_value == 1.0                           # the value kept
    peer.send(M.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9))
    peer.send(M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 2.0, 9))
    pv = peer.recv_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "COM_OF_LOSS_T")
    assert pv.param_value == 2.0
    assert any("COM_OF_LOSS_T" in m.text for m in peer.log["STATUSTEXT"])
    assert stop(peer)["param"] == 5

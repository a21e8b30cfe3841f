"""The pure parts of the MAVLink edge: connection strings, TIMESYNC, the codec
with real pymavlink framing, the .tlog format; and the session's command and
ack paths against a real UDP peer."""

from __future__ import annotations

import math
import random
import subprocess
import sys

import numpy as np
import pytest

from mavctl import frames
from mavctl.mavlink import codec, connstr
from mavctl.mavlink.errors import CommandRefused, ConnectionStringError, ControllerFault, DecodeError, NoHeartbeat
from mavctl.mavlink.session import Session
from mavctl.mavlink.timesync import SampleClock, TimeBase, TimeSync
from mavctl.mavlink.tlog import TlogWriter, record
from pymavlink.dialects.v20 import common as mav

from mavlink_peer import Peer, free_port


# ------------------------------------------------------------------ connection strings

@pytest.mark.parametrize("text, expected, baud, listens", [
    ("udp:14550", "udpin:0.0.0.0:14550", None, True),
    ("udpin:0.0.0.0:14540", "udpin:0.0.0.0:14540", None, True),
    ("udp:127.0.0.1:14540", "udpin:127.0.0.1:14540", None, True),
    ("udpout:10.0.0.2:14580", "udpout:10.0.0.2:14580", None, False),
    ("tcp:localhost:5760", "tcp:localhost:5760", None, False),
    ("udpin://0.0.0.0:14540", "udpin:0.0.0.0:14540", None, True),
    ("udp://:14540", "udpin:0.0.0.0:14540", None, True),
    ("udpout://192.168.1.5:14580", "udpout:192.168.1.5:14580", None, False),
    ("tcp://127.0.0.1:5760", "tcp:127.0.0.1:5760", None, False),
    ("serial:///dev/ttyUSB0:921600", "/dev/ttyUSB0", 921600, False),
    ("serial:///dev/ttyACM0", "/dev/ttyACM0", 57600, False),
    ("/dev/ttyS1,115200", "/dev/ttyS1", 115200, False),
])
def test_given_a_connect_string_when_parsed_then_pymavlink_gets_its_form(text, expected, baud, listens):
    e = connstr.parse(text)
    assert (e.pymavlink, e.baud, e.listens) == (expected, baud, listens)


@pytest.mark.parametrize("text, says", [
    ("bogus", "unknown transport 'bogus'"), ("udp:", "missing :PORT"), ("udp:99999", "outside 1..65535"),
    ("udpout:14550", "missing :PORT"), ("udp:host:abc", "not a number"), ("ftp://x:1", "unknown scheme"),
    ("serial://ttyUSB0:57600", "not a serial device"), ("", "empty"),
])
def test_given_a_bad_connect_string_then_one_line_names_what_is_wrong(text, says):
    with pytest.raises(ConnectionStringError) as e:
        connstr.parse(text)
    assert says in str(e.value) and "\n" not in str(e.value)


def test_bad_connect_and_no_heartbeat_exit_2_with_one_line():
    r = subprocess.run([sys.executable, "-m", "mavctl", "fly", "--connect", "udp:0"], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "port 0" in r.stderr
    port = free_port()
    r = subprocess.run([sys.executable, "-m", "mavctl", "fly", "--connect", f"udp:{port}", "--timeout", "0.5"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.strip() == \
        f"mavctl: no HEARTBEAT from an autopilot on udpin:0.0.0.0:{port} within 0.5 s"


# ------------------------------------------------------------------ TIMESYNC

def test_given_a_vehicle_clock_offset_and_symmetric_delay_then_the_offset_is_recovered():
    ts = TimeSync()
    vehicle_minus_client = -3_250_000_000       # the vehicle booted 3.25 s after the client's epoch
    for k in range(20):
        t_req = 10_000_000_000 + k * 100_000_000
        tc1, ts1 = ts.request(t_req)
        assert tc1 == 0 and ts1 == t_req
        one_way = 2_000_000 + (k % 3) * 100_000
        tc1_reply = t_req + one_way + vehicle_minus_client
        assert ts.on_reply(tc1_reply, ts1, t_req + 2 * one_way)
    assert ts.offset_ns == pytest.approx(-vehicle_minus_client, abs=1.0)
    assert ts.vehicle_to_client_s(1.0) == pytest.approx(1.0 + 3.25)
    assert ts.client_to_vehicle_s(ts.vehicle_to_client_s(7.5)) == pytest.approx(7.5)
    assert ts.rtt_ns == pytest.approx(4.2e6, rel=0.1)


def test_timesync_ignores_foreign_replies_and_long_round_trips_and_answers_requests():
    ts = TimeSync(max_rtt_s=0.1)
    assert not ts.on_reply(5, 123, 200)                         # not one of ours
    _, ts1 = ts.request(1_000)
    assert not ts.on_reply(50, ts1, 1_000 + 500_000_000)        # 0.5 s round trip
    assert ts.offset_ns is None and ts.rejected == 1
    assert TimeSync.reply_to(0, 77, 999) == (999, 77)
    assert TimeSync.reply_to(5, 77, 999) is None


def test_sample_clock_is_the_identity_on_the_vehicle_time_base_and_the_offset_otherwise():
    assert SampleClock(TimeBase.VEHICLE).to_control(12.345) == 12.345
    ts = TimeSync()
    _, ts1 = ts.request(1_998_000_000)
    assert ts.on_reply(1_999_000_000 - 5_000_000_000, ts1, 2_000_000_000)   # offset 5 s
    assert SampleClock(TimeBase.CLIENT, ts).to_control(1.0) == pytest.approx(6.0)
    with pytest.raises(ValueError):
        SampleClock(TimeBase.CLIENT)


# ------------------------------------------------------------------ codec

def _wire(msg, src=(codec.CLIENT_SYSID, codec.CLIENT_COMPID)):
    """Pack with one MAVLink 2 endpoint, parse with another."""
    tx = mav.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    buf = msg.pack(tx)
    rx = mav.MAVLink(None)
    out = rx.parse_buffer(buf)
    assert len(out) == 1 and out[0].get_srcSystem() == src[0]
    assert buf[0] == 0xFD                                        # MAVLink 2 framing
    return out[0]


def test_attitude_setpoint_round_trip_gives_the_paper_attitude_and_normalised_thrust():
    att = np.array([0.1, -0.2, math.pi / 3])                     # paper frame
    sp = codec.attitude_target(att, 25.0, 39.2, 1234, 1, 1)
    m = _wire(sp.msg)
    assert m.get_type() == "SET_ATTITUDE_TARGET" and m.target_system == 1 and m.time_boot_ms == 1234
    assert m.type_mask == 7 and m.thrust == pytest.approx(25.0 / 39.2, rel=1e-6)
    back = frames.flip(frames.quat_to_euler(m.q))
    np.testing.assert_allclose(back, att, atol=1e-6)
    assert frames.quat_to_euler(m.q)[2] == pytest.approx(-math.pi / 3, abs=1e-6)   # psi_d = pi/3 is -60 deg
    assert sp.thrust_n == pytest.approx(25.0, rel=1e-9)
    over = codec.attitude_target(att, 100.0, 39.2, 0, 1, 1)
    assert over.msg.thrust == 1.0 and over.thrust_n == 39.2


def test_torque_setpoint_round_trip_is_normalised_and_frd():
    tmax = np.array([2.77, 2.77, 0.98])
    sp = codec.actuator_target([0.5, 0.3, -0.2], 19.6, tmax, 39.2, 10_000, 1, 1)
    m = _wire(sp.msg)
    assert m.get_type() == "SET_ACTUATOR_CONTROL_TARGET" and m.group_mlx == 0
    np.testing.assert_allclose(m.controls[:4], [0.5 / 2.77, -0.3 / 2.77, 0.2 / 0.98, 0.5], rtol=1e-6)
    np.testing.assert_allclose(sp.torque_nm, [0.5, 0.3, -0.2])
    clipped = codec.actuator_target([9.0, 0, 0], 19.6, tmax, 39.2, 0, 1, 1)
    assert clipped.controls[0] == 1.0 and clipped.torque_nm[0] == pytest.approx(2.77)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_non_finite_setpoint_is_a_controller_fault_never_sent(bad):
    with pytest.raises(ControllerFault, match="not finite"):
        codec.attitude_target([0.0, bad, 0.0], 10.0, 39.2, 0, 1, 1)
    with pytest.raises(ControllerFault, match="thrust"):
        codec.actuator_target([0.0, 0.0, 0.0], bad, [1, 1, 1], 39.2, 0, 1, 1)


def test_telemetry_decoders_give_the_paper_frame():
    a = _wire(mav.MAVLink_attitude_message(2500, 0.1, -0.2, -1.0, 0.0, 0.0, 0.3), (1, 1))
    att = codec.decode_attitude(a)
    assert att.t_s == 2.5
    np.testing.assert_allclose(att.euler, [0.1, 0.2, 1.0], atol=1e-6)
    expect = frames.flip(frames.body_to_euler_rates(0.1, -0.2, [0, 0, 0.3]))
    np.testing.assert_allclose(att.euler_rates, expect, atol=1e-6)
    p = codec.decode_local_position(_wire(mav.MAVLink_local_position_ned_message(1200, 1, 2, -3, 0.1, 0.2, -0.3), (1, 1)))
    assert p.t_s == 1.2
    np.testing.assert_allclose(p.pos, [1, -2, 3])
    np.testing.assert_allclose(p.vel, [0.1, -0.2, 0.3], atol=1e-6)
    nan = float("nan")
    od = mav.MAVLink_odometry_message(3_000_000, 1, 1, nan, nan, nan, [1, 0, 0, 0], 0.5, -0.5, 1.0, 0, 0, 0,
                                      [nan] * 21, [nan] * 21)
    v = codec.decode_odometry(_wire(od, (1, 1)))
    assert v.t_s == 3.0
    np.testing.assert_allclose(v.vel, [0.5, 0.5, -1.0])
    data = [float(k) for k in range(1, 16)] + [0.0] * 43
    gt = codec.decode_truth(_wire(mav.MAVLink_debug_float_array_message(10, b"GT", 0, data), (1, 1)))
    assert [g.name for g in gt] == list(codec.GT_VECTORS)
    np.testing.assert_allclose(gt[0].value, [1, -2, -3])          # NED -> paper frame
    np.testing.assert_allclose(gt[4].value, [13, -14, -15])
    (sg,) = codec.decode_truth(_wire(mav.MAVLink_named_value_float_message(40, b"GT_SIGMA", 0.25), (1, 1)))
    assert (sg.name, sg.t_s, sg.value[0]) == ("GT_SIGMA", 0.04, 0.25)
    assert codec.decode_truth(_wire(mav.MAVLink_debug_float_array_message(0, b"OTHER", 0, data), (1, 1))) == []
    with pytest.raises(codec.DecodeError, match="GT"):
        codec.decode_truth(_wire(mav.MAVLink_debug_float_array_message(0, b"GT", 0, [nan] * 58), (1, 1)))


def test_the_float_paths_give_frames_flip_to_the_bit():
    """flip3 (telemetry, setpoints, the vehicle's streams) and the setpoint
    encoder on floats give the numbers the numpy path gave, NaN bits too."""
    rng = np.random.default_rng(5)
    vecs = [rng.normal(0.0, 2.0, 3) for _ in range(200)] + [np.array([0.0, -0.0, math.nan]),
                                                             np.array([-math.nan, math.inf, -0.0])]
    for v in vecs:
        ref = frames.flip(v)
        for got in (codec.flip3(v), codec.flip3(v.tolist()), codec.flip3(tuple(v.tolist()))):
            assert np.array(got).tobytes() == ref.tobytes()
    for v in vecs[:200]:
        sp = codec.attitude_target(v, 20.0, 39.2, 7, 1, 1)
        q = frames.euler_to_quat(*frames.flip(np.asarray(v, dtype=float)))
        assert sp.q_wxyz == tuple(q) and list(sp.msg.q) == [float(c) for c in q]
        assert codec.attitude_target(tuple(v.tolist()), 20.0, 39.2, 7, 1, 1).q_wxyz == sp.q_wxyz
    with pytest.raises(ValueError):
        codec.attitude_target([0.0, 0.0], 20.0, 39.2, 7, 1, 1)
    data = rng.normal(0.0, 1.0, 58).astype(np.float32).tolist()
    m = _wire(mav.MAVLink_debug_float_array_message(10, b"GT", 0, data), (1, 1))
    for (name, t, val), k in zip(codec.truth_floats(m), range(5)):
        assert np.array(val).tobytes() == frames.flip(m.data[3 * k:3 * k + 3]).tobytes() and t == 10 * 1e-6


def test_a_message_with_a_nan_field_names_message_and_field():
    with pytest.raises(DecodeError, match=r"ATTITUDE\.pitch is not finite"):
        codec.decode_attitude(mav.MAVLink_attitude_message(0, 0.0, float("nan"), 0.0, 0, 0, 0))
    od = mav.MAVLink_odometry_message(0, 8, 8, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0] * 21, [0] * 21)
    with pytest.raises(DecodeError, match="ODOMETRY.frame_id"):
        codec.decode_odometry(od)


def test_heartbeat_modes_are_px4_custom_modes():
    hb = mav.MAVLink_heartbeat_message(2, 12, 1 | 128, 393216, 4, 3)
    st = codec.decode_heartbeat(hb)
    assert st.armed and st.offboard and st.mode_name == "OFFBOARD"
    assert codec.custom_mode(4, 3) == 50593792 and codec.custom_mode(4, 6) == 100925440
    assert codec.decode_heartbeat(mav.MAVLink_heartbeat_message(2, 12, 1, 100925440, 3, 3)).mode_name == "AUTO.LAND"
    assert codec.is_autopilot_heartbeat(hb)
    assert not codec.is_autopilot_heartbeat(codec.heartbeat_onboard())
    m = codec.set_mode(1, 1, 4, 3)
    assert (m.command, m.param1, m.param2, m.param3) == (176, 1, 4, 3)


# ------------------------------------------------------------------ tlog

def test_tlog_records_are_big_endian_microseconds_and_mavlogdump_reads_them(tmp_path):
    assert record(b"\xfd\x01", 1) == b"\x00" * 7 + b"\x01\xfd\x01"
    path = tmp_path / "x.tlog"
    tx = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    with TlogWriter(path) as w:
        for k in range(3):
            msg = mav.MAVLink_attitude_message(k * 10, 0.1 * k, 0, 0, 0, 0, 0)
            msg.pack(tx)
            w.write(msg.get_msgbuf(), t_us=1_700_000_000_000_000 + k)
    dump = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "ATTITUDE", str(path)],
                          capture_output=True, text=True)
    if dump.returncode != 0 or "ATTITUDE" not in dump.stdout:     # older pymavlink: no -m entry point
        from shutil import which
        exe = which("mavlogdump.py") or str(__import__("pathlib").Path(sys.executable).parent / "mavlogdump.py")
        dump = subprocess.run([sys.executable, exe, "--types", "ATTITUDE", str(path)], capture_output=True, text=True)
    assert dump.stdout.count("ATTITUDE") == 3 and "roll : 0.2" in dump.stdout


# ------------------------------------------------------------------ session against a UDP peer

@pytest.mark.network
def test_session_finds_the_autopilot_and_a_refusal_carries_result_and_statustext(tmp_path):
    port = free_port()
    peer = Peer(port, refuse={176: (2, "Offboard rejected: no setpoints")})
    s = Session(connstr.parse(f"udpin:127.0.0.1:{port}"), tlog=TlogWriter(tmp_path / "s.tlog"))
    s.open()
    peer.start()
    try:
        assert s.wait_heartbeat(3.0) == (1, 1)
        s.command(400, (1.0, 0.0), "arm")                       # accepted
        with pytest.raises(CommandRefused) as e:
            s.command(176, (1, 6, 0), "switch to OFFBOARD")
        assert e.value.result == "DENIED" and "no setpoints" in e.value.reason
        assert str(e.value) == "switch to OFFBOARD refused by the vehicle (DENIED): Offboard rejected: no setpoints"
        assert (400, 1.0, 0.0, 0.0) in peer.commands
    finally:
        s.close()
        s.tlog.close()
        peer.stop()
    assert s.tlog.records > 4


@pytest.mark.network
def test_an_unanswered_command_is_retried_then_reported():
    port = free_port()
    peer = Peer(port, refuse={})
    s = Session(connstr.parse(f"udpin:127.0.0.1:{port}"))
    s.open()
    peer.start()
    try:
        s.wait_heartbeat(3.0)
        peer.stop_flag.set()                                   # the peer goes quiet
        peer.join(2)
        with pytest.raises(CommandRefused, match=r"no answer.*after 4 tries"):
            s.command(176, (1, 4, 3), "switch to Hold", timeout_s=0.05, retries=3)
    finally:
        s.close()
        peer.conn.close()


@pytest.mark.network
def test_no_heartbeat_within_the_timeout_is_a_typed_error():
    s = Session(connstr.parse(f"udpin:127.0.0.1:{free_port()}"))
    s.open()
    try:
        with pytest.raises(NoHeartbeat, match="within 0.3 s"):
            s.wait_heartbeat(0.3)
    finally:
        s.close()


@pytest.mark.network
@pytest.mark.parametrize("spin_s", [0.0, 0.002])
def test_recv_with_or_without_a_spin_takes_what_is_there_and_waits_for_what_comes(spin_s):
    # the client's poll for a lockstep simulator's answer (Session.spin_s): what has
    # arrived is read at once, a message later than the spin is still waited for
    # (the blocking wait follows the poll), and a zero timeout never waits
    import socket
    import threading
    import time
    port = free_port()
    s = Session(connstr.parse(f"udpin:127.0.0.1:{port}"), spin_s=spin_s)
    s.open()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)

    def beat():
        return mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(link)
    try:
        t0 = time.monotonic()
        assert s.recv(0.0) == [] and time.monotonic() - t0 < 0.05
        tx.sendto(beat(), ("127.0.0.1", port))
        time.sleep(0.05)
        assert [m.get_type() for m in s.recv(1.0)] == ["HEARTBEAT"]
        later = threading.Timer(0.05, lambda: tx.sendto(beat(), ("127.0.0.1", port)))
        later.start()
        t0 = time.monotonic()
        got = s.recv(2.0)
        assert [m.get_type() for m in got] == ["HEARTBEAT"] and time.monotonic() - t0 >= 0.04
        later.join()
    finally:
        tx.close()
        s.close()


def test_velocity_is_taken_at_the_step_time():
    from mavctl.fly import VelocityTrack
    vt = VelocityTrack()
    assert vt.at(0.01) is None
    vt.add(0.0037, [0.0, 0.0, 0.0])
    assert list(vt.at(0.01)) == [0.0, 0.0, 0.0]             # one sample: as it is
    vt.add(0.0137, [0.1, -0.2, 0.0])
    np.testing.assert_allclose(vt.at(0.0137), [0.1, -0.2, 0.0])     # in step: as it is
    np.testing.assert_allclose(vt.at(0.02), [0.163, -0.326, 0.0])  # 6.3 ms late: along the slope
    np.testing.assert_allclose(vt.at(1.0), [0.6, -1.2, 0.0])       # at most 50 ms ahead
    vt.add(0.005, [9.0, 9.0, 9.0])                                  # older than the newest: ignored
    np.testing.assert_allclose(vt.at(0.0137), [0.1, -0.2, 0.0])


def _sample_message(cls, rng):
    """A message of cls with random values of each field's type, a fifth of
    them zero (MAVLink 2 trims a payload's trailing zeros)."""
    args = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        if ftype == "char":
            args.append(bytes(rng.randint(97, 122) for _ in range(max(1, n // 2))))
            continue
        if ftype in ("float", "double"):
            one = lambda: rng.gauss(0.0, 100.0) if rng.random() > 0.2 else 0.0        # noqa: E731
        else:
            bits = int("".join(c for c in ftype if c.isdigit()))
            lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if ftype.startswith("int") else (0, (1 << bits) - 1)
            one = lambda: rng.randint(lo, hi) if rng.random() > 0.2 else 0             # noqa: E731
        args.append([one() for _ in range(n)] if n else one())
    return cls(*args)


def test_fast_packing_and_parsing_are_pymavlinks_for_every_message_of_the_dialect():
    # both edges send through FastMAVLink (codec.pack_fast) and read datagrams with
    # codec.parse_datagram_fast; pymavlink's m.pack and parser are the reference
    rng = random.Random(7)
    fast, ref = codec.FastMAVLink(None, srcSystem=1, srcComponent=1), mav.MAVLink(None, srcSystem=1, srcComponent=1)
    datagram, want = b"", []
    for cls in mav.mavlink_map.values():
        for _ in range(3):
            m = _sample_message(cls, rng)
            buf = m.pack(ref)
            assert codec.pack_fast(m, fast) == buf, cls.__name__
            datagram += buf
            want.append(mav.MAVLink(None).parse_buffer(buf)[0])
    got = codec.parse_datagram_fast(mav.MAVLink(None), datagram)
    assert len(got) == len(want) > 600
    for g, w in zip(got, want):
        assert (g.get_type(), g.to_dict(), g.get_msgbuf()) == (w.get_type(), w.to_dict(), w.get_msgbuf())

"""The mission microservice and mission mode of sim-bridge, as PX4 has them
(src/modules/mavlink/mavlink_mission.cpp; src/modules/navigator/mission.cpp,
mission_block.cpp).

In process and deterministic: the protocol state machine
(sim_bridge.mission.MissionProtocol) message by message, then missions flown
by the Vehicle.  Over real UDP on 127.0.0.1 with pymavlink: upload,
download, clear, set current, and a four-waypoint mission with RTL flown,
every MISSION_ITEM_REACHED seen, judged on the vehicle's ground truth.
"""

import math
import os
import time

import numpy as np
import pytest

from mavctl import frames
from mavctl import params as mparams
from sim_bridge import mission as MS
from sim_bridge import streams as S
from sim_bridge.params import ParamTable
from sim_bridge.vehicle import ACCEPTED, TEMPORARILY_REJECTED, Mode, Vehicle

ROOT = os.path.join(os.path.dirname(__file__), "..")
M = S.mavlink
GCS = (255, 190)


@pytest.fixture(scope="module")
def params():
    return mparams.load(os.path.join(ROOT, "params/paper.toml"))


def make(params, **over):
    return Vehicle(params, ParamTable(over), 1)


def from_gcs(m, src=GCS):
    """A message as if it came from src (pymavlink keeps the sender in the header)."""
    m._header = M.MAVLink_header(m.id, srcSystem=src[0], srcComponent=src[1])
    return m


def wp(seq, n, e, alt, cmd=16, frame=6, hold=0.0, radius=0.0, mission_type=0):
    lat, lon = S.ned_to_global(n, e)
    return M.MAVLink_mission_item_int_message(1, 1, seq, frame, cmd, 0, 1, hold, radius, 0, math.nan,
                                              int(round(lat * 1e7)), int(round(lon * 1e7)), alt, mission_type)


def do_item(seq, cmd, p1=0.0, p2=0.0):
    return M.MAVLink_mission_item_int_message(1, 1, seq, 2, cmd, 0, 1, p1, p2, 0, 0, 0, 0, 0, 0)


def upload(proto, items, t_us=0, mission_type=0):
    """COUNT, then each item as it is requested; returns every reply."""
    replies = proto.handle(from_gcs(M.MAVLink_mission_count_message(1, 1, len(items), mission_type)), t_us)
    seen = list(replies)
    while replies and replies[-1].get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
        replies = proto.handle(from_gcs(items[replies[-1].seq]), t_us)
        seen += replies
    return seen


def four_with_rtl():
    return [wp(0, 8, 0, 4), wp(1, 8, 8, 4, hold=1.0), do_item(2, 178, 1, 3.0), wp(3, 0, 8, 4, radius=0.5),
            wp(4, 0, 0, 4), do_item(5, 20)]


# ---------------------------------------------------------------- the protocol
def test_upload_download_clear_and_set_current():
    mp = MS.MissionProtocol()
    items = four_with_rtl()
    replies = upload(mp, items)
    kinds = [r.get_type() for r in replies]
    assert kinds == ["MISSION_REQUEST_INT"] * 6 + ["MISSION_ACK"] and replies[-1].type == MS.ACCEPTED
    assert [r.seq for r in replies[:-1]] == list(range(6)) and replies[0].target_system == GCS[0]
    assert len(mp.mission()) == 6 and mp.changed
    # download: REQUEST_LIST -> COUNT, REQUEST_INT -> ITEM_INT, ACK
    (cnt,) = mp.handle(from_gcs(M.MAVLink_mission_request_list_message(1, 1, 0)), 0)
    assert cnt.get_type() == "MISSION_COUNT" and cnt.count == 6
    got = [mp.handle(from_gcs(M.MAVLink_mission_request_int_message(1, 1, i, 0)), 0)[0] for i in range(6)]
    assert [(g.seq, g.command, g.x, g.y, g.z) for g in got] == [(i.seq, i.command, i.x, i.y, i.z) for i in items]
    assert got[0].current == 1 and got[1].current == 0
    legacy = mp.handle(from_gcs(M.MAVLink_mission_request_message(1, 1, 1, 0)), 0)[0]     # MISSION_REQUEST too
    assert legacy.get_type() == "MISSION_ITEM" and legacy.x == pytest.approx(items[1].x / 1e7, abs=1e-7)
    assert mp.handle(from_gcs(M.MAVLink_mission_ack_message(1, 1, 0, 0)), 0) == [] and mp.transfer is None
    # set current, out of range refused with a reason
    mp.handle(from_gcs(M.MAVLink_mission_set_current_message(1, 1, 3)), 0)
    assert mp.current == 3 and mp.current_set
    mp.say.clear()
    mp.handle(from_gcs(M.MAVLink_mission_set_current_message(1, 1, 9)), 0)
    assert mp.current == 3 and "out of range" in mp.say[0][1]
    # clear all
    (ack,) = mp.handle(from_gcs(M.MAVLink_mission_clear_all_message(1, 1, 0)), 0)
    assert ack.type == MS.ACCEPTED and mp.mission() == []
    (cnt,) = mp.handle(from_gcs(M.MAVLink_mission_request_list_message(1, 1, 0)), 0)
    assert cnt.count == 0


def test_fence_and_rally_are_answered_and_legacy_items_taken():
    mp = MS.MissionProtocol()
    for t in (MS.FENCE, MS.RALLY):                       # what MAVSDK and MAVProxy ask at start
        (cnt,) = mp.handle(from_gcs(M.MAVLink_mission_request_list_message(1, 1, t)), 0)
        assert cnt.count == 0 and cnt.mission_type == t
        (ack,) = mp.handle(from_gcs(M.MAVLink_mission_count_message(1, 1, 0, t)), 0)
        assert ack.type == MS.ACCEPTED and ack.mission_type == t
    (ack,) = mp.handle(from_gcs(M.MAVLink_mission_count_message(1, 1, 0, 7)), 0)
    assert ack.type == MS.UNSUPPORTED
    lat, lon = S.ned_to_global(5, 5)
    legacy = [M.MAVLink_mission_item_message(1, 1, 0, 3, 16, 0, 1, 0, 0, 0, 0, lat, lon, 3.0, 0)]
    replies = upload(mp, legacy)
    assert replies[-1].type == MS.ACCEPTED
    assert mp.mission()[0].lat == pytest.approx(lat) and mp.mission()[0].frame == 3


@pytest.mark.parametrize("bad, code, why", [
    (wp(0, 1, 1, 3, cmd=999), MS.UNSUPPORTED, "unsupported"),
    (wp(0, 1, 1, 3, frame=1), MS.UNSUPPORTED_FRAME, "frame 1"),
    (wp(0, 1, 1, 3, frame=10), MS.UNSUPPORTED_FRAME, "frame 10"),
    (wp(0, 1, 1, math.nan), MS.INVALID_PARAM7, "altitude"),
    (wp(0, 1, 1, 3, hold=-1), MS.INVALID_PARAM1, "hold time"),
    (wp(0, 1, 1, 3, radius=math.inf), MS.INVALID_PARAM2, "infinite"),
    (M.MAVLink_mission_item_int_message(1, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0, 95 * 10 ** 7, 0, 3, 0),
     MS.INVALID_PARAM5_X, "latitude"),
    (do_item(0, 177), MS.UNSUPPORTED, "unsupported"),
])
def test_a_bad_item_ends_the_upload_with_a_reason(bad, code, why):
    mp = MS.MissionProtocol()
    mp.handle(from_gcs(M.MAVLink_mission_count_message(1, 1, 1, 0)), 0)
    (ack,) = mp.handle(from_gcs(bad), 0)
    assert ack.get_type() == "MISSION_ACK" and ack.type == code
    assert why in mp.say[-1][1] and mp.transfer is None and mp.mission() == []


def test_retries_timeout_busy_and_wrong_sequence():
    mp = MS.MissionProtocol()
    (req,) = mp.handle(from_gcs(M.MAVLink_mission_count_message(1, 1, 2, 0)), 0)
    assert req.seq == 0
    assert mp.poll(100_000) == []                                       # not yet
    (again,) = mp.poll(MS.RETRY_TIMEOUT_US)                              # re-sent after the retry timeout
    assert again.get_type() == "MISSION_REQUEST_INT" and again.seq == 0
    # another partner meanwhile: denied, the transfer goes on
    (deny,) = mp.handle(from_gcs(M.MAVLink_mission_count_message(1, 1, 3, 0), src=(7, 1)), 300_000)
    assert deny.type == MS.DENIED and mp.transfer is not None
    (req,) = mp.handle(from_gcs(wp(0, 1, 1, 3)), 400_000)
    assert req.seq == 1
    (req,) = mp.handle(from_gcs(wp(0, 1, 1, 3)), 450_000)                 # a repeat: asked again for 1
    assert req.seq == 1
    assert mp.handle(from_gcs(wp(1, 2, 1, 3)), 460_000)[0].type == MS.ACCEPTED
    # silence for the protocol timeout: cancelled
    mp.handle(from_gcs(M.MAVLink_mission_count_message(1, 1, 2, 0)), 1_000_000)
    (ack,) = mp.poll(1_000_000 + MS.ACTION_TIMEOUT_US)
    assert ack.type == MS.OPERATION_CANCELLED and mp.transfer is None
    assert len(mp.mission()) == 2                                       # the old mission stays


# ---------------------------------------------------------------- flying it (in process)
def run(v, seconds, until=None):
    out = []
    for _ in range(int(round(seconds * 1e6 / v.h_us))):
        v.step()
        for what, seq in v.mission_out:
            if what == "reached":
                out.append((seq, v.t, frames.flip(v.pos)))
        v.mission_out.clear()
        if until is not None and until(v):
            break
    return out


def loaded(params, items, **over):
    v = make(params, **over)
    assert upload(v.missions, items)[-1].type == MS.ACCEPTED
    v.mission_changed()
    return v


def test_four_waypoints_with_rtl_in_process(params):
    """Takeoff from the ground (PX4's mission takeoff), four waypoints (the
    second held 1 s, the third with a 0.5 m acceptance radius), a
    DO_CHANGE_SPEED item, RTL: every item reached, in order, each within
    its acceptance radius; home at the end, disarmed.  The last waypoint is
    home: PX4's cone keeps the vehicle's 4 m as the return altitude (it was
    RTL_RETURN_ALT, 6 m, before the cone)."""
    v = loaded(params, four_with_rtl(), RTL_RETURN_ALT=6.0, RTL_DESCEND_ALT=3.0)
    assert v.command(176, [1, 4, 4]) == ACCEPTED and v.mode is Mode.AUTO_MISSION
    assert v.command(400, [1]) == ACCEPTED
    reached = run(v, 90.0, until=lambda v: not v.armed)
    seqs = [r[0] for r in reached]
    print("\nreached", [(s, round(t, 2), p.round(2).tolist()) for s, t, p in reached])
    assert seqs == [0, 1, 2, 3, 4, 5]
    targets = {0: (8, 0), 1: (8, 8), 3: (0, 8), 4: (0, 0)}
    radius = {0: 2.0, 1: 2.0, 3: 0.5, 4: 2.0}                           # NAV_ACC_RAD 2, item 3's own 0.5
    for s, _, p in reached:
        if s in targets:
            assert math.hypot(p[0] - targets[s][0], p[1] - targets[s][1]) <= radius[s] + 0.05, (s, p)
            assert abs(-p[2] - 4.0) <= 0.8 + 0.05                       # NAV_MC_ALT_RAD
    t = {s: tt for s, tt, _ in reached}
    assert t[2] == t[3] or t[3] > t[2]                                   # the DO item at once
    # disarmed after the RTL's landing, PX4 shows Hold (UserModeIntention; measured by mavctl conformance)
    assert not v.armed and v.mode is Mode.AUTO_LOITER
    assert np.linalg.norm(frames.flip(v.pos)[:2]) < 1.0 and v.contact
    assert v.mrun.cruise == 3.0                                           # set by item 2
    assert any("(4 m above destination)" in t for _, t in v.events)


def test_hold_time_and_mission_end_holds(params):
    items = [wp(0, 0, 0, 3), wp(1, 4, 0, 3, hold=2.0)]
    v = loaded(params, items)
    v.command(400, [1])
    assert v.command(300, [0, 0]) == ACCEPTED and v.mode is Mode.AUTO_MISSION
    inside = []
    reached = run(v, 40.0, until=lambda v: (inside.append((v.t, math.hypot(v.pos[0] - 4, v.pos[1]) <= 2.0)),
                                            v.mrun.phase == "done")[1])
    # the hold: item 1 is reached 2 s (param1) after the vehicle came within NAV_ACC_RAD (2 m)
    assert [r[0] for r in reached] == [0, 1]
    t_in = next(t for t, ok in inside if ok and t > reached[0][1])
    assert reached[1][1] - t_in == pytest.approx(2.0, abs=0.02)
    assert v.mrun.t_reached_us is None and v.mode is Mode.AUTO_MISSION
    run(v, 15.0)
    p = frames.flip(v.pos)
    assert np.linalg.norm(p - [4, 0, -3]) < 0.4 and np.linalg.norm(v.vel) < 0.3      # loiters there
    assert any("Mission finished, loitering" in t for _, t in v.events)


def test_takeoff_and_land_items_and_set_current(params):
    items = [wp(0, 0, 0, 3, cmd=22), wp(1, 3, 3, 3), wp(2, 3, 3, 0, cmd=21)]
    v = loaded(params, items)
    v.command(400, [1])
    v.command(300, [0])
    reached = run(v, 60.0, until=lambda v: not v.armed)
    assert [r[0] for r in reached] == [0, 1, 2]
    p = frames.flip(v.pos)
    assert v.contact and not v.armed and math.hypot(p[0] - 3, p[1] - 3) < 0.8
    assert any("Mission finished, landed" in t for _, t in v.events)
    # set current: DO_SET_MISSION_CURRENT starts from the given item; out of range is denied
    v = loaded(params, items)
    assert v.command(224, [1]) == ACCEPTED and v.missions.current == 1 and ("current", 1) in v.mission_out
    assert v.command(224, [7]) != ACCEPTED and "does not exist" in v.events[-1][1]
    v.command(400, [1])
    v.command(300, [math.nan])
    reached = run(v, 30.0, until=lambda v: any(r == ("reached", 1) for r in v.mission_out))
    assert reached and reached[0][0] == 1                                 # item 0 skipped


def test_mission_mode_needs_a_mission(params):
    v = make(params)
    assert v.command(176, [1, 4, 4]) == TEMPORARILY_REJECTED
    assert "no mission" in v.events[-1][1]
    assert v.command(300, [0]) != ACCEPTED


# ---------------------------------------------------------------- over UDP, pymavlink
pymavlink_mavutil = pytest.importorskip("pymavlink.mavutil")


@pytest.mark.network
def test_mission_over_udp_with_pymavlink(tmp_path):
    """A pymavlink ground station: upload (MISSION_COUNT / REQUEST_INT /
    ITEM_INT / ACK), download, set current, clear, upload again, then fly
    four waypoints and RTL in Mission mode; every MISSION_ITEM_REACHED is
    seen, the waypoints are judged on the vehicle's ground truth."""
    from test_sim_px4_fidelity import Truth, start_vehicle, stop_vehicle
    from mavctl.mavlink.simulator import free_udp_port
    port, truth = free_udp_port(), Truth()
    proc = start_vehicle(port, truth, "--speed", "3", "--param", "RTL_RETURN_ALT=5", "--param", "RTL_DESCEND_ALT=3",
                         "--param", "NAV_ACC_RAD=1")
    gcs = pymavlink_mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190,
                                               dialect="common")
    track, reached, currents = [], [], []
    try:
        assert gcs.wait_heartbeat(timeout=10)
        mav = gcs.mav

        def recv(kinds, timeout=5.0):
            t_end = time.monotonic() + timeout
            while time.monotonic() < t_end:
                m = gcs.recv_match(blocking=True, timeout=0.2)
                if m is None:
                    continue
                if m.get_type() == "MISSION_ITEM_REACHED":
                    reached.append(m.seq)
                    if truth.gt is not None:
                        track.append((m.seq, truth.pos()))
                if m.get_type() == "MISSION_CURRENT":
                    currents.append(m.seq)
                if m.get_type() in kinds:
                    return m
            raise AssertionError(f"no {kinds}")

        items = [wp(0, 6, 0, 4), wp(1, 6, 6, 4), wp(2, 0, 6, 4), do_item(3, 178, 1, 3.0), wp(4, 0, 0, 4),
                 do_item(5, 20)]

        def send_mission():
            mav.mission_count_send(1, 1, len(items), 0)
            while True:
                m = recv(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"))
                if m.get_type() == "MISSION_ACK":
                    return m
                it = items[m.seq]
                mav.send(M.MAVLink_mission_item_int_message(1, 1, *[getattr(it, f) for f in it.fieldnames[2:]]))

        assert send_mission().type == 0
        mav.mission_request_list_send(1, 1, 0)
        assert recv(("MISSION_COUNT",)).count == len(items)
        got = []
        for i in range(len(items)):
            mav.mission_request_int_send(1, 1, i, 0)
            got.append(recv(("MISSION_ITEM_INT",)))
        mav.mission_ack_send(1, 1, 0, 0)
        assert [(g.command, g.x, g.y, g.z) for g in got] == [(i.command, i.x, i.y, i.z) for i in items]
        mav.mission_set_current_send(1, 1, 2)
        assert recv(("MISSION_CURRENT",)).seq == 2 or 2 in currents
        mav.mission_clear_all_send(1, 1, 0)
        assert recv(("MISSION_ACK",)).type == 0
        mav.mission_request_list_send(1, 1, 0)
        assert recv(("MISSION_COUNT",)).count == 0
        assert send_mission().type == 0
        # fly it: arm, MISSION_START
        mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        assert recv(("COMMAND_ACK",)).result == 0
        mav.command_long_send(1, 1, 300, 0, 0, 0, 0, 0, 0, 0, 0)
        assert recv(("COMMAND_ACK",)).result == 0
        t_end = time.monotonic() + 45
        while time.monotonic() < t_end and not (truth.armed is False and 5 in reached):
            try:
                recv(("HEARTBEAT",), timeout=1.0)
            except AssertionError:
                pass
    finally:
        gcs.close()
        truth.close()
        code, _, err = stop_vehicle(proc)
    print("\nreached", reached, "at", [(s, p.round(2).tolist()) for s, p in track])
    assert reached == [0, 1, 2, 3, 4, 5]
    want = {0: (6, 0), 1: (6, 6), 2: (0, 6), 4: (0, 0)}
    for s, p in track:
        if s in want:     # NAV_ACC_RAD 1 m; the truth is read a moment after the message
            assert math.hypot(p[0] - want[s][0], p[1] - want[s][1]) < 1.6 and abs(-p[2] - 4) < 1.0, (s, p)
    assert truth.armed is False and np.linalg.norm(truth.pos()[:2]) < 1.0 and -truth.pos()[2] < 0.1
    assert code == 0 and "Traceback" not in err, err


# ---------------------------------------------------------------- bad input through the bridge
class FakeLink:
    """What Bridge needs of a link, keeping what is sent (no sockets)."""
    delayed = False
    signing = None
    bad_datagrams = wrong_target = received = sent = attitudes_out = 0

    def __init__(self):
        self.streams = S.StreamSet()
        self.out = []

    def send(self, m):
        self.out.append(m)

    send_now = send

    def flush(self):
        pass

    def set_latency(self, *a):
        pass


def test_garbage_gets_a_refusal_and_a_reason_never_an_exception(params):
    from sim_bridge.bridge import Bridge
    from sim_bridge.clock import Clock
    link = FakeLink()
    b = Bridge(params, [link], Clock())

    def feed(m):
        link.out.clear()
        b.dispatch(link, from_gcs(m))
        return [(o.get_type(), getattr(o, "type", None), getattr(o, "text", "")) for o in link.out]

    out = feed(M.MAVLink_mission_count_message(1, 1, 5000, 0))
    assert ("MISSION_ACK", MS.NO_SPACE, "") in out and any("at most" in t for k, _, t in out if k == "STATUSTEXT")
    out = feed(M.MAVLink_mission_request_int_message(1, 1, 3, 0))
    assert ("MISSION_ACK", MS.INVALID_SEQUENCE, "") in out
    feed(M.MAVLink_mission_count_message(1, 1, 1, 0))
    out = feed(M.MAVLink_mission_item_int_message(1, 1, 0, 6, 16, 0, 1, math.nan, -5.0, 0, 0, 0, 0, 3.0, 0))
    assert ("MISSION_ACK", MS.INVALID_PARAM2, "") in out and any("acceptance" in t for _, _, t in out)
    out = feed(M.MAVLink_manual_control_message(1, 0, 0, 5000, 0, 0))
    assert any("z = 5000" in t for _, _, t in out) and b.bad["setpoint"] == 1
    # commands with garbage: DENIED with a STATUSTEXT (judged on arrival, as every command)
    m = from_gcs(M.MAVLink_command_long_message(1, 1, 192, 0, math.nan, 1, 0, math.nan, 123.0, 8.5, 500, ))
    link.out.clear()
    b.handle(link, m, 0.0)
    kinds = [(o.get_type(), getattr(o, "result", None)) for o in link.out]
    assert ("COMMAND_ACK", 2) in kinds and any("lat/lon" in getattr(o, "text", "") for o in link.out)
    # a valid upload through the bridge: MISSION_CURRENT and the ACK
    out = feed(M.MAVLink_mission_count_message(1, 1, 1, 0))
    out = feed(wp(0, 3, 3, 3))
    assert ("MISSION_ACK", MS.ACCEPTED, "") in out and any(k == "MISSION_CURRENT" for k, _, _ in out)


# The real PX4 SIH (docs/px4-fidelity.md): this mission (4 waypoints, a 10 m square at 3 m whose last corner
# is 5 m from home, then RTL), PX4's defaults, the same pymavlink script: last waypoint -> disarmed on the
# ground in 20.0, 24.0 and 21.0 s (return at 5-6 m over the cone, land from there, the land detector's
# 4.3 s, COM_DISARM_LAND's 2 s)
PX4_RTL_DONE_S = 21.7


def test_a_mission_then_rtl_near_home_lands_and_disarms_as_px4_does(tmp_path):
    """Given PX4's RTL and landing defaults (RTL_CONE_ANG 45, RTL_RETURN_ALT 30, RTL_LAND_DELAY 0,
    MPC_LAND_ALT1/ALT2/ALT3), when four waypoints near home and RTL are flown over UDP, then the
    vehicle returns no higher than the cone asks (6 m), is down and disarmed within 30 s of its last
    waypoint, within 25 % of the real PX4's time (sim-bridge before: a climb to 60 m, 89 s)."""
    from test_sim_px4_fidelity import Truth, start_vehicle, stop_vehicle
    from test_sim_px4_inner import SIH_AIRFRAME
    from mavctl.mavlink.simulator import free_udp_port
    speed = 8.0
    sih = tmp_path / "sih.toml"                                    # SIH's airframe, as the real PX4's
    sih.write_text(SIH_AIRFRAME)
    port, truth = free_udp_port(), Truth()
    proc = start_vehicle(port, truth, "--speed", f"{speed:g}", "--params", str(sih))
    gcs = pymavlink_mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190,
                                               dialect="common")
    try:
        assert gcs.wait_heartbeat(timeout=10)
        mav = gcs.mav
        reached = {}

        def recv(kinds, timeout=5.0):
            t_end = time.monotonic() + timeout
            while time.monotonic() < t_end:
                m = gcs.recv_match(blocking=True, timeout=0.2)
                if m is not None and m.get_type() == "MISSION_ITEM_REACHED" and truth.gt is not None:
                    reached.setdefault(m.seq, truth.gt[0])
                if m is not None and m.get_type() in kinds:
                    return m
            raise AssertionError(f"no {kinds}")

        items = [wp(0, 5, 0, 3), wp(1, 5, 10, 3), wp(2, -5, 10, 3), wp(3, -5, 0, 3), do_item(4, 20)]
        mav.mission_count_send(1, 1, len(items), 0)
        while True:
            m = recv(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"))
            if m.get_type() == "MISSION_ACK":
                break
            it = items[m.seq]
            mav.send(M.MAVLink_mission_item_int_message(1, 1, *[getattr(it, f) for f in it.fieldnames[2:]]))
        assert m.type == 0
        mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        assert recv(("COMMAND_ACK",)).result == 0
        mav.command_long_send(1, 1, 300, 0, 0, 0, 0, 0, 0, 0, 0)
        assert recv(("COMMAND_ACK",)).result == 0
        heights = []
        t_end = time.monotonic() + 90 / speed
        while time.monotonic() < t_end and not (3 in reached and truth.armed is False):
            try:
                recv(("HEARTBEAT",), timeout=0.5)
            except AssertionError:
                pass
            if 3 in reached and truth.gt is not None:
                heights.append(-truth.pos()[2])
        t_disarmed = truth.gt[0]
        done = t_disarmed - reached[3]
        print(f"\nlast waypoint -> disarmed {done:.1f} s (vehicle time), highest after it {max(heights):.2f} m; "
              f"the real PX4: {PX4_RTL_DONE_S} s")
        assert truth.armed is False and abs(truth.pos()[2]) < 0.1 and np.linalg.norm(truth.pos()[:2]) < 1.0
        assert max(heights) < 6.5                                  # the cone: 5 m out, 5 m up (PX4 5.2-6.2)
        assert done < 30.0 and abs(done / PX4_RTL_DONE_S - 1.0) <= 0.25, done
    finally:
        gcs.close()
        truth.close()
        stop_vehicle(proc)

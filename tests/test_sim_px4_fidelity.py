"""sim-bridge as a stand-in for PX4 SITL: what PX4 users' scripts rely on.

- Offboard admission as PX4's code has it (offboardCheck.cpp): one fresh
  setpoint is enough, one older than COM_OF_LOSS_T is not.
- SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT read as PX4's mavlink receiver
  reads them, flown by the vehicle's own PX4 position controller
  (mavctl.control.px4.Px4PositionControl).
- Takeoff settles at its target (the controller's velocity integrator).
- GLOBAL_POSITION_INT and AUTOPILOT_VERSION as PX4 sends them.

In process (no sockets, deterministic), then with real peers over UDP on
127.0.0.1 in real time: MAVSDK (native 4.x) flying takeoff, offboard position,
velocity NED and body, land; and a pymavlink script written the way PX4's
offboard documentation describes.  Heights and positions are judged on the
vehicle's ground truth (DEBUG_FLOAT_ARRAY "GT", docs/link.md), read on a
second link of the same vehicle.
"""

import asyncio
import math
import os
import socket
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

from mavctl import frames
from mavctl import params as mparams
from mavctl.control.px4 import Px4PositionControl, Px4PositionGains
from mavctl.mavlink.simulator import free_udp_port
from sim_bridge import streams as S
from sim_bridge.bridge import position_target
from sim_bridge.params import ParamTable
from sim_bridge.vehicle import (ACCEPTED, TEMPORARILY_REJECTED, Mode, SetpointError, SetpointKind, Vehicle,
                                decode_attitude_target, decode_position_target)

ROOT = os.path.join(os.path.dirname(__file__), "..")
M = S.mavlink
OFFBOARD = [1, 6, 0, 0, 0, 0, 0]
ARM = [1, 0, 0, 0, 0, 0, 0]
# type_mask of a position-only setpoint (PX4 docs / MAVSDK set_position_ned): ignore v, a, yaw rate
POS_ONLY = 8 | 16 | 32 | 64 | 128 | 256 | 2048
VEL_ONLY = 1 | 2 | 4 | 64 | 128 | 256 | 2048


@pytest.fixture(scope="module")
def params():
    return mparams.load(os.path.join(ROOT, "params/paper.toml"))


def make(params, **over):
    return Vehicle(params, ParamTable(over), 1)


def run(v, seconds, sp=None, every_s=0.05):
    """Advance; with sp, offer it every every_s (MAVSDK streams at 20 Hz)."""
    n = int(round(seconds * 1e6 / v.h_us))
    every = int(round(every_s * 1e6))
    for _ in range(n):
        if sp is not None and v.t_us % every == 0:
            v.offer_setpoint(sp)
        v.step()


def pos_sp(n, e, d, yaw=0.0):
    return decode_position_target(1, POS_ONLY, (n, e, d), (0, 0, 0), (0, 0, 0), yaw, 0.0)


def ned(v):
    return frames.flip(v.pos)


# ---------------------------------------------------------------- offboard admission (offboardCheck.cpp)
def test_one_setpoint_admits_offboard_and_an_old_one_does_not(params):
    v = make(params)
    assert v.command(176, OFFBOARD) == TEMPORARILY_REJECTED           # no setpoint ever
    v.offer_setpoint(decode_attitude_target(7, (1, 0, 0, 0), (0, 0, 0), 0.0))
    run(v, 0.2)
    assert v.command(176, OFFBOARD) == ACCEPTED and v.mode is Mode.OFFBOARD   # one, 0.2 s old
    assert v.command(400, ARM) == ACCEPTED                            # arming: a fresh setpoint
    v = make(params, COM_OF_LOSS_T=0.5)
    v.offer_setpoint(pos_sp(0, 0, -2))
    run(v, 0.49)
    assert v.command(176, OFFBOARD) == ACCEPTED                       # younger than COM_OF_LOSS_T
    v = make(params, COM_OF_LOSS_T=0.5)
    v.offer_setpoint(pos_sp(0, 0, -2))
    run(v, 0.5)
    assert v.command(176, OFFBOARD) == TEMPORARILY_REJECTED           # as old as COM_OF_LOSS_T: lost
    assert any("Offboard is currently not available" in t for _, t in v.events)


def test_offboard_is_lost_com_of_loss_t_after_the_last_setpoint(params):
    v = make(params, COM_OF_LOSS_T=0.3, COM_OBL_RC_ACT=5)
    v.offer_setpoint(pos_sp(0, 0, -1))
    assert v.command(176, OFFBOARD) == ACCEPTED and v.command(400, ARM) == ACCEPTED
    run(v, 0.29)
    assert v.mode is Mode.OFFBOARD
    run(v, 0.02)
    assert v.mode is Mode.AUTO_LOITER and v.failsafe == "offboard lost"


# ---------------------------------------------------------------- SET_POSITION_TARGET_* decoding
def test_type_mask_and_frames_as_px4_reads_them():
    sp = decode_position_target(1, POS_ONLY, (1, 2, -3), (9, 9, 9), (9, 9, 9), 0.5, 9.0)
    assert sp.kind is SetpointKind.TRAJECTORY
    np.testing.assert_allclose(sp.pos, [1, -2, 3])                      # NED -> paper (x N, y W, z up)
    assert np.all(np.isnan(sp.vel)) and np.all(np.isnan(sp.acc)) and math.isnan(sp.yaw_rate)
    assert sp.yaw == pytest.approx(-0.5)
    sp = decode_position_target(1, VEL_ONLY & ~2048 | 1024, (9, 9, 9), (1, -1, -0.5), (0, 0, 0), 9.0, 0.2)
    np.testing.assert_allclose(sp.vel, [1, 1, 0.5])
    assert np.all(np.isnan(sp.pos)) and math.isnan(sp.yaw) and sp.yaw_rate == pytest.approx(-0.2)
    # per-component bits; a NaN field is "not set" too (PX4_ISFINITE)
    sp = decode_position_target(1, 4 | 8 | 16 | 32 | 64 | 128 | 256 | 1024 | 2048, (1, math.nan, 7), (0,) * 3,
                                (0,) * 3, 0, 0)
    assert sp.pos[0] == 1 and math.isnan(sp.pos[1]) and math.isnan(sp.pos[2])
    # MAV_FRAME_BODY_NED: no position; velocity turned by the yaw only; vz as it is
    yaw = math.pi / 2
    sp = decode_position_target(8, 1 | 2 | 4 | 64 | 128 | 256 | 1024, (5, 5, 5), (1, 0, -0.3), (0,) * 3, 0, 0.1,
                                attitude_ned=(0.2, 0.1, yaw))
    assert np.all(np.isnan(sp.pos))
    np.testing.assert_allclose(frames.flip(sp.vel), [0, 1, -0.3], atol=1e-12)   # forward at yaw 90 deg = east
    # ... any velocity bit drops the whole velocity (PX4), the acceleration turns with the attitude
    sp = decode_position_target(8, 1 | 2 | 4 | 32 | 1024 | 2048, (0,) * 3, (1, 0, 0), (1, 0, 0), 0, 0,
                                attitude_ned=(0.0, 0.0, yaw))
    assert np.all(np.isnan(sp.vel))
    np.testing.assert_allclose(frames.flip(sp.acc), [0, 1, 0], atol=1e-12)
    # refused as PX4 refuses them, and garbage
    for frame, mask, p, why in [(7, POS_ONLY, (1, 1, 1), "frame 7"), (9, VEL_ONLY, (0,) * 3, "frame 9"),
                                (1, 0xFFF, (0,) * 3, "nothing set"), (1, 0b110111111111, (0,) * 3, "nothing set"),
                                (1, 1 | 2 | 4 | 8 | 16 | 32 | 512, (0,) * 3, "FORCE"),
                                (1, POS_ONLY, (math.inf, 0, 0), "pos"), (1, POS_ONLY, (1e6, 0, 0), "pos")]:
        with pytest.raises(SetpointError, match=why):
            decode_position_target(frame, mask, p, (0,) * 3, (1, 0, 0), 0, 0)
    with pytest.raises(SetpointError, match="vel"):
        decode_position_target(1, VEL_ONLY, (0,) * 3, (0, 1e3, 0), (0,) * 3, 0, 0)


def test_global_int_target_about_home(params):
    v = make(params)
    lat, lon = S.ned_to_global(10.0, -5.0)

    def msg(frame, alt, mask=POS_ONLY, lat_lon=(lat, lon)):
        return M.MAVLink_set_position_target_global_int_message(0, 1, 1, frame, mask, int(round(lat_lon[0] * 1e7)),
                                                                int(round(lat_lon[1] * 1e7)), alt, 0, 0, 0,
                                                                0, 0, 0, 0.3, 0)
    for frame, alt in ((5, v.home_alt_amsl + 4.0), (6, 4.0)):          # AMSL, above home
        sp = position_target(msg(frame, alt), v)
        np.testing.assert_allclose(frames.flip(sp.pos), [10.0, -5.0, -4.0], atol=0.02)
    assert S.global_to_ned(*S.ned_to_global(123.0, -45.0)) == pytest.approx((123.0, -45.0))
    with pytest.raises(SetpointError, match="terrain"):
        position_target(msg(11, 4.0), v)
    with pytest.raises(SetpointError, match="frame"):
        position_target(msg(1, 4.0), v)
    sp = position_target(msg(1, 0.0, mask=VEL_ONLY), v)               # no position: the frame does not matter
    assert np.all(np.isnan(sp.pos))


# ---------------------------------------------------------------- the position controller
def test_px4_core_reads_nan_as_not_set(params):
    veh = params.vehicle
    core = Px4PositionControl(Px4PositionGains.px4_defaults(), veh.mass_kg, veh.gravity_m_s2, veh.thrust_max_n, 1.0)
    z3, nan3 = np.zeros(3), np.full(3, math.nan)
    o = core.update(0.01, z3, z3, z3, 0.0, nan3, np.array([1.0, 0.0, 0.0]), nan3)      # velocity only
    np.testing.assert_allclose(o.vel_sp, [1, 0, 0])
    assert o.theta > 0.0        # eq. 3: theta > 0 tilts the thrust north (nose down: NED pitch < 0)
    assert core.vel_int[0] > 0.0 and core.vel_int[1] == core.vel_int[2] == 0.0
    core.reset()
    z_only = np.array([math.nan, math.nan, 1.0])
    assert core.update(0.01, z3, z3, z3, 0.0, z_only, nan3, nan3) is None             # z only: nothing in xy
    o = core.update(0.01, z3, z3, z3, 0.0, z_only, np.array([0.0, 0.0, math.nan]), nan3)   # + xy velocity 0
    assert o.vel_sp[2] == pytest.approx(1.0) and o.theta == 0.0 and o.phi == 0.0
    core.reset()
    o = core.update(0.01, z3, z3, z3, 0.0, nan3, nan3, np.array([0.5, 0.0, 0.0]))      # acceleration only
    np.testing.assert_allclose(o.acc_sp, [0.5, 0, 0])
    assert np.all(np.isnan(o.vel_sp)) and np.all(core.vel_int == 0.0)                 # the I term rests
    assert core.update(0.01, z3, z3, z3, 0.0, np.array([1.0, math.nan, 1.0]), nan3, nan3) is None   # x without y
    assert core.update(0.01, z3, z3, z3, 0.0, np.array([1.0, 1.0, math.nan]), nan3, nan3) is None   # no z at all


def test_takeoff_settles_at_its_target(params):
    """NAV_TAKEOFF to MIS_TAKEOFF_ALT 2.5 m: Takeoff then Hold at 2.5 m within
    0.05 m (the paper's scenario disturbance, 0.1 m/s^2 on z, moves it by
    about +-0.025 m); without the integrator it settled at 2.38 m."""
    v = make(params)
    assert v.command(400, ARM) == ACCEPTED and v.command(22, [math.nan] * 7) == ACCEPTED
    zs = []
    for k in range(int(20e6 / v.h_us)):
        v.step()
        if v.t >= 10.0 and k % 10 == 0:
            zs.append(v.pos[2])
    zs = np.array(zs)
    print(f"\ntakeoff to 2.5 m: z over 10..20 s mean {zs.mean():.4f}, {zs.min():.4f}..{zs.max():.4f} m")
    assert v.mode is Mode.AUTO_LOITER and any("Takeoff complete" in t for _, t in v.events)
    assert abs(zs.mean() - 2.5) < 0.01 and np.abs(zs - 2.5).max() < 0.05


def test_offboard_position_and_velocity_in_process(params):
    """MAVSDK's way, deterministic: one setpoint, OFFBOARD, arm; the vehicle
    leaves the ground because the setpoint is above it (PX4), flies there and
    holds; then a velocity setpoint; an axis left unset stops it (PX4's
    failsafe setpoint)."""
    v = make(params)
    sp = pos_sp(2.0, 1.0, -2.5, yaw=0.5)
    v.offer_setpoint(sp)
    assert v.command(176, OFFBOARD) == ACCEPTED and v.command(400, ARM) == ACCEPTED
    run(v, 12.0, sp)
    err = np.linalg.norm(ned(v) - [2.0, 1.0, -2.5])
    yaw = frames.flip(v.angles)[2]
    print(f"\noffboard position (2, 1, -2.5): error after 12 s {err:.3f} m, yaw {yaw:.3f} rad")
    assert err < 0.2 and abs(yaw - 0.5) < 0.02
    vel = decode_position_target(1, VEL_ONLY | 1024, (0,) * 3, (1.0, 0.0, 0.0), (0,) * 3, 0, 0)
    run(v, 4.0, vel)
    vn = frames.flip(v.vel)
    print(f"offboard velocity (1, 0, 0): {vn.round(3)} m/s")
    assert abs(vn[0] - 1.0) < 0.25 and abs(vn[1]) < 0.1 and abs(vn[2]) < 0.1     # PI overshoot (module doc)
    half = decode_position_target(1, 2 | 4 | 8 | 16 | 32 | 64 | 128 | 256 | 1024 | 2048, (5.0, 0, 0), (0,) * 3,
                                  (0,) * 3, 0, 0)          # x only: invalid (no y, no z)
    run(v, 3.0, half)
    assert np.linalg.norm(v.vel) < 0.15 and v.mode is Mode.OFFBOARD   # stop and wait


# ---------------------------------------------------------------- GLOBAL_POSITION_INT and AUTOPILOT_VERSION
def test_global_position_int_and_autopilot_version(params):
    v = make(params)
    assert S.DEFAULT_RATES_HZ[S.GLOBAL_POSITION_INT] == 50.0           # PX4's onboard link
    m = S.global_position_int(v)                                       # before any GPS sample: home
    assert (m.lat, m.lon) == (round(S.HOME_LAT_DEG * 1e7), round(S.HOME_LON_DEG * 1e7))
    assert m.alt == round(v.home_alt_amsl * 1000) and m.relative_alt == 0
    run(v, 1.5)
    assert v.last_fix is not None
    m = S.global_position_int(v)
    assert m.time_boot_ms == round(v.last_fix.t_sample * 1000) and m.relative_alt == 0
    caps = S.autopilot_version(v).capabilities
    for bit in (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT, M.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT, M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                M.MAV_PROTOCOL_CAPABILITY_FTP, M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED, M.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
                M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE, M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY):
        assert caps & bit, bit


# ================================================================ real peers
class Truth:
    """Listens on a second link of the vehicle (its API port) and keeps the
    ground truth (GT_POS, GT_VEL, GT_ATT, NED) and the heartbeats."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.mav = M.MAVLink(None)
        self.mav.robust_parsing = True
        self.gt = None                  # (t_s, pos, vel, att)
        self.track = None               # while recording (start_track): every GT position
        self.mode = None
        self.armed = None
        self.stop = False
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self):
        while not self.stop:
            try:
                data = self.sock.recv(65536)
            except OSError:                  # the timeout too
                continue
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "DEBUG_FLOAT_ARRAY" and m.name == "GT":
                    d = np.array(m.data[:9])
                    self.gt = (m.time_usec * 1e-6, d[0:3], d[3:6], d[6:9])
                    if self.track is not None:
                        self.track.append(d[0:3])
                elif m.get_type() == "HEARTBEAT":
                    self.mode, self.armed = m.custom_mode, bool(m.base_mode & 128)

    def pos(self):
        return self.gt[1].copy()

    def start_track(self):
        """Record every ground-truth position from now on (the vehicle's rate,
        not the test's polling, which a busy machine slows)."""
        self.track = []

    def end_track(self) -> np.ndarray:
        track, self.track = self.track, None
        return np.array(track)

    def vel(self):
        return self.gt[2].copy()

    def yaw(self):
        return float(self.gt[3][2])

    def close(self):
        self.stop = True
        self.thread.join(timeout=2)
        self.sock.close()


def start_vehicle(client_port: int, truth: Truth, *extra):
    """sim-bridge for a script that arms at once: ready at boot (--ready-after 0; extra may say otherwise)."""
    return subprocess.Popen([sys.executable, "-m", "sim_bridge", "--bind", "127.0.0.1:0", "--gcs-port",
                             str(client_port), "--api-bind", "127.0.0.1:0", "--api-port", str(truth.port), "-q",
                             "--ready-after", "0", *extra], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def stop_vehicle(proc):
    if proc.poll() is None:
        proc.terminate()
    out, err = proc.communicate(timeout=10)
    return proc.returncode, out, err


async def until(pred, timeout, what):
    t_end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.05)


async def mavsdk_flight(port: int, truth: Truth) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw, VelocityBodyYawspeed, VelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    seen = {}
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "no autopilot seen"
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

        async def mean_velocity():
            """The true velocity 7 s on, averaged over 1 s."""
            await asyncio.sleep(7.0)
            vs = []
            for _ in range(20):
                vs.append(truth.vel())
                await asyncio.sleep(0.05)
            return np.mean(vs, axis=0)

        async def first_position():
            async for p in tel.subscribe_position():
                return p
        seen["position"] = await asyncio.wait_for(first_position(), 10.0)
        await until(lambda: truth.gt is not None, 5.0, "ground truth")

        # takeoff and hold (MIS_TAKEOFF_ALT), as MAVSDK's takeoff_and_land example
        seen["takeoff_alt"] = await act.get_takeoff_altitude()
        await act.arm()
        await act.takeoff()
        await until(lambda: truth.mode == Mode.AUTO_LOITER.custom_mode and -truth.pos()[2] > 2.0, 20.0, "Hold")
        await asyncio.sleep(4.0)
        zs = []
        for _ in range(20):
            zs.append(-truth.pos()[2])
            await asyncio.sleep(0.05)
        seen["hover_z"] = np.array(zs)

        # offboard position NED: one setpoint, then start (MAVSDK's offboard_position_ned example)
        target = np.array([2.0, 1.0, -2.5])
        await off.set_position_ned(PositionNedYaw(*target, 0.0))
        await off.start()
        t0 = time.monotonic()
        for _ in range(40):                                    # the next HEARTBEAT says it
            seen["mode_offboard"] = await tel.flight_mode()
            if seen["mode_offboard"].name == "OFFBOARD":
                break
            await asyncio.sleep(0.1)
        await until(lambda: np.linalg.norm(truth.pos() - target) < 0.2, 20.0, "the position setpoint")
        seen["position_s"] = time.monotonic() - t0
        await asyncio.sleep(8.0)                               # past the overshoot (module doc)
        errs = []
        for _ in range(20):
            errs.append(np.linalg.norm(truth.pos() - target))
            await asyncio.sleep(0.05)
        seen["position_err"] = np.array(errs)

        # offboard velocity NED: 1 m/s north
        await off.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
        seen["vel_ned"] = await mean_velocity()

        # yaw to 90 deg (east), then body velocity: 1 m/s forward = east
        here = truth.pos()
        await off.set_position_ned(PositionNedYaw(here[0], here[1], -2.5, 90.0))
        await until(lambda: abs(truth.yaw() - math.pi / 2) < 0.05 and np.linalg.norm(truth.vel()) < 0.2, 15.0,
                    "the yaw of 90 deg")
        await off.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 0.0))
        seen["vel_body"] = await mean_velocity()
        # a body yaw rate
        y0 = truth.yaw()
        await off.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 30.0))
        await asyncio.sleep(3.0)
        seen["yaw_turned"] = (truth.yaw() - y0 + math.pi) % (2 * math.pi) - math.pi

        await off.stop()                                       # Hold
        await until(lambda: truth.mode == Mode.AUTO_LOITER.custom_mode, 5.0, "Hold after offboard")
        await act.land()
        await until(lambda: truth.armed is False, 20.0, "landed and disarmed")
        seen["landed_z"] = -truth.pos()[2]
    return seen


@pytest.fixture(scope="module")
def mavsdk_seen():
    pytest.importorskip("mavsdk")
    port, truth = free_udp_port(), Truth()
    proc = start_vehicle(port, truth)
    try:
        seen = asyncio.run(asyncio.wait_for(mavsdk_flight(port, truth), 120))
    finally:
        truth.close()
        code, out, err = stop_vehicle(proc)
    seen["exit"] = (code, out, err)
    return seen


@pytest.mark.network
def test_mavsdk_position_yields_home(mavsdk_seen):
    p = mavsdk_seen["position"]
    assert p.latitude_deg == pytest.approx(S.HOME_LAT_DEG, abs=1e-6)
    assert p.longitude_deg == pytest.approx(S.HOME_LON_DEG, abs=1e-6)
    assert p.relative_altitude_m == pytest.approx(0.0, abs=0.05)
    assert p.absolute_altitude_m == pytest.approx(Vehicle.home_alt_amsl, abs=0.05)


@pytest.mark.network
def test_mavsdk_takeoff_and_land(mavsdk_seen):
    z = mavsdk_seen["hover_z"]
    print(f"\nMAVSDK takeoff to {mavsdk_seen['takeoff_alt']:g} m: held at {z.mean():.3f} m "
          f"({z.min():.3f}..{z.max():.3f}); landed at {mavsdk_seen['landed_z']:.3f} m")
    assert mavsdk_seen["takeoff_alt"] == pytest.approx(2.5)
    assert np.abs(z - 2.5).max() < 0.2
    assert mavsdk_seen["landed_z"] < 0.05
    code, _, err = mavsdk_seen["exit"]
    assert code == 0 and "Traceback" not in err, err


@pytest.mark.network
def test_mavsdk_offboard_position_ned(mavsdk_seen):
    e = mavsdk_seen["position_err"]
    print(f"\nMAVSDK offboard position (2, 1, -2.5): within 0.2 m after {mavsdk_seen['position_s']:.1f} s, "
          f"then {e.mean():.3f} m (max {e.max():.3f})")
    assert mavsdk_seen["mode_offboard"].name == "OFFBOARD"
    assert mavsdk_seen["position_s"] < 15.0
    # 8 s after: the paper's disturbance (0.1 m/s^2 cos t on each axis) keeps it moving (measured: 0.034 m,
    # max 0.063 m, with PX4's gains; about 0.15 m with the softer ones [autopilot] replaced)
    assert e.mean() < 0.2 and e.max() < 0.3


@pytest.mark.network
def test_mavsdk_offboard_velocity_ned_and_body(mavsdk_seen):
    vn, vb = mavsdk_seen["vel_ned"], mavsdk_seen["vel_body"]
    print(f"\nMAVSDK velocity NED (1, 0, 0): {vn.round(3)}; body forward 1 m/s at yaw 90 deg: {vb.round(3)}; "
          f"30 deg/s for 3 s turned {math.degrees(mavsdk_seen['yaw_turned']):.1f} deg")
    # 7..8 s after the step: PX4's velocity PI (MPC_XY_VEL_P_ACC 1.8, PX4's) on the paper's slow airframe
    # is still 9-12 % over (measured 1.09 and 1.12 m/s); the disturbance adds +-0.08 m/s
    for v, want in ((vn, [1.0, 0.0, 0.0]), (vb, [0.0, 1.0, 0.0])):
        np.testing.assert_allclose(v, want, atol=0.25)
        assert np.linalg.norm(v - np.dot(v, want) * np.asarray(want)) < 0.15       # in the right direction
    # clockwise (NED yaw up), behind the integrated 90 deg: the paper's vehicle (I_zz 2.5 kg m^2, yaw torque
    # from k_M/k_T 0.05 m) needs about 1.5 s to reach 30 deg/s
    assert 25.0 < math.degrees(mavsdk_seen["yaw_turned"]) < 95.0


PX4_DOC_SCRIPT = textwrap.dedent('''
    """Offboard as PX4's documentation describes it: stream setpoints at more
    than 2 Hz, switch to OFFBOARD, arm, fly a position setpoint, land."""
    import sys
    import time
    from pymavlink import mavutil

    master = mavutil.mavlink_connection(sys.argv[1])
    master.wait_heartbeat(timeout=10)
    print("heartbeat from system", master.target_system, "component", master.target_component, flush=True)
    MASK = 0b110111111000                     # position only

    def setpoint(n, e, d):
        master.mav.set_position_target_local_ned_send(
            int(time.monotonic() * 1000) & 0xFFFFFFFF, master.target_system, master.target_component,
            mavutil.mavlink.MAV_FRAME_LOCAL_NED, MASK, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0)

    def stream(n, e, d, seconds):
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            setpoint(n, e, d)
            while master.recv_match(blocking=False) is not None:    # keep up with the telemetry
                pass
            time.sleep(0.05)                  # 20 Hz

    def command(cmd, *p):
        p = list(p) + [0] * (7 - len(p))
        master.mav.command_long_send(master.target_system, master.target_component, cmd, 0, *p)
        ack = master.recv_match(type="COMMAND_ACK", condition=f"COMMAND_ACK.command=={cmd}", blocking=True,
                                timeout=3)
        print("ack", cmd, ack.result if ack else None, flush=True)
        return ack is not None and ack.result == 0

    stream(0, 0, -2.0, 1.5)                   # "more than a second" of setpoints first
    assert command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
    assert command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    stream(0, 0, -2.0, 6.0)                   # take off to 2 m
    stream(1.5, 0.5, -2.0, 9.0)               # a position setpoint
    pos = master.messages["LOCAL_POSITION_NED"]
    print("at", round(pos.x, 2), round(pos.y, 2), round(pos.z, 2), flush=True)
    print("now", master.messages["ATTITUDE"].time_boot_ms, flush=True)
    assert command(mavutil.mavlink.MAV_CMD_NAV_LAND)
    t_end = time.monotonic() + 20
    while time.monotonic() < t_end:
        hb = master.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
        if hb is not None and not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
            print("disarmed", flush=True)
            break
    else:
        sys.exit("not disarmed")
''')


@pytest.mark.network
def test_pymavlink_script_after_px4s_offboard_docs(tmp_path):
    script = tmp_path / "px4_offboard.py"
    script.write_text(PX4_DOC_SCRIPT)
    port, truth = free_udp_port(), Truth()
    proc = start_vehicle(port, truth)
    track = []
    try:
        env = {k: val for k, val in os.environ.items() if k != "MAVLINK20"}       # pymavlink as it comes
        user = subprocess.Popen([sys.executable, str(script), f"udpin:127.0.0.1:{port}"], cwd=tmp_path, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        t_end = time.monotonic() + 60
        while user.poll() is None and time.monotonic() < t_end:
            if truth.gt is not None:
                track.append((truth.gt[0], *truth.pos()))
            time.sleep(0.05)
        if user.poll() is None:
            user.kill()
        out, err = user.communicate(timeout=10)
    finally:
        truth.close()
        code, _, verr = stop_vehicle(proc)
    print(out, err)
    track = np.array(track)
    assert user.returncode == 0, err
    assert "disarmed" in out
    t_now = int(next(line for line in out.splitlines() if line.startswith("now ")).split()[1]) / 1000
    at = track[np.argmin(np.abs(track[:, 0] - t_now)), 1:]              # ground truth then
    err = np.linalg.norm(at - [1.5, 0.5, -2.0])
    print(f"PX4-docs script: at {at.round(3)} for (1.5, 0.5, -2.0), {err:.3f} m off, 9 s after the setpoint; "
          f"highest {-track[:, 3].min():.2f} m")
    assert err < 0.3            # the paper's disturbance alone moves it by up to about 0.17 m
    assert 1.8 < -track[:, 3].min() < 2.3 and -track[-1, 3] < 0.05
    assert code == 0 and "Traceback" not in verr, verr

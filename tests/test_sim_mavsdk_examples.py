"""MAVSDK's own example flows against sim-bridge, with both Python APIs:
the classic asyncio one (`mavsdk-grpc`, import mavsdk_grpc, with its bundled
mavsdk_server) and the native 4.x binding (`mavsdk`).  They are the flows of
MAVSDK-Python's examples/ (takeoff_and_land, offboard_attitude,
offboard_position_ned, offboard_velocity_ned / _body, goto, mission with
return to launch, telemetry), written here with shorter waits; every step
is judged on the vehicle's ground truth (DEBUG_FLOAT_ARRAY "GT", read on the
vehicle's second link).

The vehicle runs in real time x SPEED (sim-bridge --speed): MAVSDK's own
timeouts are wall time and loose enough, and the flows take a third of the
time.  One vehicle and one session per API (module fixtures).
"""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path

import numpy as np
import pytest

from mavctl.mavlink.simulator import free_udp_port
from sim_bridge import streams as S
from sim_bridge.vehicle import Mode
from test_sim_px4_fidelity import Truth, start_vehicle, stop_vehicle

pytestmark = [pytest.mark.network, pytest.mark.slow]
ROOT = Path(__file__).resolve().parent.parent
SPEED = 3.0                     # vehicle time per wall second
CLOCK = None                    # or a vehicle clock, .now_s() in vehicle seconds, for a vehicle whose
                                # lockstep runs slower than SPEED on a busy machine (the real PX4)


def vnow() -> float:
    """Vehicle time, s (wall time x SPEED without CLOCK)."""
    return CLOCK.now_s() if CLOCK is not None else time.monotonic() * SPEED
HOLD = Mode.AUTO_LOITER.custom_mode


async def vsleep(s: float):
    """Sleep s seconds of vehicle time."""
    if CLOCK is None:
        return await asyncio.sleep(s / SPEED)
    end = CLOCK.now_s() + s
    while CLOCK.now_s() < end:
        await asyncio.sleep(0.01)


async def until(pred, timeout_vs, what):
    t_end = vnow() + timeout_vs
    while not pred():
        if vnow() > t_end:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.02)


class Api:
    """One MAVSDK API behind the examples' names: telemetry (first value of a
    stream), action, offboard, mission and their data types."""

    def __init__(self, kind: str):
        self.kind = kind

    async def connect(self, port: int):
        if self.kind == "grpc":
            from mavsdk_grpc import System
            from mavsdk_grpc import mission, offboard
            self.drone = System(port=free_tcp_port())           # its mavsdk_server's gRPC port
            await self.drone.connect(system_address=f"udpin://127.0.0.1:{port}")
            async for state in self.drone.core.connection_state():
                if state.is_connected:
                    break
            d = self.drone
            self.telemetry, self.action, self.offboard, self.mission = d.telemetry, d.action, d.offboard, d.mission
            self.param = d.param
        else:
            from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
            from mavsdk.asyncio.plugins.action import ActionAsync
            from mavsdk.asyncio.plugins.mission import MissionAsync
            from mavsdk.asyncio.plugins.offboard import OffboardAsync
            from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
            from mavsdk.plugins import mission, offboard
            self.sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
            await self.sdk.__aenter__()
            await self.sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await self.sdk.first_autopilot(timeout_s=10.0)
            assert system is not None, "no autopilot seen"
            self.telemetry, self.action = TelemetryAsync(system), ActionAsync(system)
            self.offboard, self.mission = OffboardAsync(system), MissionAsync(system)
            from mavsdk.asyncio.plugins.param import ParamAsync
            self.param = ParamAsync(system)
        self.types_offboard, self.types_mission = offboard, mission

    async def close(self):
        if self.kind == "grpc":
            self.drone._stop_mavsdk_server()
        else:
            await self.sdk.__aexit__(None, None, None)

    async def get(self, name: str):
        """The next value of a telemetry stream (classic: an async generator;
        native: subscribe_<name>)."""
        return await self.first(name, lambda v: True)

    async def first(self, name: str, pred):
        """The first value of a telemetry stream for which pred holds (the
        examples wait so for health: global position and home OK)."""
        gen = getattr(self.telemetry, name if self.kind == "grpc" else f"subscribe_{name}")()
        async for v in gen:
            if pred(v):
                return v

    async def mission_progress(self):
        gen = self.mission.mission_progress() if self.kind == "grpc" else self.mission.subscribe_mission_progress()
        async for p in gen:
            yield p

    def of(self, name, *a):
        return getattr(self.types_offboard, name)(*a)

    def waypoint(self, lat, lon, rel_alt, speed=3.0):
        MI = self.types_mission.MissionItem
        # all fourteen fields, in the order both APIs share (the classic one wants them all)
        return MI(lat, lon, rel_alt, speed, True, math.nan, math.nan, MI.CameraAction.NONE, math.nan, math.nan,
                  1.0, math.nan, math.nan, MI.VehicleAction.NONE)


def free_tcp_port() -> int:
    import socket
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    try:
        return s.getsockname()[1]
    finally:
        s.close()


async def mean_velocity(truth, after_s=9.0):
    """The true velocity, averaged over one second after after_s (vehicle time)."""
    await vsleep(after_s)
    vs = []
    for _ in range(10):
        vs.append(truth.vel())
        await vsleep(0.1)
    return np.mean(vs, axis=0)


def gt_roll(truth):
    return float(truth.gt[3][0])


async def flows(kind: str, port: int, truth: Truth, near_m: float = 0.3, climbed_m: float = 2.0) -> dict:
    """The examples' flows; a setpoint counts as reached once the true position
    is within near_m of it, a takeoff once Hold holds it above climbed_m (the
    real PX4 flies its estimate there, which is off the truth by EKF2's error:
    tests/test_px4_mavsdk_examples.py)."""
    seen: dict = {}
    api = Api(kind)
    await asyncio.wait_for(api.connect(port), 30)
    try:
        await until(lambda: truth.gt is not None, 10, "ground truth")
        # ---- telemetry (examples/telemetry.py and friends)
        # as the examples do before they arm: wait for the global position estimate and home
        seen["health"] = await asyncio.wait_for(
            api.first("health", lambda h: h.is_global_position_ok and h.is_home_position_ok), 10)
        for name in ("position", "attitude_euler", "battery", "flight_mode", "in_air", "landed_state", "home"):
            seen[name] = await asyncio.wait_for(api.get(name), 10)
        # ---- takeoff and land (examples/takeoff_and_land.py), the landing at the end
        await api.action.arm()
        await api.action.takeoff()
        await until(lambda: truth.mode == HOLD and -truth.pos()[2] > climbed_m, 20, "Hold after takeoff")
        await vsleep(4.0)
        seen["takeoff_z"] = -truth.pos()[2]
        seen["in_air_flying"] = await api.get("in_air")
        seen["landed_state_flying"] = await api.get("landed_state")
        seen["position_flying"] = await api.get("position")
        seen["gt_flying"] = truth.pos()
        # ---- offboard position NED (examples/offboard_position_ned.py: one setpoint, start, waypoints with yaw)
        here = truth.pos()
        await api.offboard.set_position_ned(api.of("PositionNedYaw", here[0], here[1], here[2], 0.0))
        await api.offboard.start()
        seen["mode_offboard"] = await api.get("flight_mode")
        pos_err, est_err = [], []
        for n, e, d, yaw in ((3.0, 0.0, -4.0, 90.0), (3.0, 3.0, -4.0, 90.0)):
            await api.offboard.set_position_ned(api.of("PositionNedYaw", n, e, d, yaw))
            await until(lambda: np.linalg.norm(truth.pos() - [n, e, d]) < near_m, 25, f"({n}, {e}, {d})")
            await vsleep(10.0)                                  # past the overshoot (PX4's velocity PI)
            errs = []
            for _ in range(10):
                errs.append(truth.pos() - [n, e, d])
                await vsleep(0.1)
            mean = np.mean(errs, axis=0)
            pos_err.append((float(np.linalg.norm(mean)), abs(truth.yaw() - math.radians(yaw)), mean.round(3).tolist()))
            est = (await api.get("position_velocity_ned")).position       # the vehicle's own estimate
            est_err.append(float(np.linalg.norm([est.north_m - n, est.east_m - e, est.down_m - d])))
        seen["position_ned"] = pos_err
        seen["position_ned_estimate"] = est_err
        # ---- offboard velocity NED (examples/offboard_velocity_ned.py)
        await api.offboard.set_velocity_ned(api.of("VelocityNedYaw", 1.0, 0.0, 0.0, 90.0))
        seen["velocity_ned"] = await mean_velocity(truth)
        await api.offboard.set_velocity_ned(api.of("VelocityNedYaw", 0.0, 0.0, 0.0, 90.0))
        await vsleep(4.0)
        # ---- offboard velocity body (examples/offboard_velocity_body.py): forward at yaw 90 = east
        await api.offboard.set_velocity_body(api.of("VelocityBodyYawspeed", 1.0, 0.0, 0.0, 0.0))
        seen["velocity_body"] = await mean_velocity(truth)
        await api.offboard.set_velocity_body(api.of("VelocityBodyYawspeed", 0.0, 0.0, 0.0, 0.0))
        await vsleep(4.0)
        # ---- offboard attitude (examples/offboard_attitude.py): roll 30 deg, then -30, at about hover thrust
        thr = 0.52                   # the paper's vehicle hovers at 0.5 (thrust-to-weight 2)
        rolls = []
        for roll in (30.0, -30.0, 0.0):
            # the paper's vehicle (I_xx 1.25 kg m^2, 2.2 rad/s^2 at most) needs about 1.5 s for a 60 deg swing
            await api.offboard.set_attitude(api.of("Attitude", roll, 0.0, 90.0, thr / math.cos(math.radians(roll))))
            await vsleep(2.0)
            got = []
            for _ in range(5):
                got.append(math.degrees(gt_roll(truth)))
                await vsleep(0.1)
            rolls.append(float(np.mean(got)))
        seen["attitude_roll"] = rolls
        here = truth.pos()
        await api.offboard.set_position_ned(api.of("PositionNedYaw", here[0], here[1], -4.0, 90.0))
        await vsleep(8.0)
        await api.offboard.stop()
        await until(lambda: truth.mode == HOLD, 5, "Hold after offboard")
        seen["mode_after_offboard"] = await api.get("flight_mode")
        # ---- goto (examples/goto.py) and a mission with RTL (examples/mission.py)
        await goto_and_mission(api, truth, seen, near_m, climbed_m)
        # ---- land
        await api.action.land()
        await until(lambda: truth.armed is False, 40, "landed and disarmed")
        seen["landed_z"] = -truth.pos()[2]
        seen["landed_state_end"] = await api.get("landed_state")
        seen["in_air_end"] = await api.get("in_air")
    finally:
        await api.close()
    return seen


async def goto_and_mission(api: Api, truth: Truth, seen: dict, near_m: float = 0.3,
                           climbed_m: float = 2.0) -> None:
    home = await api.get("home")
    lat, lon = S.ned_to_global(-4.0, 2.0)
    await api.action.goto_location(lat, lon, home.absolute_altitude_m + 5.0, 0.0)
    t0 = vnow()
    try:
        await until(lambda: np.linalg.norm(truth.pos() - [-4.0, 2.0, -5.0]) < near_m, 40, "the goto point")
    except AssertionError:
        pass                            # judged below, on the error 3 s later
    seen["goto_s"] = vnow() - t0
    await vsleep(3.0)
    seen["goto_err"] = float(np.linalg.norm(truth.pos() - [-4.0, 2.0, -5.0]))
    seen["goto_pos"] = truth.pos()
    est = (await api.get("position_velocity_ned")).position
    seen["goto_estimate"] = np.array([est.north_m, est.east_m, est.down_m])
    # four waypoints 5 m above home, then return to launch; PX4's RTL climbs
    # to RTL_RETURN_ALT (60 m by default) first: 10 m here, descending to 5 m
    await api.param.set_param_float("RTL_RETURN_ALT", 10.0)
    await api.param.set_param_float("RTL_DESCEND_ALT", 5.0)
    corners = [(5.0, 0.0), (5.0, 5.0), (0.0, 5.0), (0.0, 0.0)]
    items = [api.waypoint(*S.ned_to_global(n, e), 5.0) for n, e in corners]
    await api.mission.set_return_to_launch_after_mission(True)
    await api.mission.upload_mission(api.types_mission.MissionPlan(items))
    progress = []

    async def watch():
        async for p in api.mission_progress():
            progress.append((p.current, p.total, truth.pos()))
            if p.current == p.total:
                return
    watcher = asyncio.ensure_future(watch())
    truth.start_track()
    # the real PX4 denies Mission ("Switching to Mission is currently not
    # available") until its navigator has checked the new mission: ask again
    t_up = vnow()
    while True:
        try:
            await api.mission.start_mission()
            break
        except Exception as e:          # MissionError DENIED (both APIs)
            if "DENIED" not in str(e) or vnow() - t_up > 10:
                raise
            await vsleep(0.2)
    seen["mission_start_wait_s"] = vnow() - t_up
    t_end = vnow() + 90
    while not watcher.done() and vnow() < t_end:
        await asyncio.sleep(0.05)
    watcher.cancel()
    seen["mission_progress"] = [(c, t) for c, t, _ in progress]
    seen["mission_track"] = truth.end_track()
    seen["mission_corners"] = corners
    t_last = vnow()
    await until(lambda: truth.armed is False, 60, "RTL landed and disarmed")
    seen["rtl_s"] = vnow() - t_last                            # from the last waypoint to disarmed
    seen["rtl_landed_at"] = truth.pos()
    # landed by RTL: take off again so that the flow's own landing still has something to land
    await api.action.arm()
    await api.action.takeoff()
    await until(lambda: truth.mode == HOLD and -truth.pos()[2] > climbed_m, 20, "Hold after the second takeoff")


def _session(kind: str) -> dict:
    port, truth = free_udp_port(), Truth()
    proc = start_vehicle(port, truth, "--speed", str(SPEED))
    try:
        seen = asyncio.run(asyncio.wait_for(flows(kind, port, truth), 240))
    finally:
        truth.close()
        code, out, err = stop_vehicle(proc)
    seen["exit"] = (code, out, err)
    return seen


@pytest.fixture(scope="module", params=["grpc", "native"])
def seen(request):
    pytest.importorskip("mavsdk_grpc" if request.param == "grpc" else "mavsdk")
    return request.param, _session(request.param)


def test_telemetry(seen):
    kind, s = seen
    h = s["health"]
    print(f"\n{kind}: health {h}; battery {s['battery'].remaining_percent}; mode {s['flight_mode']}; "
          f"in air {s['in_air']}; landed state {s['landed_state']}")
    assert h.is_global_position_ok and h.is_home_position_ok and h.is_local_position_ok
    assert s["position"].latitude_deg == pytest.approx(S.HOME_LAT_DEG, abs=1e-6)
    assert s["position"].relative_altitude_m == pytest.approx(0.0, abs=0.05)
    assert abs(s["attitude_euler"].roll_deg) < 1.0
    assert s["battery"].remaining_percent > 0.5                   # a fraction in MAVSDK 2+, of a full battery
    assert s["flight_mode"].name == "HOLD"
    assert s["in_air"] is False and s["landed_state"].name == "ON_GROUND"
    assert s["in_air_flying"] is True and s["landed_state_flying"].name == "IN_AIR"
    assert s["position_flying"].relative_altitude_m == pytest.approx(-s["gt_flying"][2], abs=0.2)
    assert s["in_air_end"] is False and s["landed_state_end"].name == "ON_GROUND"
    code, _, err = s["exit"]
    assert code == 0 and "Traceback" not in err, err


def test_takeoff_and_land(seen):
    kind, s = seen
    print(f"\n{kind}: takeoff held at {s['takeoff_z']:.3f} m (MIS_TAKEOFF_ALT 2.5), landed at {s['landed_z']:.3f} m")
    assert abs(s["takeoff_z"] - 2.5) < 0.2 and s["landed_z"] < 0.05


def test_offboard_position_ned(seen):
    kind, s = seen
    print(f"\n{kind}: offboard position NED: (distance m, yaw error rad) {s['position_ned']}")
    assert s["mode_offboard"].name == "OFFBOARD" and s["mode_after_offboard"].name == "HOLD"
    for dist, yaw_err, _ in s["position_ned"]:
        assert dist < 0.3 and yaw_err < 0.05


def test_offboard_velocity_ned_and_body(seen):
    kind, s = seen
    vn, vb = s["velocity_ned"], s["velocity_body"]
    print(f"\n{kind}: velocity NED (1, 0, 0): {vn.round(3)}; body forward 1 m/s at yaw 90: {vb.round(3)}")
    np.testing.assert_allclose(vn, [1.0, 0.0, 0.0], atol=0.3)
    np.testing.assert_allclose(vb, [0.0, 1.0, 0.0], atol=0.3)


def test_offboard_attitude(seen):
    kind, s = seen
    print(f"\n{kind}: offboard attitude roll +-30 deg: {np.round(s['attitude_roll'], 2)} deg")
    r1, r2, r0 = s["attitude_roll"]
    assert abs(r1 - 30.0) < 3.0 and abs(r2 + 30.0) < 3.0 and abs(r0) < 3.0


def test_goto(seen):
    kind, s = seen
    print(f"\n{kind}: goto (-4, 2, -5): within 0.3 m after {s['goto_s']:.1f} s; 3 s later {s['goto_err']:.3f} m off")
    # 3 s after arrival the paper's sluggish airframe still swings about the
    # point: 0.24-0.31 m (classic API) and 0.14-0.20 m (native) over runs, the
    # same at the previous stop's commit; it holds within 0.15 m later on
    assert s["goto_err"] < 0.4


def test_mission_of_four_waypoints_with_rtl(seen):
    kind, s = seen
    prog = s["mission_progress"]
    print(f"\n{kind}: mission progress {prog}; RTL landed at {s['rtl_landed_at'].round(3)}, disarmed "
          f"{s['rtl_s']:.1f} s after the last waypoint (the real PX4: test_px4_mavsdk_examples.py)")
    assert prog and prog[-1][0] == prog[-1][1] == 4                # finished as MAVSDK counts it
    track = s["mission_track"]
    for n, e in s["mission_corners"]:                              # each waypoint passed within 1 m, 5 m up
        d = np.min(np.linalg.norm(track - [n, e, -5.0], axis=1))
        assert d < 1.0, (n, e, d)
    assert np.linalg.norm(s["rtl_landed_at"][:2]) < 0.5 and -s["rtl_landed_at"][2] < 0.05

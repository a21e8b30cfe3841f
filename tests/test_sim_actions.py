"""sim-bridge's actions as PX4 answers them: land, RTL (RTL_RETURN_ALT,
RTL_DESCEND_ALT, RTL_LAND_DELAY), hold, goto (DO_REPOSITION), DO_CHANGE_SPEED,
DO_SET_HOME (HOME_POSITION and GLOBAL_POSITION_INT follow it), the arm checks
with their STATUSTEXT reasons, and the manual modes on MANUAL_CONTROL
(Manual, Altitude, Position) with the manual-control-loss failsafe.

In process (deterministic, the Vehicle called directly), then over real UDP
on 127.0.0.1 with pymavlink: goto, change speed, set home, RTL and a joystick
script, judged on the vehicle's ground truth.
"""

import math
import os
import time

import numpy as np
import pytest

from mavctl import frames
from mavctl import params as mparams
from sim_bridge import streams as S
from sim_bridge.bridge import command_params
from sim_bridge.manual import StickError, decode_manual_control, manual_thrust
from sim_bridge.navigator import Smoother, stop_distance
from sim_bridge.params import ParamTable
from sim_bridge.vehicle import (ACCEPTED, DENIED, TEMPORARILY_REJECTED, UNSUPPORTED, Mode, Vehicle,
                                command_problem)

ROOT = os.path.join(os.path.dirname(__file__), "..")
M = S.mavlink
NAN = math.nan


@pytest.fixture(scope="module")
def params():
    return mparams.load(os.path.join(ROOT, "params/paper.toml"))


@pytest.fixture(scope="module")
def x500():
    """The realistic vehicle: the paper's (I = 1.25 kg m^2) turns so slowly that
    it overshoots a speed PX4's trajectory asks for (module doc of the goto test)."""
    return mparams.load(os.path.join(ROOT, "params/x500.toml"))


def make(params, **over):
    return Vehicle(params, ParamTable(over), 1)


def run(v, seconds, until=None, each=None):
    for k in range(int(round(seconds * 1e6 / v.h_us))):
        if each is not None:
            each(v, k)
        v.step()
        if until is not None and until(v):
            return True
    return False


def ned(v):
    return frames.flip(v.pos)


def airborne(params, alt=3.0, **over):
    v = make(params, MIS_TAKEOFF_ALT=alt, **over)
    assert v.command(400, [1]) == ACCEPTED and v.command(22, [NAN] * 7) == ACCEPTED
    assert run(v, 15.0, until=lambda v: v.mode is Mode.AUTO_LOITER)
    run(v, 2.0)
    return v


def said(v, text):
    return any(text in t for _, t in v.events)


# ---------------------------------------------------------------- RTL
def test_rtl_climbs_returns_descends_and_lands(params):
    """PX4's direct return (navigator rtl): below RTL_RETURN_ALT it climbs
    first over where it was, flies home at the cruise speed, descends to
    RTL_DESCEND_ALT, waits RTL_LAND_DELAY, lands and disarms."""
    v = airborne(params, RTL_RETURN_ALT=6.0, RTL_DESCEND_ALT=3.5, RTL_LAND_DELAY=1.0, MPC_XY_CRUISE=4.0)
    lat, lon = S.ned_to_global(12.0, -6.0)
    assert v.command(192, [NAN, 1, 0, NAN, lat, lon, v.home_alt_amsl + 3.0]) == ACCEPTED
    assert run(v, 20.0, until=lambda v: np.linalg.norm(ned(v)[:2] - [12, -6]) < 0.3 and np.linalg.norm(v.vel) < 0.2)
    assert v.command(20, []) == ACCEPTED and v.mode is Mode.AUTO_RTL
    trace, phases = [], {}

    def each(v, k):
        phases.setdefault(v.rtl.phase, v.t)
        if k % 20 == 0:
            trace.append((v.t, *ned(v)))
    run(v, 60.0, until=lambda v: not v.armed, each=each)
    tr = np.array(trace)
    up = -tr[:, 3]
    d_home = np.hypot(tr[:, 1], tr[:, 2])
    i_top = int(np.argmax(up > 6.0 - 0.8))                              # the climb done (NAV_MC_ALT_RAD)
    print(f"\nRTL: highest {up.max():.2f} m, left after the climb at {d_home[i_top]:.2f} m from home, "
          f"landed {d_home[-1]:.2f} m from home; phases {[t for _, t in v.events if t.startswith('RTL')]}")
    assert 6.0 - 0.8 <= up.max() <= 6.6
    assert d_home[i_top] > 12.5                                          # climbed before it went home
    assert np.hypot(*np.diff(tr[:, 1:3], axis=0).T).max() / 0.02 < 4.0 * 1.15       # at the cruise speed
    assert not v.armed and v.contact and d_home[-1] < 0.6
    assert list(phases) == ["climb", "return", "descend", "loiter", "land", "landed"]
    assert phases["land"] - phases["loiter"] >= 1.0                    # waited RTL_LAND_DELAY at RTL_DESCEND_ALT
    i_loiter = int(np.searchsorted(tr[:, 0], phases["loiter"]))
    assert abs(up[i_loiter] - 3.5) <= 0.8 + 0.05
    assert said(v, "RTL: land at destination") and said(v, "Landing detected") and said(v, "Disarmed by landing")


def test_rtl_near_home_returns_at_the_cones_height_and_lands_as_px4():
    """PX4's RTL::computeReturnAltitude (RTL_CONE_ANG 45, RTL_MIN_DIST 10, NAV_ACC_RAD 2, RTL_RETURN_ALT
    30) and FlightTaskAuto's land speed (MPC_LAND_ALT1 10, ALT2 5, ALT3 1; 1.5, 0.7, 0.3 m/s)."""
    from sim_bridge.navigator import Home, land_speed, return_height
    from sim_bridge.params import ParamTable as PT
    p, home = PT(), Home(47.4, 8.5, 488.0, local=np.zeros(3))
    h = lambda n, z: return_height(np.array([n, 0.0, z]), home, p)       # noqa: E731
    assert h(5.0, 3.0) == pytest.approx(5.0)          # the cone: 5 m out, 5 m up
    assert h(3.0, 1.0) == pytest.approx(4.0)          # at least twice NAV_ACC_RAD
    assert h(1.5, 0.5) == pytest.approx(3.0)          # within NAV_ACC_RAD: twice the distance
    assert h(1.5, 8.0) == pytest.approx(8.0)          # never down first
    assert h(12.0, 3.0) == 30.0 and h(12.0, 40.0) == 40.0      # beyond RTL_MIN_DIST: RTL_RETURN_ALT or higher
    p.set("RTL_CONE_ANG", 0)
    assert h(5.0, 3.0) == 30.0
    assert [land_speed(z, p) for z in (20.0, 10.0, 7.5, 5.0, 2.0, 0.5)] == pytest.approx([1.5, 1.5, 1.1, 0.7, 0.7, 0.3])


def test_rtl_above_return_alt_keeps_its_altitude_and_land_delay_minus_one_holds(params):
    v = airborne(params, alt=5.0, RTL_RETURN_ALT=2.0, RTL_DESCEND_ALT=1.5, RTL_LAND_DELAY=-1.0)
    lat, lon = S.ned_to_global(10.0, 0.0)
    v.command(192, [NAN, 1, 0, NAN, lat, lon, NAN])
    run(v, 12.0)
    assert v.command(20, []) == ACCEPTED
    zs = []
    run(v, 3.0, each=lambda v, k: zs.append(v.pos[2]))
    assert v.rtl.phase == "return" and np.abs(np.array(zs) - 5.0).max() < 0.3   # already higher: kept
    run(v, 25.0)
    assert v.armed and abs(v.pos[2] - 1.5) < 0.2 and v.mode is Mode.AUTO_RTL   # -1: loiters at RTL_DESCEND_ALT


# ---------------------------------------------------------------- goto, speed, home
def _brake(v, a, a_max, j_max, dt=1e-4):
    """Distance to rest braking as hard as a_max and j_max allow, by small steps:
    the deceleration ramped in (a ramped down first if > 0), then out once
    ramping it out loses the speed that is left."""
    x = 0.0
    while v > 0.0:
        out = a < 0.0 and v <= 0.5 * a * a / j_max
        a = min(a + j_max * dt, 0.0) if out else max(a - j_max * dt, -a_max)
        x, v = x + v * dt, v + a * dt
    return x


@pytest.mark.parametrize("v, a", [(3.0, 0.0), (0.5, 0.0), (2.0, 2.0), (2.0, -1.0), (0.3, -1.2)])
def test_stop_distance_is_the_jerk_limited_braking_curve(v, a):
    assert stop_distance(v, a, 3.0, 4.0) == pytest.approx(_brake(v, a, 3.0, 4.0), abs=2e-3)


@pytest.mark.parametrize("a_max, j_max", [(3.0, 4.0), (1.5, 1.5)])
def test_the_auto_trajectory_keeps_its_limits_and_ends_on_the_target(a_max, j_max):
    """PX4's auto-mode trajectory (navigator.Smoother): speed, acceleration and
    jerk within MPC_XY_CRUISE, MPC_ACC_HOR and MPC_JERK_AUTO on a 4.5 m goto,
    never more than 2 cm past the target, then on it and at rest (measured:
    0.8 % over the speed limit while it levels off at 2 m/s, 0 m past)."""
    s, dt, target = Smoother(), 0.01, np.array([-4.0, -2.0])
    s.reset([0.0, 0.0], [0.0, 0.0])
    way = target / np.linalg.norm(target)
    a_prev, past = np.zeros(2), 0.0
    for _ in range(1000):
        p, v, a = s.step(target, dt, 2.0, a_max, j_max)
        assert np.linalg.norm(v) <= 2.0 * 1.01 and np.linalg.norm(a) <= a_max + 1e-9   # (levelling off: 1 %)
        assert np.linalg.norm(a - a_prev) <= j_max * dt + 1e-9
        a_prev, past = a, max(past, float((p - target) @ way))
    assert past < 0.02
    assert np.array_equal(p, target) and not v.any() and not a.any()


def test_a_corner_turns_the_trajectory_within_its_jerk_limit():
    """A new target across the way at full speed (a mission's corner): the
    velocity across is stopped with the jerk limited too, each component of
    the acceleration (along and across) within MPC_ACC_HOR and changing at
    most at MPC_JERK_AUTO, and the setpoint ends on the new target at rest.
    (Before, the velocity across was taken out at MPC_ACC_HOR at once: the
    acceleration jumped by 1.5 m/s^2 in one step.)"""
    s, dt, a_max, j_max = Smoother(), 0.01, 1.5, 1.5
    s.reset([0.0, 0.0], [0.0, 0.0])
    a_prev, jumps, speeds, target = np.zeros(2), [], [], np.array([20.0, 0.0])
    for k in range(2500):
        if k == 500:
            target = np.array([12.0, 8.0])              # at 2 m/s along x: turn left
        p, v, a = s.step(target, dt, 2.0, a_max, j_max)
        assert np.linalg.norm(a) <= math.sqrt(2.0) * a_max + 1e-9
        jumps.append(float(np.linalg.norm(a - a_prev)))
        speeds.append(float(np.linalg.norm(v)))
        a_prev = a
    print(f"\ncorner: largest change of the acceleration in a step {max(jumps):.4f} m/s^2 "
          f"(jerk limit x dt = {j_max * dt:.4f}); top speed {max(speeds):.3f} m/s")
    assert max(speeds) < 2.0 * 1.05           # the new way's speed up while the old one's is taken out
    assert max(jumps) <= math.sqrt(2.0) * j_max * dt + 1e-9
    assert np.array_equal(p, target) and not v.any() and not a.any()


def test_hold_entered_at_speed_on_its_own_target_comes_back_to_it():
    """Hold after offboard at 1 m/s: the target is where the vehicle was, the
    setpoint starts there with the vehicle's velocity (no 0/0 for the way)."""
    s = Smoother()
    s.reset([1.0, 2.0], [1.0, 0.0])
    for _ in range(1000):
        p, v, a = s.step([1.0, 2.0], 0.01, 5.0, 3.0, 4.0)
        assert np.all(np.isfinite(p))
    assert np.array_equal(p, [1.0, 2.0]) and not v.any()


@pytest.mark.parametrize("inner, at_3s, at_6s", [("nftsmc", 0.3, 0.1), ("px4", 0.6, 0.1)])
def test_goto_on_the_x500_settles_as_px4s_does(x500, inner, at_3s, at_6s):
    """x500.toml's [autopilot] is PX4's defaults: a 4.5 m goto at the cruise
    speed with a 90 deg yaw turn, within 0.3 m in 3 s, 0.1 m three seconds
    later (with the softer gains and unlimited jerk it had before: 0.55 m,
    without the turn; d4..d6 = 0.1 cos t remain, which PX4 SITL lacks).
    Those figures are the paper's NFTSMC inner loop's; with PX4's (x500.toml's
    default since issue 25, slower: a 10 deg roll step rises in 0.3 s, not
    0.09) it is 0.49 m off at 3 s (0.71 m at 3.5 s, past the target) and
    0.04 m at 6 s."""
    v = airborne(x500, SIM_INNER_LOOP=0 if inner == "nftsmc" else 1)
    lat, lon = S.ned_to_global(-4.0, 2.0)
    m = M.MAVLink_command_int_message(1, 1, 5, 192, 0, 0, -1, 1, 0, 90.0, int(lat * 1e7), int(lon * 1e7),
                                      v.home_alt_amsl + 5.0)
    assert v.command(192, command_params(m, v.home.alt)) == ACCEPTED
    run(v, 3.0)
    assert np.linalg.norm(ned(v) - [-4, 2, -5]) < at_3s
    run(v, 3.0)
    assert np.linalg.norm(ned(v) - [-4, 2, -5]) < at_6s


@pytest.mark.parametrize("airframe", ["params", "x500"])
def test_goto_flies_there_in_hold_at_the_given_speed(airframe, request):
    """Both airframes, each with its [autopilot].  Measured: top speed 2.06
    m/s on the paper's, 2.03 on the x500.  The paper's, with its slow
    attitude loop, went to 3.2 m/s while the auto modes' trajectory had no
    jerk limit and PX4's 3 m/s^2 (navigator.Smoother)."""
    v = airborne(request.getfixturevalue(airframe))
    lat, lon = S.ned_to_global(10.0, 5.0)
    speeds = []
    # MAVSDK's goto_location: COMMAND_INT frame GLOBAL_INT, ground speed, CHANGE_MODE, yaw 90 (east)
    m = M.MAVLink_command_int_message(1, 1, 5, 192, 0, 0, 2.0, 1, 0, 90.0, int(lat * 1e7), int(lon * 1e7),
                                      v.home_alt_amsl + 4.0)
    assert v.command(192, command_params(m, v.home.alt)) == ACCEPTED and v.mode is Mode.AUTO_LOITER
    run(v, 20.0, each=lambda v, k: speeds.append(math.hypot(*v.vel[:2])) if k % 20 == 0 else None)
    p = ned(v)
    print(f"\ngoto (10, 5, -4) at 2 m/s: at {p.round(2)}, top speed {max(speeds):.2f} m/s")
    assert np.linalg.norm(p - [10, 5, -4]) < 0.3
    assert 1.8 < max(speeds) < 2.4
    assert abs(frames.flip(v.angles)[2] - math.pi / 2) < 0.05
    # NaN lat/lon: keep the position, change the altitude only (relative frame)
    m = M.MAVLink_command_int_message(1, 1, 6, 192, 0, 0, -1, 1, 0, NAN, 0x7FFFFFFF, 0x7FFFFFFF, 6.0)
    assert v.command(192, command_params(m, v.home.alt)) == ACCEPTED
    run(v, 10.0)
    assert np.linalg.norm(ned(v) - [10, 5, -6]) < 0.3


def test_goto_disarmed_is_ignored_and_garbage_denied(params):
    v = make(params)
    lat, lon = S.ned_to_global(10.0, 5.0)
    assert v.command(192, [NAN, 1, 0, NAN, lat, lon, 500.0]) == ACCEPTED    # PX4's navigator: only when armed
    assert np.linalg.norm(v.hold_pos) < 0.01
    for p, why in (([NAN, 1, 0, NAN, 95.0, lon, 500.0], "lat/lon"), ([NAN, 1, 0, NAN, lat, NAN, 500.0], "lat/lon"),
                   ([50.0, 1, 0, NAN, lat, lon, 500.0], "ground speed"), ([NAN, 1, 0, 999, lat, lon, 500], "yaw"),
                   ([NAN, 1, 0, NAN, lat, lon, math.inf], "infinite")):
        assert command_problem(192, p, v.home_alt_amsl) is not None and why in command_problem(192, p, 488.0)
        assert v.command(192, p) == DENIED and why in v.events[-1][1]


@pytest.mark.parametrize("inner, top", [("nftsmc", 1.7), ("px4", 1.85)])
def test_change_speed_sets_the_auto_modes_speed(x500, inner, top):
    """With PX4's inner loop (x500.toml's default since issue 25; the
    position loop sees a slower attitude) the top speed overshoots more:
    1.75 m/s for 1.5 (the NFTSMC: under 1.7)."""
    v = airborne(x500, MPC_XY_CRUISE=5.0, SIM_INNER_LOOP=0 if inner == "nftsmc" else 1)
    assert v.command(178, [1, 1.5, -1]) == ACCEPTED and v.cruise_speed() == 1.5
    lat, lon = S.ned_to_global(15.0, 0.0)
    v.command(192, [NAN, 1, 0, NAN, lat, lon, NAN])
    speeds = []
    run(v, 8.0, each=lambda v, k: speeds.append(math.hypot(*v.vel[:2])) if k % 20 == 0 else None)
    assert 1.3 < max(speeds) < top
    assert v.command(178, [1, -1, -1]) == ACCEPTED and v.cruise_speed() == 5.0     # -1: the default again
    assert v.command(178, [2, 1.0, -1]) == UNSUPPORTED                  # climb speed: not implemented
    assert v.command(178, [1, 99.0, -1]) == DENIED and "speed" in v.events[-1][1]
    assert v.command(178, [7, 1.0, -1]) == DENIED


@pytest.mark.parametrize("inner, top", [("nftsmc", 1.15), ("px4", 1.25)])
def test_speed_limits_are_px4s_params_and_cap_the_auto_modes(x500, inner, top):
    """MPC_XY_VEL_MAX caps the cruise (PX4's FlightTaskAuto) and a goto's
    speed, and is the position control's limit; MPC_Z_VEL_MAX_UP its climb
    rate; a PARAM_SET takes effect in flight.  With PX4's inner loop
    (x500.toml's default since issue 25) the top speed passes the 1 m/s
    limit by more: 1.18 m/s (the NFTSMC: under 1.15)."""
    v = airborne(x500, MPC_XY_CRUISE=5.0, MPC_XY_VEL_MAX=1.0, MPC_Z_VEL_MAX_UP=0.8,
                 SIM_INNER_LOOP=0 if inner == "nftsmc" else 1)
    assert v.cruise_speed() == 1.0 and v.pos_ctrl.gains.xy_vel_max == 1.0 and v.pos_ctrl.gains.z_vel_max_up == 0.8
    lat, lon = S.ned_to_global(12.0, 0.0)
    assert v.command(192, [3.0, 1, 0, NAN, lat, lon, v.home_alt_amsl + 7.0]) == ACCEPTED    # asks 3 m/s, 4 m up
    hor, up = [], []
    run(v, 6.0, each=lambda v, k: (hor.append(math.hypot(*v.vel[:2])), up.append(v.vel[2])) if k % 20 == 0 else None)
    print(f"\nMPC_XY_VEL_MAX 1, MPC_Z_VEL_MAX_UP 0.8: top {max(hor):.2f} m/s, climb {max(up):.2f} m/s")
    assert 0.8 < max(hor) < top and 0.6 < max(up) < 0.95
    v.p.set("MPC_XY_VEL_MAX", 12.0)
    assert v.cruise_speed() == 5.0 and v.pos_ctrl.gains.xy_vel_max == 12.0
    v.command(192, [NAN, 1, 0, NAN, *S.ned_to_global(-8.0, 0.0), NAN])
    hor = []
    run(v, 8.0, each=lambda v, k: hor.append(math.hypot(*v.vel[:2])) if k % 20 == 0 else None)
    assert max(hor) > 2.0


def test_set_home_moves_home_position_global_position_int_and_rtl(params):
    v = airborne(params, RTL_RETURN_ALT=3.0, RTL_DESCEND_ALT=2.0)
    h0 = S.home_position(v)
    assert (h0.latitude, h0.longitude, h0.altitude) == (round(47.397742e7), round(8.545594e7), 488000)
    lat, lon = S.ned_to_global(-8.0, 4.0)
    assert v.command(179, [0, 0, 0, 0, lat, lon, 490.0]) == ACCEPTED
    h = S.home_position(v)
    assert (h.latitude, h.longitude, h.altitude) == (round(lat * 1e7), round(lon * 1e7), 490000)
    assert (h.x, h.y, h.z) == pytest.approx((-8.0, 4.0, -2.0), abs=1e-6)
    run(v, 1.0)
    g = S.global_position_int(v)
    # relative_alt is above the new home (2 m higher than the old one), alt AMSL unchanged
    assert g.relative_alt == pytest.approx(g.alt - 490000, abs=2) and abs(g.alt - (488000 + 3000)) < 300
    assert v.command(20, []) == ACCEPTED
    run(v, 40.0, until=lambda v: not v.armed)
    p = ned(v)
    assert np.linalg.norm(p[:2] - [-8, 4]) < 0.6                        # RTL goes to the new home
    # param1 = 1: the current position
    assert v.command(179, [1, 0, 0, 0, NAN, NAN, NAN]) == ACCEPTED
    assert np.linalg.norm(v.home.local - v.pos) < 1e-9
    assert v.command(179, [0, 0, 0, 0, NAN, NAN, NAN]) == DENIED and "not given" in v.events[-1][1]
    assert v.command(179, [0, 0, 0, 0, 91.0, 8.5, 488.0]) == DENIED


def test_land_and_hold(params):
    v = airborne(params)
    assert v.command(176, [1, 4, 3]) == ACCEPTED                        # Hold again: stays
    p0 = ned(v)
    run(v, 3.0)
    assert np.linalg.norm(ned(v) - p0) < 0.15
    assert v.command(21, [NAN] * 7) == ACCEPTED and v.mode is Mode.AUTO_LAND
    assert run(v, 20.0, until=lambda v: not v.armed) and v.contact


# ---------------------------------------------------------------- arm checks
def test_arm_checks_say_why(params):
    v = make(params)
    assert v.command(176, [1, 1, 0]) == TEMPORARILY_REJECTED and said(v, "no manual control")     # Manual
    assert v.command(176, [1, 2, 0]) == TEMPORARILY_REJECTED                                       # Altitude
    assert v.command(176, [1, 4, 4]) == TEMPORARILY_REJECTED and said(v, "no mission")            # Mission
    v.offer_sticks(decode_manual_control(0, 0, 700, 0))
    assert v.command(176, [1, 1, 0]) == ACCEPTED and v.mode is Mode.MANUAL
    assert v.command(400, [1]) == TEMPORARILY_REJECTED and said(v, "throttle stick not low")
    v.offer_sticks(decode_manual_control(0, 0, 0, 0))
    assert v.command(400, [1]) == ACCEPTED
    v = make(params)
    v.offer_sticks(decode_manual_control(0, 0, 900, 0))
    assert v.command(176, [1, 3, 0]) == ACCEPTED
    assert v.command(400, [1]) == TEMPORARILY_REJECTED and said(v, "above centre")
    assert v.command(400, [1, 21196]) == ACCEPTED                      # forced
    # takeoff disarmed: PX4's commander accepts it (Takeoff mode, nothing flies until armed)
    v = make(params)
    assert v.command(22, [NAN] * 7) == ACCEPTED and v.mode is Mode.AUTO_TAKEOFF and not v.armed
    run(v, 1.0)
    assert v.contact
    # MANUAL_CONTROL refused when out of range; ignored with COM_RC_IN_MODE 0 (RC only) or 4
    with pytest.raises(StickError, match="z = 1200"):
        decode_manual_control(0, 0, 1200, 0)
    assert decode_manual_control(0x7FFF, 0x7FFF, 0x7FFF, 0x7FFF).throttle == 0.5       # unused axes: centred
    assert not make(params, COM_RC_IN_MODE=0).offer_sticks(decode_manual_control(0, 0, 500, 0))


# ---------------------------------------------------------------- manual modes
def armed_on_sticks(params, main_mode: int, **over):
    """A vehicle with centred sticks, in PX4 main mode main_mode (1 Manual,
    2 Altitude, 3 Position) and armed."""
    v = make(params, **over)
    v.offer_sticks(decode_manual_control(0, 0, 500, 0))
    assert v.command(176, [1, main_mode, 0]) == ACCEPTED and v.command(400, [1]) == ACCEPTED
    return v


def sticks_every(v, x=0, y=0, z=500, r=0, period_s=0.05):
    st = decode_manual_control(x, y, z, r)
    every = int(period_s * 1e6 / v.h_us)
    return lambda v, k: v.offer_sticks(st) if k % every == 0 else None


def test_position_mode_on_sticks(params):
    """Position: throttle up climbs, centred holds the altitude; pitch forward
    at half stick flies at half MPC_VEL_MANUAL north (yaw 0); centred it
    brakes and holds; yaw stick turns at MPC_MAN_Y_MAX x stick."""
    v = armed_on_sticks(params, 3, MPC_VEL_MANUAL=4.0)
    run(v, 3.0, each=sticks_every(v, z=1000))
    assert v.pos[2] > 3.0 and v.vel[2] > 2.5                            # full up: MPC_Z_VEL_MAX_UP 3 m/s
    run(v, 3.0, each=sticks_every(v))
    z_held = v.pos[2]
    run(v, 3.0, each=sticks_every(v))
    assert abs(v.pos[2] - z_held) < 0.1 and abs(v.vel[2]) < 0.1
    run(v, 6.0, each=sticks_every(v, x=500))
    vn = frames.flip(v.vel)
    print(f"\nposition mode, half stick forward: {vn.round(2)} m/s")
    assert abs(vn[0] - 0.5 * 4.0 * (0.5 - 0.1) / 0.9 / 0.5) < 0.4 and abs(vn[1]) < 0.2   # deadzone rescaled
    run(v, 9.0, each=sticks_every(v))
    hold = v.manual.xy_hold.copy()                                      # locked once it was slow
    off = []
    run(v, 3.0, each=lambda v, k: (sticks_every(v)(v, k), off.append(math.hypot(*(v.pos[:2] - hold)))))
    # the paper's disturbance (0.1 m/s^2 cos t on each axis) keeps it moving by some 0.2 m/s, 0.2 m
    print(f"position mode, centred: within {max(off):.2f} m of the held position")
    assert np.linalg.norm(v.vel) < 0.3 and max(off) < 0.4 and np.array_equal(hold, v.manual.xy_hold)
    y0 = frames.flip(v.angles)[2]
    run(v, 2.0, each=sticks_every(v, r=200))
    turned = math.degrees((frames.flip(v.angles)[2] - y0 + math.pi) % (2 * math.pi) - math.pi)
    rate = 150.0 * (0.2 - 0.1) / 0.9
    assert 0.5 * rate * 2 < turned < 1.1 * rate * 2                      # clockwise, lagging a little


def test_altitude_and_manual_mode_on_sticks(params):
    v = armed_on_sticks(params, 2)
    run(v, 2.0, each=sticks_every(v, z=800))
    run(v, 2.0, each=sticks_every(v))
    z0 = v.pos[2]
    assert z0 > 1.0
    run(v, 2.0, each=sticks_every(v, y=500))            # roll right: accelerates east, altitude kept
    vn = frames.flip(v.vel)
    assert vn[1] > 1.0 and abs(v.pos[2] - z0) < 0.3
    roll = frames.flip(v.angles)[0]
    assert roll > 0.05
    # Manual: the throttle is the thrust (centre = hover), the sticks the attitude
    assert abs(manual_thrust(0.5, 0.4) - 0.4) < 1e-12 and manual_thrust(1.0, 0.4) == 1.0
    v.offer_sticks(decode_manual_control(0, 0, 500, 0))
    assert v.command(176, [1, 1, 0]) == ACCEPTED and v.mode is Mode.MANUAL
    run(v, 1.0, each=sticks_every(v, x=300))
    theta_ned = frames.flip(v.angles)[1]
    assert abs(theta_ned + math.radians(35.0) * 0.3) < 0.05              # forward stick: nose down


def test_manual_control_loss_failsafe(params):
    v = armed_on_sticks(params, 3, COM_RC_LOSS_T=0.5, NAV_RCL_ACT=3)
    run(v, 3.0, each=sticks_every(v, z=900))
    run(v, 0.45)
    assert v.mode is Mode.POSCTL
    run(v, 0.1)
    assert v.mode is Mode.AUTO_LAND and v.failsafe == "manual control lost" and said(v, "manual control lost")
    v = armed_on_sticks(params, 2, COM_RC_LOSS_T=0.5)                   # NAV_RCL_ACT 2: Return
    run(v, 3.0, each=sticks_every(v, z=900))
    run(v, 1.0)
    assert v.mode is Mode.AUTO_RTL


# ---------------------------------------------------------------- over UDP, pymavlink
@pytest.mark.network
def test_actions_and_joystick_over_udp():
    """pymavlink: takeoff, goto (COMMAND_INT DO_REPOSITION), DO_CHANGE_SPEED,
    DO_SET_HOME (HOME_POSITION and GLOBAL_POSITION_INT follow), RTL to the
    new home; then a joystick script in Position mode."""
    from pymavlink import mavutil
    from mavctl.mavlink.simulator import free_udp_port
    from test_sim_px4_fidelity import Truth, start_vehicle, stop_vehicle
    port, truth = free_udp_port(), Truth()
    proc = start_vehicle(port, truth, "--speed", "3", "--param", "RTL_RETURN_ALT=4", "--param", "RTL_DESCEND_ALT=3")
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190,
                                     dialect="common")
    out = {}
    try:
        assert gcs.wait_heartbeat(timeout=10)
        mav = gcs.mav

        def cmd(c, *p, frame=None):
            if frame is None:
                mav.command_long_send(1, 1, c, 0, *(list(p) + [0] * (7 - len(p))))
            else:
                mav.command_int_send(1, 1, frame, c, 0, 0, *p)
            ack = gcs.recv_match(type="COMMAND_ACK", condition=f"COMMAND_ACK.command=={c}", blocking=True, timeout=3)
            return None if ack is None else ack.result

        def wait(pred, timeout, what):
            t_end = time.monotonic() + timeout
            while time.monotonic() < t_end:
                gcs.recv_match(blocking=True, timeout=0.1)
                if truth.gt is not None and pred():
                    return
            raise AssertionError(what)

        assert cmd(400, 1) == 0 and cmd(22, 0, 0, 0, NAN, NAN, NAN, NAN) == 0
        wait(lambda: truth.mode == Mode.AUTO_LOITER.custom_mode, 15, "takeoff")
        lat, lon = S.ned_to_global(8.0, 4.0)
        assert cmd(178, 1, 2.5, -1) == 0
        assert cmd(192, -1, 1, 0, NAN, int(lat * 1e7), int(lon * 1e7), 3.0, frame=6) == 0
        wait(lambda: np.linalg.norm(truth.pos() - [8, 4, -3]) < 0.3, 20, "the goto")
        out["goto"] = truth.pos()
        hlat, hlon = S.ned_to_global(2.0, 6.0)
        # COMMAND_INT (degE7): in COMMAND_LONG a float32 latitude is only good to some 0.2 m
        assert cmd(179, 0, 0, 0, 0, round(hlat * 1e7), round(hlon * 1e7), 489.0, frame=0) == 0
        hp = gcs.recv_match(type="HOME_POSITION", blocking=True, timeout=3)
        out["home"] = (hp.latitude, hp.longitude, hp.altitude)
        gp = gcs.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=3)
        out["rel_alt"] = (gp.alt - gp.relative_alt)
        assert cmd(20) == 0
        wait(lambda: truth.armed is False, 30, "RTL landed")
        out["rtl"] = truth.pos()
        # a joystick script: Position mode, sticks at 10 Hz
        sticks = (0, 0, 500, 0)

        def stick_for(seconds, x=0, y=0, z=500, r=0):
            t_end = time.monotonic() + seconds / 3.0                     # --speed 3
            while time.monotonic() < t_end:
                mav.manual_control_send(1, x, y, z, r, 0)
                gcs.recv_match(blocking=True, timeout=0.03)
        mav.manual_control_send(1, *sticks, 0)
        time.sleep(0.05)
        assert cmd(176, 1, 3, 0) == 0 and cmd(400, 1) == 0
        stick_for(3.0, z=1000)
        stick_for(2.0)
        out["stick_up"] = truth.pos()
        yaw = truth.yaw()
        stick_for(4.0, y=500)
        right = np.array([-math.sin(yaw), math.cos(yaw), 0.0])          # the heading frame's right, NED
        out["stick_right_vel"] = float(truth.vel() @ right)
        stick_for(6.0)
        out["stick_stop_vel"] = truth.vel()
        t_end = time.monotonic() + 15
        while time.monotonic() < t_end and truth.mode != Mode.AUTO_RTL.custom_mode:   # sticks stop: RC loss
            gcs.recv_match(blocking=True, timeout=0.1)
        out["rcl_mode"] = truth.mode
    finally:
        gcs.close()
        truth.close()
        code, _, err = stop_vehicle(proc)
    print("\n", {k: (np.round(v, 2).tolist() if isinstance(v, np.ndarray) else v) for k, v in out.items()})
    assert out["home"] == (round(hlat * 1e7), round(hlon * 1e7), 489000)
    assert abs(out["rel_alt"] - 489000) < 5
    assert np.linalg.norm(out["rtl"][:2] - [2, 6]) < 0.7 and -out["rtl"][2] < 0.1
    assert -out["stick_up"][2] > 3.0
    # half stick: MPC_VEL_MANUAL 10 m/s x (0.5 - 0.1) / 0.9 (deadzone) = 4.4 m/s, the PI overshooting by
    # up to some 30 % on the paper vehicle; centred 6 s later, braked
    assert 3.5 < out["stick_right_vel"] < 6.0 and np.linalg.norm(out["stick_stop_vel"]) < 0.5
    assert out["rcl_mode"] == Mode.AUTO_RTL.custom_mode
    assert code == 0 and "Traceback" not in err, err


def test_home_comes_from_the_params_file(tmp_path):
    f = tmp_path / "elsewhere.toml"
    f.write_text(f'extends = "{os.path.join(os.path.abspath(ROOT), "params/paper.toml")}"\n'
                 "[home]\nlat = -33.8688\nlon = 151.2093\nalt = 58.0\n")
    v = Vehicle(mparams.load(f), ParamTable(), 1)
    h = S.home_position(v)
    assert (h.latitude, h.longitude, h.altitude) == (-338688000, 1512093000, 58000)
    g = S.global_position_int(v)
    assert (g.lat, g.lon, g.alt, g.relative_alt) == (-338688000, 1512093000, 58000, 0)
    assert v.origin == (-33.8688, 151.2093, 58.0) and v.home_alt_amsl == 58.0

"""sim-bridge flies attitude setpoints with PX4's attitude and rate controllers.

- Which inner loop a profile gets: PX4's (mc_att_control + mc_rate_control,
  PX4's MC_* defaults) unless the params file says nftsmc (paper.toml, and
  the files that extend it); `--inner-loop` chooses either; torque setpoints
  bypass it.
- The pure laws (mavctl.control.px4_att): PX4's allocator scale, the
  attitude law's rate setpoint, the rate integrator's limits.
- Over real UDP (lockstep, so the flight is the same every run): a 10 deg
  roll step in SET_ATTITUDE_TARGET, on SIH's airframe, against the vehicle's
  ground truth, has the real PX4 SIH's rise time and overshoot
  (docs/px4-fidelity.md has the figures of both, measured with one script).
"""

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from mavctl import frames
from mavctl import params as mparams
from mavctl.control import px4_att
from mavctl.mavlink.simulator import free_udp_port
from sim_bridge.params import ParamTable
from sim_bridge.vehicle import InnerLoop, Px4Cascade, Vehicle, decode_attitude_target

ROOT = os.path.join(os.path.dirname(__file__), "..")

# The real PX4 SIH (../shared/px4-sih, PX4 main of July 2025), 10 deg roll steps in SET_ATTITUDE_TARGET
# at hover thrust, 12-14 steps, on SIH's true attitude (docs/px4-fidelity.md): the mean response's
# 10-90 % rise 0.296-0.323 s, t90 0.390-0.409 s, overshoot 0.5 % (100 Hz ULog truth) to 1.6 % (25 Hz
# HIL_STATE_QUATERNION); each step's own overshoot, mostly the hover jitter of SIH's noisy gyro, median
# 2.7 % (100 Hz truth; 3.3 % at 25 Hz).
PX4_RISE_S, PX4_T90_S, PX4_OVERSHOOT_MAX, PX4_EACH_MEDIAN = 0.31, 0.40, 0.016, 0.027

# SIH's airframe (SIH_* of airframe 10040) on x500_sitl.toml's world, without its plant errors and link
# latency (params/px4_sih.toml is to replace this)
SIH_AIRFRAME = f"""
extends = "{os.path.abspath(os.path.join(ROOT, 'params', 'x500_sitl.toml'))}"
[vehicle]
mass = 1.0
inertia = [0.025, 0.025, 0.03]
arm_length = 0.2828             # the roll lever SIH_L_ROLL 0.2 is arm / sqrt 2 (eq. 2)
k_thrust = 5e-6                 # 5 N per rotor at omega_max (SIH_T_MAX)
omega_max = 1000.0
k_torque = 1e-7                 # 0.1 N m per rotor (SIH_Q_MAX)
drag_lin = [1.0, 1.0, 1.0]      # SIH_KDV
drag_rot = [0.0884, 0.0884, 0.0884]   # SIH_KDW 0.025 N m s / arm
[plant]
motor_tau = 0.05                # SIH_T_TAU
mass_scale = 1.0
inertia_scale = [1.0, 1.0, 1.0]
drag_rot_scale = [1.0, 1.0, 1.0]
drag_lin_scale = [1.0, 1.0, 1.0]
[sensors]
# SIH's gyro: PX4's filtered rates (IMU_GYRO_CUTOFF 40 Hz) scatter by 0.09 rad/s in hover, the truth by
# 0.03; white noise of 0.15 rad/s at the inner loop's 250 Hz is 0.09 rad/s behind that filter
rate_noise = 0.15
[link]
latency = 0.0
jitter = 0.0
"""


def load(name):
    return mparams.load(os.path.join(ROOT, "params", name))


# ---------------------------------------------------------------- which inner loop
@pytest.mark.parametrize("name, kind", [("paper.toml", InnerLoop), ("sitl.toml", InnerLoop),
                                        ("x500.toml", Px4Cascade), ("x500_sitl.toml", Px4Cascade)])
def test_the_px4_like_profiles_fly_px4s_inner_loop(name, kind):
    assert isinstance(Vehicle(load(name), ParamTable(), 1).inner, kind)


def test_either_inner_loop_is_one_parameter_away():
    assert isinstance(Vehicle(load("x500.toml"), ParamTable({"SIM_INNER_LOOP": 0}), 1).inner, InnerLoop)
    assert isinstance(Vehicle(load("paper.toml"), ParamTable({"SIM_INNER_LOOP": 1}), 1).inner, Px4Cascade)
    v = Vehicle(load("x500.toml"), ParamTable(), 1)
    v.p.set("SIM_INNER_LOOP", 0)
    assert isinstance(v.inner, InnerLoop)


def test_the_cli_flag_leaves_the_choice_to_the_file_unless_given():
    from sim_bridge.cli import build_parser
    assert build_parser().parse_args(["--inner-loop", "nftsmc"]).inner_loop == "nftsmc"
    assert build_parser().parse_args([]).inner_loop is None


def test_px4s_mc_defaults_are_the_real_px4s():
    """As the PX4 of ../shared/px4-sih answers PARAM_REQUEST_READ (docs/px4-fidelity.md)."""
    p = ParamTable()
    assert (p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"], p["MC_YAW_WEIGHT"]) == pytest.approx((4.0, 4.0, 2.8, 0.4))
    assert (p["MC_ROLLRATE_P"], p["MC_ROLLRATE_I"], p["MC_ROLLRATE_D"], p["MC_ROLLRATE_K"]) == \
        pytest.approx((0.15, 0.2, 0.003, 1.0))
    assert (p["MC_YAWRATE_P"], p["MC_YAWRATE_I"], p["MC_YAWRATE_D"]) == pytest.approx((0.2, 0.1, 0.0))
    assert (p["MC_ROLLRATE_MAX"], p["MC_YAWRATE_MAX"], p["MC_RR_INT_LIM"]) == pytest.approx((220.0, 200.0, 0.3))
    assert (p["IMU_GYRO_CUTOFF"], p["IMU_DGYRO_CUTOFF"]) == pytest.approx((40.0, 20.0))


# ---------------------------------------------------------------- the pure laws
def test_px4s_allocator_scale_of_an_x_quad():
    """SIH's quad (4 x 5 N, roll lever 0.2 m, 0.1 N m per rotor): a unit roll torque moves each motor by
    1/sqrt 2, 4 x 0.707 x 5 N x 0.2 m = 2.83 N m; a unit yaw torque moves each by 1: 0.4 N m."""
    T, L, Q = 5.0, 0.2, 0.1
    B = np.array([[-L * T, L * T, L * T, -L * T], [L * T, -L * T, L * T, -L * T], [Q, Q, -Q, -Q], [T] * 4])
    assert px4_att.allocation_scale(B) == pytest.approx([2.0 * math.sqrt(2.0), 2.0 * math.sqrt(2.0), 0.4])


def test_the_attitude_law_asks_for_p_times_the_error_within_the_rate_limits():
    g = px4_att.Px4AttitudeGains()
    q = frames.euler_to_quat(0.0, 0.0, 0.3)
    sp = px4_att.attitude_rate_setpoint(q, frames.euler_to_quat(math.radians(10), 0.0, 0.3), g)
    assert sp[0] == pytest.approx(4.0 * 2.0 * math.sin(math.radians(5)), rel=1e-6) and abs(sp[1]) < 1e-9
    big = px4_att.attitude_rate_setpoint(q, frames.euler_to_quat(math.radians(170), 0.0, 0.3), g)
    assert big[0] == pytest.approx(math.radians(220.0))                   # MC_ROLLRATE_MAX
    # yaw is weighted: a 20 deg yaw error asks MC_YAW_P (2.8) times about the error, not more
    yaw = px4_att.attitude_rate_setpoint(q, frames.euler_to_quat(0.0, 0.0, 0.3 + math.radians(20)), g)
    assert yaw[2] == pytest.approx(2.8 / 0.4 * 2.0 * math.sin(0.4 * math.radians(20) / 2.0), rel=1e-6)


def test_the_rate_integrator_keeps_its_limit_and_stops_at_saturation():
    rc = px4_att.Px4RateControl(px4_att.Px4AttitudeGains())
    for _ in range(2000):
        rc.update(np.zeros(3), np.array([1.0, -1.0, 0.0]), np.zeros(3), 0.004)
    assert rc.integ[:2] == pytest.approx([0.3, -0.3])                      # MC_RR_INT_LIM, MC_PR_INT_LIM
    rc.reset()
    rc.set_saturation([True, False, False], [False, False, False])
    rc.update(np.zeros(3), np.array([1.0, 0.0, 0.0]), np.zeros(3), 0.004)
    assert rc.integ[0] == 0.0                                              # no further positive windup
    rc.update(np.zeros(3), np.array([-1.0, 0.0, 0.0]), np.zeros(3), 0.004)
    assert rc.integ[0] < 0.0                                               # unwinding is allowed


# ---------------------------------------------------------------- a roll step over UDP
def _roll_steps(params_path, extra=(), steps=8):
    """A lockstep flight over UDP: climb, hover, then `steps` 10 deg roll steps (0 -> 10 -> 0 ...) of
    1.5 s each in SET_ATTITUDE_TARGET at hover thrust (tilt-compensated, altitude held on the truth);
    returns ([(t, true roll)], [step times]) in vehicle time."""
    from pymavlink.dialects.v20 import common as mav2
    from pymavlink import mavutil
    port = free_udp_port()
    proc = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--params", params_path, "--lockstep",
                             "--bind", "127.0.0.1:0", "--gcs-port", str(port), "--api-port", "off", "-q",
                             "--ready-after", "0", *extra],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250, source_component=190,
                                       dialect="common")
        m.mav = mav2.MAVLink(m, srcSystem=250, srcComponent=190)
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=30)
        assert hb is not None, proc.stderr.read1().decode() if proc.poll() is not None else "no heartbeat"
        hover = 9.8 / 20.0
        state = {"t": 0.0, "z": 0.0, "vz": 0.0, "roll": 0.0}

        def send(roll, thrust):
            m.mav.set_attitude_target_send(0, 1, 1, 7, frames.euler_to_quat(roll, 0.0, 0.0), 0, 0, 0,
                                           min(max(thrust, 0.0), 1.0))

        def tick(roll, thrust):
            send(roll, thrust)
            t_next = state["t"] + 0.0099
            while True:
                msg = m.recv_match(type=["DEBUG_FLOAT_ARRAY", "ATTITUDE"], blocking=True, timeout=10)
                assert msg is not None, "the vehicle stopped"
                if msg.get_type() == "DEBUG_FLOAT_ARRAY" and msg.name == "GT":
                    state["z"], state["vz"], state["roll"] = msg.data[2], msg.data[5], msg.data[6]
                elif msg.get_type() == "ATTITUDE" and msg.time_boot_ms * 1e-3 >= t_next:
                    state["t"] = msg.time_boot_ms * 1e-3
                    return

        def command(cmd, *p):
            m.mav.command_long_send(1, 1, cmd, 0, *(list(p) + [0.0] * (7 - len(p))))
            ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
            assert ack is not None and ack.result == 0, ack

        send(0.0, 0.0)
        command(176, 1, 6, 0)
        command(400, 1)
        while state["t"] < 1.0:
            tick(0.0, hover * 1.3)
        trace, times, integ = [], [], 0.0
        schedule = [(2.5, 0.0)] + [(1.5, math.radians(10.0) * ((k + 1) % 2)) for k in range(steps)]
        for duration, roll in schedule:
            if duration == 1.5:
                times.append(state["t"])
            end = state["t"] + duration
            while state["t"] < end:
                ez = state["z"] + 3.0                       # NED, the truth: below 3 m is > 0
                integ += 0.05 * ez * 0.01
                tick(roll, (hover + integ + 0.08 * ez + 0.08 * state["vz"]) / math.cos(roll))
                trace.append((state["t"], state["roll"]))
        return trace, times
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def step_figures(trace, times, settle_s=1.0, window_s=1.45):
    """The mean response of the steps (each scaled by its own start and end), its 10-90 % rise, t90 and
    overshoot; and each step's overshoot."""
    t = np.array([x for x, _ in trace])
    r = np.array([y for _, y in trace])
    grid = np.arange(-0.2, window_s, 0.005)
    curves, each = [], []
    for t0 in times:
        m = (t >= t0 - 0.3) & (t <= t0 + window_s)
        tt, rr = t[m] - t0, r[m]
        a, b = rr[tt < 0].mean(), rr[tt > settle_s].mean()
        f = (rr - a) / (b - a)
        curves.append(np.interp(grid, tt, f))
        each.append(float(f[tt >= 0].max() - 1.0))
    f = np.mean(curves, 0)

    def cross(level):
        k = int(np.argmax((grid >= 0) & (f >= level)))
        return grid[k - 1] + (level - f[k - 1]) / (f[k] - f[k - 1]) * (grid[k] - grid[k - 1])
    return cross(0.9) - cross(0.1), cross(0.9), float(f[grid >= 0].max() - 1.0), each


def test_a_10_deg_roll_step_rises_and_overshoots_as_on_the_real_px4(tmp_path):
    """Given SIH's airframe and gyro noise and PX4's inner loop (the profile's default), when the
    client steps the roll setpoint by 10 deg at hover thrust, then the true roll's mean response
    rises (10-90 %) and reaches 90 % within 25 % of the real PX4's times and overshoots no more than
    the real PX4's, and the steps' own overshoot (median) is within 25 % of the real PX4's (measured:
    0.322 s, 0.411 s, 0.4 %, 2.3 %; the old behaviour, the paper's NFTSMC: 0.091 s, 0.136 s, 13.5 %)."""
    path = tmp_path / "sih.toml"
    path.write_text(SIH_AIRFRAME)
    trace, times = _roll_steps(str(path))
    rise, t90, over, each = step_figures(trace, times)
    assert abs(rise / PX4_RISE_S - 1.0) <= 0.25, rise
    assert abs(t90 / PX4_T90_S - 1.0) <= 0.25, t90
    assert -0.005 <= over <= PX4_OVERSHOOT_MAX, over
    assert abs(float(np.median(each)) / PX4_EACH_MEDIAN - 1.0) <= 0.25, each


def test_px4s_gains_are_tuned_in_flight_with_the_integrator_kept():
    v = Vehicle(load("x500.toml"), ParamTable({"MIS_TAKEOFF_ALT": 1.0}), 1)
    assert v.command(22, [0, 0, 0, 0, 0, 0, math.nan]) == 0 and v.command(400, [1, 0, 0, 0, 0, 0, 0]) == 0
    for _ in range(int(4.0 / v.h)):
        v.step()
    integ = v.inner.loop.rate_ctrl.integ.copy()
    v.p.set("MC_ROLLRATE_P", 0.1)
    v.p.set("MC_ROLLRATE_K", 2.0)
    assert v.inner.loop.rate_ctrl.kp[0] == pytest.approx(0.2)
    assert list(v.inner.loop.rate_ctrl.integ) == list(integ)
    for _ in range(int(2.0 / v.h)):
        v.step()
    assert v.pos[2] == pytest.approx(1.0, abs=0.2)


def test_torque_setpoints_bypass_px4s_inner_loop():
    """SET_ACTUATOR_CONTROL_TARGET reaches the rotors as it is, whichever loop flies attitude setpoints:
    a torque-level client (the paper's inner loop on its side) is not flown through PX4's."""
    from sim_bridge.vehicle import decode_actuator_target
    v = Vehicle(load("x500.toml"), ParamTable(), 1)
    assert isinstance(v.inner, Px4Cascade)
    sp = decode_actuator_target(0, [0.1, 0.0, 0.0, 0.6, 0, 0, 0, 0], v.torque_max)
    v.offer_setpoint(sp)
    assert v.command(176, [1, 6, 0]) == 0 and v.command(400, [1]) == 0
    asked = []
    real = v.world.command
    v.world.command = lambda U: asked.append(list(U)) or real(U)
    for _ in range(20):
        v.offer_setpoint(sp)
        v.step()
    assert asked and all(u[:3] == pytest.approx(list(sp.torque)) for u in asked)

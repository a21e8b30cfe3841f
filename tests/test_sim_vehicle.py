"""sim_bridge without sockets: the commander rules, setpoint decoding,
parameters, the unrolled RK4 and the FTP refusal."""

import math

import numpy as np
import pytest

from mavctl import frames
from mavctl import params as mparams
from sim_bridge.bridge import decode_param_value, ftp_reply
from mavctl.sim.model import Quadrotor, initial_state, paper_disturbance
from sim_bridge.params import ParamRefused, ParamTable
from sim_bridge.vehicle import (ACCEPTED, DENIED, TEMPORARILY_REJECTED, UNSUPPORTED, Mode, SetpointError,
                                SetpointKind, Vehicle, decode_actuator_target, decode_attitude_target)


@pytest.fixture(scope="module")
def params():
    return mparams.load("params/paper.toml")


def make(params, **over):
    return Vehicle(params, ParamTable(over), 1)


def run(v, seconds, sp=None):
    """Advance; with sp, offer it every 10 ms as a 100 Hz client would."""
    n = int(round(seconds * 1e6 / v.h_us))
    for k in range(n):
        if sp is not None and v.t_us % 10_000 == 0:
            v.offer_setpoint(sp)
        v.step()


HOVER = None


def level(thrust):
    return decode_attitude_target(7, (1.0, 0.0, 0.0, 0.0), (0, 0, 0), thrust)


def test_custom_mode_values_are_px4s():
    assert Mode.OFFBOARD.custom_mode == 393216
    assert Mode.AUTO_LOITER.custom_mode == 50593792
    assert Mode.AUTO_LAND.custom_mode == 100925440
    assert Mode.AUTO_TAKEOFF.custom_mode == 33816576
    assert Mode.POSCTL.custom_mode == 3 << 16


def test_offboard_refused_without_a_setpoint_and_accepted_with_one_fresh_setpoint(params):
    # PX4's offboardCheck.cpp: available while the last setpoint is younger than COM_OF_LOSS_T
    v = make(params)
    assert v.command(176, [1, 6, 0, 0, 0, 0, 0]) == TEMPORARILY_REJECTED
    assert any("Offboard" in t for _, t in v.events)
    v.offer_setpoint(level(0.0))
    run(v, 0.5)
    assert v.command(176, [1, 6, 0, 0, 0, 0, 0]) == ACCEPTED
    assert v.mode is Mode.OFFBOARD


def test_a_setpoint_older_than_com_of_loss_t_does_not_admit_offboard(params):
    v = make(params)
    v.offer_setpoint(level(0.0))
    run(v, 1.1)                                            # COM_OF_LOSS_T = 1 s
    assert v.command(176, [1, 6, 0, 0, 0, 0, 0]) == TEMPORARILY_REJECTED


@pytest.mark.parametrize("action,mode", [(0, Mode.POSCTL), (5, Mode.AUTO_LOITER), (4, Mode.AUTO_LAND)])
def test_offboard_loss_after_com_of_loss_t(params, action, mode):
    v = make(params, COM_OBL_RC_ACT=action, COM_OF_LOSS_T=0.5)
    run(v, 1.1, level(0.0))
    assert v.command(400, [1, 0, 0, 0, 0, 0, 0]) == ACCEPTED
    assert v.command(176, [1, 6, 0, 0, 0, 0, 0]) == ACCEPTED
    run(v, 0.45)
    assert v.mode is Mode.OFFBOARD
    run(v, 0.1)
    assert v.mode is mode and v.failsafe
    assert any("Failsafe" in t for _, t in v.events)


def test_arming_rules_and_auto_disarm(params):
    v = make(params, COM_DISARM_PRFLT=1.0)
    assert v.command(400, [1, 0, 0, 0, 0, 0, 0]) == ACCEPTED and v.armed
    run(v, 1.05)
    assert not v.armed                                    # no takeoff: auto-disarm
    assert v.command(400, [2, 0, 0, 0, 0, 0, 0]) == DENIED
    assert v.command(12345, [0] * 7) == UNSUPPORTED


def test_takeoff_hold_land_and_disarm_on_the_ground(params):
    v = make(params, MIS_TAKEOFF_ALT=1.0)
    assert v.command(22, [0, 0, 0, 0, 0, 0, math.nan]) == ACCEPTED
    assert v.command(400, [1, 0, 0, 0, 0, 0, 0]) == ACCEPTED
    run(v, 8.0)
    assert v.mode is Mode.AUTO_LOITER
    assert v.pos[2] == pytest.approx(1.0, abs=0.3)
    assert v.command(400, [0, 0, 0, 0, 0, 0, 0]) == TEMPORARILY_REJECTED    # in the air
    assert v.command(21, [0] * 7) == ACCEPTED
    run(v, 10.0)
    assert v.contact and not v.armed                     # landed, then COM_DISARM_LAND
    assert any("landed" in t for _, t in v.events)


def test_forced_disarm_in_the_air(params):
    v = make(params, MIS_TAKEOFF_ALT=1.0)
    v.command(22, [0] * 6 + [math.nan])
    v.command(400, [1, 0, 0, 0, 0, 0, 0])
    run(v, 3.0)
    assert not v.contact
    assert v.command(400, [0, 21196, 0, 0, 0, 0, 0]) == ACCEPTED and not v.armed


def test_ground_carries_a_disarmed_vehicle(params):
    v = make(params)
    run(v, 2.0)
    assert v.contact and v.pos[2] == 0.0 and np.all(v.angles == 0.0)


def test_type_mask_rules():
    q = frames.euler_to_quat(0.1, -0.2, 0.3)
    sp = decode_attitude_target(7, q, (0, 0, 0), 0.6)
    assert sp.kind is SetpointKind.ATTITUDE
    np.testing.assert_allclose(sp.angles, frames.flip((0.1, -0.2, 0.3)), atol=1e-12)
    sp = decode_attitude_target(128, q, (0.1, 0.2, 0.3), 0.4)
    assert sp.kind is SetpointKind.RATES and list(sp.rates_frd) == [0.1, 0.2, 0.3]
    sp = decode_attitude_target(128 | 4, q, (0.1, 0.2, 0.3), 0.4)
    assert list(sp.rates_frd) == [0.1, 0.2, 0.0]
    with pytest.raises(SetpointError):
        decode_attitude_target(128 | 1, q, (0, 0, 0), 0.4)
    assert decode_attitude_target(7 | 64, q, (0, 0, 0), 0.9, prev_thrust=0.3).thrust == 0.3
    assert decode_attitude_target(7 | 32, q, (0, 0, 0), 0.9, thrust_body=(0, 0, -0.7)).thrust == 0.7
    with pytest.raises(SetpointError):
        decode_attitude_target(7, (math.nan, 0, 0, 0), (0, 0, 0), 0.5)
    with pytest.raises(SetpointError):
        decode_attitude_target(7, (0, 0, 0, 0), (0, 0, 0), 0.5)


def test_actuator_normalisation(params):
    tmax = params.vehicle.torque_max_nm
    sp = decode_actuator_target(0, [0.5, -0.5, 0.25, 0.7], tmax)
    np.testing.assert_allclose(sp.torque, frames.flip(np.array([0.5, -0.5, 0.25]) * tmax))
    assert sp.thrust == 0.7
    with pytest.raises(SetpointError):
        decode_actuator_target(1, [0, 0, 0, 0.5], tmax)


def test_param_table_refuses_out_of_range_and_keeps_old_value():
    t = ParamTable()
    assert t["COM_OF_LOSS_T"] == 1.0
    with pytest.raises(ParamRefused):
        t.set("COM_OF_LOSS_T", -1.0)
    assert t["COM_OF_LOSS_T"] == 1.0
    with pytest.raises(ParamRefused):
        t.set("COM_OBL_RC_ACT", 2)                        # in range, not implemented
    t.set("COM_OBL_RC_ACT", 4)
    assert t.get_int("COM_OBL_RC_ACT") == 4
    with pytest.raises(ParamRefused):
        t.set("SIM_GPS_DLY_MIN", 2.0)                     # above the bound
    assert all(len(n) <= 16 for n in t.names)


def test_sensor_params_reach_the_world_at_once(params):
    v = make(params, SIM_GPS_VNOISE=0.05)
    assert v.gps.vel_noise == pytest.approx(0.05)
    reads = {"SIM_GPS_NOISE": lambda: v.gps.noise, "SIM_GPS_VNOISE": lambda: v.gps.vel_noise,
             "SIM_GPS_DROP": lambda: v.gps.dropout, "SIM_VEL_NOISE": lambda: v.world.vel_sensor.noise,
             "SIM_ACC_NOISE": lambda: v.world.accelerometer.noise}
    for name, value in (("SIM_GPS_NOISE", 0.03), ("SIM_GPS_VNOISE", 0.2), ("SIM_GPS_DROP", 0.1),
                        ("SIM_VEL_NOISE", 0.04), ("SIM_ACC_NOISE", 0.35)):
        v.p.set(name, value)
        assert reads[name]() == pytest.approx(value), name


def test_bytewise_int_param_is_understood():
    import struct
    v = struct.unpack("<f", struct.pack("<i", 4))[0]
    assert decode_param_value(v, 6) == 4.0
    assert decode_param_value(4.0, 6) == 4.0
    assert decode_param_value(0.7, 9) == pytest.approx(0.7)


def _generic_rk4(f, t, s, dt):
    k1 = f(t, s)
    k2 = f(t + dt / 2, [a + dt / 2 * b for a, b in zip(s, k1)])
    k3 = f(t + dt / 2, [a + dt / 2 * b for a, b in zip(s, k2)])
    k4 = f(t + dt, [a + dt * b for a, b in zip(s, k3)])
    return [a + dt / 6 * (p + 2 * q + 2 * r + w) for a, p, q, r, w in zip(s, k1, k2, k3, k4)]


def test_quadrotor_step_is_classic_rk4_over_eq1(params):
    q = Quadrotor(params.vehicle, paper_disturbance(0.1, 0.1))
    U = (0.1, -0.2, 0.05, 21.0)
    s = initial_state((0.2, -0.1, 1.0), yaw=0.4)
    s[1], s[3], s[7] = 0.2, -0.3, 0.5
    for t in (0.0, 0.37, 5.0):
        assert q.step(t, s, U, 1e-3) == _generic_rk4(lambda tt, ss: q.derivative(tt, ss, U), t, s, 1e-3)


def test_ftp_is_refused_with_file_not_found():
    req = [7, 0, 0, 4, 0, 0, 0, 0, 0, 0, 0, 0] + [0] * 239      # seq 7, OpenFileRO
    r = ftp_reply(req)
    assert (r[0] | r[1] << 8) == 8 and r[3] == 129 and r[5] == 4 and r[4] == 1 and r[12] == 10
    assert ftp_reply([1, 0, 0, 2] + [0] * 247)[3] == 128            # ResetSessions: ACK


def test_streams_of_one_rate_share_their_instants():
    # a client asking for ODOMETRY at its ATTITUDE rate at an arbitrary moment
    # must get both at the same instants (else its velocity is a random 0..10 ms old)
    from sim_bridge.streams import ATTITUDE, ODOMETRY, StreamSet
    st = StreamSet()
    for now in range(0, 44_000, 1000):                     # run 44 ms at 1 kHz
        st.due(now)
    st.set_interval(ODOMETRY, 10_000, 43_700)               # asked at 43.7 ms
    both = []
    for now in range(44_000, 100_000, 1000):
        due = st.due(now)
        if ATTITUDE in due or ODOMETRY in due:
            both.append((now, ATTITUDE in due, ODOMETRY in due))
    assert both and all(a and o for _, a, o in both), both


def test_the_inner_loops_gains_are_the_files_and_are_tuned_in_flight():
    """SIM_ATT_*, SIM_ADOB_L_* and SIM_ACF_* (paramdecl: the NFTSMC inner
    loop's keys): the params file's values unless set, a change reaches the
    loop in flight with its state kept, and a change that breaks a params
    file rule is refused with the old value kept.  (x500.toml flies PX4's inner loop by default:
    SIM_INNER_LOOP 0 asks for the NFTSMC.)"""
    x500 = mparams.load("params/x500.toml")
    v = Vehicle(x500, ParamTable(), 1)
    assert [v.p[f"SIM_ATT_K_{a}"] for a in "RPY"] == [15.0, 15.0, 10.0]          # x500.toml, not a default
    nftsmc = {"SIM_INNER_LOOP": 0}
    assert Vehicle(x500, ParamTable({"SIM_ATT_K_R": 9.0, **nftsmc}), 1).inner.law.g.K[0] == 9.0   # explicit wins
    v = Vehicle(x500, ParamTable({"MIS_TAKEOFF_ALT": 1.0, **nftsmc}), 1)
    assert v.command(22, [0, 0, 0, 0, 0, 0, math.nan]) == ACCEPTED
    assert v.command(400, [1, 0, 0, 0, 0, 0, 0]) == ACCEPTED
    run(v, 6.0)
    r, rd = list(v.inner.filter.r_floats()), list(v.inner.filter.rd)
    v.p.set("SIM_ATT_K_R", 9.0)
    v.p.set("SIM_ACF_OMEGA_P", 30.0)
    v.p.set("SIM_ACF_ZETA", 0.8)
    assert list(v.inner.law.g.K) == [9.0, 15.0, 10.0]
    assert list(v.inner.filter.w) == [40.0, 30.0, 40.0] and v.inner.filter.zeta == 0.8
    assert list(v.inner.filter.r_floats()) == r and list(v.inner.filter.rd) == rd     # the state carries over
    with pytest.raises(ParamRefused, match="attitude_dob.L"):
        v.p.set("SIM_ADOB_L_R", 500.0)                  # L dt >= 2 at 100 Hz: eq. 7's Euler step diverges
    assert v.p["SIM_ADOB_L_R"] == 20.0 and list(v.inner.dob.L) == [20.0, 20.0, 20.0]
    run(v, 3.0)
    assert v.mode is Mode.AUTO_LOITER and v.pos[2] == pytest.approx(1.0, abs=0.2)


def test_a_command_filter_given_new_gains_steps_as_a_new_one_would():
    from mavctl.control.filters import CommandFilter
    f = CommandFilter([5.0, 5.0, 5.0], 1.0)
    f.reset(np.zeros(3))
    f.update(0.01, np.ones(3))                          # fills the step cache for (dt, w)
    f.set_gains([5.0, 5.0, 5.0], 0.5)                   # the same w, another zeta: the cache must not answer
    g = CommandFilter([5.0, 5.0, 5.0], 0.5)
    g.reset(f.r, f.rd)
    for _ in range(20):
        a, b = f.update(0.01, np.ones(3)), g.update(0.01, np.ones(3))
    np.testing.assert_allclose(np.concatenate(a), np.concatenate(b), rtol=0, atol=1e-15)


def test_the_position_controller_takes_px4s_names_units_and_the_airframes_values():
    """[autopilot] of the params file is the vehicle's MPC_* defaults (PX4's
    names, MPC_TILTMAX_AIR in degrees as PX4 has it); a PARAM_SET reaches
    the controller at once, and --param wins over the file."""
    x500 = mparams.load("params/x500.toml")
    v = Vehicle(x500, ParamTable({}), 1)
    assert (v.p["MPC_XY_P"], v.p["MPC_XY_VEL_P_ACC"], v.p["MPC_Z_VEL_P_ACC"], v.p["MPC_TILTMAX_AIR"],
            v.p["MPC_ACC_HOR"], v.p["MPC_JERK_AUTO"]) == (0.95, 1.8, 4.0, 45.0, 3.0, 4.0)
    assert v.pos_ctrl.gains.tilt_max == pytest.approx(math.radians(45.0))
    v.p.set("MPC_TILTMAX_AIR", 30.0)
    assert v.pos_ctrl.gains.tilt_max == pytest.approx(math.radians(30.0))
    v.p.set("MPC_XY_VEL_I_ACC", 0.1)
    assert v.pos_ctrl.gains.xy_vel_i == 0.1 and v.pos_ctrl.gains.z_vel_i == 2.0      # PX4's MPC_Z_VEL_I_ACC
    with pytest.raises(ParamRefused):
        v.p.set("MPC_TILTMAX_AIR", 0.6)                    # radians: below PX4's 20 deg
    assert Vehicle(x500, ParamTable({"MPC_XY_P": 0.5}), 1).pos_ctrl.gains.xy_p == 0.5


def test_px4_takeoff_handling_spools_up_then_ramps_the_climb():
    """COM_SPOOLUP_TIME and MPC_TKO_RAMP_T at PX4's defaults (1 s, 3 s): on the ground for the
    spool-up, then the climb-speed limit ramps from zero thrust; PX4 SIH leaves the ground 3.4 s
    after ARM and reaches 2 m 7.2-9.1 s after NAV_TAKEOFF (docs/conformance.md).  At 0 (the
    default here) the takeoff begins at once."""
    sih = mparams.load("params/px4_sih.toml")

    def liftoff(**over):
        v = make(sih, MIS_TAKEOFF_ALT=2.5, **over)
        assert v.command(400, [1, 0, 0, 0, 0, 0, 0]) == ACCEPTED
        assert v.command(22, [0, 0, 0, math.nan, math.nan, math.nan, math.nan]) == ACCEPTED
        t_off = t_2m = None
        for _ in range(120):
            run(v, 0.1)
            t_off = t_off if t_off is not None or v.contact else v.t
            if t_2m is None and v.pos[2] >= 2.0:
                t_2m = v.t
        return t_off, t_2m

    off, two = liftoff(COM_SPOOLUP_TIME=1.0, MPC_TKO_RAMP_T=3.0)
    assert 2.5 <= off <= 4.0 and 6.0 <= two <= 10.0, (off, two)
    off0, two0 = liftoff()
    assert off0 <= 0.5 and two0 <= 4.0, (off0, two0)

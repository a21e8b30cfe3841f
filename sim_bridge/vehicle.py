"""The simulated PX4 vehicle: eq. 1 with ground contact, the delayed GPS, an
inner loop for attitude and rate setpoints, PX4's position controller
(mavctl.control.px4.Px4PositionControl) for the hold, takeoff and land modes
and for offboard position / velocity / acceleration setpoints, and PX4's
commander rules (modes, arming, offboard admission and failsafe,
auto-disarm).

Pure: no sockets, no clock.  Time is the vehicle's boot clock, an integer
number of microseconds advanced one physics step at a time by step().
Commands and setpoints come in as plain values; what a ground station should
be told (STATUSTEXT) is queued in `events`.

State is kept in the paper's frame (eq. 1: x north, y west, z up, Euler
angles phi, theta, psi); MAVLink quantities are converted with
mavctl.frames only.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, replace

import numpy as np

from mavctl import frames
from mavctl.control.cascade import InnerLoop, kind as controller_kind
from mavctl.control import px4_att
from mavctl.control.mixer import Mixer
from mavctl.control.px4 import Px4PositionControl, Px4PositionGains, lowpass_derivative
from mavctl.control.util import wrap_pi
from mavctl.paramdecl import floats3
from mavctl.params import rule_problems
from mavctl.sim.model import PSI, X, Y
from mavctl.sim.sensors import DelayKind, DelayModel, EstimatorKind, PositionEstimate
from mavctl.sim.world import World

from . import mission as MS
from .manual import RC_IN_JOYSTICK, ManualModes, Sticks
from .navigator import RTL_LAND, Home, MissionRun, Rtl, Smoother, Target, land_speed, to_global, to_local
from .params import INNER_PX4, OBL_HOLD, OBL_LAND, OBL_POSCTL, ParamRefused, ParamTable, overrides_from_params

log = logging.getLogger("sim_bridge.vehicle")

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_SEVERITY
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6
# MAV_CMD handled by the vehicle itself
CMD_NAV_LAND, CMD_NAV_TAKEOFF, CMD_DO_SET_MODE, CMD_ARM_DISARM = 21, 22, 176, 400
CMD_NAV_RTL, CMD_DO_CHANGE_SPEED, CMD_DO_SET_HOME, CMD_DO_REPOSITION = 20, 178, 179, 192
CMD_DO_PAUSE_CONTINUE, CMD_DO_SET_MISSION_CURRENT, CMD_MISSION_START = 193, 224, 300
REPOSITION_CHANGE_MODE = 1          # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE (param2 of DO_REPOSITION)
FORCE_MAGIC = 21196
# MAV_LANDED_STATE
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4
# type_mask bits of SET_ATTITUDE_TARGET (SPEC.md 3)
TM_ROLL_RATE, TM_PITCH_RATE, TM_YAW_RATE = 1, 2, 4
TM_RATES = TM_ROLL_RATE | TM_PITCH_RATE | TM_YAW_RATE
TM_THRUST_BODY, TM_THRUST, TM_ATTITUDE = 32, 64, 128

# bounds of a setpoint: PX4's largest MC_*RATE_MAX is 1800 deg/s; q must be a
# unit quaternion (MAVLink), within float32 rounding and a client's care
RATE_MAX_RAD_S = math.radians(1800.0)
Q_NORM_TOL = 0.1
# the params file keys of the NFTSMC inner loop that the PARAM table tunes in flight (SIM_ATT_*, ...)
INNER_KEYS = frozenset(("attitude.lambda", "attitude.K", "attitude.eta", "attitude_dob.L", "command_filter.omega",
                        "command_filter.zeta", "command_filter.noise_budget", "command_filter.omega_min"))
# bounds of a NAV_TAKEOFF / NAV_LAND position (AMSL; nothing flies below the Dead Sea shore)
ALT_MIN_AMSL_M = -1000.0
TAKEOFF_MAX_ABOVE_HOME_M = 1000.0
COMMAND_NAMES = {CMD_NAV_LAND: "NAV_LAND", CMD_NAV_TAKEOFF: "NAV_TAKEOFF", CMD_DO_SET_MODE: "DO_SET_MODE",
                 CMD_ARM_DISARM: "ARM_DISARM", CMD_NAV_RTL: "NAV_RTL", CMD_DO_CHANGE_SPEED: "DO_CHANGE_SPEED",
                 CMD_DO_SET_HOME: "DO_SET_HOME", CMD_DO_REPOSITION: "DO_REPOSITION",
                 CMD_DO_PAUSE_CONTINUE: "DO_PAUSE_CONTINUE", CMD_DO_SET_MISSION_CURRENT: "SET_MISSION_CURRENT",
                 CMD_MISSION_START: "MISSION_START"}
SPEED_MAX_M_S = 20.0        # DO_CHANGE_SPEED / DO_REPOSITION: PX4's largest MPC_XY_VEL_MAX

LOGIC_PERIOD_US = 10_000    # commander and internal position controller: 100 Hz
# PX4's land detector on SIH (docs/px4-fidelity.md): ground contact 2.3 s after touchdown (the
# landing's thrust winding down), then maybe landed and landed LNDMC_TRIG_TIME apart; the auto
# disarm's COM_DISARM_LAND counts from landed: 6.3 s from touchdown to disarmed, as measured
PX4_GROUND_CONTACT_S = 2.3

# SET_POSITION_TARGET_* type_mask bits (MAVLink POSITION_TARGET_TYPEMASK)
PT_X, PT_Y, PT_Z, PT_VX, PT_VY, PT_VZ, PT_AX, PT_AY, PT_AZ, PT_FORCE, PT_YAW, PT_YAW_RATE = (1 << i for i in range(12))
PT_POS, PT_VEL, PT_ACC = PT_X | PT_Y | PT_Z, PT_VX | PT_VY | PT_VZ, PT_AX | PT_AY | PT_AZ
FRAME_LOCAL_NED, FRAME_BODY_NED = 1, 8       # MAV_FRAME: the two PX4 takes for SET_POSITION_TARGET_LOCAL_NED
# bounds of a position-target field (garbage beyond: PX4 would fly it, we refuse it)
POS_MAX_M, VEL_MAX_M_S, ACC_MAX_M_S2 = 100_000.0, 100.0, 100.0
# PX4 position-control figures the PARAM table does not have (yet): PX4's defaults
PX4_POS = Px4PositionGains.px4_defaults()   # the tilt margin and the derivative filter (no PARAM)
MPC_THR_MIN = 0.12          # lowest collective thrust, fraction of the maximum


class Mode(enum.Enum):
    """PX4 modes as (main, sub); custom_mode = main << 16 | sub << 24 (SPEC.md 3)."""
    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)
    AUTO_MISSION = (4, 4)
    AUTO_RTL = (4, 5)
    AUTO_LAND = (4, 6)
    ACRO = (5, 0)
    OFFBOARD = (6, 0)
    STABILIZED = (7, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return main << 16 | sub << 24

    @property
    def label(self) -> str:
        return self.name.replace("_", ".")


SUPPORTED_MODES = (Mode.OFFBOARD, Mode.POSCTL, Mode.AUTO_LOITER, Mode.AUTO_LAND, Mode.AUTO_TAKEOFF,
                   Mode.AUTO_RTL, Mode.AUTO_MISSION, Mode.MANUAL, Mode.STABILIZED, Mode.ALTCTL)
POSITION_MODES = (Mode.POSCTL, Mode.AUTO_LOITER, Mode.AUTO_LAND, Mode.AUTO_TAKEOFF, Mode.AUTO_RTL, Mode.AUTO_MISSION,
                  Mode.ALTCTL)
# the modes flown on MANUAL_CONTROL (sim_bridge.manual); the first two need it to be selected
STICK_MODES = (Mode.MANUAL, Mode.STABILIZED, Mode.ALTCTL, Mode.POSCTL)
NEEDS_STICKS = (Mode.MANUAL, Mode.STABILIZED, Mode.ALTCTL)
NAV_RCL_HOLD, NAV_RCL_RTL, NAV_RCL_LAND = 1, 2, 3
AUTO_MODES = (Mode.AUTO_LOITER, Mode.AUTO_TAKEOFF, Mode.AUTO_LAND, Mode.AUTO_RTL, Mode.AUTO_MISSION)


def mode_from_main_sub(main: float, sub: float) -> Mode | None:
    """DO_SET_MODE param2/param3 -> Mode.  PX4 ignores the sub mode outside AUTO."""
    try:
        m = int(main)
        s = int(sub) if m == 4 else 0
    except (ValueError, OverflowError):
        return None
    for mode in Mode:
        if mode.value == (m, s):
            return mode
    return None


class SetpointKind(enum.Enum):
    NONE = "none"
    ATTITUDE = "attitude"       # angles + thrust
    RATES = "rates"             # body rates + thrust
    ACTUATOR = "actuator"       # normalised torques + thrust, applied directly
    TRAJECTORY = "trajectory"   # position / velocity / acceleration + yaw: the vehicle's position controller


@dataclass(frozen=True)
class Setpoint:
    kind: SetpointKind
    angles: np.ndarray | None = None       # paper frame phi, theta, psi (rad)
    rates_frd: np.ndarray | None = None    # body rates FRD (rad/s); None entries = hold 0
    thrust: float = 0.0                    # normalised 0..1 (1 = thrust_max_n)
    torque: np.ndarray | None = None       # paper frame U1..U3 (N m), ACTUATOR only
    # TRAJECTORY only, paper frame, NaN = not set (PX4's trajectory_setpoint)
    pos: np.ndarray | None = None          # m
    vel: np.ndarray | None = None          # m/s
    acc: np.ndarray | None = None          # m/s^2 (feed-forward)
    yaw: float = math.nan                  # psi, rad
    yaw_rate: float = math.nan             # psi', rad/s


class SetpointError(ValueError):
    """A malformed setpoint; str() is one line for a STATUSTEXT."""


def _finite(*vals) -> bool:
    return all(math.isfinite(float(v)) for v in vals)


def decode_attitude_target(type_mask: int, q, rates, thrust: float, thrust_body=None,
                           prev_thrust: float = 0.0) -> Setpoint:
    """SET_ATTITUDE_TARGET fields -> Setpoint, with PX4's type_mask rules
    (SPEC.md 3).  Attitude mode: bit 128 clear.  Rate mode: bit 128 set and
    bits 1, 2 clear (an ignored yaw rate means 0).  Every field the mask
    does not ignore must be finite and in range (thrust 0..1, q a unit
    quaternion, rates within RATE_MAX_RAD_S), else SetpointError."""
    tm = int(type_mask)
    if tm & TM_THRUST:
        t = prev_thrust
    elif tm & TM_THRUST_BODY:
        if thrust_body is None or not _finite(*thrust_body):
            raise SetpointError("SET_ATTITUDE_TARGET: thrust_body not finite")
        t = -float(thrust_body[2])          # multicopter: -z of the body thrust vector
    else:
        if not _finite(thrust):
            raise SetpointError("SET_ATTITUDE_TARGET: thrust not finite")
        t = float(thrust)
    if not 0.0 <= t <= 1.0:
        raise SetpointError(f"SET_ATTITUDE_TARGET: thrust {t:.3g} not in 0..1")
    if tm & TM_RATES != TM_RATES:                     # a rate is used (an offboard client's attitude: none)
        used = [i for i, bit in enumerate((TM_ROLL_RATE, TM_PITCH_RATE, TM_YAW_RATE)) if not tm & bit]
        if not _finite(*(rates[i] for i in used)):
            raise SetpointError("SET_ATTITUDE_TARGET: body rates not finite")
        if any(abs(float(rates[i])) > RATE_MAX_RAD_S for i in used):
            raise SetpointError("SET_ATTITUDE_TARGET: body rate above 1800 deg/s")
    if not tm & TM_ATTITUDE:
        q0, q1, q2, q3 = (float(c) for c in q)
        if not (math.isfinite(q0) and math.isfinite(q1) and math.isfinite(q2) and math.isfinite(q3)):
            raise SetpointError("SET_ATTITUDE_TARGET: q not finite")
        n = math.sqrt(q0 ** 2 + q1 ** 2 + q2 ** 2 + q3 ** 2)
        if abs(n - 1.0) > Q_NORM_TOL:
            raise SetpointError("SET_ATTITUDE_TARGET: q is not a rotation (|q| %.3g)" % n)
        ned = frames.quat_to_euler(q)
        return Setpoint(SetpointKind.ATTITUDE, angles=frames.flip(ned), thrust=t)
    if tm & (TM_ROLL_RATE | TM_PITCH_RATE):
        raise SetpointError("SET_ATTITUDE_TARGET: neither attitude nor rates (type_mask %d)" % tm)
    r = [float(rates[0]), float(rates[1]), 0.0 if tm & TM_YAW_RATE else float(rates[2])]
    return Setpoint(SetpointKind.RATES, rates_frd=np.array(r), thrust=t)


def decode_actuator_target(group: int, controls, torque_max_nm) -> Setpoint:
    """SET_ACTUATOR_CONTROL_TARGET group 0: controls[0..2] torques (FRD,
    normalised by torque_max_nm, -1..1), controls[3] thrust 0..1
    (docs/link.md); anything else is a SetpointError."""
    if int(group) != 0:
        raise SetpointError(f"SET_ACTUATOR_CONTROL_TARGET: group {int(group)} not supported (use 0)")
    c = [float(v) for v in controls[:4]]
    if not _finite(*c):
        raise SetpointError("SET_ACTUATOR_CONTROL_TARGET: controls not finite")
    if any(abs(v) > 1.0 for v in c[:3]) or not 0.0 <= c[3] <= 1.0:
        raise SetpointError("SET_ACTUATOR_CONTROL_TARGET: controls out of range")
    tq_frd = np.array(c[:3]) * np.asarray(torque_max_nm)
    return Setpoint(SetpointKind.ACTUATOR, torque=frames.flip(tq_frd), thrust=c[3])


def decode_position_target(frame: int, type_mask: int, pos, vel, acc, yaw: float, yaw_rate: float,
                           attitude_ned=(0.0, 0.0, 0.0), name: str = "SET_POSITION_TARGET_LOCAL_NED") -> Setpoint:
    """SET_POSITION_TARGET_LOCAL_NED fields (NED, m, m/s, m/s^2, rad, rad/s)
    -> a TRAJECTORY Setpoint (paper frame), read as PX4's mavlink receiver
    reads them (src/modules/mavlink/mavlink_receiver.cpp,
    handle_message_set_position_target_local_ned): a type_mask bit ignores
    its field, which becomes "not set" (NaN), and so does a NaN field;
    MAV_FRAME_LOCAL_NED takes position, velocity and acceleration as they
    are; MAV_FRAME_BODY_NED takes no position, turns the velocity by the
    current yaw (vz as it is) and the acceleration by the current attitude
    (attitude_ned: roll, pitch, yaw), and, as PX4, drops the whole velocity
    (acceleration) if any of its three bits is set; yaw is absolute in
    either frame.  Any other frame (LOCAL_OFFSET_NED, BODY_OFFSET_NED, ...)
    is unsupported, as in PX4.  A setpoint with nothing set, or with FORCE
    and an acceleration, is refused as PX4 refuses it; an infinite or absurd
    field (beyond POS_MAX_M, VEL_MAX_M_S, ACC_MAX_M_S2, 2 pi, RATE_MAX_RAD_S)
    is a SetpointError too."""
    tm = int(type_mask)
    nan3 = np.full(3, math.nan)

    def field(vals, bits, limit, what):
        v = np.array([math.nan if tm & b else float(x) for x, b in zip(vals, bits)])
        if np.any(np.isinf(v)):
            raise SetpointError(f"{name}: {what} not finite")
        if np.any(np.abs(v[np.isfinite(v)]) > limit):
            raise SetpointError(f"{name}: {what} out of range")
        return v

    p = field(pos, (PT_X, PT_Y, PT_Z), POS_MAX_M, "pos")
    v = field(vel, (PT_VX, PT_VY, PT_VZ), VEL_MAX_M_S, "vel")
    a = field(acc, (PT_AX, PT_AY, PT_AZ), ACC_MAX_M_S2, "acc")
    (y,) = field((yaw,), (PT_YAW,), 2.0 * math.pi, "yaw")
    (r,) = field((yaw_rate,), (PT_YAW_RATE,), RATE_MAX_RAD_S, "yaw rate")
    if int(frame) == FRAME_BODY_NED:
        roll, pitch, yaw_now = (float(x) for x in attitude_ned)
        p = nan3
        if tm & PT_VEL:
            v = nan3
        else:
            c, s = math.cos(yaw_now), math.sin(yaw_now)
            v = np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])
        a = nan3 if tm & PT_ACC else frames.rotation_zyx(roll, pitch, yaw_now) @ np.asarray(a, dtype=float)
    elif int(frame) != FRAME_LOCAL_NED:
        raise SetpointError(f"{name}: frame {int(frame)} unsupported")
    has = [bool(np.any(np.isfinite(x))) for x in (p, v, a)]
    if has[2] and tm & PT_FORCE:
        raise SetpointError(f"{name}: FORCE not supported")
    if not any(has):
        raise SetpointError(f"{name}: nothing set")
    # NED -> paper frame (mavctl.frames); yaw and yaw rate as the third Euler angle (rate)
    return Setpoint(SetpointKind.TRAJECTORY, pos=frames.flip(p), vel=frames.flip(v), acc=frames.flip(a),
                    yaw=float(frames.flip((0.0, 0.0, y))[2]), yaw_rate=float(frames.flip((0.0, 0.0, r))[2]))


def command_problem(cmd: int, p, home_alt_amsl: float) -> str | None:
    """Why the parameters of a commander command are garbage (the command is
    DENIED), or None.  MAVLink: NaN is an unset parameter (it means 0, or
    the default: MIS_TAKEOFF_ALT for a NaN takeoff altitude, the current
    position and yaw for NaN lat/lon/yaw); an infinity means nothing.
    NAV_TAKEOFF / NAV_LAND: param4 yaw (deg), param5/6 latitude/longitude
    (deg), param7 altitude (AMSL) must be unset or plausible."""
    name = COMMAND_NAMES.get(cmd)
    if name is None:
        return None
    for i, v in enumerate(p[:7]):
        if math.isinf(v):
            return f"{name} denied: param{i + 1} is infinite"
    if cmd == CMD_ARM_DISARM:
        if not (math.isnan(p[0]) or p[0] in (0.0, 1.0)):
            return f"Arm/disarm: param1 must be 0 or 1, got {p[0]:g}"
    elif cmd in (CMD_NAV_RTL, CMD_MISSION_START, CMD_DO_SET_MISSION_CURRENT, CMD_DO_PAUSE_CONTINUE):
        what = {CMD_MISSION_START: "first item", CMD_DO_SET_MISSION_CURRENT: "item",
                CMD_DO_PAUSE_CONTINUE: "pause/continue"}.get(cmd)
        v = p[0]
        if what and not math.isnan(v) and not (v == int(v) and 0 <= v < 65535):
            return f"{name} denied: {what} {v:g}"
        if cmd == CMD_DO_PAUSE_CONTINUE and not math.isnan(v) and v not in (0.0, 1.0):
            return f"{name} denied: param1 must be 0 or 1"
    elif cmd == CMD_DO_CHANGE_SPEED:
        kind, speed = p[0], p[1]
        if not (math.isnan(kind) or kind in (0.0, 1.0, 2.0, 3.0)):
            return f"Change speed denied: speed type {kind:g}"
        if not (math.isnan(speed) or speed in (-1.0, -2.0) or 0.0 < speed <= SPEED_MAX_M_S):
            return f"Change speed denied: speed {speed:g} m/s"
    elif cmd in (CMD_DO_SET_HOME, CMD_DO_REPOSITION):
        lat, lon, alt = p[4], p[5], p[6]
        here = cmd == CMD_DO_SET_HOME and p[0] == 1.0
        if not here:
            if cmd == CMD_DO_SET_HOME and not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)):
                return "Set home denied: lat/lon/alt not given"
            if (math.isnan(lat) != math.isnan(lon)) or abs(lat) > 90.0 or abs(lon) > 180.0:
                return f"{name} denied: lat/lon {lat:g}, {lon:g}"
            if alt < ALT_MIN_AMSL_M or alt - home_alt_amsl > TAKEOFF_MAX_ABOVE_HOME_M:
                return f"{name} denied: altitude {alt:g} m AMSL"
        if cmd == CMD_DO_REPOSITION:
            if not (math.isnan(p[0]) or p[0] == -1.0 or 0.0 < p[0] <= SPEED_MAX_M_S):
                return f"Reposition denied: ground speed {p[0]:g} m/s"
            if abs(p[3]) > 360.0:
                return f"Reposition denied: yaw {p[3]:g} deg"
    elif cmd == CMD_DO_SET_MODE:
        base = 0.0 if math.isnan(p[0]) else p[0]
        if not int(base) & 1:
            return "Mode change denied: base mode needs CUSTOM_MODE_ENABLED"
        main, sub = (0.0 if math.isnan(v) else v for v in p[1:3])
        if mode_from_main_sub(main, sub) is None:
            return f"Mode change denied: unknown mode {main:g}/{sub:g}"
    else:
        yaw, lat, lon, alt = p[3], p[4], p[5], p[6]
        if abs(yaw) > 360.0:
            return f"{name} denied: yaw {yaw:g} deg"
        if abs(lat) > 90.0 or abs(lon) > 180.0:
            return f"{name} denied: lat/lon {lat:g}, {lon:g}"
        if alt < ALT_MIN_AMSL_M:
            return f"{name} denied: altitude {alt:g} m AMSL"
        if cmd == CMD_NAV_TAKEOFF and alt - home_alt_amsl > TAKEOFF_MAX_ABOVE_HOME_M:
            return f"Takeoff denied: {alt - home_alt_amsl:.4g} m above home"
    return None


class OffboardStream:
    """When the last valid offboard setpoint arrived.  PX4's commander
    (src/modules/commander/HealthAndArmingChecks/checks/offboardCheck.cpp)
    has offboard available while the last setpoint is younger than
    COM_OF_LOSS_T and lost once it is that old; it asks for no stream
    before (its docs' "more than a second at > 2 Hz" is not in the code):
    one setpoint, then the mode switch, as MAVSDK's examples do."""

    def __init__(self):
        self.last_us: int | None = None

    def note(self, t_us: int) -> None:
        self.last_us = t_us

    def age_s(self, t_us: int) -> float:
        return math.inf if self.last_us is None else (t_us - self.last_us) * 1e-6

    def fresh(self, t_us: int, loss_s: float) -> bool:
        """Offboard available: a setpoint younger than loss_s (COM_OF_LOSS_T)."""
        return self.last_us is not None and (t_us - self.last_us) < loss_s * 1e6


class Px4Cascade:
    """PX4's inner loop (SIM_INNER_LOOP 1): mc_att_control and mc_rate_control
    (mavctl.control.px4_att.Px4AttitudeLoop) with the PARAM table's MC_* and
    IMU_*CUTOFF, at the inner loop's rate; its normalised torque is turned
    into newton metres as PX4's control allocator scales its mix for this
    airframe (px4_att.allocation_scale of eq. 2 with thrust linear in the
    motor command, as SIH has it), and the mixer's saturation feeds the rate
    integrator's anti-windup.  Takes and gives the paper's frame at its
    edge (frames.flip); inside, NED / FRD as PX4."""

    def __init__(self, vehicle, table: ParamTable, rate_hz: float):
        self.p = table
        B = Mixer(vehicle).A * vehicle.omega2_max        # U (paper frame) per motor command 0..1
        self.scale = px4_att.allocation_scale(np.diag([1.0, -1.0, -1.0, 1.0]) @ B)   # rows to FRD
        self.loop = px4_att.Px4AttitudeLoop(self._gains(), rate_hz)
        self.t = None

    def _gains(self) -> px4_att.Px4AttitudeGains:
        g = self.p
        axes = (("ROLL", "RR"), ("PITCH", "PR"), ("YAW", "YR"))
        return px4_att.Px4AttitudeGains(
            att_p=tuple(g[f"MC_{a}_P"] for a, _ in axes), yaw_weight=g["MC_YAW_WEIGHT"],
            rate_max=tuple(math.radians(g[f"MC_{a}RATE_MAX"]) for a, _ in axes),
            rate_p=tuple(g[f"MC_{a}RATE_P"] for a, _ in axes), rate_i=tuple(g[f"MC_{a}RATE_I"] for a, _ in axes),
            rate_d=tuple(g[f"MC_{a}RATE_D"] for a, _ in axes), rate_k=tuple(g[f"MC_{a}RATE_K"] for a, _ in axes),
            rate_ff=tuple(g[f"MC_{a}RATE_FF"] for a, _ in axes), int_lim=tuple(g[f"MC_{s}_INT_LIM"] for _, s in axes),
            gyro_cutoff_hz=g["IMU_GYRO_CUTOFF"], dgyro_cutoff_hz=g["IMU_DGYRO_CUTOFF"])

    def set_gains(self) -> None:
        self.loop.set_gains(self._gains())

    @staticmethod
    def _q_gyro(angles, rates):
        ned = frames.flip(angles)
        q = frames.euler_to_quat(*ned)
        gyro = frames.euler_rates_to_body(ned[0], ned[1], frames.flip(rates))
        return q, gyro

    def reset(self, t: float, angles, rates=None) -> None:
        self.t = float(t)
        _, gyro = self._q_gyro(angles, np.zeros(3) if rates is None else rates)
        self.loop.reset(t, gyro)

    def update(self, t: float, angles, rates, attitude_sp, rates_frd=None) -> np.ndarray:
        """Paper-frame attitude and Euler rates (the estimate), and either an
        attitude setpoint (paper-frame Euler angles) or a body-rate setpoint
        (FRD, rad/s): the torque U1..U3 (paper frame, N m)."""
        q, gyro = self._q_gyro(angles, rates)
        qd = None if attitude_sp is None else frames.euler_to_quat(*frames.flip(attitude_sp))
        tn = self.loop.step(t, q, gyro, qd=qd, rate_sp_frd=rates_frd)
        self.t = float(t)
        return frames.flip(tn * self.scale)

    def commit(self, torque_wanted, torque_applied) -> None:
        """The allocator's saturation, per axis and sign (FRD), for the integrator."""
        want, got = frames.flip(torque_wanted[:3]), frames.flip(np.asarray(torque_applied)[:3])
        short = want - got
        tol = 1e-9 + 1e-6 * np.abs(want)
        self.loop.rate_ctrl.set_saturation(short > tol, short < -tol)


class Vehicle:
    """See the module docstring.  `params` is a loaded mavctl params file
    (its [vehicle] is what the firmware knows, its [plant] and [sensors] the
    world the vehicle lives in), `table` the vehicle's PARAM table, `seed`
    the run's one seed."""

    def __init__(self, params, table: ParamTable, seed: int):
        self.params = params
        self.veh = params.vehicle
        self.p = table
        scn = params.scenario
        self.world = World(params.plant, self.veh, params.sensors, seed, scn.physics_rate,
                           scn.dist_att, scn.dist_pos, ground=True)   # resting on the ground at z = 0
        self.h_us, self.h = self.world.h_us, self.world.h
        self.gps = self.world.gps
        self.mixer = Mixer(self.veh)
        self.thrust_max = self.veh.thrust_max_n
        self.torque_max = self.veh.torque_max_nm
        self.m, self.g = self.veh.mass_kg, self.veh.gravity_m_s2
        self.armed = False
        self.mode = Mode.AUTO_LOITER
        # PX4's commander (UserModeIntention): the mode a disarm returns to, the last one the user
        # chose that neither prevents arming (Land, RTL) nor is a takeoff
        self.mode_after_disarm = Mode.AUTO_LOITER
        self.failsafe: str | None = None
        self.has_flown = False
        self.t_armed_us = 0
        self.t_landed_us: int | None = None
        self.events: list[tuple[int, str]] = []
        self._said_ready = False
        self._landing_said = False
        self.offboard = OffboardStream()
        self.setpoint = Setpoint(SetpointKind.NONE)
        self._actuator_new = False
        self.hold_pos = np.zeros(3)
        self.hold_yaw = 0.0
        self.takeoff_alt = 0.0
        self._pos_cmd = (np.zeros(3), 0.0)      # internal controller: angles (paper), thrust norm
        self._rate_ref = None                   # rate mode through an angle law: integrated reference
        self._inner_wanted = np.zeros(3)
        # every PARAM that mirrors a params file key (the inner loop's gains, [autopilot]'s MPC_*,
        # the sensors, ...) starts at the file's value, where the table holds its default
        # (sim-bridge --params has set them all; --param NAME=VALUE wins)
        for name, value in overrides_from_params(params).items():
            if name not in self.p.explicit:
                self.p.set(name, value)
        # PX4's position controller (mavctl.control.px4), its derivative filter and state
        self.pos_ctrl = Px4PositionControl(self._pos_gains(), self.m, self.g, self.thrust_max,
                                           MPC_THR_MIN * self.thrust_max / self.m)
        self._pc_last_us: int | None = None     # its last run (None: not running)
        self._pc_vel_prev = np.zeros(3)
        self._pc_vel_dot = np.zeros(3)
        self._traj_yaw = 0.0                    # offboard: the yaw setpoint (paper psi)
        self._pc_warned_us = -(1 << 62)
        self._tko_us: int | None = None         # when the takeoff ramp began (PX4's TakeoffHandling)
        self.last_fix = None                    # the newest GPS sample released (GLOBAL_POSITION_INT)
        # the local origin (lat, lon, alt AMSL) and the first home: the params file's [home]
        vals = getattr(params, "values", {}) or {}
        self.origin = (float(vals.get("home.lat", 47.397742)), float(vals.get("home.lon", 8.545594)),
                       float(vals.get("home.alt", 488.0)))
        self.home_alt_amsl = self.origin[2]     # the local origin's altitude (z = 0), AMSL
        self.home = Home(*self.origin, local=np.zeros(3))   # DO_SET_HOME moves it, not the origin
        # the navigator (sim_bridge.navigator), the mission store and protocol (sim_bridge.mission)
        self.missions = MS.MissionProtocol()
        self.mrun = MissionRun()                # its cruise is the auto modes' (DO_CHANGE_SPEED)
        self.rtl = Rtl()
        self.nav_target: Target | None = None   # what RTL / Mission fly now
        self.goto_speed: float | None = None    # DO_REPOSITION's ground speed, while in Hold
        self.mission_out: list[tuple[str, int]] = []   # ("reached" | "current", seq) for the bridge
        # manual control (MANUAL_CONTROL, sim_bridge.manual)
        self.sticks: Sticks | None = None
        self.t_sticks_us: int | None = None
        self.manual = ManualModes()
        self._goto = False                      # Hold flies a goto (DO_REPOSITION): it may leave the ground
        self.smoother = Smoother()              # the auto modes' horizontal trajectory (navigator.Smoother)
        # the EKF-like current position estimate of the px4 estimator mode (SIM_EST_MODE), with a
        # generator of its own: the world's four (mavctl.sim.world) draw as they did without it
        self.estimator = EstimatorKind.PAPER
        self.estimate = PositionEstimate(np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(4,))))
        self._build_inner()
        self._apply_all_params()
        table.add_check(self._check_inner)
        table.on_change(self._param_changed)

    # ------------------------------------------------------------ parameters
    def _apply_all_params(self) -> None:
        for name in ("SIM_GPS_DLY_MODE", "SIM_DIST_ATT", "SIM_GPS_NOISE", "SIM_GPS_VNOISE", "SIM_INNER_DIV",
                     "SIM_GPS_DROP", "SIM_VEL_NOISE", "SIM_VEL_BIAS", "SIM_VEL_BIAS_T", "SIM_ATT_NOISE",
                     "SIM_RATE_NOISE", "SIM_ACC_NOISE", "SIM_EST_P_NOISE", "SIM_EST_P_WANDER", "SIM_EST_WANDER_T",
                     "SIM_EST_LAG", "SIM_EST_Z_SCALE", "SIM_EST_Z_TAU_SC", "SIM_EST_SMOOTH", "SIM_VEL_BIAS_Z"):
            self._param_changed(name, self.p[name])

    def _param_changed(self, name: str, value: float) -> None:
        """A PARAM change reaches the world's sensors at once."""
        p, w = self.p, self.world
        if name.startswith("SIM_GPS_DLY") or name in ("SIM_EST_MODE", "EKF2_GPS_DELAY"):
            self.estimator = EstimatorKind(p.get_int("SIM_EST_MODE"))
            if self.estimator is EstimatorKind.PX4:
                # PX4's world: the receiver's latency is constant, EKF2_GPS_DELAY (ms)
                kind, lo, hi = DelayKind.CONSTANT, 0.0, p["EKF2_GPS_DELAY"] * 1e-3
            else:
                kind, lo, hi = DelayKind(p.get_int("SIM_GPS_DLY_MODE")), p["SIM_GPS_DLY_MIN"], p["SIM_GPS_DLY_MAX"]
            if kind is not self.gps.delay.kind:
                self.gps.reset(self.t)
            self.gps.delay = DelayModel(kind, lo, hi)
        elif name.startswith("SIM_EST_"):
            e = self.estimate
            e.noise, e.wander, e.tau, e.lag = (p["SIM_EST_P_NOISE"], p["SIM_EST_P_WANDER"], p["SIM_EST_WANDER_T"],
                                               p["SIM_EST_LAG"])
            e.z_scale, e.tau_z_scale, e.smooth = p["SIM_EST_Z_SCALE"], p["SIM_EST_Z_TAU_SC"], p["SIM_EST_SMOOTH"]
        elif name.startswith("SIM_DIST"):
            w.set_disturbance(p["SIM_DIST_ATT"], p["SIM_DIST_POS"])
        elif name == "SIM_GPS_NOISE":
            self.gps.noise = value
        elif name == "SIM_GPS_DROP":
            self.gps.dropout = value
        elif name == "SIM_GPS_VNOISE":
            self.gps.vel_noise = value
        elif name == "SIM_VEL_NOISE":
            w.vel_sensor.noise = value
        elif name == "SIM_VEL_BIAS":
            w.vel_sensor.bias_std = value
        elif name == "SIM_VEL_BIAS_Z":
            w.vel_sensor.bias_z = value
        elif name == "SIM_VEL_BIAS_T":
            w.vel_sensor.tau = value
        elif name == "SIM_ATT_NOISE":
            w.att_sensor.angle_noise = value
        elif name == "SIM_ACC_NOISE":
            w.accelerometer.noise = value
        elif name == "SIM_RATE_NOISE":
            w.att_sensor.rate_noise = value
        elif name == "SIM_INNER_LOOP":
            self._build_inner()
        elif self.p.defs[name].key in INNER_KEYS and isinstance(self.inner, InnerLoop):
            self.inner.set_gains(self._inner_config())          # in flight: the loop's state carries over
        elif name == "SIM_INNER_DIV":
            self._inner_div = int(value)
            if isinstance(getattr(self, "inner", None), Px4Cascade):
                self._build_inner()                 # its filters run at the loop's rate
        elif (name.startswith("MC_") or name.startswith("IMU_")) and isinstance(self.inner, Px4Cascade):
            self.inner.set_gains()                  # in flight: the integrator carries over
        elif name.startswith("MPC_") and hasattr(self, "pos_ctrl"):
            try:
                self.pos_ctrl.set_gains(self._pos_gains())
            except ValueError:
                self._say(SEV_WARNING, f"{name} = {value:g} unusable: position control keeps its gains")

    def _pos_gains(self) -> Px4PositionGains:
        """PX4's position-control gains: the PARAM table's MPC_* where it has
        them, PX4's defaults (PX4_POS) for the rest."""
        p = self.p
        return Px4PositionGains(
            xy_p=p["MPC_XY_P"], z_p=p["MPC_Z_P"],
            xy_vel_p=p["MPC_XY_VEL_P_ACC"], xy_vel_i=p["MPC_XY_VEL_I_ACC"], xy_vel_d=p["MPC_XY_VEL_D_ACC"],
            z_vel_p=p["MPC_Z_VEL_P_ACC"], z_vel_i=p["MPC_Z_VEL_I_ACC"], z_vel_d=p["MPC_Z_VEL_D_ACC"],
            xy_vel_max=p["MPC_XY_VEL_MAX"], z_vel_max_up=p["MPC_Z_VEL_MAX_UP"], z_vel_max_dn=p["MPC_Z_VEL_MAX_DN"],
            tilt_max=math.radians(p["MPC_TILTMAX_AIR"]), thr_xy_margin=PX4_POS.thr_xy_margin, veld_lp_hz=PX4_POS.veld_lp_hz)

    def _inner_values(self, name: str | None = None, value: float | None = None) -> dict:
        """The params file's checked values with the inner loop's keys as the
        table has them (and name set to value, when given)."""
        f = dict(self.params.values)
        by_key: dict = {}
        for d in self.p.defs.values():
            if d.key in INNER_KEYS:
                v = value if d.name == name else self.p[d.name]
                if d.axis is None:
                    f[d.key] = v
                else:
                    by_key.setdefault(d.key, list(floats3(f[d.key])))[d.axis] = v
        f.update(by_key)
        return f

    def _inner_config(self):
        """The NFTSMC inner loop's ControllerConfig: the params file's, with
        the table's attitude, eq. 7 and command filter gains."""
        f = self._inner_values()
        cfg = self.params.controller
        return replace(cfg, attitude=replace(cfg.attitude, lam=np.asarray(f["attitude.lambda"], dtype=float),
                                             K=np.asarray(f["attitude.K"], dtype=float),
                                             eta=np.asarray(f["attitude.eta"], dtype=float)),
                       att_dob_L=np.asarray(f["attitude_dob.L"], dtype=float),
                       filter_omega=np.asarray(f["command_filter.omega"], dtype=float),
                       filter_zeta=float(f["command_filter.zeta"]),
                       filter_budget=float(f["command_filter.noise_budget"]),
                       filter_omega_min=float(f["command_filter.omega_min"]))

    def _check_inner(self, name: str, value: float) -> None:
        """A change of the inner loop's gains must keep the params file's
        cross-field rules (eq. 7's Euler step, omega_min <= omega, ...)."""
        d = self.p.defs[name]
        if d.key not in INNER_KEYS:
            return
        problems = rule_problems(self._inner_values(name, value), self.params.path)
        if problems:
            raise ParamRefused(f"{name}: {problems[0]}")

    def _build_inner(self) -> None:
        if self.p.get_int("SIM_INNER_LOOP") == INNER_PX4:
            self.inner = Px4Cascade(self.veh, self.p, 1.0 / (self.h * self.p.get_int("SIM_INNER_DIV")))
        else:
            self.inner = InnerLoop(self._inner_config(), self.veh, controller_kind("c4"))
        self.inner.reset(self.t, self.angles, self.euler_rates)
        self._rate_ref = None

    def set_gps_rate(self, hz: float) -> None:
        self.gps.period = 1.0 / hz

    # ------------------------------------------------------------ state views (truth)
    @property
    def t_us(self) -> int:
        return self.world.t_us

    @property
    def t(self) -> float:
        return self.world.t

    @property
    def s(self) -> list:
        return self.world.s

    @property
    def contact(self) -> bool:
        return self.world.contact

    @property
    def U(self) -> tuple:
        """U1..U4 the rotors really give (eq. 2 of the plant)."""
        return self.world.U

    @property
    def angles(self) -> np.ndarray:
        """phi, theta, psi (paper frame, rad)."""
        return self.world.angles

    @property
    def euler_rates(self) -> np.ndarray:
        return self.world.euler_rates

    @property
    def pos(self) -> np.ndarray:
        return self.world.pos

    @property
    def vel(self) -> np.ndarray:
        return self.world.vel

    def disturbance(self) -> tuple:
        return self.world.disturbance()

    def accel(self) -> list:
        """Paper-frame acceleration (eq. 1); zero while resting on the ground."""
        return self.world.accel()

    # what the vehicle's estimator says (the sensors of the world)
    def attitude_estimate(self) -> tuple[np.ndarray, np.ndarray]:
        return self.world.attitude_estimate()

    def velocity_estimate(self) -> np.ndarray:
        return self.world.velocity_estimate()

    def nav_pos(self) -> np.ndarray:
        """The position PX4's navigator and position control judge by: EKF2's
        estimate in the px4 estimator mode (vehicle_local_position), the truth
        in the paper's (whose LOCAL_POSITION_NED is the late GPS)."""
        return self.position_estimate() if self.estimator is EstimatorKind.PX4 else self.pos

    def nav_vel(self) -> np.ndarray:
        return self.velocity_estimate() if self.estimator is EstimatorKind.PX4 else self.vel

    def position_estimate(self) -> np.ndarray:
        """The EKF-like current position (px4 estimator mode, paper frame):
        mavctl.sim.sensors.PositionEstimate on the truth of now."""
        acc = self.accel() if self.estimate.lag > 0.0 else (0.0, 0.0, 0.0)
        return self.estimate.measure(self.t, self.pos, self.vel, acc)

    def _apply(self, U) -> None:
        self.world.command(U)

    def landed_state(self) -> int:
        # PX4 says ON_GROUND once its land detector has said "Landing detected", not at touchdown
        # (measured on SIH by mavctl conformance: NAV_LAND's ACK to ON_GROUND 8-10 s from 2.5 m)
        if self.contact and (not self.armed or not self.has_flown or self._landing_said):
            return LANDED_ON_GROUND
        if self.mode is Mode.AUTO_TAKEOFF:
            return LANDED_TAKEOFF
        if self.mode is Mode.AUTO_LAND or (self.mode is Mode.AUTO_RTL and self.rtl.phase == RTL_LAND) or \
                (self.mode is Mode.AUTO_MISSION and self.mrun.phase == "land"):
            return LANDED_LANDING
        return LANDED_IN_AIR

    def _say(self, severity: int, text: str) -> None:
        self.events.append((severity, text))
        log.log(logging.WARNING if severity <= SEV_WARNING else logging.INFO, "%.3f s: %s", self.t, text)

    # ------------------------------------------------------------ physics
    def step(self) -> list:
        """Advance one physics step.  Returns the GPS samples released by the
        end of it (mavctl.sim.sensors.GpsSample, paper frame)."""
        w = self.world
        t_us = w.t_us
        if t_us % LOGIC_PERIOD_US == 0:
            self._logic()
        if self._actuator_new or (t_us // self.h_us) % self._inner_div == 0:
            # an actuator setpoint goes to the rotors at the next physics step,
            # not at the inner loop's next turn: it bypasses that loop
            self._actuator_new = False
            self._inner_step()
        was_down = w.contact
        released = w.step()                            # sensors, rotors, eq. 1 and the ground
        for smp in released:
            if self.last_fix is None or smp.t_sample >= self.last_fix.t_sample:
                self.last_fix = smp
        if was_down and not w.contact:
            self.has_flown = self.has_flown or self.armed
        elif w.contact and not was_down:
            self.t_landed_us = w.t_us
        return released

    # ------------------------------------------------------------ inner loop
    def _inner_step(self) -> None:
        if not self.armed:
            self.world.idle()
            return
        sp = self.setpoint if self.mode is Mode.OFFBOARD else None
        if sp is not None and sp.kind is SetpointKind.TRAJECTORY:
            sp = None                                  # flown by the position controller, as hold is
        t = self.t
        if sp is not None and sp.kind is SetpointKind.ACTUATOR:
            self._apply(np.append(sp.torque, sp.thrust * self.thrust_max))
            return
        if sp is not None and sp.kind is SetpointKind.NONE:
            self.world.idle()
            return
        if sp is None:
            angles_sp, thrust = self._pos_cmd
            rates_frd = None
        elif sp.kind is SetpointKind.ATTITUDE:
            angles_sp, thrust, rates_frd = sp.angles, sp.thrust, None
        else:
            angles_sp, thrust, rates_frd = None, sp.thrust, sp.rates_frd
        if rates_frd is None:
            self._rate_ref = None
        ang, rat = self.attitude_estimate()            # the inner loop flies on the estimator
        if self.contact and thrust * self.thrust_max < self.m * self.g:
            # resting on the ground: nothing to track, no integrator or observer to wind up
            self.inner.reset(t, ang, rat)
            self._rate_ref = None
            self._apply((0.0, 0.0, 0.0, thrust * self.thrust_max))
            return
        if rates_frd is not None:
            ned = frames.flip(ang)
            er = frames.flip(frames.body_to_euler_rates(ned[0], ned[1], rates_frd))
            if isinstance(self.inner, Px4Cascade):
                tq = self.inner.update(t, ang, rat, None, rates_frd)      # PX4: straight to the rate loop
            else:
                # an angle law tracks a rate command as the integral of it,
                # kept within 0.5 rad of the attitude so that it cannot run away
                dt = self.h * self._inner_div
                ref = ang.copy() if self._rate_ref is None else self._rate_ref + er * dt
                off = ref - ang
                off[2] = wrap_pi(off[2])
                self._rate_ref = ang + np.clip(off, -0.5, 0.5)
                tq = self.inner.update(t, ang, rat, self._rate_ref).torque_nm
        else:
            out = self.inner.update(t, ang, rat, angles_sp)
            tq = out if isinstance(self.inner, Px4Cascade) else out.law.floats("torque_nm")
        # what the mixer commands (World.command takes the four as floats)
        U = self.world.command([tq[0], tq[1], tq[2], thrust * self.thrust_max])
        if isinstance(self.inner, Px4Cascade):
            self.inner.commit(tq, U)
        else:
            self.inner.commit(U[:3])           # eq. 7's input: the torques the mixer asked for

    # ------------------------------------------------------------ commander
    def _logic(self) -> None:
        t_us = self.t_us
        p = self.p
        if not self._said_ready and self.ready:
            self._said_ready = True
            log.info("%.3f s: Ready for takeoff!", self.t)    # PX4 prints it on its console, sends no STATUSTEXT
        # PX4's failsafes act on an armed vehicle only: disarmed, its heartbeat shows the user's
        # Offboard even without setpoints (measured on SIH after an offboard-loss landing)
        if self.mode is Mode.OFFBOARD and self.armed and not self.offboard.fresh(t_us, p["COM_OF_LOSS_T"]):
            act = p.get_int("COM_OBL_RC_ACT")
            new = {OBL_POSCTL: Mode.POSCTL, OBL_HOLD: Mode.AUTO_LOITER, OBL_LAND: Mode.AUTO_LAND}[act]
            self.failsafe = "offboard lost"
            self._enter(new)
            self._say(SEV_CRITICAL, f"Failsafe activated: offboard lost, {new.label}")
        if self.armed:
            if not self.contact:
                self.has_flown = True
                self.t_landed_us = None
                self._landing_said = False
            elif self.has_flown:
                if self.t_landed_us is None:
                    self.t_landed_us = t_us
                # PX4's land detector: ground contact, maybe landed, landed (LNDMC_TRIG_TIME each)
                on_ground_s = (t_us - self.t_landed_us) * 1e-6 - PX4_GROUND_CONTACT_S - 2.0 * p["LNDMC_TRIG_TIME"]
                if on_ground_s >= 0.0 and not self._landing_said:
                    self._landing_said = True
                    self._say(SEV_INFO, "Landing detected")
                lim = p["COM_DISARM_LAND"]
                if lim >= 0 and on_ground_s >= lim:
                    self._disarm("Disarmed by landing")
            else:
                lim = p["COM_DISARM_PRFLT"]
                if lim >= 0 and (t_us - self.t_armed_us) * 1e-6 >= lim:
                    self._disarm("Disarmed by auto disarm: no takeoff")
        if self.mode is Mode.AUTO_TAKEOFF and self.armed and self.nav_pos()[2] >= self.takeoff_alt - 0.1:
            # PX4 (src/modules/navigator/takeoff.cpp): the takeoff done, Hold
            # keeps the takeoff setpoint (not the position where it was judged done)
            self._enter(Mode.AUTO_LOITER, keep_setpoint=True)
            self.mode_after_disarm = Mode.AUTO_LOITER       # PX4's navigator asks for Hold: a mode change
            self._say(SEV_INFO, "Takeoff complete, holding")
        self._manual_loss()
        self._navigate()
        if self._position_controlled():
            self._pos_cmd = self._position_control()
        else:
            self._pc_last_us = None
            if self.mode in (Mode.MANUAL, Mode.STABILIZED):
                self._pos_cmd = self._manual_attitude()

    # ------------------------------------------------------------ navigator and manual modes
    def cruise_speed(self) -> float:
        """The auto modes' horizontal speed: DO_CHANGE_SPEED's, else
        MPC_XY_CRUISE; at most MPC_XY_VEL_MAX (PX4's FlightTaskAuto)."""
        v = self.mrun.cruise if self.mrun.cruise is not None else self.p["MPC_XY_CRUISE"]
        return min(v, self.p["MPC_XY_VEL_MAX"])

    def speed_limits(self, xy: float | None = None) -> tuple:
        """(horizontal, up, down) speed limits of the position control: xy
        capped at MPC_XY_VEL_MAX (default that), MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN."""
        p = self.p
        xy_max = p["MPC_XY_VEL_MAX"]
        return (xy_max if xy is None else min(xy, xy_max)), p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]

    def sticks_fresh(self) -> bool:
        """MANUAL_CONTROL younger than COM_RC_LOSS_T (PX4's manual control present)."""
        return self.t_sticks_us is not None and (self.t_us - self.t_sticks_us) * 1e-6 <= self.p["COM_RC_LOSS_T"]

    def offer_sticks(self, st: Sticks) -> bool:
        """A MANUAL_CONTROL for this vehicle; False if COM_RC_IN_MODE takes no joystick."""
        if self.p.get_int("COM_RC_IN_MODE") not in RC_IN_JOYSTICK:
            return False
        self.sticks, self.t_sticks_us = st, self.t_us
        return True

    def _manual_loss(self) -> None:
        """PX4's manual-control-loss failsafe (src/modules/commander/failsafe/
        failsafe.cpp, COM_RC_LOSS_T then NAV_RCL_ACT), in the stick modes only:
        once MANUAL_CONTROL came and then stopped.  (PX4 applies it in the auto
        modes too unless COM_RCL_EXCEPT says otherwise; left out here.)"""
        if self.mode not in STICK_MODES or self.t_sticks_us is None or self.sticks_fresh():
            return
        self.sticks, self.t_sticks_us = None, None
        if not self.armed:
            return
        act = self.p.get_int("NAV_RCL_ACT")
        new = {NAV_RCL_HOLD: Mode.AUTO_LOITER, NAV_RCL_RTL: Mode.AUTO_RTL, NAV_RCL_LAND: Mode.AUTO_LAND}[act]
        self.failsafe = "manual control lost"
        self._enter(new)
        self._say(SEV_CRITICAL, f"Failsafe activated: manual control lost, {new.label}")

    def _manual_attitude(self):
        """MANUAL / STABILIZED: the sticks as an attitude and thrust (sim_bridge.manual)."""
        hover = self.m * self.g / self.thrust_max
        if self.sticks is None:
            return np.array([0.0, 0.0, self.manual.yaw_sp]), 0.0
        return self.manual.attitude(self.sticks, LOGIC_PERIOD_US * 1e-6, self.p, hover)

    def _navigate(self) -> None:
        """Return and mission mode: the navigator's setpoint for this turn
        (sim_bridge.navigator), MISSION_ITEM_REACHED / MISSION_CURRENT for the bridge."""
        p, t_us = self.p, self.t_us
        lim = self.speed_limits(self.cruise_speed())
        if self.mode is Mode.AUTO_RTL:
            self.nav_target = self.rtl.step(self.nav_pos(), self.contact, self.home, p, t_us, self.cruise_speed(),
                                            lim, self.nav_vel())
            for sev, text in self.rtl.said:
                self._say(sev, text)
            self.rtl.said.clear()
            return
        if self.mode is not Mode.AUTO_MISSION:
            self.nav_target = None
            return
        items = self.missions.mission()
        was = self.mrun.phase
        out = self.mrun.step(items, self.nav_pos(), float(self.s[PSI]), self.contact, self.home, self.origin, p, t_us, lim,
                             self.vel)
        for seq in out.reached:
            self.mission_out.append(("reached", seq))
            self._say(SEV_INFO, f"Mission item {seq} reached")
        cur = min(self.mrun.seq, max(len(items) - 1, 0))
        if cur != self.missions.current:
            self.missions.current = cur
            self.mission_out.append(("current", cur))
        if out.set_home is not None:
            self.set_home(*out.set_home)
        if out.then == "rtl":
            self.mode_after_disarm = Mode.AUTO_LOITER       # PX4: "Mission finished, loitering", then RTL
            self._say(SEV_INFO, "Mission: return to launch")
            self._enter(Mode.AUTO_RTL)
            self._navigate()
            return
        if out.target is not None:
            self.nav_target = out.target
        if self.mrun.phase == "done" and was != "done":
            # PX4 (mission.cpp): the mission over, the multicopter loiters where it is (or stays landed)
            self._say(SEV_INFO, "Mission finished" + (", landed" if out.then == "landed" else ", loitering"))
        if out.target is None and was != "done":
            here = self.pos.copy() if self.nav_target is None or not np.all(np.isfinite(self.nav_target.pos)) \
                else self.nav_target.pos
            self.nav_target = Target(here, np.full(3, math.nan), float(self.s[PSI]), lim, False) \
                if not self.contact else Target(np.array([self.pos[0], self.pos[1], math.nan]),
                                                np.array([math.nan, math.nan, -land_speed(self.pos[2], p)]),
                                                float(self.s[PSI]), lim, False)

    def set_home(self, here: bool, lat: float = math.nan, lon: float = math.nan, alt: float = math.nan) -> None:
        """DO_SET_HOME (PX4's commander): the current position, or lat/lon/alt (AMSL)."""
        if here:
            lat, lon, alt = to_global(self.pos, self.origin)
            local = self.pos.copy()
        else:
            local = to_local(lat, lon, alt, self.origin)
        self.home = Home(lat, lon, alt, local, float(self.s[PSI]))
        self._say(SEV_INFO, f"Home set to {lat:.7f}, {lon:.7f}, {alt:.1f} m")

    def mission_changed(self) -> None:
        """A new mission was uploaded or the mission cleared (the protocol's
        `changed`): it starts over at its first item (PX4 resets the current item)."""
        self.missions.changed = False
        self.mrun.restart(0)
        self.mrun.cruise = None
        self.mission_out.append(("current", 0))
        if self.mode is Mode.AUTO_MISSION and not self.missions.mission():
            self._enter(Mode.AUTO_LOITER)

    def mission_set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT."""
        n = len(self.missions.mission())
        if not 0 <= seq < n:
            self._say(SEV_WARNING, f"Mission item {seq} does not exist ({n} items)")
            return False
        self.missions.current = seq
        self.missions.current_set = False
        self.mrun.restart(seq)
        self.mission_out.append(("current", seq))
        return True

    def _position_controlled(self) -> bool:
        """Flown by the position controller: the position modes, and OFFBOARD
        with a position / velocity / acceleration setpoint."""
        return self.mode in POSITION_MODES or (self.mode is Mode.OFFBOARD
                                               and self.setpoint.kind is SetpointKind.TRAJECTORY)

    def _enter(self, mode: Mode, keep_setpoint: bool = False) -> None:
        if mode in (Mode.POSCTL, Mode.AUTO_LOITER, Mode.AUTO_LAND) and not keep_setpoint:
            self.hold_pos = self.pos.copy()
            self.hold_yaw = float(self.s[PSI])
        if mode is Mode.AUTO_TAKEOFF:
            self.hold_pos = np.array([self.s[X], self.s[Y], self.takeoff_alt])
            self.hold_yaw = float(self.s[PSI])
        if mode is Mode.OFFBOARD or self.mode is Mode.OFFBOARD:
            self.inner.reset(self.t, self.angles, self.euler_rates)
            self._rate_ref = None
        if mode is Mode.OFFBOARD:
            self._traj_yaw = float(self.s[PSI])        # until a setpoint sets the yaw
        if mode is not self.mode:
            self.goto_speed = None                     # a goto's speed lasts while its Hold does
            self._goto = False
            if mode is Mode.AUTO_RTL:
                self.rtl.start(self.pos, float(self.s[PSI]), self.home, self.p, self.t_us, self.contact)
            if mode is Mode.AUTO_MISSION and self.mrun.phase == "done" and self.contact:
                self.mrun.restart(0)                   # a finished mission flies again from the start
            if mode in STICK_MODES:
                self.manual.reset(float(self.s[PSI]))
            self.nav_target = None
        self.mode = mode
        if mode in (Mode.AUTO_RTL, Mode.AUTO_MISSION):
            self._navigate()
        if self._position_controlled():
            self._pos_cmd = self._position_control()

    def _position_setpoint(self, dt: float):
        """What the position controller flies now: (position, velocity,
        acceleration setpoints with NaN = not set, yaw setpoint, speed limits
        (horizontal, up, down), wants to leave the ground), paper frame.
        Offboard: the client's setpoint, PX4's offboard limits (MPC_XY_VEL_MAX,
        MPC_Z_VEL_MAX_UP/DN); it leaves the ground when the setpoint is above
        the vehicle or asks to climb (PX4's MulticopterPositionControl.cpp).
        Hold (and POSCTL without sticks): the hold position.  Takeoff: the
        takeoff position, climbing at MPC_TKO_SPEED.  Land: the hold x, y,
        descending at PX4's land speed (navigator.land_speed: MPC_LAND_ALT1/ALT2/ALT3)."""
        p = self.p
        nan = math.nan
        auto = self.speed_limits(self.cruise_speed())
        if self.mode is Mode.OFFBOARD:
            sp = self.setpoint
            if math.isfinite(sp.yaw):
                self._traj_yaw = sp.yaw
            elif math.isfinite(sp.yaw_rate):
                self._traj_yaw = wrap_pi(self._traj_yaw + sp.yaw_rate * dt)
            climb = ((math.isfinite(sp.pos[2]) and sp.pos[2] > self.pos[2])
                     or (math.isfinite(sp.vel[2]) and sp.vel[2] > 0.0)
                     or (math.isfinite(sp.acc[2]) and sp.acc[2] > 0.0))
            return sp.pos, sp.vel, sp.acc, self._traj_yaw, self.speed_limits(), climb
        none = np.full(3, nan)
        if self.mode in (Mode.AUTO_RTL, Mode.AUTO_MISSION) and self.nav_target is not None:
            t = self.nav_target                    # sim_bridge.navigator
            return t.pos, t.vel, none, t.yaw, t.limits, t.leave_ground
        if self.mode in (Mode.ALTCTL, Mode.POSCTL) and self.sticks is not None and self.sticks_fresh():
            lim = _, up, dn = self.speed_limits()
            if self.mode is Mode.ALTCTL:
                ps, vs, acs, yaw, climb = self.manual.altitude(self.sticks, self.pos, dt, p, self.g, up, dn)
            else:
                ps, vs, acs, yaw, climb = self.manual.position(self.sticks, self.pos, self.vel, dt, p, up, dn)
                lim = (p["MPC_VEL_MANUAL"], up, dn)
            self.hold_pos = np.where(np.isfinite(ps), ps, self.pos)       # where Hold would stay
            self.hold_yaw = yaw
            return ps, vs, acs, yaw, lim, climb
        if self.mode is Mode.AUTO_LOITER and self.goto_speed is not None:
            auto = self.speed_limits(self.goto_speed)
        if self.mode is Mode.AUTO_LAND:
            return (np.array([self.hold_pos[0], self.hold_pos[1], nan]), np.array([nan, nan, -land_speed(self.pos[2], p)]),
                    none, self.hold_yaw, auto, False)
        if self.mode is Mode.AUTO_TAKEOFF:
            return self.hold_pos, none, none, self.hold_yaw, (auto[0], p["MPC_TKO_SPEED"], auto[2]), True
        goto_up = self.mode is Mode.AUTO_LOITER and self._goto and self.hold_pos[2] > self.pos[2] + 0.5
        return self.hold_pos, none, none, self.hold_yaw, auto, goto_up

    def _takeoff_handling(self, lim, t_us: int):
        """PX4's TakeoffHandling (src/modules/mc_pos_control/Takeoff): on the ground, the
        motors idle for COM_SPOOLUP_TIME after arming (None: idle); then, from the first
        request to climb, the upward speed limit ramps over MPC_TKO_RAMP_T from -g /
        MPC_Z_VEL_P_ACC (the velocity that asks for zero thrust) up to the mode's limit.
        Returns the limits (horizontal, up, down) to fly with."""
        p = self.p
        if self.contact and (t_us - self.t_armed_us) * 1e-6 < p["COM_SPOOLUP_TIME"]:
            return None
        if self._tko_us is None:
            if not self.contact:
                return lim                              # in the air already: no takeoff
            self._tko_us = t_us
        ramp_t = p["MPC_TKO_RAMP_T"]
        f = (t_us - self._tko_us) * 1e-6 / ramp_t if ramp_t > 0.0 else 1.0
        if f >= 1.0:
            return lim
        v0 = -self.g / max(self.pos_ctrl.gains.z_vel_p, 0.01)
        return (lim[0], min(lim[1], v0 + (lim[1] - v0) * f), lim[2])

    def _position_control(self):
        """Hold, takeoff, land and offboard position / velocity /
        acceleration setpoints: PX4's PositionControl
        (mavctl.control.px4.Px4PositionControl: P on position, PID on
        velocity, tilt and thrust limits, eq. 4) at 100 Hz, on the true state
        (PX4's own estimator is taken as perfect), or in the px4 estimator
        mode on the estimate LOCAL_POSITION_NED carries, as PX4 flies.  On the ground it idles,
        its integrator at rest, until the setpoint asks to leave it (PX4's
        takeoff handling, without its thrust ramp).  A setpoint it cannot
        fly (an axis with nothing set) gets PX4's failsafe setpoint: stop
        and wait (zero velocity).  Returns (attitude setpoint, paper frame;
        thrust 0..1)."""
        t_us = self.t_us
        fresh = self._pc_last_us is None
        dt = 0.0 if fresh else min(max(t_us - self._pc_last_us, 0), 100_000) * 1e-6
        if fresh:                                       # (re)started: PX4 resets when position control begins
            self.pos_ctrl.reset()
            self._pc_vel_prev = self.vel.copy()
            self._pc_vel_dot = np.zeros(3)
            self._traj_yaw = float(self.s[PSI])
        self._pc_last_us = t_us
        pos_sp, vel_sp, acc_sp, yaw_sp, lim, climb = self._position_setpoint(dt)
        # PX4's mc_pos_control flies on EKF2's estimate (vehicle_local_position), what
        # LOCAL_POSITION_NED and ODOMETRY carry: its errors are in the true track
        pos, vel = self.nav_pos(), self.nav_vel()
        if self.mode in AUTO_MODES and np.all(np.isfinite(pos_sp[:2])):
            # PX4's auto modes fly a smooth trajectory to the target, not a position step
            if fresh or self.smoother.p is None or (self.contact and not climb):
                self.smoother.reset(pos, vel)
            pos_sp, vel_sp, acc_sp = pos_sp.copy(), vel_sp.copy(), acc_sp.copy()
            pos_sp[:2], vel_sp[:2], acc_sp[:2] = self.smoother.step(pos_sp, dt, lim[0], self.p["MPC_ACC_HOR"],
                                                                       self.p["MPC_JERK_AUTO"])
        else:
            self.smoother.p = None
        lim = self._takeoff_handling(lim, t_us) if climb else lim
        if (self.contact and not climb) or lim is None:
            self._tko_us = None if not climb else self._tko_us
            self.pos_ctrl.reset()                       # landed (or spooling up): idle, nothing to wind up
            self._pc_vel_prev = vel.copy()
            return np.array([0.0, 0.0, yaw_sp]), 0.0
        if dt > 0.0:
            self._pc_vel_dot = lowpass_derivative(self._pc_vel_dot, vel, self._pc_vel_prev, dt, dt,
                                                  self.pos_ctrl.gains.veld_lp_hz)
        self._pc_vel_prev = vel.copy()
        psi = float(self.s[PSI])
        out = self.pos_ctrl.update(dt, pos, vel, self._pc_vel_dot, psi, pos_sp, vel_sp, acc_sp, lim)
        if out is None:
            if t_us - self._pc_warned_us >= 2_000_000:        # PX4 warns every 2 s (console only)
                self._pc_warned_us = t_us
                log.warning("%.3f s: invalid setpoints, Failsafe: stop and wait", self.t)
            none = np.full(3, math.nan)
            out = self.pos_ctrl.update(dt, pos, vel, self._pc_vel_dot, psi, none, np.zeros(3), none,
                                       self.speed_limits())
        return np.array([out.phi, out.theta, yaw_sp]), min(out.thrust_n / self.thrust_max, 1.0)

    # ------------------------------------------------------------ inputs
    def offer_setpoint(self, sp: Setpoint) -> None:
        """A valid setpoint addressed to this vehicle (any mode)."""
        changed = self.setpoint.kind is not sp.kind
        if changed:
            self._rate_ref = None
        self.setpoint = sp
        self._actuator_new = sp.kind is SetpointKind.ACTUATOR
        self.offboard.note(self.t_us)
        if changed and self.mode is Mode.OFFBOARD and sp.kind is SetpointKind.TRAJECTORY:
            self._pc_last_us = None
            self._pos_cmd = self._position_control()       # not the last hold's command until the next turn

    def command(self, cmd: int, p: list) -> int:
        """COMMAND_LONG/COMMAND_INT handled by the commander; returns MAV_RESULT.
        Unset (NaN) parameters mean 0 (SPEC.md 3); garbage is DENIED
        (command_problem).  param7 of NAV_TAKEOFF is AMSL."""
        p = [float(v) for v in p] + [math.nan] * (7 - len(p))
        why = command_problem(cmd, p, self.home_alt_amsl)
        if why is not None:
            self._say(SEV_WARNING, why)
            return DENIED
        q = [0.0 if not math.isfinite(v) else v for v in p]
        if cmd == CMD_ARM_DISARM:
            return self._cmd_arm(q[0], int(q[1]) == FORCE_MAGIC)
        if cmd == CMD_DO_SET_MODE:
            return self._cmd_set_mode(q[0], q[1], q[2])
        if cmd == CMD_NAV_TAKEOFF:
            alt = float(p[6]) - self.home_alt_amsl if math.isfinite(p[6]) else math.nan
            self.takeoff_alt = alt if math.isfinite(alt) and alt > 0.5 else self.p["MIS_TAKEOFF_ALT"]
            return self._switch(Mode.AUTO_TAKEOFF)
        if cmd == CMD_NAV_LAND:
            return self._switch(Mode.AUTO_LAND)
        if cmd == CMD_NAV_RTL:
            return self._switch(Mode.AUTO_RTL)
        if cmd == CMD_DO_REPOSITION:
            return self._cmd_reposition(p)
        if cmd == CMD_DO_CHANGE_SPEED:
            return self._cmd_change_speed(p)
        if cmd == CMD_DO_SET_HOME:
            self.set_home(p[0] == 1.0, p[4], p[5], p[6])
            return ACCEPTED
        if cmd in (CMD_MISSION_START, CMD_DO_SET_MISSION_CURRENT):
            if not self.missions.mission():
                self._say(SEV_WARNING, "Mission denied: no mission uploaded")
                return DENIED
            if math.isfinite(p[0]) and not self.mission_set_current(int(p[0])):
                return DENIED
            if cmd == CMD_MISSION_START:
                return self._switch(Mode.AUTO_MISSION)
            return ACCEPTED
        if cmd == CMD_DO_PAUSE_CONTINUE:
            # PX4 (Commander.cpp): 0 pauses into Hold, 1 continues the mission
            return self._switch(Mode.AUTO_MISSION if p[0] == 1.0 else Mode.AUTO_LOITER)
        return UNSUPPORTED

    def _cmd_reposition(self, p) -> int:
        """DO_REPOSITION (goto), as PX4 takes it: the commander switches to Hold
        when param2 has MAV_DO_REPOSITION_FLAGS_CHANGE_MODE (Commander.cpp), the
        navigator moves the hold position there, only when armed
        (navigator_main.cpp: "only update the reposition setpoint if armed");
        NaN latitude/longitude, altitude or yaw keep the current one; param1 a
        ground speed (m/s, -1 or NaN: the cruise speed)."""
        flags = int(p[1]) if math.isfinite(p[1]) else 0
        if not flags & REPOSITION_CHANGE_MODE and self.mode is not Mode.AUTO_LOITER:
            self._say(SEV_INFO, "Reposition: used when in Hold (CHANGE_MODE not set)")
            return ACCEPTED
        res = self._switch(Mode.AUTO_LOITER) if self.mode is not Mode.AUTO_LOITER else ACCEPTED
        if res != ACCEPTED or not self.armed:
            return res
        target = self.hold_pos.copy() if self.mode is Mode.AUTO_LOITER else self.pos.copy()
        if math.isfinite(p[4]) and math.isfinite(p[5]):
            target[:2] = to_local(p[4], p[5], self.origin[2], self.origin)[:2]
        if math.isfinite(p[6]):
            target[2] = p[6] - self.origin[2]
        self.hold_pos = target
        if math.isfinite(p[3]):
            self.hold_yaw = wrap_pi(-math.radians(p[3]))          # NED heading (deg) -> paper psi
        self.goto_speed = p[0] if math.isfinite(p[0]) and p[0] > 0 else None
        self._goto = True
        return ACCEPTED

    def _cmd_change_speed(self, p) -> int:
        """DO_CHANGE_SPEED: param1 0 (air) or 1 (ground speed) sets the auto
        modes' horizontal speed to param2 (m/s; -1 back to MPC_XY_CRUISE, -2
        unchanged), as PX4's navigator does for a multicopter
        (navigator_main.cpp, set_cruising_speed); climb and descent speeds
        (param1 2, 3) are not implemented."""
        kind = 1 if math.isnan(p[0]) else int(p[0])
        if kind in (2, 3):
            self._say(SEV_WARNING, "Change speed: climb/descent speed not supported")
            return UNSUPPORTED
        speed = p[1]
        if speed == -1.0:
            self.mrun.cruise = None
        elif math.isfinite(speed) and speed > 0:
            self.mrun.cruise = float(speed)
        self.goto_speed = None
        return ACCEPTED

    home_alt_amsl = 488.0

    @property
    def ready(self) -> bool:
        """Past the boot's SIM_READY_T (PX4: EKF2 has converged, the health checks pass)."""
        return self.t >= self.p["SIM_READY_T"]

    def _cmd_arm(self, what: float, force: bool) -> int:
        if what == 1.0:
            if self.armed:
                return ACCEPTED
            if not force and not self.ready:
                # PX4's commander while its health checks fail (the first seconds after boot)
                self._say(SEV_CRITICAL, "Arming denied: Resolve system health failures first")
                return TEMPORARILY_REJECTED
            if not force and self.mode is Mode.OFFBOARD and not self.offboard.fresh(self.t_us, self.p["COM_OF_LOSS_T"]):
                self._say(SEV_CRITICAL, "Arming denied: no offboard setpoints")
                return TEMPORARILY_REJECTED
            if not force and self.mode is Mode.AUTO_LAND:
                self._say(SEV_CRITICAL, "Arming denied: not possible in Land mode")
                return TEMPORARILY_REJECTED
            why = None if force else self._arm_problem()
            if why is not None:
                self._say(SEV_CRITICAL, why)
                return TEMPORARILY_REJECTED
            self.armed = True
            self.t_armed_us = self.t_us
            self._tko_us = None
            self.has_flown = not self.contact
            self.t_landed_us = None
            self.inner.reset(self.t, self.angles, self.euler_rates)
            if self.mode is Mode.AUTO_TAKEOFF and self.takeoff_alt <= 0.0:
                self.takeoff_alt = self.p["MIS_TAKEOFF_ALT"]
            self._say(SEV_INFO, "Armed by external command" + (" (forced)" if force else ""))
            return ACCEPTED
        if what == 0.0:
            if not self.armed:
                return ACCEPTED
            if not force and not self.contact:
                self._say(SEV_CRITICAL, "Disarming denied: not landed")
                return TEMPORARILY_REJECTED
            self._disarm("Disarmed by external command" + (" (forced)" if force else ""))
            return ACCEPTED
        self._say(SEV_WARNING, f"Arm/disarm: param1 must be 0 or 1, got {what:g}")
        return DENIED

    def _arm_problem(self) -> str | None:
        """PX4's arming checks this vehicle has states for
        (src/modules/commander/HealthAndArmingChecks/checks/: modeCheck,
        manualControlCheck, missionCheck), in their words as near as we know
        them: a mode that needs manual control without it, the throttle stick
        not low (Manual) or above centre (Altitude, Position), Mission mode
        without a mission."""
        if self.mode in NEEDS_STICKS and not self.sticks_fresh():
            return "Arming denied: no manual control input"
        if self.mode in STICK_MODES and self.sticks is not None and self.sticks_fresh():
            if self.mode in (Mode.MANUAL, Mode.STABILIZED) and self.sticks.throttle > 0.2:
                return "Arming denied: throttle stick not low"
            if self.mode in (Mode.ALTCTL, Mode.POSCTL) and self.sticks.throttle > 0.5 + self.p["MPC_HOLD_DZ"] / 2:
                return "Arming denied: throttle stick above centre"
        if self.mode is Mode.AUTO_MISSION and not self.missions.mission():
            return "Arming denied: no valid mission"
        return None

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.world.idle()
        self.failsafe = None
        self._say(SEV_INFO, why)
        if self.mode is not self.mode_after_disarm:
            # PX4 (UserModeIntention::onDisarm): back to the mode the user last chose that
            # allows arming; measured on SIH: Land -> Hold, and Offboard after an offboard-loss
            # failsafe and a Land, within 0.05 s of the disarm
            self._enter(self.mode_after_disarm)

    def _cmd_set_mode(self, base: float, main: float, sub: float) -> int:
        if not int(base) & 1:
            self._say(SEV_WARNING, "Mode change denied: base mode needs CUSTOM_MODE_ENABLED")
            return DENIED
        mode = mode_from_main_sub(main, sub)
        if mode is None:
            self._say(SEV_WARNING, f"Mode change denied: unknown mode {main:g}/{sub:g}")
            return DENIED
        return self._switch(mode)

    def _switch(self, mode: Mode) -> int:
        if mode not in SUPPORTED_MODES:
            self._say(SEV_WARNING, f"Switching to {mode.label} is not supported here")
            return DENIED
        if mode is Mode.OFFBOARD and not self.offboard.fresh(self.t_us, self.p["COM_OF_LOSS_T"]):
            self._say(SEV_CRITICAL, "Switching to Offboard is currently not available")
            return TEMPORARILY_REJECTED
        if mode in NEEDS_STICKS and not self.sticks_fresh():
            # PX4's modeCheck: a mode that needs manual control is unavailable without it
            self._say(SEV_CRITICAL, f"Switching to {mode.label} is currently not available: no manual control")
            return TEMPORARILY_REJECTED
        if mode is Mode.AUTO_MISSION and not self.missions.mission():
            self._say(SEV_CRITICAL, "Switching to Mission is currently not available: no mission")
            return TEMPORARILY_REJECTED
        if mode is Mode.AUTO_TAKEOFF and self.takeoff_alt <= 0.0:
            self.takeoff_alt = self.p["MIS_TAKEOFF_ALT"]
        self.failsafe = None
        if mode not in (Mode.AUTO_LAND, Mode.AUTO_RTL, Mode.AUTO_TAKEOFF):
            self.mode_after_disarm = mode
        if mode is not self.mode:
            self._enter(mode)
        return ACCEPTED

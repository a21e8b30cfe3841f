"""The simulated PX4 vehicle: eq. 1 with ground contact, the delayed GPS, an
inner loop for attitude and rate setpoints, an internal position controller
for the hold, takeoff and land modes, and PX4's commander rules (modes,
arming, offboard admission and failsafe, auto-disarm).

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
from dataclasses import dataclass

import numpy as np

from mavctl import frames
from mavctl.control.cascade import InnerLoop, kind as controller_kind
from mavctl.control.mixer import Mixer
from mavctl.control.position import virtual_to_attitude
from mavctl.control.util import wrap_pi
from mavctl.sim.model import PSI, X, Y
from mavctl.sim.sensors import DelayKind, DelayModel
from mavctl.sim.world import World

from .params import INNER_PX4, OBL_HOLD, OBL_LAND, OBL_POSCTL, ParamTable

log = logging.getLogger("sim_bridge.vehicle")

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_SEVERITY
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6
# MAV_CMD handled by the vehicle itself
CMD_NAV_LAND, CMD_NAV_TAKEOFF, CMD_DO_SET_MODE, CMD_ARM_DISARM = 21, 22, 176, 400
FORCE_MAGIC = 21196
# MAV_LANDED_STATE
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4
# type_mask bits of SET_ATTITUDE_TARGET (SPEC.md 3)
TM_ROLL_RATE, TM_PITCH_RATE, TM_YAW_RATE = 1, 2, 4
TM_THRUST_BODY, TM_THRUST, TM_ATTITUDE = 32, 64, 128

# bounds of a setpoint: PX4's largest MC_*RATE_MAX is 1800 deg/s; q must be a
# unit quaternion (MAVLink), within float32 rounding and a client's care
RATE_MAX_RAD_S = math.radians(1800.0)
Q_NORM_TOL = 0.1
# bounds of a NAV_TAKEOFF / NAV_LAND position (AMSL; nothing flies below the Dead Sea shore)
ALT_MIN_AMSL_M = -1000.0
TAKEOFF_MAX_ABOVE_HOME_M = 1000.0
COMMAND_NAMES = {CMD_NAV_LAND: "NAV_LAND", CMD_NAV_TAKEOFF: "NAV_TAKEOFF", CMD_DO_SET_MODE: "DO_SET_MODE",
                 CMD_ARM_DISARM: "ARM_DISARM"}

STREAM_GAP_S = 0.5          # "more than 2 Hz"
STREAM_MIN_S = 0.95         # "for about a second"
LOGIC_PERIOD_US = 10_000    # commander and internal position controller: 100 Hz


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


SUPPORTED_MODES = (Mode.OFFBOARD, Mode.POSCTL, Mode.AUTO_LOITER, Mode.AUTO_LAND, Mode.AUTO_TAKEOFF)
POSITION_MODES = (Mode.POSCTL, Mode.AUTO_LOITER, Mode.AUTO_LAND, Mode.AUTO_TAKEOFF)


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


@dataclass(frozen=True)
class Setpoint:
    kind: SetpointKind
    angles: np.ndarray | None = None       # paper frame phi, theta, psi (rad)
    rates_frd: np.ndarray | None = None    # body rates FRD (rad/s); None entries = hold 0
    thrust: float = 0.0                    # normalised 0..1 (1 = thrust_max_n)
    torque: np.ndarray | None = None       # paper frame U1..U3 (N m), ACTUATOR only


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
    used = [i for i, bit in enumerate((TM_ROLL_RATE, TM_PITCH_RATE, TM_YAW_RATE)) if not tm & bit]
    if not _finite(*(rates[i] for i in used)):
        raise SetpointError("SET_ATTITUDE_TARGET: body rates not finite")
    if any(abs(float(rates[i])) > RATE_MAX_RAD_S for i in used):
        raise SetpointError("SET_ATTITUDE_TARGET: body rate above 1800 deg/s")
    if not tm & TM_ATTITUDE:
        if not _finite(*q):
            raise SetpointError("SET_ATTITUDE_TARGET: q not finite")
        n = math.sqrt(sum(float(c) ** 2 for c in q))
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
    """When valid offboard setpoints arrived: PX4 admits OFFBOARD only after
    setpoints at more than 2 Hz for about a second (SPEC.md 3)."""

    def __init__(self):
        self.run_start_us: int | None = None
        self.last_us: int | None = None

    def note(self, t_us: int) -> None:
        if self.last_us is None or t_us - self.last_us > STREAM_GAP_S * 1e6:
            self.run_start_us = t_us
        self.last_us = t_us

    def age_s(self, t_us: int) -> float:
        return math.inf if self.last_us is None else (t_us - self.last_us) * 1e-6

    def established(self, t_us: int) -> bool:
        return (self.last_us is not None and self.age_s(t_us) <= STREAM_GAP_S
                and (t_us - self.run_start_us) * 1e-6 >= STREAM_MIN_S)


class Px4Cascade:
    """PX4-style inner loop: attitude P giving Euler-rate setpoints, then a
    rate PID giving angular accelerations, times the inertia (eq. 1: the
    torque U_i drives the i-th angle through b_i = 1/I_i; the drag term
    c_i x_2i of eq. 1 is compensated)."""

    def __init__(self, vehicle, table: ParamTable):
        self.I = vehicle.inertia
        self.c = np.asarray(vehicle.drag_rot) * vehicle.arm_m / self.I
        self.p = table
        self.t = None
        self.integ = np.zeros(3)
        self.rates_prev = np.zeros(3)
        self.saturated = np.zeros(3, dtype=bool)

    def reset(self, t: float, angles, rates=None) -> None:
        self.t = float(t)
        self.integ = np.zeros(3)
        self.rates_prev = np.zeros(3) if rates is None else np.asarray(rates, dtype=float).copy()
        self.saturated[:] = False

    def _gains(self):
        g = self.p
        kp = np.array([g["MC_ROLLRATE_P"], g["MC_PITCHRATE_P"], g["MC_YAWRATE_P"]])
        ki = np.array([g["MC_ROLLRATE_I"], g["MC_PITCHRATE_I"], g["MC_YAWRATE_I"]])
        kd = np.array([g["MC_ROLLRATE_D"], g["MC_PITCHRATE_D"], g["MC_YAWRATE_D"]])
        return kp, ki, kd

    def update(self, t: float, angles, rates, attitude_sp) -> np.ndarray:
        e = np.asarray(attitude_sp, dtype=float) - np.asarray(angles, dtype=float)
        e[2] = wrap_pi(e[2])
        k_att = np.array([self.p["MC_ROLL_P"], self.p["MC_PITCH_P"], self.p["MC_YAW_P"]])
        return self.update_rates(t, rates, k_att * e)

    def update_rates(self, t: float, rates, rate_sp) -> np.ndarray:
        rates = np.asarray(rates, dtype=float)
        dt = 0.0 if self.t is None else min(max(t - self.t, 0.0), 0.1)
        kp, ki, kd = self._gains()
        e = np.asarray(rate_sp, dtype=float) - rates
        if dt > 0.0:
            self.integ = np.where(self.saturated, self.integ, np.clip(self.integ + e * dt, -1.0, 1.0))
            d = (rates - self.rates_prev) / dt
        else:
            d = np.zeros(3)
        self.t, self.rates_prev = t, rates
        acc = kp * e + ki * self.integ - kd * d + self.c * rates
        return self.I * acc

    def commit(self, torque_wanted, torque_applied) -> None:
        """Anti-windup: freeze the integrator on axes the rotors could not deliver."""
        self.saturated = np.abs(np.asarray(torque_wanted) - np.asarray(torque_applied)[:3]) > 1e-9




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
        self.failsafe: str | None = None
        self.has_flown = False
        self.t_armed_us = 0
        self.t_landed_us: int | None = None
        self.events: list[tuple[int, str]] = []
        self.offboard = OffboardStream()
        self.setpoint = Setpoint(SetpointKind.NONE)
        self._actuator_new = False
        self.hold_pos = np.zeros(3)
        self.hold_yaw = 0.0
        self.takeoff_alt = 0.0
        self._pos_cmd = (np.zeros(3), 0.0)      # internal controller: angles (paper), thrust norm
        self._rate_ref = None                   # rate mode through an angle law: integrated reference
        self._inner_wanted = np.zeros(3)
        self._build_inner()
        self._apply_all_params()
        table.on_change(self._param_changed)

    # ------------------------------------------------------------ parameters
    def _apply_all_params(self) -> None:
        for name in ("SIM_GPS_DLY_MODE", "SIM_DIST_ATT", "SIM_GPS_NOISE", "SIM_INNER_DIV", "SIM_GPS_DROP",
                     "SIM_VEL_NOISE", "SIM_VEL_BIAS", "SIM_VEL_BIAS_T", "SIM_ATT_NOISE", "SIM_RATE_NOISE"):
            self._param_changed(name, self.p[name])

    def _param_changed(self, name: str, value: float) -> None:
        """A PARAM change reaches the world's sensors at once."""
        p, w = self.p, self.world
        if name.startswith("SIM_GPS_DLY"):
            kind = DelayKind(p.get_int("SIM_GPS_DLY_MODE"))
            if kind is not self.gps.delay.kind:
                self.gps.reset(self.t)
            self.gps.delay = DelayModel(kind, p["SIM_GPS_DLY_MIN"], p["SIM_GPS_DLY_MAX"])
        elif name.startswith("SIM_DIST"):
            w.set_disturbance(p["SIM_DIST_ATT"], p["SIM_DIST_POS"])
        elif name == "SIM_GPS_NOISE":
            self.gps.noise = value
        elif name == "SIM_GPS_DROP":
            self.gps.dropout = value
        elif name == "SIM_VEL_NOISE":
            w.vel_sensor.noise = value
        elif name == "SIM_VEL_BIAS":
            w.vel_sensor.bias_std = value
        elif name == "SIM_VEL_BIAS_T":
            w.vel_sensor.tau = value
        elif name == "SIM_ATT_NOISE":
            w.att_sensor.angle_noise = value
        elif name == "SIM_RATE_NOISE":
            w.att_sensor.rate_noise = value
        elif name == "SIM_INNER_LOOP":
            self._build_inner()
        elif name == "SIM_INNER_DIV":
            self._inner_div = int(value)

    def _build_inner(self) -> None:
        if self.p.get_int("SIM_INNER_LOOP") == INNER_PX4:
            self.inner = Px4Cascade(self.veh, self.p)
        else:
            self.inner = InnerLoop(self.params.controller, self.veh, controller_kind("c4"))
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

    def _apply(self, U) -> None:
        self.world.command(U)

    def landed_state(self) -> int:
        if self.contact:
            return LANDED_ON_GROUND
        if self.mode is Mode.AUTO_TAKEOFF:
            return LANDED_TAKEOFF
        if self.mode is Mode.AUTO_LAND:
            return LANDED_LANDING
        return LANDED_IN_AIR

    def _say(self, severity: int, text: str) -> None:
        self.events.append((severity, text))
        log.log(logging.WARNING if severity <= SEV_WARNING else logging.INFO, "%.3f s: %s", self.t, text)

    # ------------------------------------------------------------ physics
    def step(self) -> list:
        """Advance one physics step.  Returns the GPS samples released by the
        end of it (mavctl.sim.sensors.GpsSample, paper frame)."""
        if self.t_us % LOGIC_PERIOD_US == 0:
            self._logic()
        if self._actuator_new or (self.t_us // self.h_us) % self._inner_div == 0:
            # an actuator setpoint goes to the rotors at the next physics step,
            # not at the inner loop's next turn: it bypasses that loop
            self._actuator_new = False
            self._inner_step()
        was_down = self.world.contact
        released = self.world.step()                   # sensors, rotors, eq. 1 and the ground
        if was_down and not self.world.contact:
            self.has_flown = self.has_flown or self.armed
        elif self.world.contact and not was_down:
            self.t_landed_us = self.t_us
        return released

    # ------------------------------------------------------------ inner loop
    def _inner_step(self) -> None:
        if not self.armed:
            self.world.idle()
            return
        sp = self.setpoint if self.mode is Mode.OFFBOARD else None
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
                tq = self.inner.update_rates(t, rat, er)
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
            tq = out if isinstance(self.inner, Px4Cascade) else out.torque_nm
        U = self.world.command(np.append(tq, thrust * self.thrust_max))   # what the mixer commands
        if isinstance(self.inner, Px4Cascade):
            self.inner.commit(tq, U)
        else:
            self.inner.commit(U[:3])           # eq. 7's input: the torques the mixer asked for

    # ------------------------------------------------------------ commander
    def _logic(self) -> None:
        t_us = self.t_us
        p = self.p
        if self.mode is Mode.OFFBOARD and self.offboard.age_s(t_us) > p["COM_OF_LOSS_T"]:
            act = p.get_int("COM_OBL_RC_ACT")
            new = {OBL_POSCTL: Mode.POSCTL, OBL_HOLD: Mode.AUTO_LOITER, OBL_LAND: Mode.AUTO_LAND}[act]
            self.failsafe = "offboard lost"
            self._enter(new)
            self._say(SEV_CRITICAL, f"Failsafe activated: offboard lost, {new.label}")
        if self.armed:
            if not self.contact:
                self.has_flown = True
                self.t_landed_us = None
            elif self.has_flown:
                if self.t_landed_us is None:
                    self.t_landed_us = t_us
                lim = p["COM_DISARM_LAND"]
                if lim >= 0 and (t_us - self.t_landed_us) * 1e-6 >= lim:
                    self._disarm("Disarmed by auto disarm: landed")
            else:
                lim = p["COM_DISARM_PRFLT"]
                if lim >= 0 and (t_us - self.t_armed_us) * 1e-6 >= lim:
                    self._disarm("Disarmed by auto disarm: no takeoff")
        if self.mode is Mode.AUTO_TAKEOFF and self.armed and self.pos[2] >= self.takeoff_alt - 0.1:
            self._enter(Mode.AUTO_LOITER)
            self._say(SEV_INFO, "Takeoff complete, holding")
        if self.mode in POSITION_MODES:
            self._pos_cmd = self._position_control()

    def _enter(self, mode: Mode) -> None:
        if mode in (Mode.POSCTL, Mode.AUTO_LOITER, Mode.AUTO_LAND):
            self.hold_pos = self.pos.copy()
            self.hold_yaw = float(self.s[PSI])
        if mode is Mode.AUTO_TAKEOFF:
            self.hold_pos = np.array([self.s[X], self.s[Y], self.takeoff_alt])
            self.hold_yaw = float(self.s[PSI])
        if mode is Mode.OFFBOARD or self.mode is Mode.OFFBOARD:
            self.inner.reset(self.t, self.angles, self.euler_rates)
            self._rate_ref = None
        self.mode = mode
        if mode in POSITION_MODES:
            self._pos_cmd = self._position_control()

    def _position_control(self):
        """Hold, takeoff and land: P on position giving a velocity, P on
        velocity giving an acceleration (PX4's mc_pos_control shape), then
        eq. 4 for the attitude and thrust.  Uses the true state: PX4's own
        estimator is taken as perfect."""
        p = self.p
        pos, vel = self.pos, self.vel
        if self.mode is Mode.AUTO_LAND or (self.contact and self.mode is not Mode.AUTO_TAKEOFF):
            if self.contact:
                return np.array([0.0, 0.0, self.hold_yaw]), 0.0     # landed: idle
        e = self.hold_pos - pos
        v_sp = np.zeros(3)
        v_sp[:2] = p["MPC_XY_P"] * e[:2]
        n = float(np.hypot(*v_sp[:2]))
        if n > 2.0:
            v_sp[:2] *= 2.0 / n
        if self.mode is Mode.AUTO_LAND:
            v_sp[2] = -p["MPC_LAND_SPEED"]
        else:
            v_sp[2] = min(max(p["MPC_Z_P"] * e[2], -p["MPC_LAND_SPEED"]), p["MPC_TKO_SPEED"])
        a = np.array([p["MPC_XY_VEL_P"], p["MPC_XY_VEL_P"], p["MPC_Z_VEL_P"]]) * (v_sp - vel)
        a_xy_max = self.g * math.tan(p["MPC_TILTMAX_AIR"])
        n = float(np.hypot(*a[:2]))
        if n > a_xy_max:
            a[:2] *= a_xy_max / n
        c = np.asarray(self.veh.drag_lin) / self.m
        u = a + c * vel + np.array([0.0, 0.0, self.g])      # eq. 3: U_x, U_y, U_z wanted (eq. 1 drag undone)
        u[2] = max(u[2], 0.3 * self.g)
        phi, theta, u4 = virtual_to_attitude(u, float(self.s[PSI]), self.m)      # eq. 4
        return np.array([phi, theta, self.hold_yaw]), min(u4 / self.thrust_max, 1.0)

    # ------------------------------------------------------------ inputs
    def offer_setpoint(self, sp: Setpoint) -> None:
        """A valid setpoint addressed to this vehicle (any mode)."""
        if self.setpoint.kind is not sp.kind:
            self._rate_ref = None
        self.setpoint = sp
        self._actuator_new = sp.kind is SetpointKind.ACTUATOR
        self.offboard.note(self.t_us)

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
        return UNSUPPORTED

    home_alt_amsl = 488.0

    def _cmd_arm(self, what: float, force: bool) -> int:
        if what == 1.0:
            if self.armed:
                return ACCEPTED
            if not force and self.mode is Mode.OFFBOARD and not self.offboard.age_s(self.t_us) <= STREAM_GAP_S:
                self._say(SEV_CRITICAL, "Arming denied: no offboard setpoints")
                return TEMPORARILY_REJECTED
            if not force and self.mode is Mode.AUTO_LAND:
                self._say(SEV_CRITICAL, "Arming denied: not possible in Land mode")
                return TEMPORARILY_REJECTED
            self.armed = True
            self.t_armed_us = self.t_us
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

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.world.idle()
        self.failsafe = None
        self._say(SEV_INFO, why)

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
        if mode is Mode.OFFBOARD and not self.offboard.established(self.t_us):
            self._say(SEV_CRITICAL, "Switching to Offboard is currently not available")
            return TEMPORARILY_REJECTED
        if mode is Mode.AUTO_TAKEOFF and self.takeoff_alt <= 0.0:
            self.takeoff_alt = self.p["MIS_TAKEOFF_ALT"]
        self.failsafe = None
        if mode is not self.mode:
            self._enter(mode)
        return ACCEPTED

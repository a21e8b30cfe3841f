"""PX4's multicopter position control as a baseline outer loop.

The structure of PX4-Autopilot's mc_pos_control (PositionControl.cpp), in the
paper's frame (x north, y west, z up) and SI units: P on position -> velocity
setpoint (+ feed-forward, limited), PID on velocity -> acceleration setpoint
(+ feed-forward; D on the measured velocity's low-passed rate; integrator with
PX4's anti-windup), then gravity, the tilt limit, U_z >= uz_min, the thrust
limit with PX4's horizontal margin, and eq. 4 with the measured yaw.

It runs on the same estimates as OuterLoop: the delay observer's position
(eq. 17/18, fed with eq. 3 of the measured attitude and committed thrust) and
the measured current velocity.  PX4 has no disturbance observer, so eq. 18
gets d_hat = 0, as in c3: a constant disturbance d then biases the position
estimate by d / (k2 + k1 c), which no controller acting on it can remove; the
velocity integrator cancels d in the dynamics and drives the estimate to the
setpoint.  Like PX4 it does not compensate the model's linear drag.

Departures from PX4, both because hover thrust here is exactly m*g (no hover
thrust estimator) so a vertical disturbance sits in the z integrator: the xy
anti-windup compares a_xy with the a_xy the limited tilt stands for
(g T_xy / T_z) rather than T_xy/m, so it acts only when saturated; and after
the thrust limit the tilt is clamped again, so it never exceeds tilt_max.
Px4PositionControl is the part of it that is PX4's PositionControl class:
one step from a position / velocity / acceleration setpoint (any component
may be NaN, "not set", as in PX4's trajectory_setpoint) and the state to an
attitude and thrust.  Px4PositionLoop runs it on the observer's estimates;
sim_bridge's vehicle runs it as its own position controller (hold, takeoff,
land and offboard position / velocity setpoints).
Reimplemented from a reading of PX4's sources; nothing is copied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dataclasses import replace

from .cascade import ControllerConfig, ControllerKind, OuterOutput, ThrustHistory, predict, substitute_truth
from .observers import DelayObserver, DelayObserverState
from .position import PositionOutput, attitude_to_virtual, virtual_to_attitude
from .reference import RefPoint
from .util import floats3
from .vehicle import VehicleParams


@dataclass(frozen=True)
class Px4PositionGains:
    """PX4's position-control gains.  The velocity gains are in acceleration
    units (m/s^2 per m/s, PX4 v1.13+ *_ACC names), so they do not depend on
    the mass; PX4's hover thrust MPC_THR_HOVER is replaced by m*g exactly."""
    xy_p: float             # MPC_XY_P, 1/s
    z_p: float              # MPC_Z_P, 1/s
    xy_vel_p: float         # MPC_XY_VEL_P_ACC, 1/s
    xy_vel_i: float         # MPC_XY_VEL_I_ACC, 1/s^2
    xy_vel_d: float         # MPC_XY_VEL_D_ACC, -
    z_vel_p: float          # MPC_Z_VEL_P_ACC
    z_vel_i: float          # MPC_Z_VEL_I_ACC
    z_vel_d: float          # MPC_Z_VEL_D_ACC
    xy_vel_max: float       # MPC_XY_VEL_MAX, m/s
    z_vel_max_up: float     # MPC_Z_VEL_MAX_UP, m/s
    z_vel_max_dn: float     # MPC_Z_VEL_MAX_DN, m/s
    tilt_max: float         # MPC_TILTMAX_AIR, rad
    thr_xy_margin: float = 0.3   # MPC_THR_XY_MARG, fraction of the thrust limit
    veld_lp_hz: float = 5.0      # MPC_VELD_LP, velocity-derivative low-pass cutoff

    @classmethod
    def px4_defaults(cls) -> Px4PositionGains:
        """PX4-Autopilot's defaults, from src/modules/mc_pos_control/
        multicopter_position_control_gain_params.{c,yaml} (gains),
        multicopter_position_control_limits_params.yaml (speeds, tilt) and
        multicopter_position_control_params.yaml (margin, derivative filter).
        PX4 tunes them for vehicles hovering at about 0.5 thrust; being in
        acceleration units they apply to any mass (the paper's vehicle hovers
        at 0.5, the x500 at 0.57)."""
        return cls(xy_p=0.95, z_p=1.0, xy_vel_p=1.8, xy_vel_i=0.4, xy_vel_d=0.2,
                   z_vel_p=4.0, z_vel_i=2.0, z_vel_d=0.0, xy_vel_max=12.0,
                   z_vel_max_up=3.0, z_vel_max_dn=1.5, tilt_max=math.radians(45.0),
                   thr_xy_margin=0.3, veld_lp_hz=5.0)

    def __post_init__(self) -> None:
        vals = [getattr(self, k) for k in self.__dataclass_fields__]
        if not all(math.isfinite(v) and v >= 0.0 for v in vals):
            raise ValueError(f"Px4PositionGains must be finite and >= 0: {self}")
        if not (self.xy_vel_p > 0 and self.xy_vel_max > 0 and self.z_vel_max_up > 0
                and self.z_vel_max_dn > 0 and 0 < self.tilt_max < math.pi / 2 and self.thr_xy_margin < 1):
            raise ValueError(f"Px4PositionGains out of range: {self}")


def _finite(name: str, x) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {x!r}")
    return a


def _constrain_xy(v0: np.ndarray, v1: np.ndarray, vmax: float) -> np.ndarray:
    """|v0 + v1| <= vmax, keeping v0 (the position part) before v1 (feed-forward)."""
    if np.linalg.norm(v0 + v1) <= vmax:
        return v0 + v1
    n0 = float(np.linalg.norm(v0))
    if n0 >= vmax:
        return v0 / n0 * vmax
    u = v1 / np.linalg.norm(v1)              # v1 != 0 here, since |v0| < vmax
    m = float(u @ v0)
    return v0 + u * (-m + math.sqrt(m * m - (n0 * n0 - vmax * vmax)))


def lowpass_derivative(prev: np.ndarray, vel: np.ndarray, v_prev: np.ndarray, gap: float, dt: float,
                       cutoff_hz: float) -> np.ndarray:
    """The velocity's rate through a first-order low-pass (PX4 filters the
    derivative it feeds the D term with MPC_VELD_LP): gap is the time since
    v_prev, dt the (bounded) step the filter advances by."""
    alpha = dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz)) if cutoff_hz > 0 else 1.0
    return prev + alpha * ((vel - v_prev) / gap - prev)


@dataclass(frozen=True)
class Px4ControlOutput:
    """One step of Px4PositionControl (paper frame)."""
    phi: float                # attitude setpoint from eq. 4 at the given yaw, rad
    theta: float
    thrust_n: float           # U4, N
    thrust_vec: np.ndarray    # thrust vector after the limits, N
    acc_sp: np.ndarray        # acceleration setpoint before the limits (gravity not included), m/s^2
    vel_sp: np.ndarray        # velocity setpoint after the limits, m/s (NaN on an axis without one)


class Px4PositionControl:
    """PX4's PositionControl (src/modules/mc_pos_control/PositionControl/
    PositionControl.cpp) in the paper's frame: P on position -> velocity
    setpoint (+ feed-forward; the position part has priority within the
    horizontal limit), PID on velocity -> acceleration setpoint
    (+ feed-forward), tilt limit, U_z >= uz_min, thrust limit with the
    horizontal margin, the integrator's anti-windup, then eq. 4.

    Setpoints follow PX4's trajectory_setpoint: a NaN component is "not
    set".  Where the position is not set, the velocity setpoint is the
    feed-forward alone; where no velocity setpoint results, the acceleration
    is the feed-forward alone (and the integrator rests); an axis left with
    no acceleration at all, or x without y, makes the setpoint invalid:
    update() returns None and the caller does what PX4's
    MulticopterPositionControl does (its failsafe setpoint).  The state
    (pos, vel, vel_dot, yaw) must be finite."""

    def __init__(self, gains: Px4PositionGains, mass_kg: float, gravity_m_s2: float, thrust_max_n: float,
                 uz_min: float):
        self.set_gains(gains)
        self.m, self.g = float(mass_kg), float(gravity_m_s2)
        self.thrust_max = float(thrust_max_n)
        self.uz_min = float(uz_min)
        self.vel_int = np.zeros(3)       # velocity integrator, m/s^2
        self.vel_sp = np.zeros(3)        # last velocity setpoint, m/s

    def set_gains(self, gains: Px4PositionGains) -> None:
        """New gains (a parameter change); the integrator is kept."""
        self.gains = gn = gains
        self.kp = np.array([gn.xy_p, gn.xy_p, gn.z_p])
        self.kv = np.array([gn.xy_vel_p, gn.xy_vel_p, gn.z_vel_p])
        self.ki = np.array([gn.xy_vel_i, gn.xy_vel_i, gn.z_vel_i])
        self.kd = np.array([gn.xy_vel_d, gn.xy_vel_d, gn.z_vel_d])

    def reset(self) -> None:
        self.vel_int = np.zeros(3)
        self.vel_sp = np.zeros(3)

    def update(self, dt: float, pos, vel, vel_dot, yaw: float, pos_sp, vel_ff, acc_ff,
               vel_max: tuple[float, float, float] | None = None) -> Px4ControlOutput | None:
        """dt: the step (s, 0 leaves the integrator alone); vel_dot: the
        velocity's filtered rate (D term); yaw: the yaw eq. 4 uses (the
        measured one); pos_sp, vel_ff, acc_ff: the setpoint (NaN = not set);
        vel_max: (horizontal, up, down) speed limits, m/s (default the gains')."""
        gn = self.gains
        xy_max, up_max, dn_max = (gn.xy_vel_max, gn.z_vel_max_up, gn.z_vel_max_dn) if vel_max is None else vel_max
        pos_sp, vel_ff, acc_ff = (np.asarray(a, dtype=float) for a in (pos_sp, vel_ff, acc_ff))

        # position P -> velocity setpoint (position part has priority in xy)
        v_pos = self.kp * (pos_sp - pos)
        pos_ok, ff_ok = np.isfinite(v_pos), np.isfinite(vel_ff)
        v0 = np.where(pos_ok, v_pos, 0.0)
        v1 = np.where(ff_ok, vel_ff, 0.0)
        has_v = pos_ok | ff_ok
        if has_v[0] != has_v[1]:
            return None                       # x and y come in pairs (PX4)
        self.vel_sp = vel_sp = np.full(3, math.nan)
        if has_v[0]:
            vel_sp[:2] = _constrain_xy(v0[:2], v1[:2], xy_max)
        if has_v[2]:
            vel_sp[2] = min(max(v0[2] + v1[2], -dn_max), up_max)
        # velocity PID -> acceleration setpoint (D on the measured velocity's rate)
        vel_err = vel_sp - vel
        a_ff = np.where(np.isfinite(acc_ff), acc_ff, 0.0)
        acc_sp = a_ff + self.kv * vel_err + self.vel_int - self.kd * vel_dot
        acc_sp = np.where(np.isfinite(vel_err), acc_sp, acc_ff)
        if not np.all(np.isfinite(acc_sp)):
            return None

        # thrust direction from (a_x, a_y, g) (PX4 decouples tilt from a_z), tilt limit
        tan_max = math.tan(gn.tilt_max)
        h = acc_sp[:2] / self.g
        nh = float(np.linalg.norm(h))
        if nh > tan_max:
            h *= tan_max / nh
        uz_raw = self.g + acc_sp[2]
        uz = max(uz_raw, self.uz_min)
        T = self.m * uz * np.array([h[0], h[1], 1.0])       # thrust vector, N
        # thrust limit: vertical first, keeping a horizontal margin (PX4)
        tmax = self.thrust_max
        txy = float(np.linalg.norm(T[:2]))
        T[2] = min(T[2], math.sqrt(tmax ** 2 - min(txy, gn.thr_xy_margin * tmax) ** 2))
        txy_max = math.sqrt(max(tmax ** 2 - T[2] ** 2, 0.0))
        txy_max = min(txy_max, T[2] * tan_max)              # keep the tilt limit too
        if txy > txy_max:
            T[:2] *= txy_max / txy
        at_min = uz_raw <= self.uz_min
        at_max = T[2] < self.m * uz - 1e-9

        # integrator with anti-windup: z freezes at a thrust limit, xy tracks (PX4)
        if (at_min and vel_err[2] <= 0.0) or (at_max and vel_err[2] >= 0.0):
            vel_err[2] = 0.0
        acc_xy_prod = self.g * T[:2] / T[2]   # the a_xy this tilt stands for (module doc)
        acc_lim = acc_xy_prod if acc_sp[:2] @ acc_sp[:2] > acc_xy_prod @ acc_xy_prod else acc_sp[:2]
        vel_err[:2] -= 2.0 / gn.xy_vel_p * (acc_sp[:2] - acc_lim)
        vel_err = np.where(np.isfinite(vel_err), vel_err, 0.0)     # no velocity control: the I term rests
        self.vel_int = self.vel_int + self.ki * vel_err * dt
        self.vel_int[2] = min(max(self.vel_int[2], -self.g), self.g)

        # eq. 4 at the given (measured) yaw
        phi, theta, u4 = virtual_to_attitude(T / self.m, yaw, self.m)
        return Px4ControlOutput(phi, theta, min(u4, tmax), T, acc_sp, vel_sp)


class Px4PositionLoop:
    """Drop-in for cascade.OuterLoop with PX4's position-control structure
    (Px4PositionControl on the delay observer's estimates)."""

    def __init__(self, cfg: ControllerConfig, vehicle: VehicleParams, kind: ControllerKind,
                 gains: Px4PositionGains | None = None):
        self.cfg, self.v, self.kind = cfg, vehicle, kind
        # PX4's gains; the tilt limit is the one every controller here shares
        self.gains = replace(Px4PositionGains.px4_defaults(), tilt_max=cfg.max_tilt_rad) if gains is None else gains
        self.m, self.g = vehicle.mass_kg, vehicle.gravity_m_s2
        self.core = Px4PositionControl(self.gains, self.m, self.g, vehicle.thrust_max_n, cfg.uz_min)
        self.gvec = np.array([0.0, 0.0, self.g])
        self.c = np.asarray(vehicle.drag_lin) / self.m
        self.obs = DelayObserver(cfg.delay_k1, cfg.delay_k2, self.c, self.gvec, cfg.delay_history_s,
                                 kv=cfg.delay_kv, kb=cfg.delay_kb, compensate=cfg.delay_compensate)
        self.t: float | None = None
        self.raw_pos: np.ndarray | None = None
        self.samples = 0
        self.vel_dot = np.zeros(3)       # filtered derivative of the measured velocity

    @property
    def vel_int(self) -> np.ndarray:
        """The velocity integrator, m/s^2."""
        return self.core.vel_int

    @property
    def vel_sp(self) -> np.ndarray:
        """The last velocity setpoint, m/s."""
        return self.core.vel_sp

    def reset(self, t: float, pos, vel=None, attitude=(0.0, 0.0, 0.0)) -> None:
        pos = _finite("pos", pos)
        vel = np.zeros(3) if vel is None else _finite("vel", vel)
        att = tuple(float(a) for a in _finite("attitude", attitude))
        self.t = float(_finite("t", t))
        self.obs.reset(self.t, pos, vel)
        self.raw_pos = pos.copy()
        self.core.reset()
        self.vel_dot, self.v_prev = np.zeros(3), vel.copy()
        self._att = att
        self.history = ThrustHistory()
        self.history.clear(self.t, self.m * self.g)
        self.commit(self.m * self.g)          # as if hovering until the first command
        self._state = DelayObserverState(self.obs.pos.copy(), self.obs.vel.copy(), np.zeros(3), math.nan)

    def commit(self, thrust_n: float) -> None:
        """Record the thrust U4 really applied until the next update."""
        self.thrust = float(_finite("thrust_n", thrust_n))
        self.history.add(self.t, self.thrust)

    def add_position_sample(self, t_sample: float, pos) -> bool:
        pos = _finite("pos", pos)
        t_sample = float(_finite("t_sample", t_sample))
        self.samples += 1
        if not self.kind.delay_observer:
            self.raw_pos = pos.copy()
            return True
        return self.obs.add_sample(t_sample, pos)

    def update(self, t: float, ref: RefPoint, attitude, velocity=None, lead_s: float = 0.0,
               truth=None) -> OuterOutput:
        """attitude: measured phi, theta, psi (rad); velocity: current velocity
        (m/s) or None; truth: as OuterLoop.update."""
        if self.t is None:
            raise RuntimeError("Px4PositionLoop.update before reset")
        t = float(_finite("t", t))
        att = tuple(float(a) for a in _finite("attitude", attitude))
        p_d, v_d, a_d = (_finite(f"ref.{k}", getattr(ref, k)) for k in ("pos", "vel", "acc"))
        _finite("ref.yaw", ref.yaw)
        vel_meas = None if velocity is None else _finite("velocity", velocity)
        gap = t - self.t
        dt = 0.0
        if gap > 1e-9:
            th = self.history.at(t - lead_s)            # the thrust in force then
            u_held = 0.5 * (attitude_to_virtual(*self._att, th, self.m) + attitude_to_virtual(*att, th, self.m))
            n = max(1, math.ceil(gap / self.cfg.max_dt_s - 1e-9))
            for _ in range(n):                # eq. 18 with d_hat = 0: PX4 has no DOB
                self._state = self.obs.update(gap / n, u_held, np.zeros(3), vel_meas)
            self.t, dt = t, min(gap, self.cfg.max_dt_s)
        pos = self._state.pos if self.kind.delay_observer else self.raw_pos
        vel = vel_meas if vel_meas is not None else self._state.vel
        if truth is not None:
            pos, vel = (np.array(x) for x in substitute_truth(truth, floats3(pos), floats3(vel)))
        if lead_s > 0.0:                      # link latency, as OuterLoop
            a = attitude_to_virtual(*att, self.history.mean_after(t - lead_s), self.m) - self.gvec
            pos, vel = (np.array(x) for x in predict(floats3(pos), floats3(vel), floats3(a), lead_s))
        if dt > 0.0:                          # velocity derivative, first-order low-pass
            self.vel_dot = lowpass_derivative(self.vel_dot, vel, self.v_prev, gap, dt, self.gains.veld_lp_hz)
        self.v_prev = vel.copy()

        out = self.core.update(dt, pos, vel, self.vel_dot, att[2], p_d, v_d, a_d)
        if out is None:                       # cannot happen: the reference is finite (checked above)
            raise RuntimeError("Px4PositionControl: invalid setpoint")
        phi, theta, u4 = out.phi, out.theta, out.thrust_n
        self._att = att
        self.commit(u4)
        law = PositionOutput(attitude_to_virtual(phi, theta, att[2], u4, self.m), out.acc_sp + self.gvec,
                             phi, theta, u4, pos - p_d, vel - v_d, np.full(3, math.nan))
        return OuterOutput(np.array([phi, theta, float(ref.yaw)]), u4, law, self._state, np.zeros(3))

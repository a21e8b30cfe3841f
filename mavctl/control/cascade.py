"""The four controllers of section 4 as compositions of the laws.

  c1  SMC inner law       + both disturbance observers + delay observer
  c2  FTSMC inner law     + both disturbance observers + delay observer
  c3  NFTSMC inner law    + delay observer, no disturbance observers
  c4  NFTSMC inner law    + both disturbance observers + delay observer (the paper's)

Outer and inner loops are separate objects, so the inner loop can run inside
the vehicle (attitude setpoints) or in the client (torque setpoints).
Every gain the controllers share comes from the same ControllerConfig.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import jit
from .attitude import SURFACE_CODE, AttitudeGains, AttitudeLaw, AttitudeOutput, Surface, _law3
from .filters import BandwidthSchedule, CommandFilter, LowPass, _zoh3
from .mixer import Mixer
from .observers import DelayObserver, DelayObserverState, DisturbanceObserver, _dob3, make_position_dob
from .position import (LightPlantGains, PositionGains, PositionLaw, PositionOutput, blend_gains, eq3, light_share,
                       thrust_effectiveness)
from .reference import RefPoint
from .util import ArrayField, Lazy, check_dt, floats3
from .vehicle import VehicleParams


@dataclass(frozen=True)
class ControllerConfig:
    position: PositionGains
    attitude: AttitudeGains
    pos_dob_L: np.ndarray
    att_dob_L: np.ndarray
    delay_k1: np.ndarray
    delay_k2: np.ndarray
    delay_history_s: float
    filter_omega: np.ndarray
    filter_zeta: float
    max_tilt_rad: float
    uz_min: float
    max_dt_s: float = 0.1
    pos_dob_lpf: float = 0.0          # rad/s, low-pass on eq. 8's estimate (0: none)
    delay_kv: np.ndarray | float = 0.0   # 1/s, current-velocity gain of the delay observer (0: eq. 18)
    delay_kb: np.ndarray | float = 0.0   # 1/s, its velocity-bias gain
    delay_compensate: bool = False       # innovation carried to the present (observers.DelayObserver)
    pos_dob_omega: np.ndarray | float = 0.0  # rad/s, poles of the ramp-model observer instead of eq. 8 (0: eq. 8)
    filter_budget: float = 0.0           # rad^2/s^5, the command filter's noise budget (0: fixed omega)
    filter_omega_min: float = 2.0        # rad/s, the lowest roll/pitch bandwidth the budget may choose
    lead_dob: np.ndarray | float = 1.0   # share of d_hat in the prediction over the link's lead, per axis
    light: LightPlantGains | None = None  # the outer poles for a lighter plant (None: PositionGains always)


@dataclass(frozen=True)
class ControllerKind:
    name: str
    surface: Surface
    disturbance_observers: bool
    delay_observer: bool = True
    outer: str = "smc"             # "smc": eq. 39-41; "px4": PX4's position control (control/px4.py)


KINDS = {
    "c1": ControllerKind("c1", Surface.SMC, True),
    "c2": ControllerKind("c2", Surface.FTSMC, True),
    "c3": ControllerKind("c3", Surface.NFTSMC, False),
    "c4": ControllerKind("c4", Surface.NFTSMC, True),
    # the baseline a PX4 user would pick: PX4's position control on the same
    # estimates, with c4's inner loop where the client runs one (torque setpoints)
    "px4": ControllerKind("px4", Surface.NFTSMC, True, outer="px4"),
}


class ThrustHistory:
    """The thrusts committed at each step's (measurement) time t, which the
    vehicle applies from t + lead on (lead: the link's round trip, from the
    measurement's stamp to the setpoint's arrival).  Lets the observers take
    the thrust really in force over an interval, and the prediction over the
    lead take the thrusts already sent but not yet applied."""

    def __init__(self, n: int = 512):
        from collections import deque
        self._h = deque(maxlen=n)

    def clear(self, t: float, thrust: float) -> None:
        self._h.clear()
        self._h.append((t, thrust))

    def add(self, t: float, thrust: float) -> None:
        if self._h and self._h[-1][0] >= t:
            self._h.pop()
        self._h.append((t, thrust))

    def at(self, t: float) -> float:
        """The thrust in force at t (committed at or before it)."""
        for tc, th in reversed(self._h):
            if tc <= t + 1e-9:
                return th
        return self._h[0][1]

    def mean_after(self, t: float) -> float:
        """Mean of the thrusts committed after t (the newest if none).  From the
        newest back: a lead is a few steps of the history's 512."""
        total, n = 0.0, 0
        for tc, th in reversed(self._h):
            if tc <= t + 1e-9:
                break
            total, n = total + th, n + 1
        return total / n if n else self._h[-1][1]


def substitute_truth(truth, pos, vel):
    """(position, velocity) for the law: truth's where it gives them (not
    None), else the estimates; as lists of floats."""
    tp, tv = truth
    return (pos if tp is None else floats3(tp)), (vel if tv is None else floats3(tv))


def predict(pos, vel, accel, lead_s: float):
    """Constant-acceleration prediction over the lead, on 3 floats each
    (lists or tuples); returns (pos, vel) as lists."""
    l2 = lead_s ** 2
    return ([pos[i] + vel[i] * lead_s + 0.5 * accel[i] * l2 for i in (0, 1, 2)],
            [vel[i] + accel[i] * lead_s for i in (0, 1, 2)])


def _axes3(*arrays) -> tuple:
    """Per-axis float tuples of 3-vectors (or scalars)."""
    return tuple(zip(*(np.broadcast_to(np.asarray(a, dtype=float), (3,)).tolist() for a in arrays)))


def kind(name: str) -> ControllerKind:
    try:
        return KINDS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(KINDS)}") from None


class OuterOutput(Lazy):
    """attitude_sp: phi_d, theta_d, psi_d (rad); thrust_n: U4; law; observer;
    d_hat: the position disturbance estimate (m/s^2).  The vectors may be
    given as floats: they are made arrays when read (util.Lazy)."""

    __slots__ = ("_attitude_sp", "_d_hat", "law", "observer", "thrust_n")
    _fields = ("attitude_sp", "thrust_n", "law", "observer", "d_hat")
    attitude_sp = ArrayField()
    d_hat = ArrayField()

    def __init__(self, attitude_sp, thrust_n: float, law: PositionOutput, observer: DelayObserverState, d_hat):
        self._attitude_sp, self.thrust_n, self.law, self.observer, self._d_hat = \
            attitude_sp, thrust_n, law, observer, d_hat


class OuterLoop:
    """Delay observer (eq. 17/18) + position disturbance observer (eq. 8) +
    position law (eq. 41) + eq. 4.

    The disturbance observer needs the current velocity (SPEC 5): pass it to
    update(); without it (delayed positions only) that observer is bypassed.
    The virtual input u_j fed to eq. 8 and eq. 18 is eq. 3 evaluated with the
    measured attitude and the thrust that was commanded: the acceleration the
    vehicle really got, not the one the law asked for.  With the commanded
    one, the observer would take the inner loop's lag for a disturbance and
    close a second, poorly damped loop around it.
    With delay_observer False, the raw newest position sample and the given
    velocity go straight into the law (the "no compensation" baseline).
    """

    def __init__(self, cfg: ControllerConfig, vehicle: VehicleParams, kind: ControllerKind):
        self.cfg, self.v, self.kind = cfg, vehicle, kind
        self.m = vehicle.mass_kg
        self.c = np.asarray(vehicle.drag_lin) / self.m
        self.gvec = np.array([0.0, 0.0, vehicle.gravity_m_s2])
        self.law = PositionLaw(cfg.position, self.m, vehicle.gravity_m_s2, vehicle.drag_lin,
                               vehicle.thrust_max_n, cfg.max_tilt_rad, cfg.uz_min)
        self.dob = make_position_dob(cfg.pos_dob_L, cfg.pos_dob_omega)
        self.d_lpf = LowPass(cfg.pos_dob_lpf)
        self.obs = DelayObserver(cfg.delay_k1, cfg.delay_k2, self.c, self.gvec,
                                 cfg.delay_history_s, kv=cfg.delay_kv, kb=cfg.delay_kb,
                                 compensate=cfg.delay_compensate)
        self.t = None
        self.raw_pos = None
        self.samples = 0
        self._axes_of = self._lead_of = None

    def reset(self, t: float, pos, vel=None, attitude=(0.0, 0.0, 0.0)) -> None:
        vel = np.zeros(3) if vel is None else np.asarray(vel, dtype=float)
        self.t = float(t)
        self.obs.reset(t, pos, vel)
        self.dob.reset(vel)
        self.d_lpf.reset(np.zeros(3))
        self.v_prev = vel.copy()
        self.raw_pos = np.asarray(pos, dtype=float).copy()
        self._att = tuple(float(a) for a in attitude)
        self.history = ThrustHistory()
        self.history.clear(self.t, self.m * self.gvec[2])
        self.commit(self.m * self.gvec[2])           # as if hovering until the first command
        light = self.cfg.light
        self.effectiveness = 1.0 + light.margin if light is not None else 1.0   # start on the light gains
        self._gains_of = None
        self._state = DelayObserverState(self.obs.pos.copy(), self.obs.vel.copy(), np.zeros(3), math.nan)

    def commit(self, thrust_n: float) -> None:
        """Record the thrust U4 that is really sent at this step (default: the
        one update() returned)."""
        self.thrust = float(thrust_n)
        self.history.add(self.t, self.thrust)

    def add_position_sample(self, t_sample: float, pos) -> bool:
        self.samples += 1
        if not self.kind.delay_observer:
            self.raw_pos = np.asarray(pos, dtype=float).copy()
            return True
        return self.obs.add_sample(t_sample, pos)

    # the velocity of the last update, kept as Python floats
    v_prev = property(lambda self: np.array(self._v_prev),
                      lambda self, v: setattr(self, "_v_prev", floats3(np.asarray(v, dtype=float))))

    def update(self, t: float, ref: RefPoint, attitude, velocity=None, lead_s: float = 0.0,
               truth=None) -> OuterOutput:
        """attitude: measured phi, theta, psi (rad) and velocity: current
        velocity (m/s) or None, both measured at t; lead_s: how long after t
        the setpoint returned will take effect (the link's round trip; ref is
        the reference at t + lead_s).  truth: (position, velocity) to give
        eq. 41 instead of the estimates, either None (a simulation's
        diagnostic, study.oracle_study; the observers run as they would)."""
        if self.t is None:
            raise RuntimeError("OuterLoop.update before reset")
        # each axis on Python floats: numpy's per-call overhead is most of the cost of 3-vectors
        gap = t - self.t
        use_dob = self.kind.disturbance_observers and velocity is not None
        att = floats3(attitude)
        vel_f = None if velocity is None else floats3(velocity)
        axes = self._axes()
        if gap > 1e-9:
            # eq. 3 over the interval: the thrust in force then (sent lead_s
            # earlier), the attitude averaged
            th = self.history.at(t - lead_s)
            a0, a1 = eq3(*self._att, th, self.m), eq3(*att, th, self.m)
            u_held = [0.5 * (a0[0] + a1[0]), 0.5 * (a0[1] + a1[1]), 0.5 * (a0[2] + a1[2])]
            # a long gap (a stalled link) is crossed in steps of at most max_dt, so
            # the observers stay stable and the delay observer's clock stays on t
            max_dt = self.cfg.max_dt_s
            n = 1 if gap <= max_dt else max(1, math.ceil(gap / max_dt - 1e-9))
            h = check_dt(gap / n)
            d_for_obs = [0.0, 0.0, 0.0]
            for _ in range(n):
                if use_dob:
                    vp = self._v_prev
                    (c0, g0), (c1, g1), (c2, g2) = axes
                    a_known = [-c0 * vp[0] + u_held[0] - g0, -c1 * vp[1] + u_held[1] - g1,
                               -c2 * vp[2] + u_held[2] - g2]                             # eq. 6 without d
                    # eq. 8 (or its ramp-model departure)
                    d_for_obs = self.d_lpf.update_floats(h, self.dob.update_floats(h, vel_f, a_known))
                self._state = self.obs._update_floats(h, u_held, d_for_obs, vel_f)   # eq. 18
            if use_dob and self.cfg.light is not None:
                self.effectiveness = thrust_effectiveness(self.effectiveness, gap, self.cfg.light.omega,
                                                          u_held[2], d_for_obs[2])
            self.t = t
        d_hat = self.d_lpf.y_floats() if use_dob else [0.0, 0.0, 0.0]
        st = self._state
        if self.kind.delay_observer:
            pos_hat, vel_hat = st.floats("pos"), st.floats("vel")
        else:
            pos_hat = self.raw_pos.tolist()
            vel_hat = vel_f if vel_f is not None else st.floats("vel")
        if truth is not None:
            pos_hat, vel_hat = substitute_truth(truth, pos_hat, vel_hat)
        if lead_s > 0.0:
            # link latency: the state when this setpoint takes effect, with the
            # thrusts already sent but not yet applied, and the share w of
            # d_hat that position.lead_dob gives each axis (departure: sitl.toml
            # takes none on x and y; README, "The realistic world")
            th = self.history.mean_after(t - lead_s)
            a3, w = eq3(*att, th, self.m), self._lead_w()
            a = [a3[i] - g - c * vel_hat[i] + w[i] * d_hat[i] for i, (c, g) in enumerate(axes)]   # eq. 6
            pos_hat, vel_hat = predict(pos_hat, vel_hat, a, lead_s)
        if use_dob and self.cfg.light is not None:
            self._schedule_gains(lead_s)
        out = self.law.update_floats(pos_hat, vel_hat, floats3(ref.pos), floats3(ref.vel), floats3(ref.acc),
                                     d_hat, att[2])
        self._v_prev = vel_f if vel_f is not None else st.floats("vel")
        self._att = att
        self.commit(out.thrust_n)
        return OuterOutput((out.phi_d, out.theta_d, float(ref.yaw)), out.thrust_n, out, self._state, d_hat)

    def _schedule_gains(self, lead_s: float) -> None:
        """The law's lambda and K between cfg.position and cfg.light by the
        thrust effectiveness and the link's lead (position.LightPlantGains);
        rebuilt when the share, either set of gains (live tuning) or the
        config changes."""
        cfg = self.cfg
        f = light_share(self.effectiveness, cfg.light.margin, lead_s, cfg.light.lead)
        of = self._gains_of
        if of is None or of[0] is not cfg.position or of[1] is not cfg.light or of[2] != f:
            self.law.g = cfg.position if f == 0.0 else blend_gains(cfg.position, cfg.light, f)
            self._gains_of = (cfg.position, cfg.light, f)

    def _lead_w(self) -> list:
        """position.lead_dob per axis as floats, rebuilt when the gains are replaced (live tuning)."""
        w = self.cfg.lead_dob
        if self._lead_of is not w:
            self._lead_wf = np.broadcast_to(np.asarray(w, dtype=float), (3,)).tolist()
            self._lead_of = w
        return self._lead_wf

    def _axes(self):
        """Per-axis floats (c, g) of eq. 6, rebuilt if c or gvec is replaced."""
        of = self._axes_of
        if of is None or of[0] is not self.c or of[1] is not self.gvec:
            self._axes_c = _axes3(self.c, self.gvec)
            self._axes_of = (self.c, self.gvec)
        return self._axes_c


class InnerOutput(Lazy):
    """law; ref, ref_dot: the filtered desired angles and their rates; d_hat:
    the attitude disturbance estimate (rad/s^2).  The vectors may be given as
    floats: they are made arrays when read (util.Lazy)."""

    __slots__ = ("_d_hat", "_ref", "_ref_dot", "law")
    _fields = ("law", "ref", "ref_dot", "d_hat")
    ref = ArrayField()
    ref_dot = ArrayField()
    d_hat = ArrayField()

    def __init__(self, law: AttitudeOutput, ref, ref_dot, d_hat):
        self.law, self._ref, self._ref_dot, self._d_hat = law, ref, ref_dot, d_hat

    @property
    def torque_nm(self) -> np.ndarray:
        return self.law.torque_nm


@jit.kernel
def _inner3(code, kl, kf, kd, dobs, dt, a0, a1, a2, w0, w1, w2, s0, s1, s2, r0, r1, r2, rd0, rd1, rd2,
            ak0, ak1, ak2, Z0, Z1, Z2, d0, d1, d2):
    """One step of InnerLoop on floats, the three kernels in one call: eq. 7
    (observers._dob3, when dobs; ak: its f(X) + b u, Z and d: its state), the
    command filter (filters._zoh3; kf: its step's constants, r and r' its
    state) toward the setpoint s with the yaw unwrapped next to r2, and
    eq. 26-31 (attitude._law3; kl: its constants) on the angles a and rates w.
    Returns (Z, d_hat, r, r', r'', the law's fields)."""
    if dobs:
        Z, d = _dob3(kd, dt, w0, w1, w2, ak0, ak1, ak2, Z0, Z1, Z2, d0, d1, d2)        # eq. 7
    else:
        Z, d = (Z0, Z1, Z2), (0.0, 0.0, 0.0)
    s2 = r2 + ((s2 - r2 + math.pi) % (2.0 * math.pi) - math.pi)        # no yaw wrap jumps (util.wrap_pi)
    r, rd, rdd = _zoh3(kf, r0, r1, r2, rd0, rd1, rd2, s0, s1, s2, dt)
    f = _law3(code, kl, a0, a1, a2, w0, w1, w2, r[0], r[1], r[2], rd[0], rd[1], rd[2], rdd[0], rdd[1], rdd[2],
              d[0], d[1], d[2])                                          # eq. 26-31
    return Z, d, r, rd, rdd, f


def _warm() -> None:
    _inner3(2, jit.consts([1.0] * 21), jit.consts([0.5] * 18), jit.consts([1.0] * 3), True, *[0.1] * 25)


class InnerLoop:
    """Command filter on the desired angles + attitude disturbance observer
    (eq. 7) + the sliding attitude law (eq. 28-31)."""

    def __init__(self, cfg: ControllerConfig, vehicle: VehicleParams, kind: ControllerKind):
        self.cfg, self.kind = cfg, kind
        I = vehicle.inertia
        self.b = 1.0 / I
        self.c = np.asarray(vehicle.drag_rot) * vehicle.arm_m / I
        self.law = AttitudeLaw(kind.surface, cfg.attitude, I, vehicle.drag_rot, vehicle.arm_m,
                               vehicle.torque_max_nm)
        self.filter = CommandFilter(cfg.filter_omega, cfg.filter_zeta)
        # departure: the roll/pitch bandwidth from the setpoints' noise (filters.BandwidthSchedule)
        self.schedule = BandwidthSchedule(cfg.filter_budget, cfg.filter_omega_min,
                                          float(np.max((np.asarray(cfg.filter_omega) * np.ones(3))[:2]))) \
            if cfg.filter_budget > 0.0 else None
        self.dob = DisturbanceObserver(cfg.att_dob_L)
        jit.warm(__name__, _warm)
        self.t = None
        self._axes_of = None
        self.u_prev = np.zeros(3)
        self.rates_prev = np.zeros(3)
        self._ref = ([0.0] * 3, [0.0] * 3, [0.0] * 3)

    # the torques committed and the rates of the last update, kept as Python floats
    u_prev = property(lambda self: np.array(self._u_prev),
                      lambda self, v: setattr(self, "_u_prev", floats3(np.asarray(v, dtype=float))))
    rates_prev = property(lambda self: np.array(self._rates_prev),
                          lambda self, v: setattr(self, "_rates_prev", floats3(np.asarray(v, dtype=float))))

    def reset(self, t: float, angles, rates=None) -> None:
        rates = np.zeros(3) if rates is None else np.asarray(rates, dtype=float)
        self.t = float(t)
        self.filter.reset(angles)
        if self.schedule is not None:
            a = floats3(np.asarray(angles, dtype=float))
            self.filter.set_roll_pitch_omega(self.schedule.reset(a[0], a[1]))
        self.dob.reset(rates)
        self.u_prev = np.zeros(3)
        self.rates_prev = rates
        self._ref = (floats3(np.asarray(angles, dtype=float)), [0.0] * 3, [0.0] * 3)

    def update(self, t: float, angles, rates, attitude_sp) -> InnerOutput:
        if self.t is None:
            raise RuntimeError("InnerLoop.update before reset")
        # each axis on Python floats (numpy's per-call overhead is most of a 3-vector's cost)
        dt = min(t - self.t, self.cfg.max_dt_s)
        rates = floats3(rates)
        dobs = self.kind.disturbance_observers
        a = floats3(angles)
        if dt > 1e-9:
            sp = attitude_sp.tolist() if type(attitude_sp) is np.ndarray else \
                [float(attitude_sp[0]), float(attitude_sp[1]), float(attitude_sp[2])]
            if self.schedule is not None:
                w = self.schedule.omega
                if self.schedule.update(dt, sp[0], sp[1]) != w:
                    self.filter.set_roll_pitch_omega(self.schedule.omega)
            dob, flt = self.dob, self.filter
            if dobs:
                of = self._axes_of
                if of is None or of[0] is not self.c or of[1] is not self.b:
                    self._axes_c, self._axes_of = _axes3(self.c, self.b), (self.c, self.b)
                rp, up = self._rates_prev, self._u_prev
                (c0, b0), (c1, b1), (c2, b2) = self._axes_c
                ak = (-c0 * rp[0] + b0 * up[0], -c1 * rp[1] + b1 * up[1], -c2 * rp[2] + b2 * up[2])   # f(X) + b u
            else:
                ak = (0.0, 0.0, 0.0)
            # eq. 7, the command filter and eq. 26-31 in one kernel (_inner3)
            Z, d, r, rd, rdd, f = _inner3(
                SURFACE_CODE[self.law.kind], self.law._consts(), flt.step_consts(dt), dob.kernel_consts(), dobs, dt,
                *a, *rates, *sp, *flt.r_floats(), *CommandFilter.rd.floats(flt), *ak, *dob._Z,
                *DisturbanceObserver.d_hat.floats(dob))
            if dobs:
                dob._Z, dob.d_hat = Z, list(d)
            flt.r, flt.rd = r, rd
            self._ref = (r, rd, rdd)
            self.t = t
        else:
            d = DisturbanceObserver.d_hat.floats(self.dob) if dobs else [0.0, 0.0, 0.0]
            r, rd, rdd = self._ref
            f = self.law.update_floats(a, rates, r, rd, rdd, d)    # eq. 26-31
        out = AttitudeOutput(*f)
        self._u_prev = list(f[0])                                 # commit(): the law's output within the box
        self._rates_prev = rates
        return InnerOutput(out, r, rd, d)

    def set_gains(self, cfg: ControllerConfig) -> None:
        """Live tuning: cfg's attitude gains (eq. 28-31), eq. 7's L and the
        command filter's bandwidth, damping and noise schedule, from the next
        update on; every state (filter, observer, schedule) carries over."""
        self.cfg = cfg
        self.law.g = cfg.attitude
        self.dob.L = np.asarray(cfg.att_dob_L, dtype=float)
        self.filter.set_gains(cfg.filter_omega, cfg.filter_zeta)
        top = float(np.max(self.filter.w[:2]))
        if cfg.filter_budget <= 0.0:
            self.schedule = None
        elif self.schedule is None:
            self.schedule = BandwidthSchedule(cfg.filter_budget, cfg.filter_omega_min, top)
            r = self.filter.r_floats()
            self.filter.set_roll_pitch_omega(self.schedule.reset(r[0], r[1]))
        else:
            self.filter.set_roll_pitch_omega(self.schedule.set_bounds(cfg.filter_budget, cfg.filter_omega_min, top))

    def commit(self, torque_nm) -> None:
        """Record the torques U1..U3 really applied until the next update
        (default: the law's output within the torque box)."""
        v = torque_nm
        self._u_prev = [float(v[0]), float(v[1]), float(v[2])]


class Cascade:
    """Outer loop, inner loop and the rotor allocation, for a client that
    produces torques itself (in-process runs, torque setpoints)."""

    def __init__(self, cfg: ControllerConfig, vehicle: VehicleParams, kind: ControllerKind):
        self.outer = make_outer(cfg, vehicle, kind)
        self.inner = InnerLoop(cfg, vehicle, kind)
        self.mixer = Mixer(vehicle)

    def reset(self, t: float, pos, attitude, vel=None, rates=None) -> None:
        self.outer.reset(t, pos, vel, attitude)
        self.inner.reset(t, attitude, rates)

    def update(self, t: float, ref: RefPoint, attitude, rates, velocity=None, lead_s: float = 0.0, truth=None):
        """Returns (U1..U4 that the rotors can deliver, OuterOutput,
        InnerOutput); truth: as OuterLoop.update."""
        o = self.outer.update(t, ref, attitude, velocity, lead_s, truth)
        i = self.inner.update(t, attitude, rates, o._attitude_sp)
        tq = i.law.floats("torque_nm")
        U = self.mixer.feasible_floats([tq[0], tq[1], tq[2], o.thrust_n])   # eq. 2
        self.inner.commit(U)
        self.outer.commit(U[3])
        return np.array(U), o, i


def make_outer(cfg: ControllerConfig, vehicle: VehicleParams, kind: ControllerKind):
    """The outer loop of a kind: eq. 39-41 (c1-c4) or PX4's position control (px4)."""
    if kind.outer == "px4":
        from .px4 import Px4PositionLoop
        return Px4PositionLoop(cfg, vehicle, kind)
    return OuterLoop(cfg, vehicle, kind)

"""The control step of a flight over MAVLink: the laws of one controller
kind, fed from the telemetry store, turned into one setpoint message.

Knows no session or phase: fly.Flight decides when to step, this decides
what to send.  Link latency: every step runs its laws for the time the
setpoint will take effect, the newest telemetry's stamp plus the round trip
that TIMESYNC measures (telemetry.lead, mavlink.timesync.LeadEstimator).
"""

from __future__ import annotations

import enum
import math
from types import SimpleNamespace

import numpy as np

from .control.cascade import KINDS, Cascade, ControllerKind, Surface, make_outer
from .control.observers import RampDisturbanceObserver, make_position_dob
from .control.reference import RefPoint
from .mavlink import codec
from .mavlink.errors import ControllerFault


class SetpointKind(enum.Enum):
    ATTITUDE = "attitude"
    TORQUE = "torque"


# The vehicle's own position controller flies the trajectory (mavctl fly
# --controller autopilot): position, velocity, acceleration and yaw go out in
# SET_POSITION_TARGET_LOCAL_NED; no law of ours runs.
AUTOPILOT = ControllerKind("autopilot", Surface.SMC, False, delay_observer=False, outer="autopilot")
CONTROLLERS = (*KINDS, AUTOPILOT.name)
_NAN3 = (math.nan,) * 3


def controller_kind(name: str) -> ControllerKind:
    """c1-c4 and px4 (control.cascade.KINDS), or the vehicle's own (AUTOPILOT)."""
    if name == AUTOPILOT.name:
        return AUTOPILOT
    try:
        return KINDS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}") from None


class Follower:
    """What the client knows of the position when the vehicle flies itself:
    the newest sample carried along the measured velocity.  The outer-loop
    interface the flight logs and guards (raw_pos, obs, t)."""

    def __init__(self, t: float, pos, vel):
        self.t = t
        self.sample_t, self.sample_pos = t, np.asarray(pos, dtype=float)
        self.vel = np.asarray(vel, dtype=float)
        self.raw_pos = self.sample_pos.copy()

    def add_position_sample(self, t_s: float, pos) -> bool:
        self.sample_t, self.sample_pos = t_s, np.asarray(pos, dtype=float)
        return True

    def update(self, t: float, vel) -> SimpleNamespace:
        self.t = t
        if vel is not None:
            self.vel = np.asarray(vel, dtype=float)
        self.raw_pos = self.sample_pos + self.vel * min(max(t - self.sample_t, 0.0), 0.1)
        obs = SimpleNamespace(pos=self.raw_pos, vel=self.vel, sigma_s=t - self.sample_t, innovation=None)
        return SimpleNamespace(attitude_sp=_NAN3, thrust_n=math.nan, observer=obs, d_hat=_NAN3,
                               law=SimpleNamespace(S_hat=_NAN3))


class ControlStep:
    def __init__(self, params, kind, setpoint: SetpointKind):
        self.params, self.kind, self.setpoint = params, kind, setpoint
        self.autopilot = kind.outer == AUTOPILOT.outer
        self.veh = params.vehicle
        self.cascade = self.outer = None
        self.newest_sample_t = -math.inf
        self.meas = (math.nan,) * 3
        self.meas_t = math.nan
        self.sig_true = math.nan
        self.lead_s = 0.0

    def reset(self, t: float, tel) -> None:
        """New laws, started from the newest sample and attitude."""
        pos = tel.latest_sample.pos
        vel = tel.vel if tel.vel is not None else np.zeros(3)
        cfg = self.params.controller
        if self.autopilot:
            self.cascade = None
            self.outer = Follower(t, pos, vel)
        elif self.setpoint is SetpointKind.TORQUE:
            self.cascade = Cascade(cfg, self.veh, self.kind)
            self.outer = self.cascade.outer
            self.cascade.reset(t, pos, tel.att.euler, vel, tel.att.euler_rates)
        else:
            self.cascade = None
            self.outer = make_outer(cfg, self.veh, self.kind)
            self.outer.reset(t, pos, vel, tel.att.euler)
        self.newest_sample_t = -math.inf
        tel.pending = [tel.latest_sample] + [s for s in tel.pending if s.t_s > tel.latest_sample.t_s]

    def _feed(self, tel) -> None:
        """Give the observer every waiting sample taken at or before its own time."""
        for s in tel.ready_samples(self.outer.t):
            if s.t_s <= self.newest_sample_t or not self.outer.add_position_sample(s.t_s, s.pos):
                tel.counts["superseded"] += 1
                continue
            self.newest_sample_t = s.t_s
            self.meas, self.meas_t = tuple(s.pos), s.t_s
            self.sig_true = tel.true_sigma(s.t_s)

    def step(self, t: float, ref_at, tel, target):
        """One step of the laws at telemetry time t; ref_at(t) is the
        reference.  Returns (setpoint, outer output, inner output or None)."""
        self._feed(tel)
        self.lead_s = lead = tel.lead.lead_s
        ref = ref_at(t + lead)
        att = tel.att
        vel = tel.vel_track.at(t)
        try:
            if self.autopilot:
                o = self.outer.update(t, vel)
                ref = ref_at(t)
                sp = codec.position_target(ref.pos, ref.vel, ref.acc, ref.yaw, int(round(t * 1000)), *target)
                return sp, o, None
            if self.cascade is None:
                o = self.outer.update(t, ref, att.euler, vel, lead)
                sp = codec.attitude_target(o.attitude_sp, o.thrust_n, self.veh.thrust_max_n,
                                           int(round(t * 1000)), *target)
                self.outer.commit(sp.thrust_n)             # the thrust really sent
                return sp, o, None
            U, o, i = self.cascade.update(t, ref, att.euler, att.euler_rates, vel, lead)
            sp = codec.actuator_target(U[:3], U[3], self.veh.torque_max_nm, self.veh.thrust_max_n,
                                       int(round(t * 1e6)), *target)
            self.cascade.inner.commit(sp.torque_nm)
            self.cascade.outer.commit(sp.thrust_n)
            return sp, o, i
        except ControllerFault:
            raise
        except (ValueError, FloatingPointError, ArithmeticError) as e:
            raise ControllerFault(f"{type(e).__name__}: {e}") from None

    def neutral(self, t: float, att, target, thrust_norm: float = 0.0, pos=None):
        """Level attitude at the measured yaw (or zero torques) and a fixed
        thrust; for the vehicle's own controller, the position `pos` held
        (MAVSDK's offboard start), when it is known."""
        yaw = float(att.euler[2]) if att is not None else 0.0
        if self.autopilot and pos is not None:
            return codec.position_target(pos, np.zeros(3), np.zeros(3), yaw, int(round(t * 1000)), *target)
        thrust = thrust_norm * self.veh.thrust_max_n
        if self.setpoint is SetpointKind.TORQUE:
            return codec.actuator_target(np.zeros(3), thrust, self.veh.torque_max_nm, self.veh.thrust_max_n,
                                         int(round(t * 1e6)), *target)
        return codec.attitude_target((0.0, 0.0, yaw), thrust, self.veh.thrust_max_n, int(round(t * 1000)), *target)

    def hold_ref(self, att) -> RefPoint | None:
        """Where the vehicle is, by the estimate: the point to hold."""
        if self.outer is None:
            return None
        p = self.outer.obs.pos.copy() if self.kind.delay_observer else np.asarray(self.outer.raw_pos)
        if not np.all(np.isfinite(p)):
            return None
        return RefPoint(p, np.zeros(3), np.zeros(3), float(att.euler[2]))

    def apply(self, params) -> None:
        """New gains (live tuning) into the running laws, from the next step on:
        the outer loop's surface and reaching gains, eq. 8's L and low-pass,
        eq. 18's gains; the estimates and observer states carry over."""
        self.params = params
        cfg, o = params.controller, self.outer
        if o is None or self.autopilot:
            return
        o.cfg = cfg
        if hasattr(o, "law"):                     # eq. 39-41 (c1-c4)
            o.law.g = cfg.position
            dob = make_position_dob(cfg.pos_dob_L, cfg.pos_dob_omega)
            if type(dob) is not type(o.dob):          # eq. 8 <-> the ramp observer: start from the estimate
                dob.reset(o.v_prev, o.dob.d_hat)
                o.dob = dob
            elif isinstance(dob, RampDisturbanceObserver):   # the same observer: its new gain, its state kept
                o.dob.omega = dob.omega
            else:
                o.dob.L = dob.L
            o.d_lpf.w = float(cfg.pos_dob_lpf)
        obs = o.obs
        obs.k1, obs.k2 = np.asarray(cfg.delay_k1, dtype=float), np.asarray(cfg.delay_k2, dtype=float)
        obs.kv = np.asarray(cfg.delay_kv, dtype=float) * np.ones(3)
        obs.kb = np.asarray(cfg.delay_kb, dtype=float) * np.ones(3)
        obs.compensate = bool(cfg.delay_compensate)

    def position_estimate(self) -> np.ndarray:
        return self.outer.obs.pos if self.kind.delay_observer else np.asarray(self.outer.raw_pos)

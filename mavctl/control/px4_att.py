"""PX4's multicopter attitude and rate controllers, as the inner loop of a simulated PX4.

The structure of PX4-Autopilot's mc_att_control (AttitudeControl.cpp: the
quaternion law of Brescianini, Hehn and D'Andrea, 2013, with the reduced
attitude that gives roll and pitch priority over yaw, MC_YAW_WEIGHT) and
mc_rate_control (src/lib/rate_control: PID on the body rates with the
integrator's rate-error factor, its limits MC_*R_INT_LIM and the control
allocator's saturation flags), with the gyro filters in front of them
(IMU_GYRO_CUTOFF on the rates, IMU_DGYRO_CUTOFF on their derivative, the D
term's input).  Everything here is in NED / FRD, as PX4 has it; the rate
controller's output is PX4's normalised torque (-1..1), which
`allocation_scale` turns into newtons metres the way PX4's control allocator
normalises its mix (ControlAllocationPseudoInverse: roll and pitch share one
scale, yaw has its own).  Reimplemented from a reading of PX4's sources (PX4
main of July 2025, the build in ../shared/px4-sih, which has no attitude
reference model yet); nothing is copied.  Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Px4AttitudeGains:
    """MC_* of mc_att_control and mc_rate_control (rates in rad/s, the rate
    gains in normalised torque per rad/s), and the IMU filters' cutoffs."""
    att_p: tuple = (4.0, 4.0, 2.8)              # MC_ROLL_P, MC_PITCH_P, MC_YAW_P (1/s)
    yaw_weight: float = 0.4                     # MC_YAW_WEIGHT
    rate_max: tuple = (math.radians(220.0), math.radians(220.0), math.radians(200.0))   # MC_*RATE_MAX
    rate_p: tuple = (0.15, 0.15, 0.2)           # MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P
    rate_i: tuple = (0.2, 0.2, 0.1)             # MC_*RATE_I
    rate_d: tuple = (0.003, 0.003, 0.0)         # MC_*RATE_D
    rate_k: tuple = (1.0, 1.0, 1.0)             # MC_*RATE_K (scales P, I and D)
    rate_ff: tuple = (0.0, 0.0, 0.0)            # MC_*RATE_FF
    int_lim: tuple = (0.3, 0.3, 0.3)            # MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM
    gyro_cutoff_hz: float = 40.0                # IMU_GYRO_CUTOFF
    dgyro_cutoff_hz: float = 20.0               # IMU_DGYRO_CUTOFF

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            v = np.asarray(getattr(self, name), dtype=float)
            if not np.all(np.isfinite(v)) or np.any(v < 0.0):
                raise ValueError(f"Px4AttitudeGains.{name} must be finite and >= 0, got {getattr(self, name)!r}")


class LowPass2:
    """A second-order Butterworth low-pass (PX4's LowPassFilter2p, a biquad),
    per component; cutoff 0 passes the input through."""

    def __init__(self, sample_hz: float, cutoff_hz: float, n: int = 3):
        self.n = n
        self.set_cutoff(sample_hz, cutoff_hz)

    def set_cutoff(self, sample_hz: float, cutoff_hz: float) -> None:
        self.on = 0.0 < cutoff_hz < sample_hz / 2.0
        if self.on:
            fr = sample_hz / cutoff_hz
            ohm = math.tan(math.pi / fr)
            c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
            self.b = np.array([ohm * ohm, 2.0 * ohm * ohm, ohm * ohm]) / c
            self.a1 = 2.0 * (ohm * ohm - 1.0) / c
            self.a2 = (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c
        self.d1 = self.d2 = None

    def reset(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if self.on:             # the steady state of input x
            self.d1 = self.d2 = x / (1.0 + self.a1 + self.a2)
        return x.copy()

    def apply(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if not self.on:
            return x.copy()
        if self.d1 is None:
            self.reset(x)
        d0 = x - self.d1 * self.a1 - self.d2 * self.a2
        y = d0 * self.b[0] + self.d1 * self.b[1] + self.d2 * self.b[2]
        self.d2, self.d1 = self.d1, d0
        return y


def _qmul(a, b) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def _qinv(q) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def _zaxis(q) -> np.ndarray:
    """The body z axis in the world frame (the rotation's third column)."""
    w, x, y, z = q
    return np.array([2 * (w * y + x * z), 2 * (y * z - w * x), w * w - x * x - y * y + z * z])


def _q_between(u, v) -> np.ndarray:
    """The shortest rotation taking unit vector u to v."""
    cr = np.cross(u, v)
    d = float(u @ v)
    if d < -1.0 + 1e-6:          # opposite: any axis normal to u
        axis = np.cross(u, [1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.cross(u, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return np.array([0.0, *axis])
    q = np.array([1.0 + d, *cr])
    return q / np.linalg.norm(q)


def attitude_rate_setpoint(q, qd, gains: Px4AttitudeGains, yawspeed_ff: float = 0.0) -> np.ndarray:
    """PX4's AttitudeControl::update: the body-rate setpoint (FRD, rad/s)
    that turns attitude q toward qd (both w, x, y, z, NED -> FRD).  The tilt
    is corrected first; only MC_YAW_WEIGHT of the yaw error is kept in the
    combined error, and MC_YAW_P is divided by that weight to make up for
    it.  yawspeed_ff (rad/s, about the world's down axis) is fed forward;
    each axis is limited to MC_*RATE_MAX."""
    q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
    q, qd = q / np.linalg.norm(q), qd / np.linalg.norm(qd)
    yw = min(max(gains.yaw_weight, 0.0), 1.0)
    kp = np.array(gains.att_p, dtype=float)
    if yw > 1e-4:
        kp[2] /= yw
    ez, ezd = _zaxis(q), _zaxis(qd)
    qd_red = _q_between(ez, ezd)
    if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
        qd_red = qd
    else:
        qd_red = _qmul(qd_red, q)
    qd_dyaw = _qmul(_qinv(qd_red), qd)
    if qd_dyaw[0] < 0.0:
        qd_dyaw = -qd_dyaw
    w0, w3 = min(max(qd_dyaw[0], -1.0), 1.0), min(max(qd_dyaw[3], -1.0), 1.0)
    qd_mix = _qmul(qd_red, np.array([math.cos(yw * math.acos(w0)), 0.0, 0.0, math.sin(yw * math.asin(w3))]))
    qe = _qmul(_qinv(q), qd_mix)
    eq = 2.0 * (qe[1:] if qe[0] >= 0.0 else -qe[1:])
    rate_sp = eq * kp
    if yawspeed_ff:
        # the world's down axis in the body frame, times the yaw rate
        rate_sp = rate_sp + _rotate(_qinv(q), np.array([0.0, 0.0, 1.0])) * yawspeed_ff
    lim = np.asarray(gains.rate_max, dtype=float)
    return np.clip(rate_sp, -lim, lim)


def _rotate(q, v) -> np.ndarray:
    return _qmul(_qmul(q, np.array([0.0, *v])), _qinv(q))[1:]


class Px4RateControl:
    """PX4's RateControl: torque = P e + I (integral) - D (angular
    acceleration) + FF rate_sp, in normalised torque (FRD).  The integral
    grows by (1 - (e / 400 deg/s)^2) I e dt, not past the allocator's
    saturation (set_saturation), within MC_*R_INT_LIM, and rests on the
    ground (landed)."""

    def __init__(self, gains: Px4AttitudeGains):
        self.set_gains(gains)
        self.integ = np.zeros(3)
        self.sat_pos = np.zeros(3, dtype=bool)
        self.sat_neg = np.zeros(3, dtype=bool)

    def set_gains(self, gains: Px4AttitudeGains) -> None:
        k = np.asarray(gains.rate_k, dtype=float)
        self.kp = k * np.asarray(gains.rate_p, dtype=float)
        self.ki = k * np.asarray(gains.rate_i, dtype=float)
        self.kd = k * np.asarray(gains.rate_d, dtype=float)
        self.kff = np.asarray(gains.rate_ff, dtype=float)
        self.lim = np.asarray(gains.int_lim, dtype=float)

    def reset(self) -> None:
        self.integ = np.zeros(3)
        self.sat_pos[:] = False
        self.sat_neg[:] = False

    def set_saturation(self, positive, negative) -> None:
        self.sat_pos = np.asarray(positive, dtype=bool)
        self.sat_neg = np.asarray(negative, dtype=bool)

    def update(self, rate, rate_sp, ang_accel, dt: float, landed: bool = False) -> np.ndarray:
        rate, rate_sp, ang_accel = (np.asarray(a, dtype=float) for a in (rate, rate_sp, ang_accel))
        e = rate_sp - rate
        torque = self.kp * e + self.integ - self.kd * ang_accel + self.kff * rate_sp
        if not landed and dt > 0.0:
            e = np.where(self.sat_pos, np.minimum(e, 0.0), e)
            e = np.where(self.sat_neg, np.maximum(e, 0.0), e)
            f = np.maximum(0.0, 1.0 - (e / math.radians(400.0)) ** 2)
            self.integ = np.clip(self.integ + f * self.ki * e * dt, -self.lim, self.lim)
        return torque


def allocation_scale(effectiveness) -> np.ndarray:
    """Newton metres of roll, pitch and yaw torque per unit of PX4's
    normalised torque, for a multicopter whose effectiveness matrix
    (rows roll, pitch, yaw torque (N m) and thrust (N); columns the motors'
    commands 0..1) is given: PX4's allocator scales the pseudo-inverse's roll
    and pitch columns by one factor, sqrt(max(|col|^2) / (n/2)), and the yaw
    column by its largest entry, so that a unit torque is that factor's
    inverse (ControlAllocationPseudoInverse::updateControlAllocationMatrixScale)."""
    B = np.asarray(effectiveness, dtype=float)
    mix = np.linalg.pinv(B)
    n = mix.shape[0]
    rp = math.sqrt(max(float(mix[:, 0] @ mix[:, 0]), float(mix[:, 1] @ mix[:, 1])) / (n / 2.0))
    yaw = float(np.max(mix[:, 2]))
    return np.array([1.0 / rp, 1.0 / rp, 1.0 / yaw])


class Px4AttitudeLoop:
    """mc_att_control and mc_rate_control in series, fed as PX4 feeds them:
    the attitude estimate and the gyro, which goes through IMU_GYRO_CUTOFF
    (the rates the controllers see) and, differentiated, IMU_DGYRO_CUTOFF
    (the D term's angular acceleration).  step() is one turn of the rate
    loop at `rate_hz`; an attitude setpoint or a rate setpoint drives it."""

    def __init__(self, gains: Px4AttitudeGains, rate_hz: float):
        self.gains = gains
        self.rate_hz = float(rate_hz)
        self.rate_ctrl = Px4RateControl(gains)
        self.gyro_lp = LowPass2(rate_hz, gains.gyro_cutoff_hz)
        self.dgyro_lp = LowPass2(rate_hz, gains.dgyro_cutoff_hz)
        self.t: float | None = None
        self.gyro_prev = np.zeros(3)
        self.rate_sp = np.zeros(3)

    def set_gains(self, gains: Px4AttitudeGains) -> None:
        """New gains (a parameter change): the integrator carries over."""
        self.gains = gains
        self.rate_ctrl.set_gains(gains)
        self.gyro_lp.set_cutoff(self.rate_hz, gains.gyro_cutoff_hz)
        self.dgyro_lp.set_cutoff(self.rate_hz, gains.dgyro_cutoff_hz)

    def reset(self, t: float, gyro_frd=None) -> None:
        g = np.zeros(3) if gyro_frd is None else np.asarray(gyro_frd, dtype=float)
        self.t = float(t)
        self.rate_ctrl.reset()
        self.gyro_prev = self.gyro_lp.reset(g)
        self.dgyro_lp.reset(np.zeros(3))
        self.rate_sp = np.zeros(3)

    def step(self, t: float, q, gyro_frd, qd=None, rate_sp_frd=None, yawspeed_ff: float = 0.0,
             landed: bool = False) -> np.ndarray:
        """One turn: attitude q (w, x, y, z, NED -> FRD), the gyro (FRD,
        rad/s), and either an attitude setpoint qd or a body-rate setpoint;
        returns the normalised torque (FRD)."""
        if self.t is None:
            self.reset(t, gyro_frd)
        dt = min(max(t - self.t, 0.0), 0.02)
        self.t = float(t)
        rate = self.gyro_lp.apply(gyro_frd)
        accel = self.dgyro_lp.apply((rate - self.gyro_prev) / dt if dt > 0.0 else np.zeros(3))
        self.gyro_prev = rate
        if rate_sp_frd is None:
            rate_sp_frd = attitude_rate_setpoint(q, qd, self.gains, yawspeed_ff)
        self.rate_sp = np.asarray(rate_sp_frd, dtype=float)
        return self.rate_ctrl.update(rate, self.rate_sp, accel, dt, landed)

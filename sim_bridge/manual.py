"""PX4's manual modes for a joystick script: MANUAL_CONTROL in, a setpoint out.

PX4 takes MANUAL_CONTROL from a ground station or a script as its manual
control input when COM_RC_IN_MODE allows a joystick (1, 2, 3; 0 is RC only,
4 none) (src/modules/mavlink/mavlink_receiver.cpp,
handle_message_manual_control: x pitch and y roll stick, r yaw, -1000..1000;
z throttle 0..1000, centre 500).  What each mode makes of the sticks, after
PX4's flight tasks (src/modules/flight_mode_manager/tasks/ManualAltitude/
FlightTaskManualAltitude.cpp, ManualPosition/FlightTaskManualPosition.cpp)
and the stabilized mode (src/modules/mc_att_control, manual attitude):

- MANUAL / STABILIZED: roll and pitch stick -> tilt (MPC_MAN_TILT_MAX at
  full stick), yaw stick -> yaw rate (MPC_MAN_Y_MAX), throttle stick ->
  collective thrust with PX4's MPC_THR_CURVE 0 (centre = hover thrust).
- ALTCTL: the throttle stick outside MPC_HOLD_DZ of centre is a climb rate
  (MPC_Z_VEL_MAX_UP above, MPC_Z_VEL_MAX_DN below); centred, the altitude is
  held; the roll and pitch sticks are a tilt, given to the position
  controller as the horizontal acceleration it stands for (g tan(tilt), as
  PX4's ManualAltitude task does), so the altitude loop keeps the thrust.
- POSCTL: the roll and pitch sticks are a horizontal velocity in the
  heading frame (MPC_VEL_MANUAL at full stick); centred, the vehicle brakes
  and holds the position where it stopped; the throttle and yaw sticks as
  in ALTCTL.

Deadzone MPC_HOLD_DZ on every stick (PX4 applies it to the sticks of the
position and altitude modes).  The manual-control-loss failsafe
(COM_RC_LOSS_T, NAV_RCL_ACT) lives in the commander (Vehicle._logic).

Pure: no sockets, no clock.  Frames: sticks are body FRD (x forward, y right);
the outputs are in the paper frame (x north, y west, z up; psi = -NED yaw).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

INT16_MAX = 0x7FFF       # MAVLink: a MANUAL_CONTROL axis that is not used
HOVER_LOCK_SPEED = 0.2   # m/s: position mode locks the hold position once this slow
MANTHR_MIN = 0.08        # PX4's MPC_MANTHR_MIN: the lowest manual thrust (fraction)
RC_IN_JOYSTICK = (1, 2, 3)


class StickError(ValueError):
    """A MANUAL_CONTROL the vehicle refuses; str() is one line for a STATUSTEXT."""


@dataclass(frozen=True)
class Sticks:
    pitch: float      # x, forward positive, -1..1
    roll: float       # y, right positive, -1..1
    throttle: float   # z, 0..1 (0.5 centre)
    yaw: float        # r, clockwise positive, -1..1


def decode_manual_control(x: int, y: int, z: int, r: int) -> Sticks:
    """MANUAL_CONTROL axes -> Sticks (INT16_MAX: the axis is unused: centred)."""
    vals = []
    for name, v, lo, centre in (("x", x, -1000, 0), ("y", y, -1000, 0), ("z", z, 0, 500), ("r", r, -1000, 0)):
        v = int(v)
        if v == INT16_MAX:
            v = centre
        if not lo <= v <= 1000:
            raise StickError(f"MANUAL_CONTROL: {name} = {v} out of {lo}..1000")
        vals.append(v / 1000.0)
    return Sticks(vals[0], vals[1], vals[2], vals[3])


def deadzone(v: float, dz: float) -> float:
    """PX4's math::deadzone: 0 inside, rescaled to -1..1 outside."""
    if abs(v) <= dz:
        return 0.0
    return math.copysign((abs(v) - dz) / (1.0 - dz), v) if dz < 1.0 else 0.0


def manual_thrust(throttle: float, hover: float) -> float:
    """MPC_THR_CURVE 0: 0 -> MANTHR_MIN, 0.5 -> hover thrust, 1 -> full."""
    t = min(max(throttle, 0.0), 1.0)
    if t <= 0.5:
        return MANTHR_MIN + (hover - MANTHR_MIN) * t / 0.5
    return hover + (1.0 - hover) * (t - 0.5) / 0.5


class ManualModes:
    """The manual modes' state: the yaw setpoint (integrated from the yaw
    stick), the altitude held and the position held."""

    def __init__(self):
        self.reset(0.0)

    def reset(self, yaw: float) -> None:
        self.yaw_sp = float(yaw)
        self.z_hold: float | None = None
        self.xy_hold: np.ndarray | None = None

    def _yaw(self, st: Sticks, dt: float, p) -> float:
        rate = -deadzone(st.yaw, p["MPC_HOLD_DZ"]) * math.radians(p["MPC_MAN_Y_MAX"])   # FRD -> paper psi
        self.yaw_sp = math.remainder(self.yaw_sp + rate * dt, 2.0 * math.pi)
        return self.yaw_sp

    def attitude(self, st: Sticks, dt: float, p, hover: float) -> tuple[np.ndarray, float]:
        """MANUAL / STABILIZED: (phi, theta, psi setpoint in the paper frame, thrust 0..1)."""
        tilt = math.radians(p["MPC_MAN_TILT_MAX"])
        # roll right = NED roll +, the paper's phi is the same; pitch forward = NED pitch -, paper theta +
        return np.array([st.roll * tilt, st.pitch * tilt, self._yaw(st, dt, p)]), manual_thrust(st.throttle, hover)

    def _vertical(self, st: Sticks, pos, p, up_max: float, dn_max: float):
        """(z position setpoint or NaN, z velocity setpoint or NaN, wants to climb)."""
        c = deadzone((st.throttle - 0.5) * 2.0, p["MPC_HOLD_DZ"])
        if c == 0.0:
            if self.z_hold is None:
                self.z_hold = float(pos[2])
            return self.z_hold, math.nan, False
        self.z_hold = None
        return math.nan, c * (up_max if c > 0 else dn_max), c > 0

    def altitude(self, st: Sticks, pos, dt: float, p, g: float, up_max: float, dn_max: float):
        """ALTCTL: (pos, vel, acc setpoints, yaw, leaves the ground), paper frame."""
        tilt = math.radians(p["MPC_MAN_TILT_MAX"])
        dz = p["MPC_HOLD_DZ"]
        yaw = self._yaw(st, dt, p)
        fwd, right = (deadzone(v, dz) * tilt for v in (st.pitch, st.roll))
        a_fwd, a_right = g * math.tan(fwd), g * math.tan(right)
        # heading frame -> paper frame (x north, y west): forward = (cos psi, sin psi), right = (sin psi, -cos psi)
        c, s = math.cos(yaw), math.sin(yaw)
        acc = np.array([a_fwd * c + a_right * s, a_fwd * s - a_right * c, math.nan])
        z, vz, climb = self._vertical(st, pos, p, up_max, dn_max)
        self.xy_hold = None
        return np.array([math.nan, math.nan, z]), np.array([math.nan, math.nan, vz]), acc, yaw, climb

    def position(self, st: Sticks, pos, vel, dt: float, p, up_max: float, dn_max: float):
        """POSCTL: (pos, vel, acc setpoints, yaw, leaves the ground), paper frame."""
        dz = p["MPC_HOLD_DZ"]
        yaw = self._yaw(st, dt, p)
        fwd, right = (deadzone(v, dz) * p["MPC_VEL_MANUAL"] for v in (st.pitch, st.roll))
        z, vz, climb = self._vertical(st, pos, p, up_max, dn_max)
        nan = math.nan
        if fwd == 0.0 and right == 0.0:
            if self.xy_hold is None and math.hypot(vel[0], vel[1]) < HOVER_LOCK_SPEED:
                self.xy_hold = np.array(pos[:2], dtype=float)
            if self.xy_hold is not None:
                return np.array([*self.xy_hold, z]), np.array([nan, nan, vz]), np.full(3, nan), yaw, climb
            return np.array([nan, nan, z]), np.array([0.0, 0.0, vz]), np.full(3, nan), yaw, climb
        self.xy_hold = None
        c, s = math.cos(yaw), math.sin(yaw)
        v = np.array([fwd * c + right * s, fwd * s - right * c, vz])
        return np.array([nan, nan, z]), v, np.full(3, nan), yaw, climb

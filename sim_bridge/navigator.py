"""PX4's navigator for the simulated vehicle: what the auto modes fly.

Given the vehicle's state (paper frame: x north, y west, z up, as the
Vehicle keeps it), the home position and the PARAM table, each of these
turns the current task into a position setpoint for the vehicle's PX4
position controller (mavctl.control.px4.Px4PositionControl):

- Rtl: PX4's return mode, direct to home (src/modules/navigator/rtl.cpp,
  rtl_direct.cpp, RTL_TYPE 0, as PX4 main has it): climb to the return
  altitude (return_height: RTL_RETURN_ALT above home, but within RTL_MIN_DIST
  of home only what the cone of half-angle RTL_CONE_ANG over home needs, at
  least twice NAV_ACC_RAD; never lower than the vehicle is), fly home at the
  cruise speed, then land straight from there (RTL_LAND_DELAY 0: PX4 1.16
  on); with a delay, descend to RTL_DESCEND_ALT first and wait it there (-1:
  hold there for good).
- MissionRun: PX4's mission mode for a multicopter (src/modules/navigator/
  mission.cpp, mission_block.cpp): a waypoint is reached within its
  acceptance radius (param2, or NAV_ACC_RAD when it has none) and
  NAV_MC_ALT_RAD of its altitude, then held for its hold time (param1)
  before MISSION_ITEM_REACHED; a takeoff item climbs over the vehicle to its
  altitude; a land item flies over its position at the current altitude,
  then descends at MPC_LAND_SPEED and is reached on touchdown; a return item
  hands over to the return mode (PX4 switches to RTL); DO_CHANGE_SPEED sets
  the cruise speed; every other DO item is reached at once, as PX4 marks
  them.  A mission started on the ground takes off to MIS_TAKEOFF_ALT first
  (PX4's mission takeoff).  At the end PX4 holds where the last item left
  it (or stays landed after a land item).
- Hold and goto (DO_REPOSITION) need no state here: the hold position
  (moved by a goto) at the cruise speed (or the goto's ground speed).

Yaw: an item's yaw (param4, deg) where it has one, else towards the item
when it is more than 2 m away (PX4's MPC_YAW_MODE 0: towards the waypoint),
else kept.

Geographic <-> local: one conversion, to_local / to_global here, through
sim_bridge.streams.global_to_ned / ned_to_global about the vehicle's local
origin (Vehicle.origin, the params file's [home]); altitudes AMSL are
z = alt - origin_alt, altitudes above home (the RELATIVE frames) are taken
about the current home, as PX4 takes them.

Pure: no sockets, no clock, no files.  Time comes in as vehicle time (us).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import mission as MS

NAN3 = (math.nan, math.nan, math.nan)
YAW_TOWARDS_MIN_M = 2.0          # below this distance the yaw is kept
# A landing begins over its point only once the vehicle is this near and this slow.  PX4's
# trajectory brings it there at once; the paper's vehicle, whose attitude loop is slow,
# can still be a metre or two off and moving when it is within NAV_ACC_RAD, and would
# touch down there.  (A departure from PX4's rule, which is NAV_ACC_RAD alone.)
LAND_SETTLE_M, LAND_SETTLE_M_S = 0.5, 0.5


def settled_over(pos, vel, xy) -> bool:
    return (math.hypot(pos[0] - xy[0], pos[1] - xy[1]) <= LAND_SETTLE_M
            and (vel is None or math.hypot(vel[0], vel[1]) <= LAND_SETTLE_M_S))


@dataclass
class Home:
    """The home position: geographic (deg, AMSL) and in the local frame (paper, m)."""
    lat: float
    lon: float
    alt: float                    # AMSL, m
    local: np.ndarray             # paper frame x, y, z
    yaw: float = 0.0              # paper psi


def to_local(lat: float, lon: float, alt_amsl: float, origin) -> np.ndarray:
    """(lat, lon deg, alt AMSL m) -> paper-frame position about the local
    origin (lat, lon, alt AMSL).  The one geographic -> local conversion."""
    from .streams import global_to_ned            # streams imports vehicle, vehicle imports us: lazily
    n, e = global_to_ned(lat, lon, origin[:2])
    return np.array([n, -e, alt_amsl - origin[2]])


def to_global(pos, origin) -> tuple[float, float, float]:
    """Paper-frame position -> (lat, lon deg, alt AMSL m): to_local's inverse."""
    from .streams import ned_to_global
    lat, lon = ned_to_global(float(pos[0]), -float(pos[1]), origin[:2])
    return lat, lon, float(pos[2]) + origin[2]


def item_alt_amsl(frame: int, alt: float, home: Home) -> float:
    """An item's (command's) altitude as AMSL: the RELATIVE frames are above home."""
    return alt + home.alt if frame in MS.RELATIVE_FRAMES else alt


def item_target(it: MS.Item, here, home: Home, origin) -> np.ndarray:
    """A position item's target, paper frame; NaN latitude/longitude (or
    altitude) of a takeoff or land item: here."""
    if math.isfinite(it.lat) and math.isfinite(it.lon):
        alt = item_alt_amsl(it.frame, it.alt, home) if math.isfinite(it.alt) else here[2] + origin[2]
        return to_local(it.lat, it.lon, alt, origin)
    z = item_alt_amsl(it.frame, it.alt, home) - origin[2] if math.isfinite(it.alt) else float(here[2])
    return np.array([here[0], here[1], z])


def yaw_towards(here, target, keep: float) -> float:
    d = np.asarray(target[:2], dtype=float) - np.asarray(here[:2], dtype=float)
    if not np.all(np.isfinite(d)) or math.hypot(*d) < YAW_TOWARDS_MIN_M:
        return keep
    return math.atan2(d[1], d[0])                 # paper psi: atan2(west, north) = -(NED yaw)


@dataclass
class Target:
    """What the position controller flies: position and velocity setpoints
    (paper frame, NaN = not set), yaw, speed limits (horizontal, up, down),
    and whether it may leave the ground."""
    pos: np.ndarray
    vel: np.ndarray
    yaw: float
    limits: tuple
    leave_ground: bool = True


def hold_target(pos, yaw: float, limits: tuple, leave_ground: bool = False) -> Target:
    return Target(np.asarray(pos, dtype=float), np.full(3, math.nan), yaw, limits, leave_ground)


def land_speed(height_m: float, p) -> float:
    """PX4's landing descent speed (FlightTaskAuto's land speed) at a height
    above the ground: MPC_Z_V_AUTO_DN above MPC_LAND_ALT1, MPC_LAND_SPEED
    below MPC_LAND_ALT2, linear between, and MPC_LAND_CRWL below
    MPC_LAND_ALT3 (PX4: with a distance sensor, which SIH has)."""
    h = float(height_m)
    if h < p["MPC_LAND_ALT3"]:
        return min(p["MPC_LAND_CRWL"], p["MPC_LAND_SPEED"])
    lo, hi = p["MPC_LAND_ALT2"], p["MPC_LAND_ALT1"]
    slow, fast = p["MPC_LAND_SPEED"], max(p["MPC_Z_V_AUTO_DN"], p["MPC_LAND_SPEED"])
    if h <= lo or hi <= lo:
        return slow if h <= lo else fast
    return slow + (fast - slow) * min((h - lo) / (hi - lo), 1.0)


def return_height(pos, home, p) -> float:
    """PX4's return altitude above home (RTL::computeReturnAltitude, a
    multicopter): RTL_RETURN_ALT; within NAV_ACC_RAD of home twice the
    distance; within RTL_MIN_DIST the cone's height over that distance,
    distance / tan(RTL_CONE_ANG), at most RTL_RETURN_ALT and at least twice
    NAV_ACC_RAD; never below the vehicle's height (nor capped then).
    RTL_CONE_ANG 0: RTL_RETURN_ALT or the vehicle's height if higher."""
    ret, cone, acc, near = p["RTL_RETURN_ALT"], p["RTL_CONE_ANG"], p["NAV_ACC_RAD"], p["RTL_MIN_DIST"]
    above = float(pos[2]) - float(home.local[2])
    if cone <= 0:
        return max(above, ret)
    d = math.hypot(float(pos[0]) - float(home.local[0]), float(pos[1]) - float(home.local[1]))
    h = ret
    if d <= acc:
        h = 2.0 * d
    else:
        if d <= near:
            h = min(d / math.tan(math.radians(min(max(cone, 1.0), 89.0))), h)
        h = max(h, 2.0 * acc)
    return above if h < above else min(h, ret)


def land_target(xy, yaw: float, land_speed: float, limits: tuple) -> Target:
    return Target(np.array([xy[0], xy[1], math.nan]), np.array([math.nan, math.nan, -land_speed]), yaw, limits,
                  False)


# ---------------------------------------------------------------- return mode
RTL_CLIMB, RTL_RETURN, RTL_DESCEND, RTL_LOITER, RTL_LAND, RTL_LANDED = (
    "climb", "return", "descend", "loiter", "land", "landed")


@dataclass
class Rtl:
    """PX4's direct return (see the module docstring).  start() fixes the
    return altitude; step() gives the setpoint and moves through the
    phases."""
    return_z: float = 0.0         # paper z of the return leg
    descend_z: float = 0.0
    phase: str = RTL_CLIMB
    yaw: float = 0.0
    t_phase_us: int = 0
    climb_xy: tuple = (0.0, 0.0)
    said: list = field(default_factory=list)       # STATUSTEXTs (severity, text)

    def start(self, pos, yaw: float, home: Home, p, t_us: int, contact: bool = False) -> None:
        h = return_height(pos, home, p)
        self.return_z = home.local[2] + h
        self.descend_z = home.local[2] + min(h, p["RTL_DESCEND_ALT"])
        self.yaw = yaw
        self.climb_xy = (float(pos[0]), float(pos[1]))          # the climb is over where RTL began
        self.phase = RTL_CLIMB
        self.t_phase_us = t_us
        if contact:                                 # on the ground already: nothing to return from
            self.phase = RTL_LANDED
            return
        self.said.append((6, f"RTL: start return at {home.alt + h:.0f} m ({h:.0f} m above destination)"))

    def _to(self, phase: str, t_us: int) -> None:
        self.phase, self.t_phase_us = phase, t_us

    def step(self, pos, contact: bool, home: Home, p, t_us: int, cruise: float, limits: tuple,
             vel=None) -> Target:
        hx, hy = float(home.local[0]), float(home.local[1])
        xy_lim = (cruise, limits[1], limits[2])
        alt_rad, acc_rad = p["NAV_MC_ALT_RAD"], p["NAV_ACC_RAD"]
        if self.phase == RTL_CLIMB:
            if pos[2] >= self.return_z - alt_rad:
                self.yaw = yaw_towards(pos, home.local, self.yaw)
                self._to(RTL_RETURN, t_us)
            else:
                return hold_target((self.climb_xy[0], self.climb_xy[1], self.return_z), self.yaw, xy_lim, True)
        if self.phase == RTL_RETURN:
            if math.hypot(pos[0] - hx, pos[1] - hy) <= acc_rad:
                if p["RTL_LAND_DELAY"] == 0:
                    self._to(RTL_LOITER, t_us)         # PX4 1.16 on: land from the return altitude
                else:
                    self._to(RTL_DESCEND, t_us)
                    self.said.append((6, "RTL: descend to land altitude"))
            else:
                return hold_target((hx, hy, self.return_z), self.yaw, xy_lim, True)
        if self.phase == RTL_DESCEND:
            if pos[2] <= self.descend_z + alt_rad:
                self._to(RTL_LOITER, t_us)
            else:
                return hold_target((hx, hy, self.descend_z), self.yaw, xy_lim, True)
        if self.phase == RTL_LOITER:
            delay = p["RTL_LAND_DELAY"]
            hold_z = self.return_z if delay == 0 else self.descend_z
            if delay < 0 or (t_us - self.t_phase_us) * 1e-6 < delay or not settled_over(pos, vel, (hx, hy)):
                return hold_target((hx, hy, hold_z), self.yaw, xy_lim, True)
            self._to(RTL_LAND, t_us)
            self.said.append((6, "RTL: land at destination"))
        if self.phase == RTL_LAND and contact:
            self._to(RTL_LANDED, t_us)
            self.said.append((6, "RTL: landed"))
        return land_target((hx, hy), self.yaw, land_speed(pos[2] - home.local[2], p), xy_lim)


# ---------------------------------------------------------------- mission mode
@dataclass
class MissionOut:
    target: Target | None = None  # None: nothing to fly (the mission is over)
    reached: list = field(default_factory=list)    # seqs for MISSION_ITEM_REACHED
    then: str | None = None       # "rtl" (an RTL item), "done" (hold), "landed"
    set_home: tuple | None = None  # a DO_SET_HOME item: (use current, lat, lon, alt AMSL)


@dataclass
class MissionRun:
    """Flies the mission store's items from `seq` on (see the module docstring)."""
    seq: int = 0
    phase: str = "start"          # start, takeoff (mission takeoff), fly, hold, land_move, land, done
    target: np.ndarray | None = None
    yaw: float = 0.0
    t_reached_us: int | None = None
    cruise: float | None = None   # DO_CHANGE_SPEED (m/s); None: MPC_XY_CRUISE

    def restart(self, seq: int) -> None:
        self.seq, self.phase, self.target, self.t_reached_us = seq, "start", None, None

    def step(self, items: list, pos, yaw_now: float, contact: bool, home: Home, origin, p, t_us: int,
             limits: tuple, vel=None) -> MissionOut:
        out = MissionOut()
        cruise = self.cruise if self.cruise is not None else p["MPC_XY_CRUISE"]
        lim = (cruise, limits[1], limits[2])
        for _ in range(len(items) + 2):             # DO items fall through at once
            if self.phase == "done":
                out.then = out.then or "done"
                return out
            if self.seq >= len(items):
                self.phase = "done"
                out.then = "done"
                return out
            it = items[self.seq]
            if self.phase == "start":
                self.t_reached_us = None
                if it.command in MS.NAV_WITH_POSITION:
                    self.target = item_target(it, pos, home, origin)
                    self.yaw = (math.radians(-it.params[3]) if math.isfinite(it.params[3])
                                else yaw_towards(pos, self.target, yaw_now))
                if contact and it.command not in (MS.NAV_TAKEOFF, MS.NAV_RTL, MS.NAV_LAND) and \
                        it.command not in MS.DO_ITEMS:
                    # on the ground with a waypoint to fly: PX4's mission takeoff first
                    self._takeoff_z = home.local[2] + p["MIS_TAKEOFF_ALT"]
                    self._takeoff_xy = (float(pos[0]), float(pos[1]))
                    self.phase = "takeoff"
                elif it.command == MS.NAV_TAKEOFF:
                    self.target = np.array([pos[0], pos[1], self.target[2]])   # straight up (multicopter)
                    self.yaw = yaw_now if not math.isfinite(it.params[3]) else self.yaw
                    self.phase = "fly"
                elif it.command == MS.NAV_LAND:
                    self.phase = "land_move" if not contact else "land"
                else:
                    self.phase = "fly"
            c = it.command
            if c in MS.DO_ITEMS:
                if c == MS.DO_CHANGE_SPEED and it.params[1] > 0:
                    self.cruise = min(it.params[1], 20.0)        # ground/air speed, m/s
                elif c == MS.DO_CHANGE_SPEED and it.params[1] == -1:
                    self.cruise = None                          # -1: back to the default
                elif c == MS.DO_SET_HOME:
                    out.set_home = (it.params[0] == 1, it.lat, it.lon, item_alt_amsl(it.frame, it.alt, home))
                out.reached.append(it.seq)
                self._next()
                continue
            if c == MS.NAV_RTL:
                out.reached.append(it.seq)
                self._next()
                if self.seq >= len(items):
                    self.phase = "done"          # the last item: the mission is complete (MISSION_STATE 5)
                out.then = "rtl"
                return out
            if self.phase == "takeoff":
                if pos[2] >= self._takeoff_z - p["NAV_MC_ALT_RAD"]:
                    self.phase = "start"
                    continue
                out.target = hold_target((*self._takeoff_xy, self._takeoff_z), yaw_now if self.target is None
                                         else self.yaw, lim, True)
                return out
            if c == MS.NAV_LAND:
                if self.phase == "land_move":
                    if settled_over(pos, vel, self.target):
                        self.phase = "land"
                    else:
                        out.target = hold_target((self.target[0], self.target[1], pos[2] if self._z_move is None
                                                  else self._z_move), self.yaw, lim, True)
                        self._z_move = float(pos[2]) if self._z_move is None else self._z_move
                        return out
                if contact and self.phase == "land" and self._landing_started(t_us):
                    out.reached.append(it.seq)
                    self.phase = "done"
                    out.then = "landed"
                    return out
                out.target = land_target(self.target[:2], self.yaw, land_speed(pos[2], p), lim)
                return out
            # waypoint, takeoff, loiter: fly there, then the hold time
            tgt = self.target
            radius = it.params[1] if c == MS.NAV_WAYPOINT and it.params[1] > 0 else p["NAV_ACC_RAD"]
            out.target = hold_target(tgt, self.yaw, lim, True)
            close = (math.hypot(pos[0] - tgt[0], pos[1] - tgt[1]) <= radius or c == MS.NAV_TAKEOFF) and \
                abs(pos[2] - tgt[2]) <= p["NAV_MC_ALT_RAD"]
            if self.t_reached_us is None:
                if not close:
                    return out
                self.t_reached_us = t_us
            if c == MS.NAV_LOITER_UNLIM:
                return out                                      # loiters for good
            hold_s = 0.0 if c == MS.NAV_TAKEOFF else max(it.params[0], 0.0)
            if (t_us - self.t_reached_us) * 1e-6 < hold_s:
                return out
            out.reached.append(it.seq)
            self._next()
            if it.autocontinue == 0:
                self.phase = "done"
                out.then = "done"
                return out
        return out

    _z_move: float | None = None
    _t_land_us: int | None = None

    def _landing_started(self, t_us: int) -> bool:
        """On the ground after a land item has descended for a moment (not
        the instant it began on the ground)."""
        if self._t_land_us is None:
            self._t_land_us = t_us
        return t_us - self._t_land_us >= 200_000

    def _next(self) -> None:
        self.seq += 1
        self.phase = "start"
        self.t_reached_us = None
        self._z_move = None
        self._t_land_us = None


# ---------------------------------------------------------------- the auto modes' trajectory
def stop_distance(v: float, a: float, a_max: float, j_max: float) -> float:
    """How far a point moving at v (> 0) with acceleration a (both along the
    way) goes before it can be at rest, braking at most at a_max with the
    acceleration changing at most at j_max (Smoother's braking curve).

    With a > 0, a is first ramped down to 0 (a / j_max s, a^2 / (2 j_max) m/s
    more).  With a = -b < 0, the state is a point of the symmetric stop from
    vs = v + b^2 / (2 j_max): that stop covers vs^2 / (2 a_max) + vs a_max /
    (2 j_max) (its deceleration ramps in and out at j_max, so it takes
    vs / a_max + a_max / j_max at a mean speed vs / 2), or vs ap / j_max when
    the peak deceleration ap = sqrt(vs j_max) stays under a_max; less what its
    ramp from 0 to b covered, vs tb - j_max tb^3 / 6 with tb = b / j_max."""
    d0 = 0.0
    if a > 0.0:
        t0 = a / j_max
        d0 = v * t0 + 0.5 * a * t0 * t0 - j_max * t0 ** 3 / 6.0
        v, a = v + 0.5 * a * a / j_max, 0.0
    b = -a
    vs = v + 0.5 * b * b / j_max
    if vs >= a_max * a_max / j_max:
        d = vs * vs / (2.0 * a_max) + vs * a_max / (2.0 * j_max)
    else:
        d = vs * math.sqrt(vs * j_max) / j_max
    tb = b / j_max
    return d0 + max(d - (vs * tb - j_max * tb ** 3 / 6.0), 0.0)


class Smoother:
    """The horizontal trajectory the auto modes feed the position controller
    with, after PX4's FlightTaskAutoLineSmoothVel
    (src/modules/flight_mode_manager/tasks/AutoLineSmoothVel/): a setpoint
    that moves towards the target at most at the speed limit, its
    acceleration at most MPC_ACC_HOR and changing at most at MPC_JERK_AUTO,
    given with its velocity and acceleration as feed-forward.  Along the
    way to the target the jerk is +-MPC_JERK_AUTO: braking once the braking
    curve (stop_distance) one step on reaches the target, else towards the
    speed limit; moving away from it (past it, or Hold entered at speed), it
    stops first; a velocity across the way is stopped the same way.
    Within 1 cm and 5 cm/s, the acceleration ramped out, it is on the target.
    Without it a far target is a position step, which PX4's velocity loop
    tracks with a large overshoot; without the jerk limit the acceleration
    feed-forward steps by 2 MPC_ACC_HOR, the attitude cannot follow, and the
    vehicle lags the setpoint (x500.toml, goto 4.5 m: 0.3-0.6 m behind, then
    0.7 m past the target).  Paper frame, x and y only."""

    # closer and slower than this, the acceleration ramped out: on the target, at rest
    ARRIVED_M, ARRIVED_M_S = 0.01, 0.05

    def __init__(self):
        self.p: np.ndarray | None = None
        self.v = np.zeros(2)
        self.a = np.zeros(2)

    def reset(self, pos, vel) -> None:
        self.p = np.array(pos[:2], dtype=float)
        self.v = np.array(vel[:2], dtype=float)
        self.a = np.zeros(2)

    def _out(self):
        return self.p.copy(), self.v.copy(), self.a.copy()

    @staticmethod
    def _stop(v: float, a: float, j_max: float) -> float:
        """The jerk that stops a motion at speed v (either sign) with
        acceleration a as fast as the limits let it, the acceleration ramped
        out so that it is 0 at rest: against the motion until the speed left
        is what ramping the deceleration out takes away, then back."""
        s = 1.0 if v > 0.0 or (v == 0.0 and a < 0.0) else -1.0
        vs, as_ = s * v, s * a
        return s * (j_max if as_ < 0.0 and vs <= 0.5 * as_ * as_ / j_max else -j_max)

    @staticmethod
    def _towards(v: float, a: float, dist: float, dt: float, v_max: float, a_max: float, j_max: float) -> float:
        """The jerk along the way for speed v >= 0 and acceleration a, dist
        from the target: towards the speed limit while the braking curve
        (stop_distance) one step on still ends short of the target, else
        braking, the deceleration ramped out once that loses the speed left."""
        if v + 0.5 * a * abs(a) / j_max < v_max:
            jerk = j_max
        else:
            jerk = -j_max if a > 0.0 else 0.0               # at the speed limit: level off
        a1 = min(max(a + jerk * dt, -a_max), a_max)
        v1 = v + a1 * dt
        if v1 > 0.0 and stop_distance(v1, a1, a_max, j_max) >= dist - v1 * dt:
            jerk = j_max if a < 0.0 and v <= 0.5 * a * a / j_max else -j_max
        return jerk

    def step(self, target, dt: float, v_max: float, a_max: float, j_max: float):
        """(position setpoint, velocity and acceleration feed-forward) in x, y for this step, at most
        v_max (m/s), a_max (MPC_ACC_HOR, m/s^2) and j_max (MPC_JERK_AUTO, m/s^3)."""
        if dt <= 0.0:
            return self._out()
        d = np.asarray(target[:2], dtype=float) - self.p
        dist = float(math.hypot(*d))
        speed = float(math.hypot(*self.v))
        if dist < self.ARRIVED_M and speed < self.ARRIVED_M_S and (
                float(math.hypot(*self.a)) <= j_max * dt or (dist <= 1e-6 and speed <= 1e-9)):
            self.p, self.v, self.a = np.array(target[:2], dtype=float), np.zeros(2), np.zeros(2)
            return self._out()
        # the way to the target; on it but moving (Hold entered at speed): the target is behind
        u = d / dist if dist > 1e-6 else -self.v / speed
        v_al, a_al = float(self.v @ u), float(self.a @ u)
        if v_al < 0.0:
            # moving away (past the target, or Hold entered at speed): stop first; then from rest as below
            jerk = self._stop(v_al, a_al, j_max)
        else:
            jerk = self._towards(v_al, a_al, dist, dt, v_max, a_max, j_max)
        a_al = min(max(a_al + jerk * dt, -a_max), a_max)
        # across the way (2-D: one direction, w): stopped the same way, the
        # acceleration ramped out at rest; the acceleration is split on (u, w)
        # as it was, so a new way (a mission's corner) turns it without a jump
        w = np.array((-u[1], u[0]))
        v_c, a_c = float(self.v @ w), float(self.a @ w)
        if abs(v_c) <= j_max * dt * dt and abs(a_c) <= j_max * dt:
            v = v_al * u                                   # at rest across: the last crumbs taken out
            a_c = 0.0
        else:
            a_c = min(max(a_c + self._stop(v_c, a_c, j_max) * dt, -a_max), a_max)
            v = self.v
        self.a = a_al * u + a_c * w
        self.v = v + self.a * dt
        self.p = self.p + self.v * dt
        return self._out()

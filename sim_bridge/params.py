"""The vehicle's own parameters, as a ground station sees them over the
PARAM protocol (PARAM_REQUEST_LIST / _READ / _SET, answered by PARAM_VALUE).

Each parameter has PX4-style metadata: a name of at most 16 characters, a
type, a unit, a range (or a set of allowed values), a default and a meaning.
A value outside its range is refused and the old value kept (the caller
reports it with a PARAM_VALUE carrying the old value and a STATUSTEXT).
Defaults for the GPS delay and the disturbances come from the params file
(`[scenario]`), so `sim-bridge --params X` flies what `mavctl` expects.
Pure: no sockets, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mavctl.sim.sensors import DelayKind

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class ParamDef:
    name: str                 # <= 16 characters
    kind: str                 # "int" or "float"
    default: float
    lo: float
    hi: float
    unit: str
    desc: str
    allowed: tuple = ()       # int parameters: the values implemented (empty: any in range)

    @property
    def mav_type(self) -> int:
        return MAV_PARAM_TYPE_INT32 if self.kind == "int" else MAV_PARAM_TYPE_REAL32


class ParamRefused(ValueError):
    """str() is one line saying why; the old value stays."""


# COM_OBL_RC_ACT values, as PX4 numbers them
OBL_POSCTL, OBL_LAND, OBL_HOLD = 0, 4, 5
# SIM_INNER_LOOP values
INNER_NFTSMC, INNER_PX4 = 0, 1

DEFS: tuple[ParamDef, ...] = (
    ParamDef("COM_OF_LOSS_T", "float", 1.0, 0.0, 60.0, "s",
             "time without offboard setpoints before the offboard-loss failsafe"),
    ParamDef("COM_OBL_RC_ACT", "int", 0, 0, 7, "",
             "action on offboard loss: 0 position mode (holds position), 4 land, 5 hold",
             allowed=(OBL_POSCTL, OBL_LAND, OBL_HOLD)),
    ParamDef("COM_DISARM_LAND", "float", 2.0, -1.0, 20.0, "s",
             "auto-disarm this long after landing (< 0: never)"),
    ParamDef("COM_DISARM_PRFLT", "float", 10.0, -1.0, 60.0, "s",
             "auto-disarm this long after arming if the vehicle did not take off (< 0: never)"),
    ParamDef("MIS_TAKEOFF_ALT", "float", 2.5, 0.0, 100.0, "m", "takeoff altitude above home"),
    ParamDef("MPC_LAND_SPEED", "float", 0.7, 0.1, 3.0, "m/s", "descent speed in land mode"),
    ParamDef("MPC_TKO_SPEED", "float", 1.5, 0.1, 5.0, "m/s", "climb speed in takeoff mode"),
    ParamDef("MPC_XY_P", "float", 0.5, 0.0, 5.0, "1/s", "hold/takeoff/land: horizontal position gain"),
    ParamDef("MPC_Z_P", "float", 1.0, 0.0, 5.0, "1/s", "hold/takeoff/land: vertical position gain"),
    ParamDef("MPC_XY_VEL_P", "float", 1.0, 0.0, 10.0, "1/s", "horizontal velocity gain (m/s^2 per m/s)"),
    ParamDef("MPC_Z_VEL_P", "float", 3.0, 0.0, 20.0, "1/s", "vertical velocity gain (m/s^2 per m/s)"),
    ParamDef("MPC_TILTMAX_AIR", "float", 0.35, 0.05, 1.2, "rad", "largest tilt of the internal position controller"),
    ParamDef("SIM_GPS_DLY_MODE", "int", 1, 0, 4, "",
             "GPS delay model: 0 none, 1 uniform per sample, newest used (network), 2 constant max, "
             "3 bounded random walk, 4 paper (eq. 16: sigma(t) old, in order)"),
    ParamDef("SIM_GPS_DLY_MIN", "float", 0.0, 0.0, 5.0, "s", "smallest GPS delay"),
    ParamDef("SIM_GPS_DLY_MAX", "float", 1.0, 0.0, 5.0, "s", "largest GPS delay (the bound)"),
    ParamDef("SIM_GPS_NOISE", "float", 0.0, 0.0, 10.0, "m", "position noise std"),
    ParamDef("SIM_GPS_DROP", "float", 0.0, 0.0, 0.9, "", "probability that a position sample is lost"),
    ParamDef("SIM_VEL_NOISE", "float", 0.0, 0.0, 5.0, "m/s", "white noise std of the published velocity"),
    ParamDef("SIM_VEL_BIAS", "float", 0.0, 0.0, 5.0, "m/s", "std of the velocity's wandering bias"),
    ParamDef("SIM_VEL_BIAS_T", "float", 30.0, 0.1, 3600.0, "s", "correlation time of that bias"),
    ParamDef("SIM_ATT_NOISE", "float", 0.0, 0.0, 0.5, "rad", "attitude noise std"),
    ParamDef("SIM_RATE_NOISE", "float", 0.0, 0.0, 5.0, "rad/s", "angular rate noise std"),
    ParamDef("SIM_LINK_LAT", "float", 0.0, 0.0, 1.0, "s", "one-way latency of each direction of every link"),
    ParamDef("SIM_LINK_JIT", "float", 0.0, 0.0, 0.5, "s", "uniform jitter on that latency"),
    ParamDef("SIM_DIST_ATT", "float", 0.1, 0.0, 100.0, "rad/s^2", "amplitude A of d1..d3 = A sin t"),
    ParamDef("SIM_DIST_POS", "float", 0.1, 0.0, 100.0, "m/s^2", "amplitude B of d4..d6 = B cos t"),
    ParamDef("SIM_INNER_LOOP", "int", INNER_NFTSMC, 0, 1, "",
             "inner loop for attitude/rate setpoints: 0 NFTSMC + disturbance observer (c4), 1 PX4-style cascade"),
    # 4: 250 Hz, the rate of PX4's attitude loop.  1 (the physics rate) costs
    # about 3 s more wall time per 60 s lockstep flight (13.1 s against 9.9 s).
    ParamDef("SIM_INNER_DIV", "int", 4, 1, 100, "",
             "the inner loop runs every N physics steps (4 at 1 kHz: 250 Hz; 1: at the physics rate)"),
    ParamDef("MC_ROLL_P", "float", 4.0, 0.0, 20.0, "1/s", "PX4 cascade: roll angle gain"),
    ParamDef("MC_PITCH_P", "float", 4.0, 0.0, 20.0, "1/s", "PX4 cascade: pitch angle gain"),
    ParamDef("MC_YAW_P", "float", 2.0, 0.0, 10.0, "1/s", "PX4 cascade: yaw angle gain"),
    ParamDef("MC_ROLLRATE_P", "float", 12.0, 0.0, 200.0, "1/s", "PX4 cascade: roll rate P (rad/s^2 per rad/s)"),
    ParamDef("MC_ROLLRATE_I", "float", 2.0, 0.0, 200.0, "1/s^2", "PX4 cascade: roll rate I"),
    ParamDef("MC_ROLLRATE_D", "float", 0.0, 0.0, 10.0, "", "PX4 cascade: roll rate D"),
    ParamDef("MC_PITCHRATE_P", "float", 12.0, 0.0, 200.0, "1/s", "PX4 cascade: pitch rate P"),
    ParamDef("MC_PITCHRATE_I", "float", 2.0, 0.0, 200.0, "1/s^2", "PX4 cascade: pitch rate I"),
    ParamDef("MC_PITCHRATE_D", "float", 0.0, 0.0, 10.0, "", "PX4 cascade: pitch rate D"),
    ParamDef("MC_YAWRATE_P", "float", 8.0, 0.0, 200.0, "1/s", "PX4 cascade: yaw rate P"),
    ParamDef("MC_YAWRATE_I", "float", 1.0, 0.0, 200.0, "1/s^2", "PX4 cascade: yaw rate I"),
    ParamDef("MC_YAWRATE_D", "float", 0.0, 0.0, 10.0, "", "PX4 cascade: yaw rate D"),
)

assert all(len(d.name) <= 16 for d in DEFS)


class ParamTable:
    """Name -> value with checks; the order of DEFS is the PARAM index."""

    def __init__(self, overrides: dict | None = None):
        self.defs = {d.name: d for d in DEFS}
        self.names = [d.name for d in DEFS]
        self.values = {d.name: float(d.default) for d in DEFS}
        self._listeners = []
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def get_int(self, name: str) -> int:
        return int(round(self.values[name]))

    def index(self, name: str) -> int:
        return self.names.index(name)

    def on_change(self, fn) -> None:
        """fn(name, value) after every accepted set."""
        self._listeners.append(fn)

    def check(self, name: str, value: float) -> float:
        d = self.defs.get(name)
        if d is None:
            raise ParamRefused(f"unknown parameter {name}")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParamRefused(f"{name}: not a number: {value!r}") from None
        if not math.isfinite(v):
            raise ParamRefused(f"{name}: must be finite")
        if d.kind == "int":
            if v != round(v):
                raise ParamRefused(f"{name}: must be an integer, got {v:g}")
            v = float(round(v))
        if v < d.lo or v > d.hi:
            raise ParamRefused(f"{name}: {v:g} out of range [{d.lo:g}, {d.hi:g}]")
        if d.allowed and int(v) not in d.allowed:
            raise ParamRefused(f"{name}: {int(v)} not supported; use one of "
                               f"{', '.join(str(a) for a in d.allowed)}")
        if name == "SIM_GPS_DLY_MIN" and v > self.values["SIM_GPS_DLY_MAX"]:
            raise ParamRefused(f"{name}: {v:g} above SIM_GPS_DLY_MAX = {self.values['SIM_GPS_DLY_MAX']:g}")
        if name == "SIM_GPS_DLY_MAX" and v < self.values["SIM_GPS_DLY_MIN"]:
            raise ParamRefused(f"{name}: {v:g} below SIM_GPS_DLY_MIN = {self.values['SIM_GPS_DLY_MIN']:g}")
        return v

    def set(self, name: str, value: float) -> float:
        """Check and store; raises ParamRefused (old value kept)."""
        v = self.check(name, value)
        self.values[name] = v
        for fn in self._listeners:
            fn(name, v)
        return v


def overrides_from_params(params) -> dict:
    """PARAM defaults taken from a loaded mavctl params file ([scenario])."""
    s = params.scenario
    return {
        "SIM_GPS_DLY_MODE": int(DelayKind.from_label(s.delay_model)),
        "SIM_GPS_DLY_MAX": s.delay_max,        # max before min: min <= max is checked
        "SIM_GPS_DLY_MIN": s.delay_min,
        "SIM_GPS_NOISE": params.sensors.gps_noise,
        "SIM_GPS_DROP": params.sensors.gps_dropout,
        "SIM_VEL_NOISE": params.sensors.vel_noise,
        "SIM_VEL_BIAS": params.sensors.vel_bias,
        "SIM_VEL_BIAS_T": params.sensors.vel_bias_tau,
        "SIM_ATT_NOISE": params.sensors.att_noise,
        "SIM_RATE_NOISE": params.sensors.rate_noise,
        "SIM_LINK_LAT": params.link.latency,
        "SIM_LINK_JIT": params.link.jitter,
        "SIM_DIST_ATT": s.dist_att,
        "SIM_DIST_POS": s.dist_pos,
    }

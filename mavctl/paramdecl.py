"""Every tunable value, declared once.

One list, DECLS, holds every parameter of the project: the keys of a
`params/*.toml` file (the vehicle's and the plant's constants, each law's
gains, the observers, the boundary layer, limits, loop rates, sensors, link,
the guard's bounds and the scenario) and the parameters only the simulated
vehicle has (COM_*, MIS_*, MPC_*, MC_*, SIM_INNER_*).  Each entry (a Spec)
has a PX4-style name of at most 16 characters, a unit, a range (both ends), a
default, a one-line meaning and the tables it belongs to:

- "file": it has a `key` ("section.key") in a params file; mavctl.params
  builds its SCHEMA from these and checks every file against them.  The
  client's PARAM names (and a QGroundControl .params export) are `name`,
  with _X/_Y/_Z or _R/_P/_Y (`axes`) for the three components of a vec3.
- "vehicle": it has a `vehicle` name in the simulated vehicle's PARAM table;
  sim_bridge.params builds DEFS from these.  A file key the vehicle also
  exposes (the SIM_* mirrors of [sensors], [link] and the [scenario]'s delay
  and disturbances) is one entry with both: the vehicle's parameter takes its
  unit, range, default and meaning from it (a string with choices becomes an
  integer, the index in `choices`), and the params file sets its default
  (sim_bridge.params.overrides_from_params).

The cross-field rules a params file must obey (RULES) live here too, each with
the keys it reads and a one-line statement; mavctl.params applies them, and a
rule that orders two mirrored keys (Rule.order) is enforced by the vehicle's
PARAM table as well.  params/README.md is generated from this module
(mavctl.params_cli.reference_markdown).

Adding a parameter is one entry here (and the code that uses it): it then
appears in the file schema, the vehicle's table if it has a `vehicle` name,
the client's PARAM names and the reference.  A new vehicle parameter is
appended to the vehicle's PARAM index order (VEHICLE_ORDER keeps the indices
ground stations have already seen).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator

from .control.observers import delay_margin_s
from .control.vehicle import VehicleParams


class ParamError(ValueError):
    """A parameter file is wrong; str() is the one line to show the user."""


MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class Spec:
    key: str | None     # "section.key" in a params file; None: the vehicle's only
    name: str           # PX4-style name (per-axis names add _R/_P/_Y or _X/_Y/_Z)
    unit: str
    kind: str           # "float", "int", "str", "vec3", "bool"
    lo: float | None = None         # bounds; lo_open/hi_open make them strict
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    desc: str = ""
    default: Any = None             # None: required; "derived": computed from other keys when absent
    choices: tuple = ()
    axes: str = "XYZ"               # vec3: the suffixes of the three per-axis names
    vehicle: str | None = None      # the name in the vehicle's PARAM table (None: not there)
    vehicle_range: tuple | None = None   # the vehicle's (lo, hi) where it differs from the file's
    allowed: tuple = ()             # vehicle int parameters: the values implemented (empty: any in range)

    @property
    def tables(self) -> tuple[str, ...]:
        return (("file",) if self.key else ()) + (("vehicle",) if self.vehicle else ())

    @property
    def px4_names(self) -> tuple[str, ...]:
        """The client's PARAM names of this key: one, or one per axis of a vec3."""
        if self.kind == "vec3":
            return tuple(f"{self.name}_{a}" for a in self.axes)
        return (self.name,)

    @property
    def vehicle_names(self) -> tuple[str, ...]:
        """The vehicle's PARAM names of this key: one, or one per axis of a vec3."""
        if not self.vehicle:
            return ()
        if self.kind == "vec3":
            return tuple(f"{self.vehicle}_{a}" for a in self.axes)
        return (self.vehicle,)

    @property
    def mav_type(self) -> int:
        return MAV_PARAM_TYPE_REAL32 if self.kind in ("float", "vec3") else MAV_PARAM_TYPE_INT32


def vehicle_param(name: str, kind: str, default: float, lo: float, hi: float, unit: str, desc: str,
                  allowed: tuple = ()) -> Spec:
    """A parameter of the vehicle's PARAM table only (not in a params file)."""
    return Spec(None, name, unit, kind, lo=lo, hi=hi, desc=desc, default=default, vehicle=name, allowed=allowed)


POS = dict(lo=0.0, lo_open=True)     # strictly positive
NONNEG = dict(lo=0.0)
RPY = dict(axes="RPY")

# COM_OBL_RC_ACT values, as PX4 numbers them
OBL_POSCTL, OBL_LAND, OBL_HOLD = 0, 4, 5
# SIM_INNER_LOOP values
INNER_NFTSMC, INNER_PX4 = 0, 1

FILE_DECLS: tuple[Spec, ...] = (
    # vehicle: eq. 1 and eq. 2
    Spec("vehicle.mass", "VEH_MASS", "kg", "float", **POS, hi=1000.0, desc="total mass m"),
    Spec("vehicle.gravity", "VEH_GRAVITY", "m/s^2", "float", **POS, hi=100.0, desc="gravity g"),
    Spec("vehicle.arm_length", "VEH_ARM", "m", "float", **POS, hi=10.0, desc="rotor-to-centre distance l"),
    Spec("vehicle.inertia", "VEH_INERTIA", "kg*m^2", "vec3", **POS, hi=1000.0, desc="I1, I2, I3"),
    Spec("vehicle.drag_rot", "VEH_DRAG_ROT", "N*s/rad", "vec3", **NONNEG, hi=100.0, **RPY,
         desc="k1..k3 (eq. 1 uses k*l)"),
    Spec("vehicle.drag_lin", "VEH_DRAG_LIN", "N*s/m", "vec3", **NONNEG, hi=100.0, desc="k4..k6"),
    Spec("vehicle.k_thrust", "VEH_KT", "N/(rad/s)^2", "float", **POS, hi=1.0, desc="thrust coefficient kT (eq. 2)"),
    Spec("vehicle.k_torque", "VEH_KM", "N*m/(rad/s)^2", "float", **POS, hi=1.0,
         desc="rotor drag torque coefficient kM (eq. 2)"),
    Spec("vehicle.omega_max", "VEH_W_MAX", "rad/s", "float", **POS, hi=1e5, desc="rotor speed limit"),
    # outer loop: eq. 39-41.  Upper bounds on gains (SI): surface slopes and
    # reaching gains (poles of the error dynamics) <= 100 1/s, observer gains
    # <= 1000 1/s, filter bandwidths <= 1000 rad/s: far above what a quadrotor
    # at 100 Hz can use (eq. 8 stepped at dt needs L dt < 2), and finite.
    Spec("position.lambda", "PSMC_LAM", "1/s", "vec3", **POS, hi=100.0, desc="sliding surface slope lambda_j (eq. 39)"),
    Spec("position.K", "PSMC_K", "1/s", "vec3", **POS, hi=100.0, desc="reaching gain K_j (eq. 41)"),
    Spec("position.max_error", "PSMC_E_MAX", "m", "float", **NONNEG, hi=1000.0, default=0.0,
         desc="position error at which the surface saturates: S = e' + lambda sat(e), so a large error is "
              "closed at lambda times this at most (0: eq. 39 as printed; position._eq41)"),
    Spec("position.lead_dob", "PSMC_LEAD_DOB", "", "vec3", lo=0.0, hi=1.0, default=1.0,
         desc="share of the disturbance estimate in the prediction over the link's lead, per axis "
              "(1: all of it; cascade.OuterLoop)"),
    Spec("position.max_tilt", "PSMC_TILT_MAX", "rad", "float", lo=0.0, hi=math.pi / 2, lo_open=True, hi_open=True,
         desc="largest tilt the position law may ask for"),
    Spec("position.light_lambda", "PSMC_LT_LAM", "1/s", "vec3", **NONNEG, hi=100.0, default=0.0,
         desc="lambda_j for a plant lighter than the model, and until its thrust is known (0: lambda "
              "always; position.LightPlantGains)"),
    Spec("position.light_K", "PSMC_LT_K", "1/s", "vec3", **NONNEG, hi=100.0, default=0.0,
         desc="K_j for a plant lighter than the model, and until its thrust is known (0: K always)"),
    Spec("position.light_margin", "PSMC_LT_MARGIN", "", "float", **POS, hi=10.0, default=0.1,
         desc="thrust effectiveness above 1 (the plant's thrust acceleration over the model's, from z's "
              "disturbance estimate) at which light_lambda and light_K apply fully"),
    Spec("position.light_omega", "PSMC_LT_OMEGA", "rad/s", "float", **POS, hi=1000.0, default=0.5,
         desc="bandwidth of that effectiveness estimate"),
    Spec("position.light_lead", "PSMC_LT_LEAD", "s", "float", **NONNEG, hi=10.0, default=0.0,
         desc="the link's lead (round trip, from TIMESYNC) at which light_lambda and light_K apply fully, "
              "from 2/3 of it on (0: not on the lead)"),
    Spec("position.uz_min", "PSMC_UZ_MIN", "m/s^2", "float", **POS, hi=100.0,
         desc="lower bound on U_z (eq. 4 needs U_z > 0)"),
    Spec("position_dob.L", "PDOB_L", "1/s", "vec3", **POS, hi=1000.0,
         desc="position disturbance observer gain L_j (eq. 8)"),
    # delay observer: eq. 17-20
    Spec("delay_observer.kn", "DOBS_KN", "1/s", "vec3", **POS, hi=100.0, default="derived",
         desc="pole kn of eq. 20: k1 = 2 kn, k2 = kn^2"),
    Spec("delay_observer.k1", "DOBS_K1", "1/s", "vec3", hi=200.0, default="derived",
         desc="k_1j of eq. 18 (instead of kn)"),
    Spec("delay_observer.k2", "DOBS_K2", "1/s^2", "vec3", hi=1e4, default="derived",
         desc="k_2j of eq. 18 (instead of kn)"),
    Spec("delay_observer.kv", "DOBS_KV", "1/s", "vec3", lo=0.0, hi=100.0, default=0.0,
         desc="gain on the current-velocity innovation (0: eq. 18 as printed; a departure)"),
    Spec("delay_observer.kb", "DOBS_KB", "1/s", "vec3", lo=0.0, hi=10.0, default=0.0,
         desc="gain of the velocity-bias estimate from the delayed innovation (0: none)"),
    Spec("delay_observer.compensate", "DOBS_COMP", "", "bool", default=False,
         desc="carry the delayed innovation to the present with the observer's own corrections "
              "(needs kv > 0; a departure, observers.DelayObserver)"),
    Spec("delay_observer.max_delay", "DOBS_DLY_MAX", "s", "float", **NONNEG, hi=60.0,
         desc="largest measurement age the observer must handle (nabla of eq. 16)"),
    # inner loop: eq. 28-31
    # (the vehicle's own NFTSMC inner loop, SIM_INNER_LOOP 0, flies attitude setpoints with these; its
    # SIM_ATT_*, SIM_ADOB_L and SIM_ACF_* tune it in flight, sim_bridge.vehicle)
    Spec("attitude.lambda", "ASMC_LAM", "1/s", "vec3", **POS, hi=100.0, **RPY, desc="surface gain lambda_i (eq. 28)",
         vehicle="SIM_ATT_LAM"),
    Spec("attitude.K", "ASMC_K", "1/s", "vec3", **POS, hi=100.0, **RPY, desc="reaching gain K_i (eq. 31)",
         vehicle="SIM_ATT_K"),
    Spec("attitude.eta", "ASMC_ETA", "rad/s^2", "vec3", **POS, hi=100.0, **RPY, desc="switching gain eta_i (eq. 31)",
         vehicle="SIM_ATT_ETA"),
    Spec("attitude.p", "ASMC_P", "", "int", lo=1, hi=99, desc="numerator p of p/q (eq. 30), positive odd, p < q"),
    Spec("attitude.q", "ASMC_Q", "", "int", lo=1, hi=99, desc="denominator q of p/q (eq. 30), positive odd"),
    Spec("attitude.varsigma", "ASMC_VSIG", "rad", "float", lo=0.0, hi=1.0, lo_open=True, hi_open=True,
         desc="exponent switch threshold varsigma (eq. 30)"),
    Spec("attitude.delta", "ASMC_DELTA", "rad/s", "float", **POS, hi=10.0, desc="tanh boundary layer Delta"),
    Spec("attitude_dob.L", "ADOB_L", "1/s", "vec3", **POS, hi=1000.0, **RPY,
         desc="attitude disturbance observer gain L_i (eq. 7)", vehicle="SIM_ADOB_L"),
    Spec("command_filter.omega", "ACF_OMEGA", "rad/s", "vec3", **POS, hi=1000.0, **RPY,
         desc="bandwidth of the filter giving the desired angles' derivatives", vehicle="SIM_ACF_OMEGA"),
    Spec("command_filter.zeta", "ACF_ZETA", "", "float", **POS, hi=10.0, desc="damping of that filter",
         vehicle="SIM_ACF_ZETA"),
    # scenario of section 4
    Spec("scenario.trajectory", "SCN_TRAJ", "", "str", default="infinity",
         choices=("circle", "infinity", "hover", "step"), desc="reference"),
    Spec("scenario.duration", "SCN_DURATION", "s", "float", **POS, hi=86400.0, default=60.0, desc="flight time"),
    Spec("scenario.yaw", "SCN_YAW", "rad", "float", lo=-math.pi, hi=math.pi, default=math.pi / 3, desc="psi_d"),
    Spec("scenario.dist_att", "SCN_DIST_ATT", "rad/s^2", "float", **NONNEG, hi=100.0, default=0.1,
         desc="amplitude of d1..d3 = A sin t", vehicle="SIM_DIST_ATT"),
    Spec("scenario.dist_pos", "SCN_DIST_POS", "m/s^2", "float", **NONNEG, hi=100.0, default=0.1,
         desc="amplitude of d4..d6 = B cos t", vehicle="SIM_DIST_POS"),
    # the vehicle's GPS delay line holds 5 s: its SIM_GPS_DLY_* stop there
    Spec("scenario.delay_min", "SCN_DLY_MIN", "s", "float", **NONNEG, hi=60.0, default=0.0, desc="smallest GPS delay",
         vehicle="SIM_GPS_DLY_MIN", vehicle_range=(0.0, 5.0)),
    Spec("scenario.delay_max", "SCN_DLY_MAX", "s", "float", **NONNEG, hi=60.0, default=1.0, desc="largest GPS delay",
         vehicle="SIM_GPS_DLY_MAX", vehicle_range=(0.0, 5.0)),
    # the order of the choices is the vehicle's SIM_GPS_DLY_MODE (mavctl.sim.sensors.DelayKind)
    Spec("scenario.delay_model", "SCN_DLY_MODEL", "", "str", default="uniform",
         choices=("none", "uniform", "constant", "random_walk", "paper"),
         desc="how sigma(t) is drawn: paper = eq. 16 (the sample in use is sigma(t) old, in order), "
              "uniform = a delay per sample, newest used (docs/link.md)", vehicle="SIM_GPS_DLY_MODE"),
    Spec("scenario.physics_rate", "SCN_PHYS_RATE", "Hz", "float", lo=10.0, hi=20000.0, default=1000.0,
         desc="RK4 integration rate"),
    Spec("scenario.control_rate", "SCN_CTRL_RATE", "Hz", "float", lo=1.0, hi=2000.0, default=100.0,
         desc="controller rate (outer and inner loop) in process"),
    Spec("scenario.settle", "SCN_SETTLE", "s", "float", **NONNEG, hi=86400.0, default=5.0,
         desc="time left out of max_abs_error_settled"),
    # the controller's robustness (departures from the paper, README)
    Spec("position_dob.filter", "PDOB_LPF", "rad/s", "float", **NONNEG, hi=1000.0, default=0.0,
         desc="first-order low-pass on the eq. 8 estimate (0: none)"),
    Spec("position_dob.omega", "PDOB_OMEGA", "rad/s", "float", **NONNEG, hi=1000.0, default=0.0,
         desc="triple pole of the ramp-model observer used instead of eq. 8 (0: eq. 8 with L; "
              "observers.RampDisturbanceObserver)"),
    Spec("command_filter.noise_budget", "ACF_BUDGET", "rad^2/s^5", "float", **NONNEG, hi=1e6, default=0.0,
         desc="roll/pitch bandwidth from the setpoints' noise q: omega = (budget/q)^(1/4), up to "
              "command_filter.omega (0: omega fixed; filters.BandwidthSchedule)", vehicle="SIM_ACF_BUDGET"),
    Spec("command_filter.omega_min", "ACF_OMEGA_MIN", "rad/s", "float", **POS, hi=1000.0, default=2.0,
         desc="lowest roll/pitch bandwidth that noise_budget may choose, and the one it starts at",
         vehicle="SIM_ACF_OMG_MIN"),
    # sensors: what the vehicle's estimator publishes (mavctl.sim.sensors)
    Spec("sensors.gps_rate", "SNS_GPS_RATE", "Hz", "float", lo=0.5, hi=100.0, default=30.0,
         desc="position sample rate"),
    Spec("sensors.gps_noise", "SNS_GPS_NOISE", "m", "float", lo=0.0, hi=10.0, default=0.0,
         desc="position noise std per axis", vehicle="SIM_GPS_NOISE"),
    Spec("sensors.gps_dropout", "SNS_GPS_DROP", "", "float", lo=0.0, hi=0.9, default=0.0,
         desc="probability that a position sample is lost", vehicle="SIM_GPS_DROP"),
    Spec("sensors.gps_vel_noise", "SNS_GPS_VNOISE", "m/s", "float", lo=0.0, hi=5.0, default=0.0,
         desc="velocity noise std per axis of a position sample (the velocity fields of LOCAL_POSITION_NED, "
              "GPS_RAW_INT and GLOBAL_POSITION_INT)", vehicle="SIM_GPS_VNOISE"),
    Spec("sensors.vel_noise", "SNS_VEL_NOISE", "m/s", "float", lo=0.0, hi=5.0, default=0.0,
         desc="white noise std of the published velocity", vehicle="SIM_VEL_NOISE"),
    Spec("sensors.vel_bias", "SNS_VEL_BIAS", "m/s", "float", lo=0.0, hi=5.0, default=0.0,
         desc="std of the velocity's slowly wandering bias", vehicle="SIM_VEL_BIAS"),
    Spec("sensors.vel_bias_tau", "SNS_VEL_BIAS_T", "s", "float", lo=0.1, hi=3600.0, default=30.0,
         desc="correlation time of that bias", vehicle="SIM_VEL_BIAS_T"),
    Spec("sensors.vel_bias_z", "SNS_VEL_BIAS_Z", "", "float", lo=0.0, hi=20.0, default=1.0,
         desc="the velocity bias's std on z as a multiple of vel_bias", vehicle="SIM_VEL_BIAS_Z"),
    Spec("sensors.att_noise", "SNS_ATT_NOISE", "rad", "float", lo=0.0, hi=0.5, default=0.0,
         desc="attitude noise std", vehicle="SIM_ATT_NOISE"),
    Spec("sensors.rate_noise", "SNS_RATE_NOISE", "rad/s", "float", lo=0.0, hi=5.0, default=0.0,
         desc="angular rate noise std", vehicle="SIM_RATE_NOISE"),
    Spec("sensors.acc_noise", "SNS_ACC_NOISE", "m/s^2", "float", lo=0.0, hi=20.0, default=0.0,
         desc="accelerometer white noise std per axis (HIGHRES_IMU)", vehicle="SIM_ACC_NOISE"),
    # where the delay lives (docs/link.md; the order of the choices is mavctl.sim.sensors.EstimatorKind)
    Spec("sensors.estimator", "SNS_EST_MODE", "", "str", default="paper", choices=("paper", "px4"),
         desc="paper = LOCAL_POSITION_NED carries the late samples (eq. 16); px4 = as PX4 publishes: "
              "LOCAL_POSITION_NED / ODOMETRY the EKF's current estimate, GPS_RAW_INT the raw fixes, "
              "EKF2_GPS_DELAY late, stamped on reception", vehicle="SIM_EST_MODE"),
    Spec("sensors.gps_delay", "SNS_GPS_DELAY", "ms", "float", lo=0.0, hi=1000.0, default=110.0,
         desc="px4 estimator: the receiver's latency, constant (PX4's EKF2_GPS_DELAY, default 110 ms)",
         vehicle="EKF2_GPS_DELAY"),
    Spec("sensors.est_pos_noise", "SNS_EST_PNOISE", "m", "float", lo=0.0, hi=5.0, default=0.01,
         desc="px4 estimator: white noise std of the current position estimate", vehicle="SIM_EST_P_NOISE"),
    Spec("sensors.est_pos_wander", "SNS_EST_P_WAND", "m", "float", lo=0.0, hi=10.0, default=0.1,
         desc="px4 estimator: std of the estimate's slow wander (GPS-aided EKF)", vehicle="SIM_EST_P_WANDER"),
    Spec("sensors.est_wander_tau", "SNS_EST_WAND_T", "s", "float", lo=0.1, hi=3600.0, default=20.0,
         desc="px4 estimator: correlation time of that wander", vehicle="SIM_EST_WANDER_T"),
    Spec("sensors.est_lag", "SNS_EST_LAG", "s", "float", lo=0.0, hi=0.1, default=0.0,
         desc="px4 estimator: lag the output predictor leaves in the current estimate", vehicle="SIM_EST_LAG"),
    Spec("sensors.est_z_scale", "SNS_EST_ZSC", "", "float", lo=0.0, hi=20.0, default=1.0,
         desc="px4 estimator: the wander's std on z as a multiple of est_pos_wander (EKF2's height wanders more)",
         vehicle="SIM_EST_Z_SCALE"),
    Spec("sensors.est_z_tau_scale", "SNS_EST_ZTSC", "", "float", lo=0.01, hi=100.0, default=1.0,
         desc="px4 estimator: the wander's correlation time (and its est_smooth) on z as a multiple of "
              "est_wander_tau",
         vehicle="SIM_EST_Z_TAU_SC"),
    Spec("sensors.est_smooth", "SNS_EST_SMOOTH", "s", "float", lo=0.0, hi=10.0, default=0.0,
         desc="px4 estimator: time constant of a low-pass on the wander (its spectrum falls as f^-4 "
              "above it, as EKF2's error does; 0: a plain Gauss-Markov wander)", vehicle="SIM_EST_SMOOTH"),
    # link: the vehicle's MAVLink link, both directions (sim-bridge)
    Spec("link.latency", "LNK_LATENCY", "s", "float", lo=0.0, hi=1.0, default=0.0,
         desc="one-way latency of each direction", vehicle="SIM_LINK_LAT"),
    Spec("link.jitter", "LNK_JITTER", "s", "float", lo=0.0, hi=0.5, default=0.0,
         desc="uniform jitter on that latency (order kept)", vehicle="SIM_LINK_JIT"),
    # autopilot: the simulated vehicle's own PX4 position controller (Hold, Takeoff, Land, Mission, RTL,
    # offboard position and velocity setpoints) and the auto modes' trajectory (navigator.Smoother), set
    # per airframe as PX4's airframe files do (param set-default).  The defaults are PX4's but where the
    # paper's airframe, whose attitude loop is slow (2.2 rad/s^2 at most), needs less: a 4.5 m goto at
    # PX4's 3 m/s^2 and 4 m/s^3 ran up to 2 m past the target (0.9 m off 3 s after arrival; at half of
    # each, 0.24 m and 0.06-0.09 m), and with PX4's 45 deg tilt too it diverged.  params/x500.toml has PX4's.
    Spec("autopilot.xy_p", "AP_XY_P", "1/s", "float", lo=0.0, hi=5.0, default=0.95,
         desc="horizontal position gain of the vehicle's own position controller", vehicle="MPC_XY_P"),
    Spec("autopilot.z_p", "AP_Z_P", "1/s", "float", lo=0.0, hi=5.0, default=1.0,
         desc="vertical position gain of the vehicle's own position controller", vehicle="MPC_Z_P"),
    Spec("autopilot.xy_vel_p", "AP_XY_VEL_P", "1/s", "float", lo=0.0, hi=10.0, default=1.8,
         desc="its horizontal velocity gain (m/s^2 per m/s)", vehicle="MPC_XY_VEL_P_ACC"),
    Spec("autopilot.z_vel_p", "AP_Z_VEL_P", "1/s", "float", lo=0.0, hi=20.0, default=4.0,
         desc="its vertical velocity gain (m/s^2 per m/s)", vehicle="MPC_Z_VEL_P_ACC"),
    Spec("autopilot.xy_vel_i", "AP_XY_VEL_I", "1/s^2", "float", lo=0.0, hi=60.0, default=0.4,
         desc="its horizontal velocity integral gain (m/s^2 per m)", vehicle="MPC_XY_VEL_I_ACC"),
    Spec("autopilot.xy_vel_d", "AP_XY_VEL_D", "", "float", lo=0.0, hi=2.0, default=0.2,
         desc="its horizontal velocity derivative gain (m/s^2 per m/s^2)", vehicle="MPC_XY_VEL_D_ACC"),
    Spec("autopilot.z_vel_i", "AP_Z_VEL_I", "1/s^2", "float", lo=0.0, hi=3.0, default=2.0,
         desc="its vertical velocity integral gain (m/s^2 per m)", vehicle="MPC_Z_VEL_I_ACC"),
    Spec("autopilot.z_vel_d", "AP_Z_VEL_D", "", "float", lo=0.0, hi=2.0, default=0.0,
         desc="its vertical velocity derivative gain (m/s^2 per m/s^2)", vehicle="MPC_Z_VEL_D_ACC"),
    # in degrees, as PX4 has it (its range too)
    Spec("autopilot.tilt_max", "AP_TILT_MAX", "deg", "float", lo=20.0, hi=89.0, default=20.0,
         desc="its largest tilt", vehicle="MPC_TILTMAX_AIR"),
    Spec("autopilot.acc_hor", "AP_ACC_HOR", "m/s^2", "float", lo=0.5, hi=15.0, default=1.5,
         desc="horizontal acceleration in the auto modes", vehicle="MPC_ACC_HOR"),
    Spec("autopilot.jerk_auto", "AP_JERK_AUTO", "m/s^3", "float", lo=1.0, hi=80.0, default=1.5,
         desc="horizontal jerk limit in the auto modes", vehicle="MPC_JERK_AUTO"),
    # which inner loop flies attitude and rate setpoints (SIM_INNER_LOOP; sim-bridge --inner-loop): PX4's
    # (mc_att_control and mc_rate_control with PX4's MC_* defaults) unless the profile is the paper's
    # airframe, whose 1.25 kg m^2 PX4's defaults cannot fly (paper.toml says nftsmc; docs/px4-fidelity.md).
    # Torque setpoints (SET_ACTUATOR_CONTROL_TARGET) bypass it either way.
    Spec("autopilot.inner_loop", "AP_INNER_LOOP", "", "str", default="px4", choices=("nftsmc", "px4"),
         desc="inner loop of the simulated vehicle for attitude/rate setpoints: nftsmc = the paper's c4 "
              "(NFTSMC + disturbance observer, [attitude]), px4 = PX4's attitude and rate controllers (MC_*)",
         vehicle="SIM_INNER_LOOP"),
    # guard: the client's own bounds on its flight
    Spec("guard.max_error", "GRD_MAX_ERR", "m", "float", lo=0.01, hi=100.0, default=0.5,
         desc="largest estimated tracking error (per axis) while flying the trajectory"),
    Spec("guard.max_tilt", "GRD_MAX_TILT", "rad", "float", lo=0.05, hi=1.5, default=0.8,
         desc="largest measured tilt"),
    Spec("guard.max_innovation", "GRD_MAX_INNOV", "m", "float", lo=0.01, hi=100.0, default=1.0,
         desc="largest delay-observer innovation y(t-s) - x_hat(t-s) (per axis)"),
    Spec("guard.persist", "GRD_PERSIST", "s", "float", lo=0.0, hi=5.0, default=0.3,
         desc="how long a bound must be exceeded before the guard acts"),
    Spec("guard.grace", "GRD_GRACE", "s", "float", lo=0.0, hi=60.0, default=0.0,
         desc="error bound not applied for this long after the climb starts"),
    # home: where the simulated vehicle boots (its local origin and first home; PX4 SITL's default)
    Spec("home.lat", "HOME_LAT", "deg", "float", lo=-89.0, hi=89.0, default=47.397742,
         desc="latitude of the vehicle's first home and local origin (sim-bridge)"),
    Spec("home.lon", "HOME_LON", "deg", "float", lo=-180.0, hi=180.0, default=8.545594,
         desc="longitude of the vehicle's first home and local origin (sim-bridge)"),
    Spec("home.alt", "HOME_ALT", "m", "float", lo=-1000.0, hi=9000.0, default=488.0,
         desc="altitude (AMSL) of the vehicle's first home and local origin (sim-bridge)"),
)

# [plant]: the simulated vehicle's true constants, each as a value or as a
# scale of [vehicle]'s (mass = 2.2 or mass_scale = 1.1); read by the
# simulator only.  Without [plant] the plant is the model.  A value has the
# upper bound of the [vehicle] constant it stands for (bounds()).
PLANT_KEYS = {"mass": ("float", "MASS"), "inertia": ("vec3", "INER"), "drag_rot": ("vec3", "DROT"),
              "drag_lin": ("vec3", "DLIN"), "k_thrust": ("float", "KT"), "k_torque": ("float", "KM"),
              "omega_max": ("float", "WMAX")}


def _plant_decls(file_decls) -> Iterator[Spec]:
    by_key = {s.key: s for s in file_decls}
    for key, (kind, short) in PLANT_KEYS.items():
        model = by_key[f"vehicle.{key}"]
        yield Spec(f"plant.{key}", f"PLT_{short}", model.unit, kind, **POS, default="derived", axes=model.axes,
                   desc=f"true {key} (default: vehicle.{key})")
        yield Spec(f"plant.{key}_scale", f"PLT_{short}_SC", "", kind, lo=0.05, hi=20.0, axes=model.axes,
                   default="derived", desc=f"true {key} = scale x vehicle.{key}")
    yield Spec("plant.motor_tau", "PLT_MOTOR_TAU", "s", "float", lo=0.0, hi=1.0, default=0.0,
               desc="motor time constant (first-order lag of the rotor speeds)")


VEHICLE_DECLS: tuple[Spec, ...] = (
    vehicle_param("COM_OF_LOSS_T", "float", 1.0, 0.0, 60.0, "s",
                  "time without offboard setpoints before the offboard-loss failsafe"),
    vehicle_param("COM_OBL_RC_ACT", "int", OBL_POSCTL, 0, 7, "",
                  "action on offboard loss: 0 position mode (holds position), 4 land, 5 hold",
                  allowed=(OBL_POSCTL, OBL_LAND, OBL_HOLD)),
    vehicle_param("COM_DISARM_LAND", "float", 2.0, -1.0, 20.0, "s",
                  "auto-disarm this long after the land detector's landed (< 0: never)"),
    vehicle_param("LNDMC_TRIG_TIME", "float", 1.0, 0.1, 10.0, "s",
                  "land detector: from ground contact to maybe landed, and from that to landed"),
    vehicle_param("COM_DISARM_PRFLT", "float", 10.0, -1.0, 60.0, "s",
                  "auto-disarm this long after arming if the vehicle did not take off (< 0: never)"),
    # PX4 refuses to arm for its first seconds, until EKF2 has converged: the PX4 of ../shared/px4-sih
    # armed at 3.6-3.8 s of vehicle time (docs/px4-fidelity.md); sim-bridge's --ready-after sets it
    # (default READY_AFTER_S), a Vehicle built without it is ready at once
    vehicle_param("SIM_READY_T", "float", 0.0, 0.0, 120.0, "s",
                  "arming is refused (TEMPORARILY_REJECTED: Resolve system health failures first) until this "
                  "vehicle time after boot, as PX4 until its estimator has converged (0: ready at once)"),
    vehicle_param("MIS_TAKEOFF_ALT", "float", 2.5, 0.0, 100.0, "m", "takeoff altitude above home"),
    vehicle_param("MPC_LAND_SPEED", "float", 0.7, 0.1, 3.0, "m/s",
                  "landing descent speed below MPC_LAND_ALT2 (navigator.land_speed)"),
    vehicle_param("MPC_TKO_SPEED", "float", 1.5, 0.1, 5.0, "m/s", "climb speed in takeoff mode"),
    # PX4's takeoff handling (mc_pos_control's TakeoffHandling): after arming the motors idle for
    # COM_SPOOLUP_TIME; then the climb speed ramps over MPC_TKO_RAMP_T from the one that asks for zero
    # thrust (-g / MPC_Z_VEL_P_ACC) up to the mode's.  PX4 main's defaults are 1 s and 3 s (read from
    # the PX4 of ../shared/px4-sih), and with them PX4 leaves the ground 3.4 s after ARM (mavctl
    # conformance).  Here they default to 0 (a takeoff at once, as sim-bridge always flew) until the
    # flights and tests that assume it are re-measured; `mavctl conformance` sets PX4's values.
    vehicle_param("COM_SPOOLUP_TIME", "float", 0.0, 0.0, 30.0, "s",
                  "after arming, the motors idle this long before a takeoff may begin (PX4: 1)"),
    vehicle_param("MPC_TKO_RAMP_T", "float", 0.0, 0.0, 10.0, "s",
                  "takeoff: the climb-speed limit ramps up from zero thrust over this time (0: at once; PX4: 3)"),
    # 4: 250 Hz, the rate of PX4's attitude loop.  1 (the physics rate) costs
    # about 3 s more wall time per 60 s lockstep flight (13.1 s against 9.9 s).
    vehicle_param("SIM_INNER_DIV", "int", 4, 1, 100, "",
                  "the inner loop runs every N physics steps (4 at 1 kHz: 250 Hz; 1: at the physics rate)"),
    # PX4's inner loop (SIM_INNER_LOOP 1: mc_att_control, mc_rate_control; mavctl.control.px4_att), its
    # parameters with the values the PX4 of ../shared/px4-sih reports over PARAM_REQUEST_READ (PX4 main,
    # July 2025, airframe 10040).  The rate gains are PX4's: normalised torque per rad/s.
    vehicle_param("MC_ROLL_P", "float", 4.0, 0.0, 12.0, "1/s", "PX4 attitude control: roll angle gain"),
    vehicle_param("MC_PITCH_P", "float", 4.0, 0.0, 12.0, "1/s", "PX4 attitude control: pitch angle gain"),
    vehicle_param("MC_YAW_P", "float", 2.8, 0.0, 5.0, "1/s", "PX4 attitude control: yaw angle gain"),
    vehicle_param("MC_ROLLRATE_P", "float", 0.15, 0.0, 1.0, "", "PX4 rate control: roll rate P (normalised torque per rad/s)"),
    vehicle_param("MC_ROLLRATE_I", "float", 0.2, 0.0, 5.0, "1/s", "PX4 rate control: roll rate I"),
    vehicle_param("MC_ROLLRATE_D", "float", 0.003, 0.0, 0.1, "s", "PX4 rate control: roll rate D"),
    vehicle_param("MC_PITCHRATE_P", "float", 0.15, 0.0, 1.0, "", "PX4 rate control: pitch rate P"),
    vehicle_param("MC_PITCHRATE_I", "float", 0.2, 0.0, 5.0, "1/s", "PX4 rate control: pitch rate I"),
    vehicle_param("MC_PITCHRATE_D", "float", 0.003, 0.0, 0.1, "s", "PX4 rate control: pitch rate D"),
    vehicle_param("MC_YAWRATE_P", "float", 0.2, 0.0, 1.0, "", "PX4 rate control: yaw rate P"),
    vehicle_param("MC_YAWRATE_I", "float", 0.1, 0.0, 5.0, "1/s", "PX4 rate control: yaw rate I"),
    vehicle_param("MC_YAWRATE_D", "float", 0.0, 0.0, 0.1, "s", "PX4 rate control: yaw rate D"),
    vehicle_param("MC_ROLLRATE_K", "float", 1.0, 0.01, 5.0, "", "PX4 rate control: roll gain scale (P, I and D)"),
    vehicle_param("MC_PITCHRATE_K", "float", 1.0, 0.01, 5.0, "", "PX4 rate control: pitch gain scale"),
    vehicle_param("MC_YAWRATE_K", "float", 1.0, 0.01, 5.0, "", "PX4 rate control: yaw gain scale"),
    vehicle_param("MC_ROLLRATE_FF", "float", 0.0, 0.0, 1.0, "", "PX4 rate control: roll rate feed-forward"),
    vehicle_param("MC_PITCHRATE_FF", "float", 0.0, 0.0, 1.0, "", "PX4 rate control: pitch rate feed-forward"),
    vehicle_param("MC_YAWRATE_FF", "float", 0.0, 0.0, 1.0, "", "PX4 rate control: yaw rate feed-forward"),
    vehicle_param("MC_RR_INT_LIM", "float", 0.3, 0.0, 1.0, "", "PX4 rate control: roll integrator limit"),
    vehicle_param("MC_PR_INT_LIM", "float", 0.3, 0.0, 1.0, "", "PX4 rate control: pitch integrator limit"),
    vehicle_param("MC_YR_INT_LIM", "float", 0.3, 0.0, 1.0, "", "PX4 rate control: yaw integrator limit"),
    vehicle_param("MC_ROLLRATE_MAX", "float", 220.0, 0.0, 1800.0, "deg/s", "PX4 attitude control: largest roll rate"),
    vehicle_param("MC_PITCHRATE_MAX", "float", 220.0, 0.0, 1800.0, "deg/s", "PX4 attitude control: largest pitch rate"),
    vehicle_param("MC_YAWRATE_MAX", "float", 200.0, 0.0, 1800.0, "deg/s", "PX4 attitude control: largest yaw rate"),
    vehicle_param("MC_YAW_WEIGHT", "float", 0.4, 0.0, 1.0, "",
                  "PX4 attitude control: share of the yaw error against roll and pitch"),
    vehicle_param("IMU_GYRO_CUTOFF", "float", 40.0, 0.0, 1000.0, "Hz",
                  "PX4's gyro low-pass (2nd order) before the rate controller (0: none)"),
    vehicle_param("IMU_DGYRO_CUTOFF", "float", 20.0, 0.0, 1000.0, "Hz",
                  "PX4's low-pass (2nd order) on the gyro's derivative, the rate D term's input (0: none)"),
    # navigator and manual modes (sim_bridge.navigator, sim_bridge.manual), PX4's names and defaults
    # (src/modules/navigator/rtl_params.yaml, navigator_params.yaml; NAV_ACC_RAD as PX4's
    # rc.mc_defaults sets it for a multicopter; mc_pos_control's MPC_*; commander's COM_RC_* / NAV_RCL_ACT)
    # PX4 main's (rtl_params.yaml; the PX4 of ../shared/px4-sih reports 30, 10, 0, 45 deg, 10 m)
    vehicle_param("RTL_RETURN_ALT", "float", 30.0, 0.0, 1000.0, "m",
                  "return mode: climb to this height above home first, unless higher (near home: RTL_CONE_ANG)"),
    vehicle_param("RTL_DESCEND_ALT", "float", 10.0, 0.0, 1000.0, "m",
                  "return mode with RTL_LAND_DELAY not 0: over home, descend to this height, wait, land"),
    vehicle_param("RTL_LAND_DELAY", "float", 0.0, -1.0, 300.0, "s",
                  "return mode: wait at RTL_DESCEND_ALT this long before landing (0: land from the return "
                  "altitude at once; -1: hold there)"),
    vehicle_param("RTL_CONE_ANG", "int", 45, 0, 90, "deg",
                  "return mode: half-angle of the cone over home that sets the return altitude within "
                  "RTL_MIN_DIST (0: always RTL_RETURN_ALT)"),
    vehicle_param("RTL_MIN_DIST", "float", 10.0, 0.5, 100.0, "m",
                  "return mode: within this distance of home the cone sets the return altitude"),
    vehicle_param("MPC_Z_V_AUTO_DN", "float", 1.5, 0.5, 4.0, "m/s", "auto modes: descent speed (landing above "
                  "MPC_LAND_ALT1)"),
    vehicle_param("MPC_LAND_ALT1", "float", 10.0, 0.0, 122.0, "m",
                  "landing: above this height descend at MPC_Z_V_AUTO_DN, below it slow down"),
    vehicle_param("MPC_LAND_ALT2", "float", 5.0, 0.0, 122.0, "m", "landing: below this height MPC_LAND_SPEED"),
    vehicle_param("MPC_LAND_ALT3", "float", 1.0, 0.0, 122.0, "m",
                  "landing: below this height MPC_LAND_CRWL (PX4: with a distance sensor, as SIH has)"),
    vehicle_param("MPC_LAND_CRWL", "float", 0.3, 0.1, 10.0, "m/s", "landing: speed below MPC_LAND_ALT3"),
    vehicle_param("MPC_XY_CRUISE", "float", 5.0, 0.5, 20.0, "m/s",
                  "horizontal speed in the auto modes (at most MPC_XY_VEL_MAX)"),
    # PX4's speed limits (multicopter_position_control_limits_params.yaml; PX4 takes 0 too, which would hold
    # the vehicle still: refused here, as MPC_XY_CRUISE under 0.5 is)
    vehicle_param("MPC_XY_VEL_MAX", "float", 12.0, 0.5, 20.0, "m/s",
                  "largest horizontal speed of the vehicle's position control (offboard, altitude mode)"),
    vehicle_param("MPC_Z_VEL_MAX_UP", "float", 3.0, 0.5, 8.0, "m/s", "largest climb rate of its position control"),
    vehicle_param("MPC_Z_VEL_MAX_DN", "float", 1.5, 0.5, 4.0, "m/s", "largest descent rate of its position control"),
    vehicle_param("NAV_ACC_RAD", "float", 2.0, 0.05, 200.0, "m",
                  "mission: horizontal acceptance radius of a waypoint without its own (param2)"),
    vehicle_param("NAV_MC_ALT_RAD", "float", 0.8, 0.05, 200.0, "m", "mission: altitude acceptance radius"),
    vehicle_param("MPC_VEL_MANUAL", "float", 10.0, 0.5, 20.0, "m/s", "position mode: speed at full stick"),
    vehicle_param("MPC_MAN_TILT_MAX", "float", 35.0, 1.0, 85.0, "deg", "manual/altitude mode: tilt at full stick"),
    vehicle_param("MPC_MAN_Y_MAX", "float", 150.0, 1.0, 400.0, "deg/s", "manual modes: yaw rate at full stick"),
    vehicle_param("MPC_HOLD_DZ", "float", 0.1, 0.0, 1.0, "", "manual modes: stick deadzone (fraction of full)"),
    vehicle_param("COM_RC_IN_MODE", "int", 3, 0, 4, "",
                  "manual control source: 0 RC only (MANUAL_CONTROL ignored), 1 joystick only, 2 RC and "
                  "joystick, 3 RC or joystick (first kept), 4 none"),
    vehicle_param("COM_RC_LOSS_T", "float", 0.5, 0.0, 35.0, "s",
                  "manual modes: MANUAL_CONTROL older than this is lost (NAV_RCL_ACT)"),
    vehicle_param("NAV_RCL_ACT", "int", 2, 0, 6, "", "action on manual control loss: 1 hold, 2 return, 3 land",
                  allowed=(1, 2, 3)),
)

# The declaration: every parameter, once.  A list, so that a program may
# declare more before mavctl.params and sim_bridge.params are imported.
DECLS: list[Spec] = [*FILE_DECLS, *_plant_decls(FILE_DECLS), *VEHICLE_DECLS]

# The vehicle's PARAM indices as ground stations first saw them (PARAM_VALUE
# param_index); a vehicle parameter not listed follows, in DECLS order.
# MPC_XY_VEL_P and MPC_Z_VEL_P took PX4's names for them (the _ACC ones of
# PX4 1.13 on, whose unit, m/s^2 per m/s, they always had) at their indices.
VEHICLE_ORDER = (
    "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DISARM_LAND", "COM_DISARM_PRFLT", "MIS_TAKEOFF_ALT", "MPC_LAND_SPEED",
    "MPC_TKO_SPEED", "MPC_XY_P", "MPC_Z_P", "MPC_XY_VEL_P_ACC", "MPC_Z_VEL_P_ACC", "MPC_TILTMAX_AIR",
    "SIM_GPS_DLY_MODE", "SIM_GPS_DLY_MIN", "SIM_GPS_DLY_MAX", "SIM_GPS_NOISE", "SIM_GPS_DROP", "SIM_VEL_NOISE", "SIM_VEL_BIAS",
    "SIM_VEL_BIAS_T", "SIM_ATT_NOISE", "SIM_RATE_NOISE", "SIM_LINK_LAT", "SIM_LINK_JIT", "SIM_DIST_ATT",
    "SIM_DIST_POS", "SIM_INNER_LOOP", "SIM_INNER_DIV", "MC_ROLL_P", "MC_PITCH_P", "MC_YAW_P", "MC_ROLLRATE_P",
    "MC_ROLLRATE_I", "MC_ROLLRATE_D", "MC_PITCHRATE_P", "MC_PITCHRATE_I", "MC_PITCHRATE_D", "MC_YAWRATE_P",
    "MC_YAWRATE_I", "MC_YAWRATE_D", "SIM_GPS_VNOISE", "SIM_ACC_NOISE", "SIM_EST_MODE", "EKF2_GPS_DELAY",
    "SIM_EST_P_NOISE", "SIM_EST_P_WANDER", "SIM_EST_WANDER_T", "SIM_EST_LAG", "RTL_RETURN_ALT", "RTL_DESCEND_ALT",
    "RTL_LAND_DELAY", "MPC_XY_CRUISE", "MPC_ACC_HOR", "NAV_ACC_RAD", "NAV_MC_ALT_RAD", "MPC_VEL_MANUAL",
    "MPC_MAN_TILT_MAX", "MPC_MAN_Y_MAX", "MPC_HOLD_DZ", "COM_RC_IN_MODE", "COM_RC_LOSS_T", "NAV_RCL_ACT",
)


def file_specs(decls: Iterable[Spec] | None = None) -> tuple[Spec, ...]:
    """The params file's keys, in declaration order (mavctl.params.SCHEMA)."""
    return tuple(d for d in (DECLS if decls is None else decls) if d.key)


def vehicle_specs(decls: Iterable[Spec] | None = None) -> tuple[Spec, ...]:
    """The vehicle's parameters in PARAM index order (sim_bridge.params.DEFS)."""
    mine = [d for d in (DECLS if decls is None else decls) if d.vehicle]
    rank = {n: i for i, n in enumerate(VEHICLE_ORDER)}
    return tuple(sorted(mine, key=lambda d: (rank.get(d.vehicle, len(rank)), mine.index(d))))


def bounds(spec: Spec, specs: dict | None = None) -> tuple[float | None, float | None]:
    """(lo, hi) a file value is checked against: a [plant] value without its
    own upper bound has that of the [vehicle] constant it stands for."""
    hi = spec.hi
    if hi is None and specs is None:
        specs = {s.key: s for s in file_specs()}
    if hi is None and spec.key and spec.key.startswith("plant.") and f"vehicle.{spec.key[6:]}" in specs:
        hi = specs[f"vehicle.{spec.key[6:]}"].hi
    return spec.lo, hi


def range_text(lo, hi, lo_open=False, hi_open=False) -> str:
    """[0, 1000], (0, 1.5708): the range in interval notation."""
    a = "(-inf" if lo is None else f"{'(' if lo_open else '['}{lo:g}"
    b = "inf)" if hi is None else f"{hi:g}{')' if hi_open else ']'}"
    return f"{a}, {b}"




# --------------------------------------------------------------------------- the client's PARAM names

def px4_index(schema: Iterable[Spec] | None = None) -> dict[str, tuple[Spec, int | None]]:
    """PX4-style name -> (spec, axis index or None) over the file keys."""
    out = {}
    for s in (file_specs() if schema is None else schema):
        if s.kind == "vec3":
            for i, n in enumerate(s.px4_names):
                out[n] = (s, i)
        else:
            out[s.name] = (s, None)
    return out


def floats3(v) -> list[float]:
    """A vec3 value (a number for all three axes, or three numbers) as 3 floats."""
    return [float(x) for x in v] if hasattr(v, "__len__") else [float(v)] * 3


def to_px4(values: dict, schema: Iterable[Spec] | None = None) -> list[tuple[str, float | int, int]]:
    """A loaded params file's values ("section.key" -> value) as the client's
    PARAM table: (name, number, MAV_PARAM_TYPE), in declaration order.  A
    string is the index of its value in `choices`; a bool is 0 or 1."""
    out = []
    for s in (file_specs() if schema is None else schema):
        if s.key not in values:
            continue
        v = values[s.key]
        if s.kind == "vec3":
            items = floats3(v)
            out += [(n, x, s.mav_type) for n, x in zip(s.px4_names, items)]
        elif s.kind == "str":
            out.append((s.name, s.choices.index(v), s.mav_type))
        elif s.kind in ("int", "bool"):
            out.append((s.name, int(v), s.mav_type))
        else:
            out.append((s.name, float(v), s.mav_type))
    return out


def from_px4(named: dict[str, float], schema: Iterable[Spec] | None = None,
             base: dict | None = None) -> tuple[dict, list[tuple[str, str]]]:
    """The inverse of to_px4: PX4-style name -> number to a params file's
    sections ({"section": {"key": value}}), and the problems (name, rule).
    A vec3 needs its three names unless `base` (a flat "section.key" -> value
    of the file it will extend) gives the rest."""
    index = px4_index(schema)
    flat: dict[str, Any] = {}
    partial: dict[str, list] = {}
    problems = []
    for name, x in named.items():
        if name not in index:
            problems.append((name, "unknown parameter"))
            continue
        s, axis = index[name]
        if not isinstance(x, (int, float)) or isinstance(x, bool) or not math.isfinite(x):
            problems.append((name, f"must be a finite number (got {x!r})"))
            continue
        if axis is not None:
            partial.setdefault(s.key, [None, None, None])[axis] = float(x)
        elif s.kind == "str":
            if float(x) != int(x) or not 0 <= int(x) < len(s.choices):
                problems.append((name, f"must be 0..{len(s.choices) - 1} "
                                       f"({', '.join(f'{i} {c}' for i, c in enumerate(s.choices))})"))
                continue
            flat[s.key] = s.choices[int(x)]
        elif s.kind in ("int", "bool"):
            if float(x) != round(float(x)):
                problems.append((name, "must be an integer"))
                continue
            flat[s.key] = bool(round(x)) if s.kind == "bool" else int(round(x))
        else:
            flat[s.key] = float(x)
    by_key = {t.key: t for t in (file_specs() if schema is None else schema)}
    for key, items in partial.items():
        s = by_key[key]
        if None in items:
            have = None if base is None else base.get(key)
            if have is None:
                missing = ", ".join(n for n, v in zip(s.px4_names, items) if v is None)
                problems.append((s.px4_names[items.index(None)], f"{key} needs all three of "
                                 f"{', '.join(s.px4_names)}: missing {missing}"))
                continue
            items = [h if v is None else v for v, h in zip(items, floats3(have))]
        flat[key] = items
    raw: dict[str, dict] = {}
    order = list(by_key)
    for key in sorted(flat, key=order.index):
        section, k = key.split(".")
        raw.setdefault(section, {})[k] = flat[key]
    return raw, problems


# --------------------------------------------------------------------------- cross-field rules

@dataclass(frozen=True)
class Rule:
    keys: tuple[str, ...]       # what it reads: skipped (when collecting) if any of them is wrong or missing
    doc: str                    # the rule in one line (params/README.md)
    fn: Callable                # fn(flat) yields (key, rule, value or None) for each breach
    order: tuple[str, str] | None = None    # (lo, hi): the rule is lo <= hi (the vehicle's table checks it too)


def _odd_positive(x) -> bool:
    return isinstance(x, int) and x > 0 and x % 2 == 1


def _pq(f):
    p, q = f["attitude.p"], f["attitude.q"]
    bad = False
    if not _odd_positive(p):
        bad = True
        yield "attitude.p", "must be a positive odd integer", p
    if not _odd_positive(q):
        bad = True
        yield "attitude.q", "must be a positive odd integer", q
    if not bad and not p < q:
        yield "attitude.p", f"must be less than attitude.q = {q} (eq. 30 needs 0 < p/q < 1)", p


def delay_gains(f: dict):
    """(k1, k2) of eq. 18: from kn (eq. 20) or given; None if neither."""
    if "delay_observer.kn" in f:
        kn = f["delay_observer.kn"]
        return 2.0 * kn, kn ** 2                              # eq. 20
    if "delay_observer.k1" in f and "delay_observer.k2" in f:
        return f["delay_observer.k1"], f["delay_observer.k2"]
    return None


def oldest_sample(f: dict) -> float:
    """The oldest sample the observer must take: the delay bound, one GPS
    period, and the link's round trip (the outer loop runs at the time its
    command applies)."""
    return (f["delay_observer.max_delay"] + 1.0 / f["sensors.gps_rate"]
            + 2.0 * (f["link.latency"] + f["link.jitter"]))


def _delay_observer(f):
    import numpy as np
    has_kn = "delay_observer.kn" in f
    has_k = "delay_observer.k1" in f or "delay_observer.k2" in f
    if has_kn and has_k:
        yield "delay_observer.kn", "give either kn or k1 and k2, not both", None
        return
    gains = delay_gains(f)
    if gains is None:
        yield "delay_observer.kn", "missing (give kn, or k1 and k2)", None
        return
    k1, k2 = gains
    for axis, a, b in zip("xyz", k1, k2):
        # F - KC of eq. 19 has characteristic polynomial s^2 + k1 s + k2 (eq. 20)
        if not (a > 0.0 and b > 0.0):
            yield ("delay_observer.k1" if not has_kn else "delay_observer.kn",
                   f"F - KC is not Hurwitz on {axis} (eq. 20 needs k1 > 0 and k2 > 0)", [a, b])
            return
    sigma_max = oldest_sample(f)
    kv = np.asarray(f["delay_observer.kv"]) * np.ones(3)
    if f["delay_observer.compensate"]:
        kb = np.asarray(f["delay_observer.kb"]) * np.ones(3)
        for axis, a, v, b in zip("xyz", k1, kv, kb):
            if v <= 0.0:
                yield ("delay_observer.compensate", f"needs the current velocity (kv > 0), kv on {axis} is 0", True)
                return
            # the compensated error dynamics s^2 + (k1 - kb sigma) s + kb (observers.DelayObserver)
            if a <= b * sigma_max:
                yield ("delay_observer.kb", f"the compensated observer is unstable on {axis} for delays up to "
                       f"{sigma_max:.3f} s (max_delay + one GPS period + the link's round trip): "
                       f"k1 = {a:g} must exceed kb times that delay; lower kb below {a / sigma_max:.3f}",
                       float(b))
                return
        return
    for axis, a, b, v in zip("xyz", k1, k2, kv):
        margin = delay_margin_s(a, b, v)
        if margin <= sigma_max:
            yield ("delay_observer.kn" if has_kn else "delay_observer.k1",
                   f"eq. 18 is unstable on {axis} for delays up to {sigma_max:.3f} s "
                   f"(max_delay + one GPS period + the link's round trip): its delay margin is {margin:.3f} s; "
                   + (f"lower the gain (kn < {0.6475 / sigma_max:.3f})" if v <= 0 else
                      "lower k1/kn or raise kv"), [round(float(a), 4), round(float(b), 4)])
            return


def _euler_step(key, pole_gain: float = 1.0):
    def rule(f):
        import numpy as np
        # eq. 7/8 are stepped at the control rate: Euler is stable for L dt < 2
        # (the ramp observer: for its largest gain 3 omega)
        dt = 1.0 / f["scenario.control_rate"]
        v = float(np.max(f[key]))
        if pole_gain * v * dt >= 2.0:
            what = "" if pole_gain == 1.0 else f"{pole_gain:g} "
            yield (key, f"{what}times the control period ({dt:g} s) must stay below 2 "
                   f"(the observer's step diverges): below {2.0 / dt / pole_gain:g}", v)
    return rule


def _omega_min(f):
    import numpy as np
    if f["command_filter.noise_budget"] > 0.0:
        w = float(np.min((np.asarray(f["command_filter.omega"], dtype=float) * np.ones(3))[:2]))
        if f["command_filter.omega_min"] > w:
            yield ("command_filter.omega_min", f"must not exceed command_filter.omega on roll and pitch ({w:g})",
                   f["command_filter.omega_min"])


def _order(lo, hi):
    def rule(f):
        if f[hi] < f[lo]:
            yield hi, f"must be >= {lo} = {f[lo]}", f[hi]
    return rule


def _within_observer(f):
    if f["scenario.delay_max"] > f["delay_observer.max_delay"]:
        yield ("scenario.delay_max", f"exceeds delay_observer.max_delay = {f['delay_observer.max_delay']}",
               f["scenario.delay_max"])


def model(f: dict) -> VehicleParams:
    """[vehicle] as the controller's VehicleParams."""
    return VehicleParams(
        mass_kg=f["vehicle.mass"], gravity_m_s2=f["vehicle.gravity"], arm_m=f["vehicle.arm_length"],
        inertia_kg_m2=tuple(f["vehicle.inertia"]), drag_rot=tuple(f["vehicle.drag_rot"]),
        drag_lin=tuple(f["vehicle.drag_lin"]), k_thrust=f["vehicle.k_thrust"],
        k_torque=f["vehicle.k_torque"], omega_max_rad_s=f["vehicle.omega_max"])


def _lift(f):
    veh = model(f)
    if veh.thrust_max_n <= veh.mass_kg * veh.gravity_m_s2:
        yield ("vehicle.omega_max", f"the rotors cannot lift the vehicle: 4 kT w_max^2 = {veh.thrust_max_n:.2f} N "
               f"<= m g = {veh.mass_kg * veh.gravity_m_s2:.2f} N", f["vehicle.omega_max"])


def _uz_min(f):
    if f["position.uz_min"] >= f["vehicle.gravity"]:
        yield "position.uz_min", f"must be below gravity ({f['vehicle.gravity']})", f["position.uz_min"]


def _light(f):
    lam, K = floats3(f["position.light_lambda"]), floats3(f["position.light_K"])
    if not (all(g > 0 for g in lam + K) or all(g == 0 for g in lam + K)):
        key, other, vals = (("position.light_K", "position.light_lambda", K) if all(g > 0 for g in lam) or
                            all(g == 0 for g in lam) else ("position.light_lambda", "position.light_K", lam))
        yield key, f"must be positive on every axis where {other} is, or 0 on every axis with it (off)", vals


def _jitter(f):
    if f["link.jitter"] > f["link.latency"]:
        yield "link.jitter", f"must not exceed link.latency = {f['link.latency']:g} s", f["link.jitter"]


def _gps_delay_within_observer(f):
    if f["sensors.estimator"] == "px4" and f["sensors.gps_delay"] / 1000.0 > f["delay_observer.max_delay"]:
        yield ("sensors.gps_delay", f"exceeds delay_observer.max_delay = {f['delay_observer.max_delay']} s "
               "(px4 estimator: the raw fixes are that late)", f["sensors.gps_delay"])


def _plant_value_or_scale(f):
    for key in PLANT_KEYS:
        if f.get(f"plant.{key}") is not None and f.get(f"plant.{key}_scale") is not None:
            yield f"plant.{key}", f"give plant.{key} or plant.{key}_scale, not both", None


_VEHICLE_KEYS = tuple(s.key for s in FILE_DECLS if s.key.startswith("vehicle."))

# In the order mavctl.params.load applies them (it reports the first breach).
RULES: tuple[Rule, ...] = (
    Rule(("attitude.p", "attitude.q"), "attitude.p and attitude.q are positive odd integers with p < q (eq. 30)",
         _pq),
    Rule(("delay_observer.kn", "delay_observer.k1", "delay_observer.k2", "delay_observer.kv",
          "delay_observer.kb", "delay_observer.compensate",
          "delay_observer.max_delay", "sensors.gps_rate", "link.latency", "link.jitter"),
         "delay_observer: kn, or k1 and k2 (not both); k1 > 0 and k2 > 0 (eq. 20); eq. 18's delay margin "
         "(observers.delay_margin_s) above max_delay + one GPS period + the link's round trip; "
         "compensate: kv > 0 and k1 > kb times that delay",
         _delay_observer),
    Rule(("position_dob.L", "scenario.control_rate"),
         "position_dob.L times the control period below 2 (eq. 8 stepped by Euler)", _euler_step("position_dob.L")),
    Rule(("position_dob.omega", "scenario.control_rate"),
         "3 position_dob.omega times the control period below 2 (the ramp observer stepped by Euler)",
         _euler_step("position_dob.omega", 3.0)),
    Rule(("command_filter.omega_min", "command_filter.omega", "command_filter.noise_budget"),
         "command_filter.omega_min <= command_filter.omega on roll and pitch (with a noise_budget)",
         _omega_min),
    Rule(("attitude_dob.L", "scenario.control_rate"),
         "attitude_dob.L times the control period below 2 (eq. 7 stepped by Euler)", _euler_step("attitude_dob.L")),
    Rule(("scenario.delay_min", "scenario.delay_max"), "scenario.delay_min <= scenario.delay_max "
         "(the vehicle: SIM_GPS_DLY_MIN <= SIM_GPS_DLY_MAX)", _order("scenario.delay_min", "scenario.delay_max"),
         order=("scenario.delay_min", "scenario.delay_max")),
    Rule(("scenario.delay_max", "delay_observer.max_delay"), "scenario.delay_max <= delay_observer.max_delay",
         _within_observer),
    Rule(("sensors.estimator", "sensors.gps_delay", "delay_observer.max_delay"),
         "px4 estimator: sensors.gps_delay (ms) / 1000 <= delay_observer.max_delay", _gps_delay_within_observer),
    Rule(_VEHICLE_KEYS, "the rotors lift the vehicle: 4 kT omega_max^2 > m g", _lift),
    Rule(("position.uz_min", "vehicle.gravity"), "position.uz_min below vehicle.gravity", _uz_min),
    Rule(("link.jitter", "link.latency"), "link.jitter <= link.latency", _jitter),
    Rule(("position.light_lambda", "position.light_K"), "light_lambda and light_K both positive or both 0",
         _light),
    Rule(tuple(f"plant.{k}{s}" for k in PLANT_KEYS for s in ("", "_scale")),
         "each [plant] constant as a value or a scale, not both", _plant_value_or_scale),
)

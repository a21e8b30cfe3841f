"""Parameter files: one schema, checked on load.

Every key of a `params/*.toml` file is described once here: its section and
key, a PX4-style name of at most 16 characters (what a ground station will see
over the parameter protocol), its unit, its range and its meaning.  Values are
stored in SI units.  Loading checks everything and raises ParamError with a
one-line message naming the file, the key and the rule that was broken.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .control.attitude import AttitudeGains
from .control.cascade import ControllerConfig
from .control.observers import delay_margin_s
from .control.position import PositionGains
from .control.vehicle import VehicleParams
from .sim.link import LinkConfig
from .sim.sensors import DelayKind
from .sim.world import PlantConfig, SensorConfig


class ParamError(ValueError):
    """A parameter file is wrong; str() is the one line to show the user."""


@dataclass(frozen=True)
class Spec:
    key: str            # "section.key"
    name: str           # PX4-style name (per-axis names add _R/_P/_Y or _X/_Y/_Z)
    unit: str
    kind: str           # "float", "int", "str", "vec3", "bool"
    lo: float | None = None         # bounds; lo_open/hi_open make them strict
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    desc: str = ""
    default: Any = None             # None: required
    choices: tuple = ()


POS = dict(lo=0.0, lo_open=True)     # strictly positive
NONNEG = dict(lo=0.0)

SCHEMA: tuple[Spec, ...] = (
    # vehicle: eq. 1 and eq. 2
    Spec("vehicle.mass", "VEH_MASS", "kg", "float", **POS, hi=1000.0, desc="total mass m"),
    Spec("vehicle.gravity", "VEH_GRAVITY", "m/s^2", "float", **POS, hi=100.0, desc="gravity g"),
    Spec("vehicle.arm_length", "VEH_ARM", "m", "float", **POS, hi=10.0, desc="rotor-to-centre distance l"),
    Spec("vehicle.inertia", "VEH_INERTIA", "kg*m^2", "vec3", **POS, hi=1000.0, desc="I1, I2, I3"),
    Spec("vehicle.drag_rot", "VEH_DRAG_ROT", "N*s/rad", "vec3", **NONNEG, hi=100.0, desc="k1..k3 (eq. 1 uses k*l)"),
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
    Spec("position.max_tilt", "PSMC_TILT_MAX", "rad", "float", lo=0.0, hi=math.pi / 2, lo_open=True, hi_open=True,
         desc="largest tilt the position law may ask for"),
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
    Spec("delay_observer.max_delay", "DOBS_DLY_MAX", "s", "float", **NONNEG, hi=60.0,
         desc="largest measurement age the observer must handle (nabla of eq. 16)"),
    # inner loop: eq. 28-31
    Spec("attitude.lambda", "ASMC_LAM", "1/s", "vec3", **POS, hi=100.0, desc="surface gain lambda_i (eq. 28)"),
    Spec("attitude.K", "ASMC_K", "1/s", "vec3", **POS, hi=100.0, desc="reaching gain K_i (eq. 31)"),
    Spec("attitude.eta", "ASMC_ETA", "rad/s^2", "vec3", **POS, hi=100.0, desc="switching gain eta_i (eq. 31)"),
    Spec("attitude.p", "ASMC_P", "", "int", lo=1, hi=99, desc="numerator p of p/q (eq. 30), positive odd, p < q"),
    Spec("attitude.q", "ASMC_Q", "", "int", lo=1, hi=99, desc="denominator q of p/q (eq. 30), positive odd"),
    Spec("attitude.varsigma", "ASMC_VSIG", "rad", "float", lo=0.0, hi=1.0, lo_open=True, hi_open=True,
         desc="exponent switch threshold varsigma (eq. 30)"),
    Spec("attitude.delta", "ASMC_DELTA", "rad/s", "float", **POS, hi=10.0, desc="tanh boundary layer Delta"),
    Spec("attitude_dob.L", "ADOB_L", "1/s", "vec3", **POS, hi=1000.0,
         desc="attitude disturbance observer gain L_i (eq. 7)"),
    Spec("command_filter.omega", "ACF_OMEGA", "rad/s", "vec3", **POS, hi=1000.0,
         desc="bandwidth of the filter giving the desired angles' derivatives"),
    Spec("command_filter.zeta", "ACF_ZETA", "", "float", **POS, hi=10.0, desc="damping of that filter"),
    # scenario of section 4
    Spec("scenario.trajectory", "SCN_TRAJ", "", "str", default="infinity",
         choices=("circle", "infinity", "hover", "step"), desc="reference"),
    Spec("scenario.duration", "SCN_DURATION", "s", "float", **POS, hi=86400.0, default=60.0, desc="flight time"),
    Spec("scenario.yaw", "SCN_YAW", "rad", "float", lo=-math.pi, hi=math.pi, default=math.pi / 3, desc="psi_d"),
    Spec("scenario.dist_att", "SCN_DIST_ATT", "rad/s^2", "float", **NONNEG, hi=100.0, default=0.1,
         desc="amplitude of d1..d3 = A sin t"),
    Spec("scenario.dist_pos", "SCN_DIST_POS", "m/s^2", "float", **NONNEG, hi=100.0, default=0.1,
         desc="amplitude of d4..d6 = B cos t"),
    Spec("scenario.delay_min", "SCN_DLY_MIN", "s", "float", **NONNEG, hi=60.0, default=0.0, desc="smallest GPS delay"),
    Spec("scenario.delay_max", "SCN_DLY_MAX", "s", "float", **NONNEG, hi=60.0, default=1.0, desc="largest GPS delay"),
    Spec("scenario.delay_model", "SCN_DLY_MODEL", "", "str", default="uniform",
         choices=("none", "uniform", "constant", "random_walk", "paper"),
         desc="how sigma(t) is drawn: paper = eq. 16 (the sample in use is sigma(t) old, in order), "
              "uniform = a delay per sample, newest used (docs/link.md)"),
    Spec("scenario.physics_rate", "SCN_PHYS_RATE", "Hz", "float", lo=10.0, hi=20000.0, default=1000.0,
         desc="RK4 integration rate"),
    Spec("scenario.control_rate", "SCN_CTRL_RATE", "Hz", "float", lo=1.0, hi=2000.0, default=100.0,
         desc="controller rate (outer and inner loop) in process"),
    Spec("scenario.settle", "SCN_SETTLE", "s", "float", **NONNEG, hi=86400.0, default=5.0,
         desc="time left out of max_abs_error_settled"),
    # the controller's robustness (departures from the paper, README)
    Spec("position_dob.filter", "PDOB_LPF", "rad/s", "float", **NONNEG, hi=1000.0, default=0.0,
         desc="first-order low-pass on the eq. 8 estimate (0: none)"),
    # sensors: what the vehicle's estimator publishes (mavctl.sim.sensors)
    Spec("sensors.gps_rate", "SNS_GPS_RATE", "Hz", "float", lo=0.5, hi=100.0, default=30.0,
         desc="position sample rate"),
    Spec("sensors.gps_noise", "SNS_GPS_NOISE", "m", "float", lo=0.0, hi=10.0, default=0.0,
         desc="position noise std per axis"),
    Spec("sensors.gps_dropout", "SNS_GPS_DROP", "", "float", lo=0.0, hi=0.9, default=0.0,
         desc="probability that a position sample is lost"),
    Spec("sensors.vel_noise", "SNS_VEL_NOISE", "m/s", "float", lo=0.0, hi=5.0, default=0.0,
         desc="white noise std of the published velocity"),
    Spec("sensors.vel_bias", "SNS_VEL_BIAS", "m/s", "float", lo=0.0, hi=5.0, default=0.0,
         desc="std of the velocity's slowly wandering bias"),
    Spec("sensors.vel_bias_tau", "SNS_VEL_BIAS_T", "s", "float", lo=0.1, hi=3600.0, default=30.0,
         desc="correlation time of that bias"),
    Spec("sensors.att_noise", "SNS_ATT_NOISE", "rad", "float", lo=0.0, hi=0.5, default=0.0,
         desc="attitude noise std"),
    Spec("sensors.rate_noise", "SNS_RATE_NOISE", "rad/s", "float", lo=0.0, hi=5.0, default=0.0,
         desc="angular rate noise std"),
    # link: the vehicle's MAVLink link, both directions (sim-bridge)
    Spec("link.latency", "LNK_LATENCY", "s", "float", lo=0.0, hi=1.0, default=0.0,
         desc="one-way latency of each direction"),
    Spec("link.jitter", "LNK_JITTER", "s", "float", lo=0.0, hi=0.5, default=0.0,
         desc="uniform jitter on that latency (order kept)"),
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
)

# [plant]: the simulated vehicle's true constants, each as a value or as a
# scale of [vehicle]'s (mass = 2.2 or mass_scale = 1.1); read by the
# simulator only.  Without [plant] the plant is the model.
PLANT_KEYS = {"mass": ("float", "MASS"), "inertia": ("vec3", "INER"), "drag_rot": ("vec3", "DROT"),
              "drag_lin": ("vec3", "DLIN"), "k_thrust": ("float", "KT"), "k_torque": ("float", "KM"),
              "omega_max": ("float", "WMAX")}
def _plant_specs():
    for key, (kind, short) in PLANT_KEYS.items():
        unit = SPECS[f"vehicle.{key}" if key != "mass" else "vehicle.mass"].unit
        yield Spec(f"plant.{key}", f"PLT_{short}", unit, kind, **POS, default="derived",
                   desc=f"true {key} (default: vehicle.{key})")
        yield Spec(f"plant.{key}_scale", f"PLT_{short}_SC", "", kind, lo=0.05, hi=20.0,
                   default="derived", desc=f"true {key} = scale x vehicle.{key}")
    yield Spec("plant.motor_tau", "PLT_MOTOR_TAU", "s", "float", lo=0.0, hi=1.0, default=0.0,
               desc="motor time constant (first-order lag of the rotor speeds)")


SPECS = {s.key: s for s in SCHEMA}
SCHEMA = SCHEMA + tuple(_plant_specs())

SPECS = {s.key: s for s in SCHEMA}
SECTIONS = sorted({s.key.split(".")[0] for s in SCHEMA})


@dataclass(frozen=True)
class Scenario:
    trajectory: str
    duration: float
    yaw: float
    dist_att: float
    dist_pos: float
    delay_min: float
    delay_max: float
    delay_model: str
    physics_rate: float
    control_rate: float
    settle: float


@dataclass(frozen=True)
class GuardConfig:
    max_error: float
    max_tilt: float
    max_innovation: float
    persist: float
    grace: float


@dataclass(frozen=True)
class Params:
    path: str
    vehicle: VehicleParams          # what the controller knows
    controller: ControllerConfig
    scenario: Scenario
    values: dict                    # flat "section.key" -> value, as loaded
    plant: PlantConfig              # what the simulator flies ([plant]; the model without it)
    sensors: SensorConfig
    link: LinkConfig
    guard: GuardConfig

    @property
    def gps_rate(self) -> float:
        return self.sensors.gps_rate


def _fail(path, key, rule, value=None) -> ParamError:
    got = "" if value is None else f" (got {value!r})"
    return ParamError(f"{path}: {key}: {rule}{got}")


def _check_value(path, spec: Spec, value):
    k = spec.key

    def num(v) -> float:            # an integer beyond the float range is not finite
        try:
            return float(v)
        except OverflowError:
            return math.inf
    if spec.kind == "vec3":
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value] * 3
        if not (isinstance(value, list) and len(value) == 3
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            raise _fail(path, k, "must be a number or a list of 3 numbers", value)
        items = [num(v) for v in value]
    elif spec.kind == "float":
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise _fail(path, k, "must be a number", value)
        items = [num(value)]
    elif spec.kind == "bool":
        if not isinstance(value, bool):
            raise _fail(path, k, "must be true or false", value)
        return value
    elif spec.kind == "int":
        if not isinstance(value, int) or isinstance(value, bool):
            raise _fail(path, k, "must be an integer", value)
        items = [value]
    else:
        if not isinstance(value, str):
            raise _fail(path, k, "must be a string", value)
        if spec.choices and value not in spec.choices:
            raise _fail(path, k, f"must be one of {', '.join(spec.choices)}", value)
        return value
    shown = value if len(repr(value)) <= 120 else None     # not 400 digits of an integer
    hi = spec.hi
    if hi is None and k.startswith("plant.") and f"vehicle.{k[6:]}" in SPECS:
        hi = SPECS[f"vehicle.{k[6:]}"].hi       # a true constant has the bound of the modelled one
    for v in items:
        if spec.kind != "int" and not math.isfinite(v):
            raise _fail(path, k, "must be finite", shown)
        if spec.lo is not None and (v < spec.lo or (spec.lo_open and v == spec.lo)):
            rule = "must be positive" if spec.lo == 0.0 and spec.lo_open else \
                f"must be {'>' if spec.lo_open else '>='} {spec.lo:g}"
            raise _fail(path, k, rule + (f" {spec.unit}" if spec.unit and spec.lo != 0.0 else ""), shown)
        if hi is not None and (v > hi or (spec.hi_open and v == hi)):
            raise _fail(path, k, f"must be {'<' if spec.hi_open else '<='} {hi:g}"
                        + (f" {spec.unit}" if spec.unit else ""), shown)
    return np.array(items) if spec.kind == "vec3" else (items[0] if spec.kind == "float" else value)


def read_raw(path, _seen=()) -> dict:
    """A params file as a dict of sections, with `extends = "other.toml"`
    (relative to the file) resolved: the other file's sections, then this
    file's keys over them."""
    path = str(path)
    if Path(path).exists() and not Path(path).is_dir() and not Path(path).is_file():
        raise ParamError(f"{path}: not a regular file")
    if Path(path).is_file() and Path(path).stat().st_size > 1 << 20:
        raise ParamError(f"{path}: larger than 1 MiB: not a parameter file")
    try:
        raw = tomllib.loads(Path(path).read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise ParamError(f"{path}: no such parameter file") from None
    except IsADirectoryError:
        raise ParamError(f"{path}: is a directory, not a parameter file") from None
    except OSError as e:
        raise ParamError(f"{path}: cannot read: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ParamError(f"{path}: not a text file (not UTF-8)") from None
    except tomllib.TOMLDecodeError as e:
        raise ParamError(f"{path}: not valid TOML: {e}") from None
    base = raw.pop("extends", None)
    if base is None:
        return raw
    if not isinstance(base, str):
        raise _fail(path, "extends", "must be a file name", base)
    base_path = Path(path).parent / base
    if str(base_path.resolve()) in _seen or str(Path(path).resolve()) == str(base_path.resolve()):
        raise _fail(path, "extends", "extends itself (a loop)", base)
    merged = read_raw(base_path, (*_seen, str(Path(path).resolve())))
    for section, body in raw.items():
        if isinstance(body, dict) and isinstance(merged.get(section), dict):
            merged[section] = {**merged[section], **body}
        else:
            merged[section] = body
    return merged


def load(path) -> Params:
    """Read and check a parameter file.  Raises ParamError."""
    return from_dict(read_raw(path), str(path))


def from_dict(raw: dict, path: str = "<params>") -> Params:
    flat: dict[str, Any] = {}
    for section, body in raw.items():
        if section == "extends":
            continue
        if section not in SECTIONS:
            raise _fail(path, section, f"unknown section; known: {', '.join(SECTIONS)}")
        if not isinstance(body, dict):
            raise _fail(path, section, "must be a table")
        for key, value in body.items():
            full = f"{section}.{key}"
            if full not in SPECS:
                known = ", ".join(s.key.split(".")[1] for s in SCHEMA if s.key.startswith(section + "."))
                raise _fail(path, full, f"unknown key; known in [{section}]: {known}")
            flat[full] = _check_value(path, SPECS[full], value)
    for spec in SCHEMA:
        if spec.key not in flat:
            if spec.default is None:
                raise _fail(path, spec.key, f"missing ({spec.desc}, {spec.unit or 'no unit'})")
            if spec.default != "derived":
                flat[spec.key] = _check_value(path, spec, spec.default)
    return _build(flat, path)


def _odd_positive(x) -> bool:
    return isinstance(x, int) and x > 0 and x % 2 == 1


def _build(f: dict, path: str) -> Params:
    p, q = f["attitude.p"], f["attitude.q"]
    if not _odd_positive(p):
        raise _fail(path, "attitude.p", "must be a positive odd integer", p)
    if not _odd_positive(q):
        raise _fail(path, "attitude.q", "must be a positive odd integer", q)
    if not p < q:
        raise _fail(path, "attitude.p", f"must be less than attitude.q = {q} (eq. 30 needs 0 < p/q < 1)", p)

    # delay observer gains: kn, or k1 and k2 together
    has_kn = "delay_observer.kn" in f
    has_k = "delay_observer.k1" in f or "delay_observer.k2" in f
    if has_kn and has_k:
        raise _fail(path, "delay_observer.kn", "give either kn or k1 and k2, not both")
    if has_kn:
        kn = f["delay_observer.kn"]
        k1, k2 = 2.0 * kn, kn ** 2                              # eq. 20
    elif "delay_observer.k1" in f and "delay_observer.k2" in f:
        k1, k2 = f["delay_observer.k1"], f["delay_observer.k2"]
    else:
        raise _fail(path, "delay_observer.kn", "missing (give kn, or k1 and k2)")
    for axis, a, b in zip("xyz", k1, k2):
        # F - KC of eq. 19 has characteristic polynomial s^2 + k1 s + k2 (eq. 20)
        if not (a > 0.0 and b > 0.0):
            raise _fail(path, "delay_observer.k1" if not has_kn else "delay_observer.kn",
                        f"F - KC is not Hurwitz on {axis} (eq. 20 needs k1 > 0 and k2 > 0)", [a, b])
    # the oldest sample the observer must take: the delay bound, one GPS period,
    # and the link's round trip (the outer loop runs at the time its command applies)
    sigma_max = (f["delay_observer.max_delay"] + 1.0 / f["sensors.gps_rate"]
                 + 2.0 * (f["link.latency"] + f["link.jitter"]))
    kv = np.asarray(f["delay_observer.kv"]) * np.ones(3)
    for axis, a, b, v in zip("xyz", k1, k2, kv):
        margin = delay_margin_s(a, b, v)
        if margin <= sigma_max:
            raise _fail(path, "delay_observer.kn" if has_kn else "delay_observer.k1",
                        f"eq. 18 is unstable on {axis} for delays up to {sigma_max:.3f} s "
                        f"(max_delay + one GPS period + the link's round trip): its delay margin is {margin:.3f} s; "
                        + (f"lower the gain (kn < {0.6475 / sigma_max:.3f})" if v <= 0 else
                           "lower k1/kn or raise kv"), [round(float(a), 4), round(float(b), 4)])
    dt = 1.0 / f["scenario.control_rate"]
    for key in ("position_dob.L", "attitude_dob.L"):
        # eq. 7/8 are stepped at the control rate: Euler is stable for L dt < 2
        if float(np.max(f[key])) * dt >= 2.0:
            raise _fail(path, key, f"times the control period ({dt:g} s) must stay below 2 "
                        f"(the observer's step diverges): L < {2.0 / dt:g} 1/s", float(np.max(f[key])))
    if f["scenario.delay_max"] < f["scenario.delay_min"]:
        raise _fail(path, "scenario.delay_max", f"must be >= scenario.delay_min = {f['scenario.delay_min']}",
                    f["scenario.delay_max"])
    if f["scenario.delay_max"] > f["delay_observer.max_delay"]:
        raise _fail(path, "scenario.delay_max",
                    f"exceeds delay_observer.max_delay = {f['delay_observer.max_delay']}", f["scenario.delay_max"])

    veh = VehicleParams(
        mass_kg=f["vehicle.mass"], gravity_m_s2=f["vehicle.gravity"], arm_m=f["vehicle.arm_length"],
        inertia_kg_m2=tuple(f["vehicle.inertia"]), drag_rot=tuple(f["vehicle.drag_rot"]),
        drag_lin=tuple(f["vehicle.drag_lin"]), k_thrust=f["vehicle.k_thrust"],
        k_torque=f["vehicle.k_torque"], omega_max_rad_s=f["vehicle.omega_max"])
    if veh.thrust_max_n <= veh.mass_kg * veh.gravity_m_s2:
        raise _fail(path, "vehicle.omega_max",
                    f"the rotors cannot lift the vehicle: 4 kT w_max^2 = {veh.thrust_max_n:.2f} N "
                    f"<= m g = {veh.mass_kg * veh.gravity_m_s2:.2f} N", f["vehicle.omega_max"])
    if f["position.uz_min"] >= veh.gravity_m_s2:
        raise _fail(path, "position.uz_min", f"must be below gravity ({veh.gravity_m_s2})", f["position.uz_min"])

    ctl = ControllerConfig(
        position=PositionGains(f["position.lambda"], f["position.K"]),
        attitude=AttitudeGains(f["attitude.lambda"], f["attitude.K"], f["attitude.eta"], p, q,
                               f["attitude.varsigma"], f["attitude.delta"]),
        pos_dob_L=f["position_dob.L"], att_dob_L=f["attitude_dob.L"],
        delay_k1=np.asarray(k1), delay_k2=np.asarray(k2),
        delay_history_s=sigma_max + 0.5,
        filter_omega=f["command_filter.omega"], filter_zeta=f["command_filter.zeta"],
        max_tilt_rad=f["position.max_tilt"], uz_min=f["position.uz_min"],
        pos_dob_lpf=f["position_dob.filter"], delay_kv=f["delay_observer.kv"],
        delay_kb=f["delay_observer.kb"])
    scn = Scenario(**{k.split(".")[1]: v for k, v in f.items() if k.startswith("scenario.")})
    sensors = SensorConfig(
        gps_rate=f["sensors.gps_rate"], gps_noise=f["sensors.gps_noise"], gps_dropout=f["sensors.gps_dropout"],
        delay_kind=DelayKind.from_label(scn.delay_model), delay_min=scn.delay_min, delay_max=scn.delay_max,
        vel_noise=f["sensors.vel_noise"], vel_bias=f["sensors.vel_bias"], vel_bias_tau=f["sensors.vel_bias_tau"],
        att_noise=f["sensors.att_noise"], rate_noise=f["sensors.rate_noise"])
    link = LinkConfig(f["link.latency"], f["link.jitter"])
    if link.jitter > link.latency:
        raise _fail(path, "link.jitter", f"must not exceed link.latency = {link.latency:g} s", link.jitter)
    guard = GuardConfig(*(f[f"guard.{k}"] for k in ("max_error", "max_tilt", "max_innovation", "persist", "grace")))
    return Params(path, veh, ctl, scn, dict(f), _plant(f, veh, path), sensors, link, guard)


def _plant(f: dict, veh: VehicleParams, path: str) -> PlantConfig:
    """[plant] over [vehicle]: each constant as a value or a scale."""
    nominal = {"mass": veh.mass_kg, "inertia": np.asarray(veh.inertia_kg_m2), "drag_rot": np.asarray(veh.drag_rot),
               "drag_lin": np.asarray(veh.drag_lin), "k_thrust": veh.k_thrust, "k_torque": veh.k_torque,
               "omega_max": veh.omega_max_rad_s}
    true = {}
    for key, nom in nominal.items():
        val, scale = f.get(f"plant.{key}"), f.get(f"plant.{key}_scale")
        if val is not None and scale is not None:
            raise _fail(path, f"plant.{key}", f"give plant.{key} or plant.{key}_scale, not both")
        true[key] = val if val is not None else (nom * scale if scale is not None else nom)
    v = VehicleParams(
        mass_kg=float(true["mass"]), gravity_m_s2=veh.gravity_m_s2, arm_m=veh.arm_m,
        inertia_kg_m2=tuple(float(x) for x in true["inertia"]), drag_rot=tuple(float(x) for x in true["drag_rot"]),
        drag_lin=tuple(float(x) for x in true["drag_lin"]), k_thrust=float(true["k_thrust"]),
        k_torque=float(true["k_torque"]), omega_max_rad_s=float(true["omega_max"]))
    return PlantConfig(v, f["plant.motor_tau"])

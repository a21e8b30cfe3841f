"""Parameter files: one schema, checked on load.

Every key of a `params/*.toml` file is declared once, in mavctl.paramdecl
(with the vehicle's own PARAM table beside it): its section and key, a
PX4-style name of at most 16 characters (what a ground station will see over
the parameter protocol), its unit, its range and its meaning; SCHEMA and SPECS
here are its file keys.  Values are stored in SI units.  Loading checks
everything (each value, then the cross-field rules paramdecl.RULES) and
raises ParamError with a one-line message naming the file, the key and the
rule that was broken; check() returns every such line instead of the first.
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
from .control.position import LightPlantGains, PositionGains
from .control.vehicle import VehicleParams
from .sim.link import LinkConfig
from .sim.sensors import DelayKind
from .sim.world import PlantConfig, SensorConfig
from .paramdecl import (NONNEG, PLANT_KEYS, POS, RULES, ParamError, Spec,  # noqa: F401
                        bounds, delay_gains, file_specs, floats3, model, oldest_sample)

__all__ = ["ParamError", "Spec", "SCHEMA", "SPECS", "SECTIONS", "Params", "Scenario", "GuardConfig",
           "load", "check", "check_raw", "from_dict", "read_raw"]

SCHEMA: tuple[Spec, ...] = file_specs()       # the declaration's file keys, as it is when this is imported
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
    _, hi = bounds(spec, SPECS)     # a true constant has the bound of the modelled one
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
    """Read and check a parameter file.  Raises ParamError (the first problem)."""
    return from_dict(read_raw(path), str(path))


def check(path) -> list[str]:
    """Every problem of a parameter file, one line each ("file: key: rule"),
    in the order load would meet them; [] if it loads."""
    try:
        raw = read_raw(path)
    except ParamError as e:
        return [str(e)]
    return check_raw(raw, str(path))


def check_raw(raw: dict, path: str = "<params>") -> list[str]:
    """check() of a file already read (sections -> keys -> values)."""
    problems: list[str] = []
    flat, bad = _values(raw, path, problems)
    _apply_rules(flat, path, problems, bad)
    return problems


def from_dict(raw: dict, path: str = "<params>") -> Params:
    flat, _ = _values(raw, path, None)
    return _build(flat, path)


def _values(raw: dict, path: str, problems: list | None) -> tuple[dict, set]:
    """The flat "section.key" -> checked value, defaults filled in, and the
    keys that are wrong or missing.  problems None: raise the first problem;
    a list: append each problem's line and go on."""
    flat: dict[str, Any] = {}
    bad: set[str] = set()

    def report(key, err: ParamError):
        if problems is None:
            raise err
        problems.append(str(err))
        bad.add(key)
    for section, body in raw.items():
        if section == "extends":
            continue
        if section not in SECTIONS:
            report(section, _fail(path, section, f"unknown section; known: {', '.join(SECTIONS)}"))
            continue
        if not isinstance(body, dict):
            report(section, _fail(path, section, "must be a table"))
            bad.update(s.key for s in SCHEMA if s.key.startswith(section + "."))
            continue
        for key, value in body.items():
            full = f"{section}.{key}"
            if full not in SPECS:
                known = ", ".join(s.key.split(".")[1] for s in SCHEMA if s.key.startswith(section + "."))
                report(full, _fail(path, full, f"unknown key; known in [{section}]: {known}"))
                continue
            try:
                flat[full] = _check_value(path, SPECS[full], value)
            except ParamError as e:
                report(full, e)
    for spec in SCHEMA:
        if spec.key not in flat and spec.key not in bad:
            if spec.default is None:
                report(spec.key, _fail(path, spec.key, f"missing ({spec.desc}, {spec.unit or 'no unit'})"))
            elif spec.default != "derived":
                flat[spec.key] = _check_value(path, spec, spec.default)
    return flat, bad


def _apply_rules(f: dict, path: str, problems: list | None, bad: frozenset | set = frozenset()) -> None:
    """The cross-field rules (paramdecl.RULES) over checked values: raise the
    first breach (problems None) or append every one; a rule reading a key
    that is wrong or missing is not applied."""
    for rule in RULES:
        if bad and not bad.isdisjoint(rule.keys):
            continue
        for key, text, value in rule.fn(f):
            err = _fail(path, key, text, value)
            if problems is None:
                raise err
            problems.append(str(err))


def rule_problems(values: dict, path: str = "<values>") -> list[str]:
    """Every cross-field rule (paramdecl.RULES) that checked values (the
    flat "section.key" dict of Params.values) break, one line each,
    "key: rule (got value)"; the ranges are the caller's to check."""
    problems: list = []
    _apply_rules(values, path, problems)
    return [p.split(": ", 1)[1] if p.startswith(f"{path}: ") else p for p in problems]


def _build(f: dict, path: str) -> Params:
    _apply_rules(f, path, None)
    p, q = f["attitude.p"], f["attitude.q"]
    k1, k2 = delay_gains(f)
    sigma_max = oldest_sample(f)
    veh = model(f)
    ctl = ControllerConfig(
        position=PositionGains(f["position.lambda"], f["position.K"], f["position.max_error"]),
        attitude=AttitudeGains(f["attitude.lambda"], f["attitude.K"], f["attitude.eta"], p, q,
                               f["attitude.varsigma"], f["attitude.delta"]),
        pos_dob_L=f["position_dob.L"], att_dob_L=f["attitude_dob.L"],
        delay_k1=np.asarray(k1), delay_k2=np.asarray(k2),
        delay_history_s=sigma_max + 0.5,
        filter_omega=f["command_filter.omega"], filter_zeta=f["command_filter.zeta"],
        max_tilt_rad=f["position.max_tilt"], uz_min=f["position.uz_min"],
        pos_dob_lpf=f["position_dob.filter"], delay_kv=f["delay_observer.kv"],
        delay_kb=f["delay_observer.kb"], delay_compensate=f["delay_observer.compensate"],
        pos_dob_omega=f["position_dob.omega"], filter_budget=f["command_filter.noise_budget"],
        filter_omega_min=f["command_filter.omega_min"], lead_dob=f["position.lead_dob"],
        light=LightPlantGains(f["position.light_lambda"], f["position.light_K"], f["position.light_margin"],
                              f["position.light_omega"], f["position.light_lead"])
        if any(g > 0 for g in floats3(f["position.light_lambda"])) else None)       # the rule: all or none
    scn = Scenario(**{k.split(".")[1]: v for k, v in f.items() if k.startswith("scenario.")})
    sensors = SensorConfig(
        gps_rate=f["sensors.gps_rate"], gps_noise=f["sensors.gps_noise"], gps_dropout=f["sensors.gps_dropout"],
        gps_vel_noise=f["sensors.gps_vel_noise"],
        delay_kind=DelayKind.from_label(scn.delay_model), delay_min=scn.delay_min, delay_max=scn.delay_max,
        vel_noise=f["sensors.vel_noise"], vel_bias=f["sensors.vel_bias"], vel_bias_tau=f["sensors.vel_bias_tau"],
        vel_bias_z=f["sensors.vel_bias_z"],
        att_noise=f["sensors.att_noise"], rate_noise=f["sensors.rate_noise"], acc_noise=f["sensors.acc_noise"])
    link = LinkConfig(f["link.latency"], f["link.jitter"])
    guard = GuardConfig(*(f[f"guard.{k}"] for k in ("max_error", "max_tilt", "max_innovation", "persist", "grace")))
    return Params(path, veh, ctl, scn, dict(f), _plant(f, veh, path), sensors, link, guard)


def _plant(f: dict, veh: VehicleParams, path: str) -> PlantConfig:
    """[plant] over [vehicle]: each constant as a value or a scale."""
    nominal = {"mass": veh.mass_kg, "inertia": np.asarray(veh.inertia_kg_m2), "drag_rot": np.asarray(veh.drag_rot),
               "drag_lin": np.asarray(veh.drag_lin), "k_thrust": veh.k_thrust, "k_torque": veh.k_torque,
               "omega_max": veh.omega_max_rad_s}
    true = {}
    for key, nom in nominal.items():
        val, scale = f.get(f"plant.{key}"), f.get(f"plant.{key}_scale")     # not both (RULES)
        true[key] = val if val is not None else (nom * scale if scale is not None else nom)
    v = VehicleParams(
        mass_kg=float(true["mass"]), gravity_m_s2=veh.gravity_m_s2, arm_m=veh.arm_m,
        inertia_kg_m2=tuple(float(x) for x in true["inertia"]), drag_rot=tuple(float(x) for x in true["drag_rot"]),
        drag_lin=tuple(float(x) for x in true["drag_lin"]), k_thrust=float(true["k_thrust"]),
        k_torque=float(true["k_torque"]), omega_max_rad_s=float(true["omega_max"]))
    return PlantConfig(v, f["plant.motor_tau"])

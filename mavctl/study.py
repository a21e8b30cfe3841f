"""Studies over many flights: the same controller over seeds, and a
controller over a table of conditions (the robustness table).

Each flight is a params file (a base plus overrides, written as a small
file that `extends` the base) flown in process or over MAVLink in lockstep;
what is kept of it is its settled error against the ground truth and
whether it diverged.  A flight diverged when the simulation blew up, when
the client's guard stopped it, or when its true settled error exceeds
guard.max_error: it never counts as flown.
"""

from __future__ import annotations

import json
import math
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from . import params as params_mod


@dataclass(frozen=True)
class FlightSummary:
    controller: str
    trajectory: str
    seed: int
    max_abs: tuple          # settled max |e| per position axis (m)
    rms: tuple              # settled RMS error per position axis (m)
    diverged: bool
    detail: str = ""

    @property
    def worst(self) -> float:
        return max(self.max_abs) if self.max_abs else math.nan


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


def variant(base: str, overrides: dict, directory: Path) -> str:
    """A params file that extends `base` with overrides {"section.key": value}."""
    sections: dict = {}
    for k, v in overrides.items():
        sec, key = k.split(".", 1)
        sections.setdefault(sec, {})[key] = v
    lines = [f"extends = {json.dumps(str(Path(base).resolve()))}"]
    for sec, body in sections.items():
        lines.append(f"\n[{sec}]")
        lines += [f"{k} = {toml_value(v)}" for k, v in body.items()]
    name = "variant-" + "-".join(f"{k}={v}" for k, v in overrides.items()).replace("/", "_")[:80] or "variant"
    path = directory / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def _settled(t, e, settle):
    e = e[t >= t[0] + settle]
    if e.size == 0:                     # ended before it settled
        return math.nan, math.nan
    return float(np.max(np.abs(e))), float(np.sqrt(np.mean(e ** 2)))


def summarize(log, settle: float, bound: float, controller: str, trajectory: str, seed: int) -> FlightSummary:
    t = np.asarray(log["t"], dtype=float)
    mx, rm = [], []
    for a in "xyz":
        e = np.asarray(log[a], dtype=float) - np.asarray(log[a + "_ref"], dtype=float)
        ok = np.isfinite(e)
        a_max, a_rms = _settled(t[ok], e[ok], settle) if ok.any() else (math.nan, math.nan)
        mx.append(a_max)
        rm.append(a_rms)
    diverged = not all(math.isfinite(v) and v <= bound for v in mx)
    detail = f"true settled error {max(mx):.3f} m > guard.max_error {bound:g} m" if diverged else ""
    return FlightSummary(controller, trajectory, seed, tuple(mx), tuple(rm), diverged, detail)


def _fly(path, controller, trajectory, seed, duration, truth=()) -> tuple:
    """One in-process flight of a params file: (params, log, summary); the
    log is None when the simulation blew up (the summary says so)."""
    from . import inprocess
    p = params_mod.load(path)
    try:
        log = inprocess.fly(p, controller, trajectory, duration, seed, truth=truth)
    except (FloatingPointError, ValueError, ArithmeticError) as e:
        return p, None, FlightSummary(controller, trajectory, seed, (math.nan,) * 3, (math.nan,) * 3, True, str(e))
    return p, log, summarize(log, p.scenario.settle, p.guard.max_error, controller, trajectory, seed)


def fly_inprocess(job) -> FlightSummary:
    return _fly(*job)[2]


def fly_mavlink(job) -> FlightSummary:
    """Over MAVLink against a fresh sim-bridge in lockstep (attitude setpoints
    unless told), with the params file's [link]."""
    path, controller, trajectory, seed, duration, setpoint = job
    from . import report
    from .control_step import SetpointKind
    from .mavlink_compare import fly_one
    p = params_mod.load(path)
    with tempfile.TemporaryDirectory() as d:
        flight, res = fly_one(path, controller, trajectory, duration, seed, Path(d) / "f",
                              setpoint=SetpointKind(setpoint))
        if not flight.rows:
            return FlightSummary(controller, trajectory, seed, (math.nan,) * 3, (math.nan,) * 3, True,
                                 f"{res.ending.reason}: {res.ending.detail}")
        try:
            log = report.flight_log(report.read_csv(res.out / "flight.csv"), controller, trajectory, seed)
            s = summarize(log, p.scenario.settle, p.guard.max_error, controller, trajectory, seed)
        except report.ReportError as e:
            s = FlightSummary(controller, trajectory, seed, (math.nan,) * 3, (math.nan,) * 3, True, str(e))
    if not res.ending.ok:
        s = FlightSummary(controller, trajectory, seed, s.max_abs, s.rms, True,
                          f"{res.ending.reason}: {res.ending.detail}")
    return s


def run_jobs(fn, jobs, workers: int = 2) -> list:
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            return list(ex.map(fn, jobs))
    return [fn(j) for j in jobs]


# ------------------------------------------------------------ seeds
def seeds_study(params_path: str, controllers, trajectories, seeds, duration: float | None = None,
                workers: int = 2) -> dict:
    """Every controller on every trajectory and seed, in process."""
    p = params_mod.load(params_path)
    duration = p.scenario.duration if duration is None else duration
    jobs = [(params_path, c, tr, s, duration) for tr in trajectories for c in controllers for s in seeds]
    flights = run_jobs(fly_inprocess, jobs, workers)
    rows = []
    for tr in trajectories:
        for c in controllers:
            fs = [f for f in flights if f.controller == c and f.trajectory == tr]
            rows.append(_aggregate({"controller": c, "trajectory": tr}, fs))
    return {"params": params_path, "duration_s": duration, "seeds": list(seeds), "rows": rows,
            "flights": [asdict(f) for f in flights]}


def _aggregate(key: dict, fs) -> dict:
    ok = [f for f in fs if not f.diverged]
    mean = lambda vals: float(np.mean(vals)) if vals else math.nan   # noqa: E731
    return {**key, "flights": len(fs), "diverged": len(fs) - len(ok),
            "mean_max": [mean([f.max_abs[k] for f in ok]) for k in range(3)],
            "mean_rms": [mean([f.rms[k] for f in ok]) for k in range(3)],
            "worst": max((f.worst for f in fs), default=math.nan),
            "why": sorted({f.detail for f in fs if f.diverged})[:3]}


def seeds_table(doc: dict) -> str:
    head = ("| trajectory | controller | diverged | mean settled max abs x / y / z (m) | "
            "mean settled RMS x / y / z (m) | worst (m) |\n|---|---|---|---|---|---|")
    lines = [head]
    for r in doc["rows"]:
        lines.append(f"| {r['trajectory']} | {r['controller']} | {r['diverged']}/{r['flights']} | "
                     + " / ".join(f"{v:.4f}" for v in r["mean_max"]) + " | "
                     + " / ".join(f"{v:.4f}" for v in r["mean_rms"]) + f" | {r['worst']:.3f} |")
    return "\n".join(lines)


# ------------------------------------------------------------ robustness
def robustness_conditions(quick: bool = False) -> list:
    """(group, label, overrides, over MAVLink) of the robustness table."""
    vel = [0.0, 0.05, 0.2] if quick else [0.0, 0.01, 0.05, 0.1, 0.2]
    lat = [0.0, 0.05] if quick else [0.0, 0.01, 0.025, 0.05, 0.1]
    conds = [("velocity noise", f"{v:g} m/s", {"sensors.vel_noise": v}, False) for v in vel]
    conds += [("one-way latency", f"{l * 1e3:g} ms", {"link.latency": l, "link.jitter": l / 5}, True) for l in lat]
    conds += [("plant mass", f"{m:+.0%}", {"plant.mass_scale": 1.0 + m}, False) for m in (-0.3, -0.2, -0.1, 0.2, 0.3)]
    conds += [("delay kind", k, {"scenario.delay_model": k}, False) for k in ("uniform", "paper")]
    conds += [("delay kind", "constant 1 s", {"scenario.delay_model": "constant", "scenario.delay_max": 1.0}, False)]
    return conds


def robustness(params_path: str, controller: str = "c4", trajectory: str = "infinity", seeds=(1, 2, 3),
               duration: float | None = None, quick: bool = False, workers: int = 2, setpoint: str = "attitude",
               directory: Path | None = None) -> dict:
    p = params_mod.load(params_path)
    duration = p.scenario.duration if duration is None else duration
    tmp = tempfile.TemporaryDirectory() if directory is None else None
    d = Path(tmp.name) if tmp else directory
    rows = []
    try:
        for group, label, over, mavlink in robustness_conditions(quick):
            try:
                path = variant(params_path, over, d)
                params_mod.load(path)
            except params_mod.ParamError as e:
                rows.append({"condition": group, "value": label, "flights": 0, "diverged": 0,
                             "refused": str(e).split(": ", 1)[-1]})
                continue
            if mavlink:
                fs = run_jobs(fly_mavlink, [(path, controller, trajectory, s, duration, setpoint) for s in seeds], 1)
            else:
                fs = run_jobs(fly_inprocess, [(path, controller, trajectory, s, duration) for s in seeds], workers)
            rows.append(_aggregate({"condition": group, "value": label,
                                    "mode": "over MAVLink (lockstep, attitude setpoints)" if mavlink else "in process"},
                                   fs))
    finally:
        if tmp:
            tmp.cleanup()
    return {"params": params_path, "controller": controller, "trajectory": trajectory, "seeds": list(seeds),
            "duration_s": duration, "rows": rows}


def robustness_table(doc: dict) -> str:
    lines = ["| condition | value | flown | diverged | mean settled max abs x / y / z (m) | worst (m) |",
             "|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        if "refused" in r:
            lines.append(f"| {r['condition']} | {r['value']} | refused | - | params check: {r['refused']} | - |")
            continue
        where = "MAVLink" if "MAVLink" in r.get("mode", "") else "in process"
        why = f" ({'; '.join(r['why'])})" if r["diverged"] else ""
        lines.append(f"| {r['condition']} | {r['value']} | {where} | {r['diverged']}/{r['flights']}{why} | "
                     + " / ".join(f"{v:.4f}" for v in r["mean_max"]) + f" | {r['worst']:.3f} |")
    return "\n".join(lines)


# ------------------------------------------------------------ oracle
ORACLE_CASES = (("the estimates (as flown)", ()), ("the true velocity", ("velocity",)),
                ("the true position", ("position",)), ("the true position and velocity", ("position", "velocity")))


def _band_rms(e, dt: float, hz: float) -> tuple:
    """(RMS, RMS below hz, RMS above hz) of e, split on its periodogram."""
    e = np.asarray(e, dtype=float) - np.mean(e)
    power = np.abs(np.fft.rfft(e)) ** 2
    power[1:] *= 2.0                                    # one-sided
    if e.size % 2 == 0:
        power[-1] /= 2.0
    power *= np.mean(e ** 2) / power.sum() if power.sum() > 0.0 else 0.0
    low = np.fft.rfftfreq(e.size, dt) < hz
    return float(math.sqrt(power.sum())), float(math.sqrt(power[low].sum())), float(math.sqrt(power[~low].sum()))


def fly_truth(job) -> dict:
    """One in-process flight whose position law flies on `truth` (inprocess.fly):
    its summary and, per axis, the velocity estimate's error split at 1 Hz
    and the settled max that Rice's formula expects from the error's RMS and
    rate (floor.expected_max)."""
    from . import floor
    from .control.cascade import kind as controller_kind
    p, log, s = _fly(*job)
    if log is None:
        return {"summary": s}
    t = np.asarray(log["t"], dtype=float)
    m = t >= t[0] + p.scenario.settle
    dt = float(t[1] - t[0])
    rice = []
    for a in "xyz":
        e = (log[a] - log[a + "_ref"])[m]
        rice.append(floor.expected_max(float(np.std(e)), float(np.std(np.gradient(e, dt))), float(t[m][-1] - t[m][0])))
    out = {"summary": s, "rice": rice}
    if controller_kind(s.controller).outer != "px4":      # eq. 41 flies on the delay observer's velocity (logged)
        out["vel_err"] = [_band_rms((log["v" + a + "_hat"] - log["v" + a])[m], dt, 1.0) for a in "xyz"]
    return out


def oracle_study(params_path: str, controller: str = "c4", trajectory: str = "infinity", seeds=range(1, 11),
                 duration: float | None = None, workers: int = 2) -> dict:
    """What limits a controller in a params file's world: the same flights
    (in process, the same seeds) with the position law given the plant's
    true velocity, position or both instead of the estimates (ORACLE_CASES);
    the observers run as they would.  For the flights as flown, the
    velocity estimate's error below and above 1 Hz and the settled max
    Rice's formula expects from each flight's error (is it Gaussian, or do
    rare events carry the max?)."""
    p = params_mod.load(params_path)
    duration = p.scenario.duration if duration is None else duration
    jobs = [(params_path, controller, trajectory, s, duration, truth) for _, truth in ORACLE_CASES for s in seeds]
    out = run_jobs(fly_truth, jobs, workers)
    n = len(seeds)
    rows = []
    for k, (label, truth) in enumerate(ORACLE_CASES):
        rs = out[k * n:(k + 1) * n]
        row = _aggregate({"law_flies_on": label, "truth": list(truth)}, [r["summary"] for r in rs])
        flown = [r for r in rs if "rice" in r and not r["summary"].diverged]
        if not truth and flown:
            row["rice_max"] = np.mean([r["rice"] for r in flown], axis=0).tolist()
            if "vel_err" in flown[0]:
                row["vel_err"] = np.mean([r["vel_err"] for r in flown], axis=0).tolist()   # per axis: total, low, high
        rows.append(row)
    return {"params": params_path, "controller": controller, "trajectory": trajectory, "seeds": list(seeds),
            "duration_s": duration, "rows": rows}


def oracle_table(doc: dict) -> str:
    lines = ["| the position law flies on | diverged | mean settled max abs x / y / z (m) | "
             "mean settled RMS x / y / z (m) |", "|---|---|---|---|"]
    for r in doc["rows"]:
        lines.append(f"| {r['law_flies_on']} | {r['diverged']}/{r['flights']} | "
                     + " / ".join(f"{v:.4f}" for v in r["mean_max"]) + " | "
                     + " / ".join(f"{v:.4f}" for v in r["mean_rms"]) + " |")
    flown, notes = doc["rows"][0], []
    if "vel_err" in flown:
        ve = flown["vel_err"]
        notes.append("As flown, the error of the velocity eq. 41 flies on (m/s RMS, x / y / z): "
                     + " / ".join(f"{a[0]:.4f}" for a in ve) + "; below 1 Hz "
                     + " / ".join(f"{a[1]:.4f}" for a in ve) + ", above 1 Hz "
                     + " / ".join(f"{a[2]:.4f}" for a in ve) + ".")
    if "rice_max" in flown:
        notes.append("Rice's formula from each flight's error RMS and rate (a Gaussian error): expected settled "
                     "max " + " / ".join(f"{v:.4f}" for v in flown["rice_max"]) + " m, against "
                     + " / ".join(f"{v:.4f}" for v in flown["mean_max"]) + " m flown.")
    if notes:
        lines += ["", *notes]
    return "\n".join(lines)

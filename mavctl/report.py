"""`mavctl report DIR`: metrics.json, report.md and figures from a flight's logs
(flight.csv and flight.json written by `mavctl fly`).

metrics.json has the schema of `mavctl compare` with one controller.  Errors
are against the ground truth the vehicle published (GT_* messages) when the
log has it, else against the best estimate the client had (the delay
observer's position, the measured attitude), and the document says which.
"""

from __future__ import annotations

import csv
import json
import math
import warnings
from pathlib import Path

import numpy as np

from . import metrics
from .inprocess import COLUMNS, FlightLog


class ReportError(ValueError):
    """The directory does not hold a usable flight log; str() says what is missing."""


FLY_PHASE = 4          # fly.Phase.FLY (not imported: the report needs no MAVLink)

_ESTIMATE_FOR = {"x": "x_hat", "y": "y_hat", "z": "z_hat", "vx": "vx_hat", "vy": "vy_hat", "vz": "vz_hat",
                 "phi": "phi_meas", "theta": "theta_meas", "psi": "psi_meas"}


def read_csv(path: Path) -> dict:
    try:
        with open(path, newline="", encoding="utf-8") as f:
            head = next(csv.reader(f))
            try:
                # numbers straight into one float array: a 10-minute flight's 60 000 rows as
                # Python lists took 150 MB more at the report than during the flight
                a = np.loadtxt(f, delimiter=",", dtype=float, ndmin=2)
            except ValueError:
                a = None                      # the row-by-row reading below says what is wrong
        if a is not None and (a.size == 0 or a.shape[1] == len(head)):
            missing = [c for c in COLUMNS if c not in head]
            if missing:
                raise ReportError(f"{path}: missing columns {', '.join(missing[:5])}")
            a = a.reshape(-1, len(head))
            return {c: a[:, k] for k, c in enumerate(head)}
        with open(path, newline="", encoding="utf-8") as f:
            r = csv.reader(f)
            head = next(r)
            rows = [[float(v) for v in row] for row in r if row]
    except FileNotFoundError:
        raise ReportError(f"{path}: no such file (not a `mavctl fly` output directory?)") from None
    except UnicodeDecodeError:
        raise ReportError(f"{path}: not a flight log (not a text file)") from None
    except OSError as e:
        raise ReportError(f"{path}: cannot read: {e.strerror or e}") from None
    except (StopIteration, ValueError, csv.Error) as e:
        raise ReportError(f"{path}: not a flight log ({' '.join(str(e).split()) or 'empty'})") from None
    missing = [c for c in COLUMNS if c not in head]
    if missing:
        raise ReportError(f"{path}: missing columns {', '.join(missing[:5])}")
    for n, row in enumerate(rows, 2):
        if len(row) != len(head):
            raise ReportError(f"{path}: not a flight log (row {n} has {len(row)} values, the header {len(head)})")
    a = np.asarray(rows, dtype=float).reshape(-1, len(head))
    return {c: a[:, k] for k, c in enumerate(head)}


def flight_log(data: dict, controller: str, trajectory: str, seed) -> FlightLog:
    """The trajectory part of a flight as a FlightLog; truth replaced by the
    best estimate where the vehicle published none."""
    sel = data["phase"] == FLY_PHASE if "phase" in data else np.ones(len(data["t"]), bool)
    d = {k: v[sel] for k, v in data.items()}
    if not sel.any():
        raise ReportError("the log has no step of the trajectory (the flight ended before it began)")
    truth = bool(np.isfinite(d["x"]).any() and np.isfinite(d["phi"]).any())
    if not truth:
        for k, est in _ESTIMATE_FOR.items():
            if est in d:
                d[k] = d[est].copy()
    return FlightLog(d, controller=controller, trajectory=trajectory,
                     seed=-1 if seed is None else int(seed), truth=truth)


def build(out, figures: bool = True) -> dict:
    out = Path(out)
    if not out.exists():
        raise ReportError(f"{out}: no such directory")
    if not out.is_dir():
        raise ReportError(f"{out}: not a directory (give the directory `mavctl fly --out` wrote)")
    info_path = out / "flight.json"
    try:
        info = json.loads(info_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ReportError(f"{info_path}: no such file (not a `mavctl fly` output directory?)") from None
    except UnicodeDecodeError:
        raise ReportError(f"{info_path}: not valid JSON (not a text file)") from None
    except OSError as e:
        raise ReportError(f"{info_path}: cannot read: {e.strerror or e}") from None
    except json.JSONDecodeError as e:
        raise ReportError(f"{info_path}: not valid JSON: {e}") from None
    if not isinstance(info, dict) or not isinstance(info.get("config", {}), dict):
        raise ReportError(f"{info_path}: not a `mavctl fly` flight.json (expected an object with a config)")
    data = read_csv(out / "flight.csv")
    try:
        return _write(out, info, data, figures)
    except OSError as e:
        raise ReportError(f"{e.filename or out}: cannot write the report: {e.strerror or e}") from None


def _write(out: Path, info: dict, data: dict, figures: bool) -> dict:
    cfg = info.get("config", {})
    controller = info.get("controller", cfg.get("controller", "c?"))
    log = flight_log(data, controller, info.get("trajectory", "?"), cfg.get("seed"))
    settle = float(info.get("settle_s", 5.0))
    against = "ground truth" if log.truth else "best estimate (delay observer position, measured attitude)"
    t = log["t"]
    doc = metrics.document(
        log.trajectory, float(t[-1] - t[0]) if len(t) else 0.0, log.seed, settle,
        {controller: metrics.compute(log, settle)},
        errors_against=against, mode="over-mavlink", setpoint=cfg.get("setpoint"),
        delay_observer=info.get("delay_observer", True), ending=info.get("ending"), loop=info.get("loop"),
        sigma=_sigma_stats(log))
    (out / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
    figs = []
    if figures:
        from . import plots                 # matplotlib: only when figures are drawn
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)     # all-NaN columns (e.g. U1..U3 in attitude mode)
            figs = plots.all_figures({controller: _thinned(log)}, out, settle=settle)
    (out / "report.md").write_text(_markdown(doc, info, figs))
    return doc


PLOT_ROWS = 12000       # a figure's rows at most: a long flight is thinned for its figures only


def _thinned(log: FlightLog) -> FlightLog:
    """Every k-th row, so that a figure draws at most PLOT_ROWS of them (matplotlib
    took 260 MB more for a 10-minute flight's 60 000 rows); metrics use them all."""
    n = len(log["t"])
    k = -(-n // PLOT_ROWS)
    if k <= 1:
        return log
    return FlightLog({c: v[::k] for c, v in log.data.items()}, controller=log.controller,
                     trajectory=log.trajectory, seed=log.seed, truth=log.truth)


def _sigma_stats(log) -> dict:
    """How well the sample ages the client computed match the true delays."""
    est, true = np.asarray(log["sigma_meas"]), np.asarray(log["sigma_true"])
    ok = np.isfinite(est) & np.isfinite(true)
    return {"true_max_s": float(np.nanmax(true)) if np.isfinite(true).any() else math.nan,
            "steps_with_both": int(ok.sum()),
            "age_minus_true_min_s": float((est[ok] - true[ok]).min()) if ok.any() else math.nan}


def _markdown(doc: dict, info: dict, figs) -> str:
    cfg = info.get("config", {})
    end = info.get("ending", {})
    loop = info.get("loop", {})
    lines = [f"# Flight report: {cfg.get('controller', '?')} on {doc['trajectory']}", "",
             f"- vehicle: `{cfg.get('connect')}`, {cfg.get('setpoint')} setpoints at {cfg.get('rate_hz')} Hz, "
             f"delay observer {'on' if info.get('delay_observer', True) else 'off'}",
             f"- params: `{cfg.get('params_path')}`; trajectory {doc['duration_s']:.1f} s",
             f"- errors are against **{doc['errors_against']}**",
             f"- ending: **{end.get('reason', '?')}** {end.get('detail', '')}; "
             f"actions: {', '.join(end.get('actions', [])) or 'none'}; final mode {end.get('final_mode', '?')}"]
    for r in end.get("refused", []):
        lines.append(f"- refused: {r.get('command')}: {r.get('result')} {r.get('reason', '')}")
    if loop:
        lines.append(f"- control loop: {loop.get('steps')} steps, {loop.get('overruns')} overruns "
                     f"({loop.get('overrun_pct', 0):.2f} %), lateness mean {loop['late_s']['mean'] * 1e3:.3f} ms "
                     f"max {loop['late_s']['max'] * 1e3:.3f} ms (vehicle time); compute p99 "
                     f"{loop['compute_s']['p99'] * 1e3:.2f} ms; wall rate {loop.get('wall_rate_hz', math.nan):.1f} Hz")
    ps = info.get("position_source")
    if ps:
        sg, tr = ps.get("sigma_s", {}), ps.get("true_sigma_s", {})
        dly = ps.get("ekf2_gps_delay_ms")
        lines.append(f"- late positions from **{ps.get('source')}**: {ps.get('message')}"
                     + (f", EKF2_GPS_DELAY {dly:g} ms" if dly is not None else "")
                     + f"; delay compensated (sigma over the trajectory) mean {sg.get('mean', math.nan):.3f} s, "
                     f"max {sg.get('max', math.nan):.3f} s"
                     + (f"; true delay of the samples mean {tr['mean']:.3f} s, max {tr['max']:.3f} s"
                        if tr.get("steps") else ""))
    lines.append(f"- wall time: {info.get('wall_s', math.nan):.1f} s in all, "
                 f"{info.get('fly_wall_s', math.nan):.1f} s for the trajectory")
    lines += ["", "```", metrics.summary(doc), "```", ""]
    for f in figs:
        lines.append(f"![{Path(f).stem}]({Path(f).name})")
    return "\n".join(lines) + "\n"

"""The sim-to-real table (issue 25, Build 4): the flights of `mavctl px4
table` flown again in sim-bridge with a calibrated params file, beside the
real PX4's, and EKF2's error statistics that calibrated it.

    python -m mavctl.sim_to_real --real out/px4-table --params params/px4_sih.toml \\
        --out out/sim-to-real [--seeds 1,2,3] [--parallel 1]

- the real side: every <controller>-<trajectory>-<n>/flight.json of a
  `mavctl px4 table` directory (truth_link.settled.true: the true settled
  max and RMS, EKF2's mean offset removed);
- the simulated side: the same controller, trajectory and duration flown in
  lockstep against a fresh sim-bridge per seed (mavlink_compare.fly_one,
  attitude setpoints, as `mavctl fly` flies PX4), judged the same way
  (running.TrackingErrors on the settled trajectory: the truth sim-bridge
  publishes against the client's estimate);
- estimator_stats: EKF2's (or sim-bridge's) position error, truth - estimate,
  per 40 s flight: RMS, the 1/e time of its autocorrelation and the split of
  its variance below 0.1 Hz, 0.1-1 Hz and above (params/px4_sih.toml's
  comments).

Writes table.md (markdown), table.json and one directory per simulated
flight under --out.  Knows nothing of control laws.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

CONTROLLERS = ("c4", "autopilot", "px4")
TRAJECTORIES = ("infinity", "circle")
AXES = "xyz"
FS = 25.0                   # Hz: the grid the error statistics are taken on


# ---------------------------------------------------------------- error statistics
def window_stats(e: np.ndarray, fs: float = FS) -> dict:
    """Per axis, of one window of an error sampled at fs ((n, 3)): RMS, std
    about the window's mean, the 1/e time of the (mean-removed)
    autocorrelation, and the fractions of the variance below 0.1 Hz, in
    0.1-1 Hz and above 1 Hz (periodogram, no taper)."""
    e = np.asarray(e, dtype=float)
    rms, std = np.sqrt((e ** 2).mean(axis=0)), e.std(axis=0)
    tau, split = [], []
    for k in range(e.shape[1]):
        x = e[:, k] - e[:, k].mean()
        n = len(x)
        f = np.fft.rfft(x, 2 * n)                               # autocorrelation by FFT, no wrap-around
        ac = np.fft.irfft(np.abs(f) ** 2)[:n]
        ac = ac / ac[0] if ac[0] > 0 else ac
        below = np.nonzero(ac < math.exp(-1.0))[0]
        tau.append(below[0] / fs if len(below) else n / fs)
        p = np.abs(np.fft.rfft(x)) ** 2
        fr = np.fft.rfftfreq(n, 1.0 / fs)
        p, fr = p[1:], fr[1:]
        tot = p.sum() or 1.0
        split.append([p[fr < 0.1].sum() / tot, p[(fr >= 0.1) & (fr < 1.0)].sum() / tot, p[fr >= 1.0].sum() / tot])
    return {"rms": rms, "std": std, "tau_s": np.array(tau), "split": np.array(split)}


def mean_stats(windows: list) -> dict:
    return {k: np.mean([w[k] for w in windows], axis=0) for k in windows[0]}


def _read_csv(path: Path) -> dict:
    a = np.genfromtxt(path, delimiter=",", names=True)
    return {n: a[n] for n in a.dtype.names}


def estimator_error(csv_path: Path, fs: float = FS) -> np.ndarray:
    """truth - LOCAL_POSITION_NED (x,y,z - x_meas,..) over the trajectory
    (phase 4) of a flight.csv, on an fs grid: the truth's own samples (the
    rows where it changed) and the estimate's held value at them,
    interpolated."""
    a = _read_csv(Path(csv_path))
    m = a["phase"] == 4
    t = a["t_vehicle"][m]
    X = np.stack([a[c][m] for c in AXES], 1)
    M = np.stack([a[c + "_meas"][m] for c in AXES], 1)
    new = np.r_[True, np.any(np.diff(X, axis=0) != 0, axis=1)]
    tt, e = t[new], X[new] - M[new]
    tu = np.arange(tt[0], tt[-1], 1.0 / fs)
    return np.stack([np.interp(tu, tt, e[:, k]) for k in range(3)], 1)


def estimator_stats(csv_paths, fs: float = FS, min_s: float = 30.0) -> dict:
    """mean_stats over flights (each at least min_s long) of window_stats of
    estimator_error; "flights" is how many were used."""
    ws = []
    for p in csv_paths:
        e = estimator_error(p, fs)
        if len(e) >= min_s * fs:
            ws.append(window_stats(e, fs))
    if not ws:
        raise ValueError("no flight long enough")
    return {**mean_stats(ws), "flights": len(ws)}


def simulated_estimate_stats(noise, wander, tau_s, smooth_s=0.0, z_scale=1.0, tau_z_scale=1.0, windows=10,
                             seed=0, rate=30.0, window_s=40.0, lead_s=20.0) -> dict:
    """The same statistics of sim-bridge's PositionEstimate, in process:
    sampled at rate (LOCAL_POSITION_NED's 30 Hz), windows of window_s after
    lead_s, on the FS grid."""
    from .sim.sensors import PositionEstimate
    e = PositionEstimate(np.random.default_rng(seed), noise, wander, tau_s, 0.0, z_scale, tau_z_scale, smooth_s)
    ts = np.arange(0.0, lead_s + window_s * windows, 1.0 / rate)
    zero = np.zeros(3)
    err = np.array([e.measure(float(t), zero, zero) for t in ts])
    out = []
    for i in range(windows):
        tu = np.arange(lead_s + window_s * i, lead_s + window_s * (i + 1), 1.0 / FS)
        out.append(window_stats(np.stack([np.interp(tu, ts, err[:, k]) for k in range(3)], 1)))
    return mean_stats(out)


# ---------------------------------------------------------------- tracking errors
def settled_truth(csv_path: Path, settle_s: float) -> dict:
    """running.TrackingErrors' summary of a flight.csv's settled trajectory
    (phase 4, t >= settle_s): truth (x,y,z) against the client's estimate
    (x_hat,..) and the reference, as `mavctl fly --truth` judges a real PX4
    flight (its flight.json's truth_link.settled)."""
    from .running import TrackingErrors
    a = _read_csv(Path(csv_path))
    m = (a["phase"] == 4) & (a["t"] >= settle_s)
    tr = TrackingErrors()
    tr.add(*(np.stack([a[f"{c}{s}"][m] for c in AXES], 1) for s in ("", "_hat", "_ref")))
    return tr.summary()


def error_correlation(csv_path: Path, settle_s: float) -> np.ndarray:
    """Per axis, over the settled trajectory: the correlation of the
    tracking error against the estimate (x_hat - x_ref) with the
    estimator's error about its mean (x - x_hat).  Independent of each other
    they would add in quadrature in the true error; on the real PX4 they
    are 0.6-0.9 correlated (docs/sim-to-real.md)."""
    a = _read_csv(Path(csv_path))
    m = (a["phase"] == 4) & (a["t"] >= settle_s)
    out = []
    for c in AXES:
        e, d = a[f"{c}_hat"][m] - a[f"{c}_ref"][m], a[c][m] - a[f"{c}_hat"][m]
        ok = np.isfinite(e) & np.isfinite(d)
        out.append(float(np.corrcoef(e[ok], d[ok] - d[ok].mean())[0, 1]) if ok.sum() > 10 else math.nan)
    return np.array(out)


def real_flights(real_dir: Path, controller: str, trajectory: str, settle_s: float = 5.0) -> list:
    """flight.json's truth_link.settled of every completed flight of a
    `mavctl px4 table` directory."""
    out = []
    for d in sorted(Path(real_dir).glob(f"{controller}-{trajectory}-*")):
        f = d / "flight.json"
        if not d.is_dir() or not f.exists() or not d.name[len(controller) + len(trajectory) + 2:].isdigit():
            continue
        info = json.loads(f.read_text())
        s = ((info.get("truth_link") or {}).get("settled")) or {}
        if s.get("samples"):
            corr = error_correlation(d / "flight.csv", settle_s).tolist() if (d / "flight.csv").exists() else None
            out.append({"flight": d.name, "ending": info.get("ending", {}).get("reason"), "corr": corr, **s})
    return out


def fly_sim(params: str, controller: str, trajectory: str, seed: int, duration: float, settle_s: float,
            out: Path) -> dict:
    from .control_step import SetpointKind
    from .mavlink_compare import fly_one
    d = out / f"{controller}-{trajectory}-{seed}"
    if not (d / "flight.csv").exists() or not (d / "done").exists():
        _, res = fly_one(params, controller, trajectory, duration, seed, d, setpoint=SetpointKind.ATTITUDE,
                         settle=settle_s)
        (d / "done").write_text(res.ending.reason + "\n")
    s = settled_truth(d / "flight.csv", settle_s)
    return {"flight": d.name, "ending": (d / "done").read_text().strip(),
            "corr": error_correlation(d / "flight.csv", settle_s).tolist(), **s}


def _mean(rows, part, stat):
    v = [r[part][stat] for r in rows if r.get("samples")]
    return np.mean(v, axis=0) if v else np.full(3, math.nan)


def build(real_dir: Path, params: str, out: Path, controllers=CONTROLLERS, trajectories=TRAJECTORIES,
          seeds=(1, 2, 3), duration=40.0, settle_s=5.0, parallel=1) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(c, tr, s) for c in controllers for tr in trajectories for s in seeds]
    with ThreadPoolExecutor(parallel) as ex:
        sims = list(ex.map(lambda j: fly_sim(params, j[0], j[1], j[2], duration, settle_s, out), jobs))
    rows = []
    for c in controllers:
        for tr in trajectories:
            real = real_flights(real_dir, c, tr, settle_s)
            sim = [r for r, j in zip(sims, jobs) if j[:2] == (c, tr)]
            row = {"controller": c, "trajectory": tr, "real_flights": len(real), "sim_flights": len(sim),
                   "sim_endings": [r["ending"] for r in sim]}
            for stat in ("rms", "max"):
                rv, sv = _mean(real, "true", stat), _mean(sim, "true", stat)
                row[f"real_{stat}"], row[f"sim_{stat}"] = rv.tolist(), sv.tolist()
                row[f"ratio_{stat}"] = (sv / rv).tolist()
            row["real_ekf_rms"] = _mean(real, "estimator", "std").tolist()
            row["sim_ekf_rms"] = _mean(sim, "estimator", "std").tolist()
            row["real_est_rms"] = _mean(real, "estimate", "rms").tolist()
            row["sim_est_rms"] = _mean(sim, "estimate", "rms").tolist()
            for side, fl in (("real", real), ("sim", sim)):
                cs = [f["corr"] for f in fl if f.get("corr")]
                row[f"{side}_corr"] = np.mean(cs, axis=0).tolist() if cs else [math.nan] * 3
                v = [f["true"]["rms"] for f in fl if f.get("samples")]
                row[f"{side}_rms_range"] = [np.min(v, axis=0).tolist(), np.max(v, axis=0).tolist()] if v else None
            rows.append(row)
    doc = {"params": params, "real": str(real_dir), "seeds": list(seeds), "duration_s": duration,
           "settle_s": settle_s, "rows": rows, "sim": sims}
    (out / "table.json").write_text(json.dumps(doc, indent=1, default=float) + "\n")
    (out / "table.md").write_text(markdown(rows) + "\n")
    return doc


def _f(v, d=3):
    return " / ".join(f"{x:.{d}f}" for x in v)


def markdown(rows) -> str:
    lines = ["| controller | trajectory | real RMS x / y / z (m) | sim RMS | ratio sim/real | "
             "real max | sim max | ratio | estimator std real ; sim | est. RMS real ; sim | corr real ; sim |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ok = all(abs(x - 1.0) <= 0.25 for x in r["ratio_rms"])
        lines.append(f"| {r['controller']} | {r['trajectory']} | {_f(r['real_rms'])} | {_f(r['sim_rms'])} | "
                     f"{'**' if not ok else ''}{_f(r['ratio_rms'], 2)}{'**' if not ok else ''} | "
                     f"{_f(r['real_max'], 2)} | {_f(r['sim_max'], 2)} | {_f(r['ratio_max'], 2)} | "
                     f"{_f(r['real_ekf_rms'], 2)} ; {_f(r['sim_ekf_rms'], 2)} | "
                     f"{_f(r['real_est_rms'], 2)} ; {_f(r['sim_est_rms'], 2)} | "
                     f"{_f(r['real_corr'], 2)} ; {_f(r['sim_corr'], 2)} |")
    lines += ["", "Per flight, true settled RMS x / y / z (m), lowest and highest:", "",
              "| controller | trajectory | real flights | sim flights |", "|---|---|---|---|"]
    for r in rows:
        rr, sr = r.get("real_rms_range"), r.get("sim_rms_range")
        span = lambda q: f"{_f(q[0], 2)} to {_f(q[1], 2)}" if q else "-"
        lines.append(f"| {r['controller']} | {r['trajectory']} | {span(rr)} ({r['real_flights']}) | "
                     f"{span(sr)} ({r['sim_flights']}) |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mavctl.sim_to_real", description=__doc__.splitlines()[0])
    ap.add_argument("--real", required=True, help="a `mavctl px4 table` output directory")
    ap.add_argument("--params", default="params/px4_sih.toml")
    ap.add_argument("--out", default="out/sim-to-real")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--trajectories", default=",".join(TRAJECTORIES))
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--settle", type=float, default=5.0)
    ap.add_argument("--parallel", type=int, default=1)
    ap.add_argument("--estimator-stats", action="store_true",
                    help="print EKF2's error statistics of the real flights (c4, px4, autopilot) and stop")
    a = ap.parse_args(argv)
    if a.estimator_stats:
        paths = [d / "flight.csv" for c in CONTROLLERS for tr in TRAJECTORIES
                 for d in sorted(Path(a.real).glob(f"{c}-{tr}-*")) if (d / "flight.csv").exists()]
        s = estimator_stats(paths)
        print(f"{s['flights']} flights: RMS {_f(s['rms'])} m, std {_f(s['std'])} m, 1/e time {_f(s['tau_s'], 2)} s")
        for ax, sp in zip(AXES, s["split"]):
            print(f"  {ax}: variance below 0.1 Hz {sp[0]:.1%}, 0.1-1 Hz {sp[1]:.1%}, above 1 Hz {sp[2]:.2%}")
        return 0
    doc = build(Path(a.real), a.params, Path(a.out), tuple(a.controllers.split(",")), tuple(a.trajectories.split(",")),
                tuple(int(s) for s in a.seeds.split(",")), a.duration, a.settle, a.parallel)
    print(markdown(doc["rows"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""`mavctl px4 table`: the controllers flown on a real PX4 SITL, judged against its truth.

Every flight gets a PX4 of its own (px4sitl.Px4Sitl, a clean start: PX4's
defaults, EKF2 converged from scratch) and is flown by `mavctl fly` in a
process of its own, with SIH's ground truth (--truth), exactly as a user
flies it.  The table gives, per controller and trajectory, the mean over the
flights of the settled max and RMS against the estimate, against the truth
(the estimator's mean offset removed: running.TrackingErrors) and the
estimator's own error, the overruns, and how many flights completed.

    mavctl px4 table --px4-dir ../shared/px4-sih --params params/px4_sih.toml \\
        --controllers c4,c1,c2,c3,px4,autopilot --trajectories infinity,circle --flights 3 --out out/px4-table

Knows nothing of control laws: it runs flights and reads their flight.json.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .fly_cli import UsageError, integer, number, prepare_out, seconds

CONTROLLERS = ("c1", "c2", "c3", "c4", "px4", "autopilot")
SOURCES = ("local", "gps_raw")      # --controllers c4:gps_raw flies c4 on GPS_RAW_INT
TRAJECTORIES = ("infinity", "circle", "hover", "step")
AXES = "xyz"
_LIVE: set = set()          # the PX4s running now: stopped on any ending (run)


@dataclass(frozen=True)
class FlightSpec:
    controller: str
    trajectory: str
    n: int                  # 1.. within its controller and trajectory

    @property
    def name(self) -> str:
        return f"{self.controller.replace(':', '-')}-{self.trajectory}-{self.n}"


def _names(text: str, allowed: tuple, what: str, variants: tuple = ()) -> tuple:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n.partition(":")[0] not in allowed
           or (":" in n and (n.partition(":")[2] not in variants or n.startswith("autopilot")))]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"{text!r}: {what} must be among {', '.join(allowed)}")
    return names


def add_arguments(p: argparse.ArgumentParser, param_type) -> None:
    p.add_argument("--px4-dir", default=os.environ.get("PX4_SITL_DIR"),
                   help="a PX4 SITL build directory (bin/px4, etc/); default $PX4_SITL_DIR")
    p.add_argument("--params", default="params/px4_sih.toml")
    p.add_argument("--controllers", type=lambda t: _names(t, CONTROLLERS, "controllers", SOURCES),
                   default=("c4", "c4:gps_raw", "c1", "c2", "c3", "px4", "autopilot"),
                   help="NAME or NAME:gps_raw (flown on GPS_RAW_INT, --position-source gps_raw)")
    p.add_argument("--trajectories", type=lambda t: _names(t, TRAJECTORIES, "trajectories"),
                   default=("infinity", "circle"))
    p.add_argument("--flights", type=integer(1, 100), default=3, help="flights per controller and trajectory")
    p.add_argument("--duration", type=seconds(3600.0), default=40.0, help="s of trajectory per flight")
    p.add_argument("--speed", type=number(0.1, 20.0), default=1.0,
                   help="PX4_SIM_SPEED_FACTOR (1: real time, as a companion computer flies it)")
    p.add_argument("--parallel", type=integer(1, 8), default=1,
                   help="flights at once, each with its own PX4 instance")
    p.add_argument("--instance", type=integer(0, 9), default=0, help="the first PX4 instance number")
    p.add_argument("--px4-param", type=param_type, action="append", default=[], metavar="NAME=VALUE",
                   help="a PX4 parameter for every flight (e.g. EKF2_GPS_DELAY=200); repeatable")
    p.add_argument("--out", default="out/px4-table")
    p.add_argument("--force", action="store_true", help="fly again the flights the directory already holds")


def fly_one(spec: FlightSpec, args, instance: int, out: Path) -> dict:
    """One flight on a fresh PX4; returns its row (flight.json's figures)."""
    from .px4sitl import Px4Sitl, Px4SitlError
    d = out / spec.name
    if _STOP.is_set():
        return {"flight": spec.name, "controller": spec.controller, "trajectory": spec.trajectory,
                "ending": "not flown (interrupted)", "exit": -1}
    if (d / "flight.json").exists() and not args.force:
        return _row(spec, d)
    try:
        px4 = Px4Sitl(args.px4_dir, workdir=out / "px4" / f"i{instance}", instance=instance,
                      speed_factor=args.speed, params=dict(args.px4_param), client_port=0)
        _LIVE.add(px4)
        px4.start()
    except Px4SitlError as e:
        return {"flight": spec.name, "controller": spec.controller, "trajectory": spec.trajectory,
                "ending": f"PX4 did not start: {e}", "exit": -1}
    try:
        controller, _, source = spec.controller.partition(":")
        cmd = [sys.executable, "-m", "mavctl", "fly", "--connect", px4.listen_url, "--truth", px4.truth_url,
               "--params", args.params, "--controller", controller, "--trajectory", spec.trajectory,
               "--duration", f"{args.duration:g}", "--position-source", source or "local",
               "--out", str(d), "--force", "--no-report"]
        t0 = time.monotonic()
        with open(out / f"{spec.name}.log", "w") as logf:
            try:
                rc = subprocess.run(cmd, stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    timeout=args.duration / args.speed * 3 + 180).returncode
            except subprocess.TimeoutExpired:
                rc = -1                          # its row says what flight.json holds, if anything
        wall = time.monotonic() - t0
    finally:
        px4.stop()
        _LIVE.discard(px4)
    row = _row(spec, d)
    row.update(exit=rc, wall_s=wall)
    return row


def _row(spec: FlightSpec, d: Path) -> dict:
    row = {"flight": spec.name, "controller": spec.controller, "trajectory": spec.trajectory}
    try:
        info = json.loads((d / "flight.json").read_text())
    except (OSError, ValueError):
        return {**row, "ending": "no flight.json", "exit": -1}
    tl = (info.get("truth_link") or {}).get("settled") or {}
    loop = info.get("loop") or {}
    row.update(ending=info.get("ending", {}).get("reason", "?"), exit=info.get("exit_code", -1),
               overrun_pct=loop.get("overrun_pct", math.nan),
               late_p99_ms=1e3 * loop.get("late_s", {}).get("p99", math.nan))
    for part, stats in (("est", tl.get("estimate", {})), ("true", tl.get("true", {})),
                        ("ekf", tl.get("vehicle_estimator", {}))):
        for k in (("max", "rms") if part != "ekf" else ("rms", "std")):
            v = stats.get(k) or [math.nan] * 3
            for ax, x in zip(AXES, v):
                row[f"{part}_{k}_{ax}"] = x
    return row


def _mean(rows, key) -> float:
    v = np.array([r.get(key, math.nan) for r in rows], dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else math.nan


def summarize(rows: list, controllers, trajectories) -> list:
    """Per controller and trajectory: the mean over its completed flights."""
    out = []
    for tr in trajectories:
        for c in controllers:
            group = [r for r in rows if r["controller"] == c and r["trajectory"] == tr]
            done = [r for r in group if r.get("ending") == "completed"]
            s = {"controller": c, "trajectory": tr, "flights": len(group), "completed": len(done)}
            use = done or group
            for key in {k for r in use for k in r if k[:3] in ("est", "tru", "ekf", "ove", "lat")}:
                s[key] = _mean(use, key)
            out.append(s)
    return out


def _f3(s, key) -> str:
    return " / ".join(f"{s.get(f'{key}_{ax}', math.nan):.3f}" for ax in AXES)


def table_markdown(summary: list, args) -> str:
    lines = [f"Real PX4 SIH (`{args.px4_dir}`), speed factor {args.speed:g}, `{args.params}`, "
             f"{args.duration:g} s of each trajectory, errors settled (after the params file's settle time), "
             f"m, x / y / z, the mean over the completed flights.  *True*: against SIH's ground truth with the "
             f"EKF's mean offset removed; *EKF*: the estimator's own error (truth - estimate), RMS.",
             "",
             "| trajectory | controller | completed | max vs estimate | RMS vs estimate | true max | true RMS | "
             "EKF RMS | overruns |",
             "|---|---|---|---|---|---|---|---|---|"]
    for s in summary:
        lines.append(f"| {s['trajectory']} | {s['controller']} | {s['completed']}/{s['flights']} | "
                     f"{_f3(s, 'est_max')} | {_f3(s, 'est_rms')} | {_f3(s, 'true_max')} | {_f3(s, 'true_rms')} | "
                     f"{_f3(s, 'ekf_rms')} | {s.get('overrun_pct', math.nan):.2f} % |")
    lines += ["", *checks(summary)]
    return "\n".join(lines) + "\n"


def checks(summary: list) -> list:
    """The bounds issue 24 sets on x and y: c4's true RMS at most 0.6 x the
    autopilot's and at most 1.5 x the EKF's own error RMS."""
    out = []
    by = {(s["controller"], s["trajectory"]): s for s in summary}
    for (c, tr), s in by.items():
        if c.partition(":")[0] != "c4":
            continue
        ap = by.get(("autopilot", tr))
        for ax in "xy":
            t = s.get(f"true_rms_{ax}", math.nan)
            e = s.get(f"ekf_rms_{ax}", math.nan)
            parts = [f"{tr} {ax}: {c} true RMS {t:.3f} m = {t / e:.2f} x the EKF's own error ({e:.3f} m; bound 1.5)"]
            if ap is not None:
                a = ap.get(f"true_rms_{ax}", math.nan)
                parts.append(f"{t / a:.2f} x autopilot's ({a:.3f} m; bound 0.6)")
            out.append("- " + ", ".join(parts))
    return out


_STOP = threading.Event()


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def run(args) -> int:
    from .params import load as load_params
    from .px4sitl import check_build_dir
    if not args.px4_dir:
        raise UsageError("--px4-dir: no PX4 build directory given and PX4_SITL_DIR is not set")
    check_build_dir(args.px4_dir)                 # Px4BuildDirError: one line
    load_params(args.params)                      # ParamError: one line
    out = Path(args.out)
    prepare_out(str(out))
    specs = [FlightSpec(c, tr, n) for tr in args.trajectories for c in args.controllers
             for n in range(1, args.flights + 1)]
    rows: list = []
    t0 = time.monotonic()

    def work(k_spec):
        k, spec = k_spec
        inst = args.instance + k % args.parallel
        return fly_one(spec, args, inst, out)

    # flight k goes to instance (k mod parallel): with one thread per instance,
    # no two flights share an instance at once
    old_term = signal.signal(signal.SIGTERM, _interrupt)
    pool = ThreadPoolExecutor(max_workers=args.parallel)
    try:
        lanes = [[(k, s) for k, s in enumerate(specs) if k % args.parallel == lane] for lane in range(args.parallel)]
        futures = [pool.submit(lambda lane=lane: [work(ks) for ks in lane]) for lane in lanes]
        for f in futures:
            rows += f.result()
    except KeyboardInterrupt:
        _STOP.set()                              # no new flight; the PX4s stopped, their flights end with them
        for px4 in list(_LIVE):
            px4.stop()
        raise
    finally:
        pool.shutdown(wait=True)
        signal.signal(signal.SIGTERM, old_term)
    rows.sort(key=lambda r: r["flight"])
    keys = sorted({k for r in rows for k in r}, key=lambda k: (k not in ("flight", "controller", "trajectory"), k))
    with open(out / "flights.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    summary = summarize(rows, args.controllers, args.trajectories)
    md = table_markdown(summary, args)
    (out / "table.md").write_text(md)
    print(md)
    print(f"{len(rows)} flights in {time.monotonic() - t0:.0f} s; wrote {out / 'table.md'} and {out / 'flights.csv'}")
    bad = [r["flight"] for r in rows if r.get("ending") != "completed"]
    if bad:
        print(f"not completed: {', '.join(bad)}", file=sys.stderr)
    return 0 if not bad else 1

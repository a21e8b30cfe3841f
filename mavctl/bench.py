"""`mavctl bench`: how fast the pieces are, against the issue's targets.

    mavctl bench                   # the full set (a few minutes)
    mavctl bench --short --json -  # CI: every benchmark once, short, JSON on stdout

Each benchmark runs in a fresh Python process, so that its peak memory
(ru_maxrss) is its own:

- controller_step_us: one Cascade.update of c4 (params file's gains), timed
  call by call inside an in-process flight, so its inputs are a flight's;
- physics_step_us: one World.step (RK4 of eq. 1, rotors, sensors), likewise;
- inprocess_flight_60s: mavctl.inprocess.fly, 60 s of the trajectory;
- lockstep_flight_60s: mavctl.mavlink_compare.fly_one against sim-bridge in
  lockstep over loopback UDP (attitude setpoints); the ratio to real time is
  the trajectory's 60 s over the wall time they took (the session's whole
  wall time, with start-up, climb and landing, is session_wall_s);
- sweep_1000x20s: mavctl.sweep over 4 settings (position.K x velocity
  noise) x 250 seeds of 20 s on every
  core (the batched simulator); vehicle_s_per_s is simulated flight seconds
  per wall second.

Benchmarks are not tests: the test suite runs `--short` once to check that
they still run, and checks no timing.  --profile adds each benchmark's top
entries of cProfile (by own time) to its result.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGETS = {   # the figures: (key, field, comparison, value, unit)
    "controller_step_us": ("median", "<=", 50.0, "us"),
    "inprocess_flight_60s": ("realtime_factor", ">=", 100.0, "x"),
    "lockstep_flight_60s": ("realtime_factor", ">=", 20.0, "x"),
    "sweep_1000x20s": ("wall_s", "<", 60.0, "s"),
}
NAMES = ("steps", "inprocess", "lockstep", "sweep")


# ------------------------------------------------------------ helpers (in the child)
def _rss_mb(who=None) -> float:
    import resource
    r = resource.getrusage(resource.RUSAGE_SELF if who is None else who).ru_maxrss
    return r / 1024.0 if sys.platform != "darwin" else r / 2 ** 20


def _stats(us) -> dict:
    import numpy as np
    a = np.asarray(us, dtype=float)
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)), "p10": float(np.percentile(a, 10)),
            "mean": float(np.mean(a)), "n": int(a.size)}


def _profiled(fn, profile: bool, top: int = 8):
    """fn() under cProfile when asked; returns (result, top entries or None)."""
    if not profile:
        return fn(), None
    import cProfile
    import pstats
    pr = cProfile.Profile()
    res = pr.runcall(fn)
    st = pstats.Stats(pr)
    rows = []
    for (file, line, name), (cc, nc, tt, ct, _) in sorted(st.stats.items(), key=lambda kv: -kv[1][2])[:top]:
        rows.append({"function": f"{Path(file).name}:{line}({name})", "calls": nc, "tottime_s": round(tt, 4),
                     "cumtime_s": round(ct, 4)})
    return res, rows


def _bench_steps(params: str, short: bool, profile: bool) -> dict:
    """Controller and physics steps, each call timed, inside a flight."""
    import numpy as np

    from . import inprocess
    from .control.cascade import Cascade, kind
    from .control.reference import make
    from .params import load
    p = load(params)
    seconds = 3.0 if short else 30.0
    ref = make(p.scenario.trajectory, p.scenario.yaw)
    world = inprocess.make_world(p, 1)
    r0 = ref.at(0.0)
    world.place(r0.pos, yaw=0.0, hover=True)
    ctl = Cascade(p.controller, p.vehicle, kind("c4"))
    att, rates = world.attitude_estimate()
    ctl.reset(0.0, r0.pos, att, vel=world.velocity_estimate(), rates=rates)
    n_sub = max(1, int(round(p.scenario.physics_rate / p.scenario.control_rate)))
    ns = time.perf_counter_ns
    c_us, p_us = [], []
    released = []
    events = []              # what the controller was given, to replay it under the profiler

    def run():
        nonlocal released
        for _ in range(int(round(seconds * p.scenario.control_rate))):
            t = world.t
            for smp in released:
                ctl.outer.add_position_sample(smp.t_sample, smp.pos)
                events.append(("sample", smp.t_sample, smp.pos))
            released = []
            a, r = world.attitude_estimate()
            v = world.velocity_estimate()
            rp = ref.at(t)
            t0 = ns()
            U, _, _ = ctl.update(t, rp, a, r, velocity=v)
            c_us.append((ns() - t0) / 1e3)
            events.append(("update", t, rp, a, r, v))
            world.command(U)
            for _ in range(n_sub):
                t0 = ns()
                released += world.step()
                p_us.append((ns() - t0) / 1e3)
    att0, rates0, vel0 = att, rates, world.velocity_estimate()
    run()
    out = {"controller_step_us": _stats(c_us), "physics_step_us": _stats(p_us)}
    for k in out:
        out[k]["peak_rss_mb"] = _rss_mb()
    assert np.all(np.isfinite(world.s))
    if profile:
        # the controller alone: the same inputs again, to a fresh Cascade
        c2 = Cascade(p.controller, p.vehicle, kind("c4"))
        c2.reset(0.0, r0.pos, att0, vel=vel0, rates=rates0)

        def replay():
            for e in events:
                if e[0] == "sample":
                    c2.outer.add_position_sample(e[1], e[2])
                else:
                    c2.update(e[1], e[2], e[3], e[4], velocity=e[5])
        _, out["controller_step_us"]["profile"] = _profiled(replay, True)
        # the physics alone: World.step from a hover
        w2 = inprocess.make_world(p, 1)
        w2.place(r0.pos, yaw=0.0, hover=True)
        w2.command(np.array([0.0, 0.0, 0.0, p.plant.vehicle.mass_kg * p.plant.vehicle.gravity_m_s2]))
        _, out["physics_step_us"]["profile"] = _profiled(lambda: [w2.step() for _ in range(len(p_us))], True)
    return out


def _bench_inprocess(params: str, short: bool, profile: bool) -> dict:
    from . import inprocess
    from .params import load
    p = load(params)
    dur = 2.0 if short else 60.0
    inprocess.fly(p, "c4", None, 0.5, 1)                 # imports and caches warm
    t0 = time.perf_counter()
    _, prof = _profiled(lambda: inprocess.fly(p, "c4", None, dur, 1), profile)
    wall = time.perf_counter() - t0
    out = {"duration_s": dur, "wall_s": wall, "realtime_factor": dur / wall, "peak_rss_mb": _rss_mb()}
    if prof:
        out["profile"] = prof
    return {"inprocess_flight_60s": out}


def _bench_lockstep(params: str, short: bool, profile: bool) -> dict:
    import resource

    from .control_step import SetpointKind
    from .mavlink_compare import fly_one
    dur = 2.0 if short else 60.0
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        (_, res), prof = _profiled(lambda: fly_one(params, "c4", "infinity", dur, 1, Path(d) / "f",
                                                        setpoint=SetpointKind.ATTITUDE), profile)
        total = time.perf_counter() - t0
    if not res.ending.ok:
        raise RuntimeError(f"the lockstep flight did not complete: {res.ending.reason}: {res.ending.detail}")
    out = {"duration_s": dur, "wall_s": res.fly_wall_s, "realtime_factor": dur / res.fly_wall_s,
           "session_wall_s": total, "peak_rss_mb": _rss_mb(), "sim_peak_rss_mb": _rss_mb(resource.RUSAGE_CHILDREN),
           "client_compute_ms_mean": 1e3 * res.loop["compute_s"]["mean"],
           "wall_interval_ms_mean": 1e3 * res.loop["wall_interval_s"]["mean"]}
    if prof:
        out["profile"] = prof
    return {"lockstep_flight_60s": out}


def _bench_sweep(params: str, short: bool, profile: bool) -> dict:
    import resource

    from . import sweep
    if short:       # settled after 1 s, so that 2 s flights have a settled error
        grid, fixed, seeds, dur = {"position.K": [2.2, 2.6]}, {"scenario.settle": 1.0}, list(range(1, 9)), 2.0
    else:
        grid = {"position.K": [2.2, 2.6], "sensors.vel_noise": [0.03, 0.05]}
        fixed, seeds, dur = {}, list(range(1, 251)), 20.0
    workers = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        res, prof = _profiled(lambda: sweep.run(params, grid, fixed, seeds, "c4", None, dur, workers, Path(d) / "s",
                                                progress=False), profile)
        wall = time.perf_counter() - t0
    n = len(res.rows)
    out = {"flights": n, "duration_s": dur, "wall_s": wall, "workers": res.workers,
           "vehicle_s_per_s": n * dur / wall, "diverged": sum(r["diverged"] for r in res.rows),
           "peak_rss_mb": _rss_mb(), "worker_peak_rss_mb": _rss_mb(resource.RUSAGE_CHILDREN)}
    if prof:
        out["profile"] = prof
        out["profile_note"] = "the main process only (the workers fly)"
    return {"sweep_1000x20s": out}


def _child(name: str, params: str, short: bool, profile: bool) -> dict:
    fn = {"steps": _bench_steps, "inprocess": _bench_inprocess, "lockstep": _bench_lockstep,
          "sweep": _bench_sweep}[name]
    return fn(params, short, profile)


# ------------------------------------------------------------ driver
def run(params: str = "params/sitl.toml", short: bool = False, only=NAMES, repeats: int | None = None,
        profile: bool = False, log=None) -> dict:
    """Every benchmark in `only`, each in its own process, `repeats` times
    (the median run is kept, with the spread of the others)."""
    params = str(Path(params).resolve())
    reps = repeats or (1 if short else {"steps": 1, "inprocess": 3, "lockstep": 3, "sweep": 1})
    doc: dict = {}
    for name in only:
        n = reps if isinstance(reps, int) else reps[name]
        results = []
        for _ in range(n):
            if log:
                log(f"bench: {name}{' (short)' if short else ''} ...")
            cmd = [sys.executable, "-m", "mavctl.bench", "--child", name, "--params", params]
            cmd += ["--short"] if short else []
            cmd += ["--profile"] if profile else []
            r = subprocess.run(cmd, capture_output=True, text=True, cwd=str(Path(__file__).resolve().parents[1]))
            if r.returncode != 0:
                raise RuntimeError(f"bench {name} failed: " + (r.stderr.strip().splitlines() or ["?"])[-1])
            results.append(json.loads(r.stdout.strip().splitlines()[-1]))
        for key in results[0]:
            runs = [res[key] for res in results]
            if "wall_s" in runs[0] and len(runs) > 1:
                runs.sort(key=lambda x: x["wall_s"])
                best = dict(runs[len(runs) // 2])
                best["runs"] = len(runs)
                best["wall_s_min"], best["wall_s_max"] = runs[0]["wall_s"], runs[-1]["wall_s"]
                doc[key] = best
            else:
                doc[key] = runs[0]
    try:
        load = os.getloadavg()
    except OSError:
        load = (math.nan,) * 3
    import numpy
    doc["meta"] = {"short": short, "params": params, "cpus": os.cpu_count(), "load_avg": list(load),
                   "python": platform.python_version(), "numpy": numpy.__version__, "machine": platform.machine()}
    return doc


def _verdict(key: str, res: dict, short: bool = False) -> str:
    if key not in TARGETS:
        return ""
    if short:
        return "n/a (short run)"
    field, op, val, unit = TARGETS[key]
    v = res.get(field, math.nan)
    ok = v <= val if op == "<=" else v >= val if op == ">=" else v < val
    return f"{op} {val:g} {unit}: {'met' if ok else 'NOT met'}"


def table(doc: dict) -> str:
    short = doc.get("meta", {}).get("short", False)
    rows = [("benchmark", "median", "spread", "x real time", "peak RSS", "target")]
    for key, label in (("controller_step_us", "controller step (c4 Cascade.update)"),
                       ("physics_step_us", "physics step (World.step)")):
        if key in doc:
            r = doc[key]
            rows.append((label, f"{r['median']:.1f} us", f"p10 {r['p10']:.1f} / p90 {r['p90']:.1f} us", "",
                         f"{r['peak_rss_mb']:.0f} MB", _verdict(key, r, short)))
    for key, label in (("inprocess_flight_60s", "in-process flight"), ("lockstep_flight_60s", "lockstep flight")):
        if key in doc:
            r = doc[key]
            spread = (f"{r['wall_s_min']:.2f}-{r['wall_s_max']:.2f} s over {r['runs']}" if "runs" in r else "1 run")
            extra = f" (session {r['session_wall_s']:.1f} s)" if "session_wall_s" in r else ""
            rows.append((f"{label} {r['duration_s']:g} s", f"{r['wall_s']:.2f} s{extra}", spread,
                         f"{r['realtime_factor']:.1f}x", f"{r['peak_rss_mb']:.0f} MB", _verdict(key, r, short)))
    if "sweep_1000x20s" in doc:
        r = doc["sweep_1000x20s"]
        rows.append((f"sweep {r['flights']} x {r['duration_s']:g} s ({r['workers']} workers)", f"{r['wall_s']:.1f} s",
                     "1 run", f"{r['vehicle_s_per_s']:.0f}x (vehicle-s/s)",
                     f"{r['peak_rss_mb']:.0f} + {r['worker_peak_rss_mb']:.0f} MB", _verdict("sweep_1000x20s", r, short)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    m = doc.get("meta", {})
    lines.append(f"\n{m.get('cpus')} cores, load average {', '.join(f'{x:.1f}' for x in m.get('load_avg', []))}"
                 f"{' (short run: durations cut, figures not comparable with the targets)' if m.get('short') else ''}")
    for key, r in doc.items():
        if isinstance(r, dict) and r.get("profile"):
            lines.append(f"\nprofile of {key} (top by own time):")
            lines += [f"  {e['tottime_s']:8.3f} s  {e['calls']:>8}  {e['function']}" for e in r["profile"]]
    return "\n".join(lines)


def _cmd(args) -> int:
    from .cli import UsageError
    only = tuple(args.only.split(",")) if args.only else NAMES
    bad = [n for n in only if n not in NAMES]
    if bad:
        raise UsageError(f"--only {args.only!r}: choose from {', '.join(NAMES)}")
    doc = run(args.params, args.short, only, args.repeats, args.profile,
              log=lambda s: print(s, file=sys.stderr, flush=True))
    if args.json == "-":
        print(json.dumps(doc, indent=2))
        return 0
    print(table(doc))
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
        print(f"\nwrote {args.json}")
    return 0


def add_commands(sub) -> None:
    b = sub.add_parser("bench", help="benchmarks: controller and physics steps, flights, a sweep; peak memory",
                       description=__doc__.splitlines()[0])
    b.add_argument("--params", default="params/sitl.toml")
    b.add_argument("--short", action="store_true", help="each benchmark once and short (CI: that they run)")
    b.add_argument("--json", nargs="?", const="-", default=None, metavar="FILE",
                   help="write the results as JSON to FILE (- or no FILE: on stdout instead of the table)")
    b.add_argument("--only", default=None, help=f"a comma-separated subset of {','.join(NAMES)}")
    b.add_argument("--repeats", type=int, default=None, help="runs of each benchmark (default: 3 in-process flights)")
    b.add_argument("--profile", action="store_true", help="add each benchmark's top cProfile entries")
    b.set_defaults(func=_cmd)


def _child_main(argv=None) -> int:
    import argparse
    p = argparse.ArgumentParser(prog="python -m mavctl.bench")
    p.add_argument("--child", required=True, choices=NAMES)
    p.add_argument("--params", required=True)
    p.add_argument("--short", action="store_true")
    p.add_argument("--profile", action="store_true")
    a = p.parse_args(argv)
    print(json.dumps(_child(a.child, a.params, a.short, a.profile)))
    return 0


if __name__ == "__main__":
    sys.exit(_child_main())

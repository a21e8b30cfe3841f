"""Benchmark of `mavctl fly` against the built-in simulator.

    python benchmarks/bench_fly.py [--duration 60] [--rate 100]

1. lockstep: wall time of a 60 s infinity flight (c4, attitude setpoints);
2. real time: the same flight paced by the vehicle's clock, reporting the
   control loop's rate on the wall clock, its jitter and its overruns.
Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mavctl.fly import Flight, FlightConfig, SetpointKind  # noqa: E402
from mavctl.mavlink import simulator  # noqa: E402


def run(lockstep: bool, duration: float, rate: float, setpoint: str, out: Path) -> dict:
    with simulator.start("params/paper.toml", seed=1, lockstep=lockstep, log_path=out / "sim.log") as sim:
        f = Flight(FlightConfig(connect=sim.connect, duration_s=duration, rate_hz=rate,
                                setpoint=SetpointKind(setpoint), out=str(out), report=False))
        res = f.run()
    lp = res.loop
    return {"mode": "lockstep" if lockstep else "real time", "setpoint": setpoint, "ending": res.ending.reason,
            "trajectory_wall_s": round(res.fly_wall_s, 2), "session_wall_s": round(res.wall_s, 2),
            "steps": lp["steps"], "overruns": lp["overruns"], "overrun_pct": round(lp["overrun_pct"], 3),
            "vehicle_time_late_max_ms": round(lp["late_s"]["max"] * 1e3, 3),
            "compute_mean_ms": round(lp["compute_s"]["mean"] * 1e3, 3),
            "compute_p99_ms": round(lp["compute_s"]["p99"] * 1e3, 3),
            "compute_over_period": lp["compute_over_period"],
            "wall_rate_hz": round(lp["wall_rate_hz"], 2),
            "wall_interval_std_ms": round(lp["wall_interval_s"]["std"] * 1e3, 3),
            "wall_interval_max_ms": round(lp["wall_interval_s"]["max"] * 1e3, 3)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--skip-realtime", action="store_true")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        runs = [("lockstep", True, "attitude"), ("lockstep-torque", True, "torque")]
        if not a.skip_realtime:
            runs.append(("realtime", False, "attitude"))
        for name, lockstep, sp in runs:
            out = Path(tmp) / name
            out.mkdir()
            print(json.dumps(run(lockstep, a.duration, a.rate, sp, out)), flush=True)


if __name__ == "__main__":
    main()

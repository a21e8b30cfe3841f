"""`mavctl compare --over-mavlink`: controllers c1-c4 flown one after another
against the built-in simulator in lockstep, with the same seed, each with
torque setpoints so that the client runs each controller's own inner law
(with attitude setpoints the vehicle's inner loop would be the same for all).
The metrics document has the schema of the in-process comparison."""

from __future__ import annotations

import json
import logging
from pathlib import Path

from . import metrics, plots, report
from .compare import CONTROLLERS
from .fly import Flight, FlightConfig, SetpointKind
from .mavlink import simulator
from .params import load as load_params

log = logging.getLogger("mavctl.compare")


class OverMavlinkError(RuntimeError):
    """A flight of the comparison did not complete; str() says which and why."""


def fly_one(params_path: str, controller: str, trajectory: str, duration: float, seed: int, out: Path,
            setpoint: SetpointKind = SetpointKind.TORQUE, rate_hz: float = 100.0, settle: float | None = None,
            delay_observer: bool = True, sim_args=()):
    """One lockstep flight against a fresh simulator (started with sim_args
    besides); returns (Flight, FlightResult)."""
    out.mkdir(parents=True, exist_ok=True)
    with simulator.start(params_path, seed=seed, lockstep=True, extra=sim_args,
                         log_path=out / "sim_bridge.log") as sim:
        cfg = FlightConfig(connect=sim.connect, params_path=params_path, trajectory=trajectory,
                           controller=controller, duration_s=duration, rate_hz=rate_hz, setpoint=setpoint,
                           delay_observer=delay_observer, out=str(out), seed=seed, settle_s=settle, report=False,
                           force=True, spin_s=simulator.LOCKSTEP_SPIN_S)
        flight = Flight(cfg)
        res = flight.run()
    return flight, res


def run_over_mavlink(args) -> dict:
    load_params(args.params)                       # a bad file fails here, in one line
    base = Path(args.out) if args.out else Path("out/compare-mavlink")
    logs, per = {}, {}
    loops = {}
    for c in CONTROLLERS:
        flight, res = fly_one(args.params, c, args.trajectory, args.duration, args.seed, base / c,
                              settle=args.settle)
        if not res.ending.ok:
            raise OverMavlinkError(f"{c}: the flight ended early: {res.ending.reason} ({res.ending.detail})")
        data = report.read_csv(base / c / "flight.csv")
        log_c = report.flight_log(data, c, args.trajectory, args.seed)
        logs[c] = log_c
        per[c] = metrics.compute(log_c, args.settle)
        loops[c] = {"wall_s": res.wall_s, "fly_wall_s": res.fly_wall_s, "overruns": res.loop["overruns"]}
        log.info("%s: %.1f s wall", c, res.wall_s)
    doc = metrics.document(args.trajectory, args.duration, args.seed, args.settle, per,
                           errors_against="ground truth" if all(lg.truth for lg in logs.values())
                           else "best estimate", mode="over-mavlink", setpoint="torque", lockstep=True,
                           runs=loops)
    if args.out:
        base.mkdir(parents=True, exist_ok=True)
        (base / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
        plots.all_figures(logs, base, settle=args.settle)
    return doc

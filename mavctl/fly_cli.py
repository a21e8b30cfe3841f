"""Subcommands `fly`, `report` and `demo` of the mavctl command line."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path

from .control.reference import BUILTIN

DEMO_PORT = 14541


def _target(text: str):
    try:
        a, b = text.split(",") if "," in text else text.split("/")
        return int(a), int(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected SYSTEM,COMPONENT, e.g. 1,1") from None


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be positive")
    return v


def _flight_args(p: argparse.ArgumentParser, demo: bool = False) -> None:
    if not demo:
        p.add_argument("--connect", default="udp:127.0.0.1:14550",
                       help="udp:PORT (listen on all addresses), udp:HOST:PORT, udpin:HOST:PORT, udpout:HOST:PORT, "
                            "tcp:HOST:PORT, udpin://HOST:PORT, serial:///dev/ttyX:BAUD or /dev/ttyX,BAUD "
                            "(default udp:127.0.0.1:14550, where PX4 SITL and sim-bridge send)")
        p.add_argument("--target", type=_target, default=None, help="SYSTEM,COMPONENT (default: from the heartbeat)")
        p.add_argument("--timeout", type=_positive, default=10.0, help="s to wait for the first heartbeat")
    p.add_argument("--params", default="params/paper.toml")
    p.add_argument("--trajectory", default="infinity",
                   help=f"{', '.join(BUILTIN)} or a CSV of t, x, y, z, psi (paper frame)")
    p.add_argument("--controller", default="c4", choices=("c1", "c2", "c3", "c4"))
    p.add_argument("--duration", type=_positive, default=60.0, help="s of trajectory")
    p.add_argument("--rate", type=_positive, default=100.0, help="control rate, Hz")
    p.add_argument("--setpoint", default="attitude", choices=("attitude", "torque"))
    p.add_argument("--no-delay-observer", action="store_true",
                   help="feed the raw delayed positions into the position law (baseline)")
    p.add_argument("--link-timeout", type=_positive, default=3.0, help="s without heartbeat = link lost")
    p.add_argument("--prestream", type=float, default=1.0, help="s of setpoints before OFFBOARD")
    p.add_argument("--settle", type=float, default=None, help="s left out of max_abs_error_settled")
    p.add_argument("--out", default="out/demo" if demo else "out/fly", help="directory for logs and report")
    p.add_argument("--no-report", action="store_true")
    p.add_argument("-v", "--verbose", action="store_true")


def _config(args, connect: str, seed=None):
    from .fly import FlightConfig, SetpointKind
    return FlightConfig(
        connect=connect, params_path=args.params, trajectory=args.trajectory, controller=args.controller,
        duration_s=args.duration, rate_hz=args.rate, setpoint=SetpointKind(args.setpoint),
        delay_observer=not args.no_delay_observer, out=args.out,
        timeout_s=getattr(args, "timeout", 10.0), target=getattr(args, "target", None),
        link_timeout_s=args.link_timeout, prestream_s=args.prestream, settle_s=args.settle,
        seed=seed, report=not args.no_report)


def _logging(args) -> None:
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)


class _Signals:
    """SIGINT/SIGTERM ask the flight to end safely; a second one exits at once."""

    def __init__(self, flight):
        self.flight = flight
        self.count = 0

    def __enter__(self):
        self.old = {s: signal.signal(s, self._on) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def _on(self, signum, frame):
        self.count += 1
        if self.count > 1:
            raise KeyboardInterrupt
        name = "SIGINT (Ctrl-C)" if signum == signal.SIGINT else "SIGTERM"
        print(f"mavctl: {name}: ending the flight (Hold, then Land)", file=sys.stderr)
        self.flight.request_stop(name)

    def __exit__(self, *exc):
        for s, h in self.old.items():
            signal.signal(s, h)


def run_flight(cfg) -> int:
    from . import report
    from .fly import Flight
    flight = Flight(cfg)
    with _Signals(flight):
        res = flight.run()
    e = res.ending
    print(f"flight ended: {e.reason}{' (' + e.detail + ')' if e.detail else ''}; "
          f"{', '.join(e.actions) or 'no action'}")
    for r in e.refused:
        print(f"  refused: {r['command']}: {r['result']}{' - ' + r['reason'] if r.get('reason') else ''}")
    lp = res.loop
    print(f"control loop: {lp['steps']} steps at {cfg.rate_hz:g} Hz, {lp['overruns']} overruns "
          f"({lp['overrun_pct']:.2f} %), late max {lp['late_s']['max'] * 1e3:.2f} ms, "
          f"wall {res.wall_s:.1f} s")
    if res.out is not None and cfg.report and flight.rows:
        try:
            doc = report.build(res.out)
        except report.ReportError as err:
            print(f"mavctl: no report: {err}", file=sys.stderr)
        else:
            m = doc["controllers"][flight.kind.name]["max_abs_error_settled"]
            print(f"max |e| after {doc['settle_s']:g} s ({doc['errors_against']}): "
                  f"x {m['x']:.4f} m, y {m['y']:.4f} m, z {m['z']:.4f} m")
            print(f"report: {res.out / 'report.md'}")
    return res.exit_code


def _fly(args) -> int:
    _logging(args)
    return run_flight(_config(args, args.connect))


def _report(args) -> int:
    from . import metrics, report
    doc = report.build(Path(args.dir), figures=not args.no_figures)
    print(metrics.summary(doc))
    print(f"\nerrors against {doc['errors_against']}; wrote {Path(args.dir) / 'metrics.json'}, "
          f"{Path(args.dir) / 'report.md'}")
    return 0


def _demo(args) -> int:
    from .mavlink import simulator
    _logging(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with simulator.start(args.params, port=args.port, seed=args.seed, lockstep=not args.real_time,
                         log_path=out / "sim_bridge.log") as sim:
        code = run_flight(_config(args, sim.connect, seed=args.seed))
    print(f"demo done: {out.resolve()} (report.md, metrics.json, figures, flight.tlog, flight.csv)")
    return code


def add_commands(sub) -> None:
    f = sub.add_parser("fly", help="fly a trajectory with a controller over MAVLink")
    _flight_args(f)
    f.set_defaults(func=_fly)

    r = sub.add_parser("report", help="rebuild metrics.json, report.md and figures from a flight's logs")
    r.add_argument("dir")
    r.add_argument("--no-figures", action="store_true")
    r.set_defaults(func=_report)

    d = sub.add_parser("demo", help="start the built-in simulator and fly the paper's infinity with c4")
    _flight_args(d, demo=True)
    d.add_argument("--port", type=int, default=DEMO_PORT, help="UDP port the client listens on")
    d.add_argument("--seed", type=int, default=1)
    d.add_argument("--real-time", action="store_true", help="run the simulator in real time, not lockstep")
    d.set_defaults(func=_demo)

"""The `mavctl` command line.

Bad input (a parameter file, a connection string, an argument) ends with one
line on stderr naming what was wrong and exit status 2, never a traceback;
argparse's own errors are one line too (no usage block).  A run that was set
up correctly but failed (a comparison flight that diverged or ended early, an
I/O error while writing results) ends with one line and exit status 1.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import fly_cli
from .fly_cli import DAY_S, UsageError, prepare_out, seconds, seed_arg

__all__ = ["UsageError", "OneLineParser", "build_parser", "main"]


class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors are one line on stderr, naming the option, exit 2.
    Subparsers made by add_subparsers() are of the same class."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {_one_line(message)}\n")


def _one_line(message) -> str:
    return " ".join(str(message).split())


def _compare(args) -> int:
    from .params import load as load_params

    load_params(args.params)                 # a bad file fails first, in one line
    if args.out:
        prepare_out(args.out)                # before minutes of flying, not after
    from . import compare, metrics
    if args.seeds:                           # many seeds: the sweep's machinery (mavctl.sweep)
        from . import sweep
        from .study_cli import parse_seeds
        res = sweep.compare_seeds(args.params, compare.CONTROLLERS, args.trajectory, args.duration,
                                  parse_seeds(args.seeds), out=args.out or "out/compare-seeds")
        print(sweep.summary_table(res.summary))
        print(f"\n{len(res.rows)} flights; wrote {res.out / 'flights.csv'} and {res.out / 'summary.csv'}")
        return 0
    if args.over_mavlink:
        from .mavlink_compare import run_over_mavlink   # the MAVLink edge, imported only here
        doc = run_over_mavlink(args)
    else:
        doc = compare.run(args.params, args.trajectory, args.duration, args.seed, args.out, args.settle)
    print(metrics.summary(doc))
    if args.out:
        print(f"\nwrote {Path(args.out) / 'metrics.json'} and figures in {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="mavctl", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)

    c = sub.add_parser("compare", help="fly controllers c1-c4 on the paper's scenario and compare them")
    c.add_argument("--params", default="params/paper.toml")
    c.add_argument("--trajectory", default="infinity", choices=("circle", "infinity", "hover", "step"))
    c.add_argument("--duration", type=seconds(DAY_S), default=60.0, help="s (at most 24 h)")
    c.add_argument("--seed", type=seed_arg, default=1)
    c.add_argument("--settle", type=seconds(DAY_S, allow_zero=True), default=5.0,
                   help="s left out of max_abs_error_settled")
    c.add_argument("--out", default=None, help="directory for metrics.json and figures")
    c.add_argument("--seeds", default=None, metavar="N-M",
                   help="fly every controller over these seeds (the sweep's machinery; tables, not figures)")
    c.add_argument("--over-mavlink", action="store_true",
                   help="fly them one after another against the built-in simulator in lockstep")
    c.set_defaults(func=_compare)

    fly_cli.add_commands(sub)
    from . import study_cli
    study_cli.add_commands(sub)
    from . import params_cli
    params_cli.add_commands(sub)
    from . import bench, sweep, tune
    bench.add_commands(sub)
    sweep.add_commands(sub)
    tune.add_commands(sub)
    from . import px4_cli
    px4_cli.add_commands(sub)
    from . import conformance
    conformance.add_commands(sub)

    from . import relay
    r = sub.add_parser("relay", allow_abbrev=False,
                       help="a fault-injecting UDP relay between a MAVLink client and a vehicle",
                       description=relay.__doc__.splitlines()[0])
    relay.add_arguments(r)
    relay.one_line_errors(r)
    r.set_defaults(func=relay.run)
    return p


def _loaded(*names: str) -> tuple:
    """Exception classes `module:Class`, of the modules already imported only (an
    exception of a module never imported cannot have been raised, and importing
    pymavlink or matplotlib just to print an error line would be slow)."""
    out = []
    for name in names:
        mod, cls = name.split(":")
        m = sys.modules.get(f"mavctl.{mod}")
        if m is not None and hasattr(m, cls):
            out.append(getattr(m, cls))
    return tuple(out)


def _input_errors() -> tuple:
    """Bad input: a parameter file, and the MAVLink edge's user-facing errors
    (bad --connect, no heartbeat, ...); exit status 2."""
    return (UsageError,) + _loaded(
        "params:ParamError", "mavlink.errors:ConnectionStringError", "mavlink.errors:LinkError",
        "mavlink.errors:NoHeartbeat", "fly:FlightConfigError", "report:ReportError",
        "mavlink.simulator:SimulatorError", "px4sitl:Px4BuildDirError")


def _run_failures() -> tuple:
    """A run that was set up correctly but did not succeed (exit status 1)."""
    return _loaded("compare:CompareError", "mavlink_compare:OverMavlinkError", "px4sitl:Px4SitlError",
                   "conformance:ConformanceError")


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("mavctl: interrupted", file=sys.stderr)
        return 130
    except Exception as e:
        if isinstance(e, _input_errors()):
            print(f"mavctl: {_one_line(e)}", file=sys.stderr)
            return 2
        if isinstance(e, _run_failures()):
            print(f"mavctl: {_one_line(e)}", file=sys.stderr)
            return 1
        if isinstance(e, OSError):           # e.g. the disk filled up while writing results
            where = f"{e.filename}: " if e.filename else ""
            print(f"mavctl: {where}{_one_line(e.strerror or e)}", file=sys.stderr)
            return 1
        raise


if __name__ == "__main__":
    sys.exit(main())

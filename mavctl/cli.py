"""The `mavctl` command line.

Bad input (a parameter file, a connection string, an argument) ends with one
line on stderr naming what was wrong and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .params import ParamError


class UsageError(Exception):
    """A user mistake; str() is the line to print."""


def _compare(args) -> int:
    from . import compare, metrics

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
    p = argparse.ArgumentParser(prog="mavctl", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)

    c = sub.add_parser("compare", help="fly controllers c1-c4 on the paper's scenario and compare them")
    c.add_argument("--params", default="params/paper.toml")
    c.add_argument("--trajectory", default="infinity", choices=("circle", "infinity", "hover", "step"))
    c.add_argument("--duration", type=float, default=60.0, help="s")
    c.add_argument("--seed", type=int, default=1)
    c.add_argument("--settle", type=float, default=5.0, help="s left out of max_abs_error_settled")
    c.add_argument("--out", default=None, help="directory for metrics.json and figures")
    c.add_argument("--over-mavlink", action="store_true",
                   help="fly them one after another against the built-in simulator in lockstep")
    c.set_defaults(func=_compare)

    from . import fly_cli
    fly_cli.add_commands(sub)
    return p


def _edge_errors() -> tuple:
    """The MAVLink edge's user-facing errors (bad --connect, no heartbeat, ...)."""
    from .fly import FlightConfigError
    from .mavlink.errors import ConnectionStringError, LinkError, NoHeartbeat
    from .mavlink.simulator import SimulatorError
    from .report import ReportError
    return (ConnectionStringError, LinkError, NoHeartbeat, FlightConfigError, ReportError, SimulatorError)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ParamError, UsageError, *_edge_errors()) as e:
        print(f"mavctl: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mavctl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

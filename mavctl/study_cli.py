"""`mavctl seeds`, `mavctl robustness`, `mavctl floor` and `mavctl oracle`:
the long studies (mavctl.study, mavctl.floor) as commands whose tables the
README quotes."""

from __future__ import annotations

import json
from pathlib import Path


def parse_seeds(text: str) -> list[int]:
    """"1-10", "1,3,5" or "4" -> seeds."""
    from .cli import UsageError
    out = []
    try:
        for part in text.split(","):
            a, _, b = part.partition("-")
            lo, hi = int(a), int(b) if b else int(a)
            if hi < lo or lo < 0 or hi - lo > 100000:
                raise ValueError
            out += range(lo, hi + 1)
    except ValueError:
        raise UsageError(f"--seeds {text!r}: give N, N-M or a comma-separated list of them") from None
    return out


def _names(text: str, allowed, what: str) -> list[str]:
    from .cli import UsageError
    names = [n for n in text.split(",") if n]
    bad = [n for n in names if n not in allowed]
    if bad or not names:
        raise UsageError(f"--{what} {text!r}: choose from {', '.join(allowed)}")
    return names


def _one(text: str, allowed, what: str) -> str:
    from .cli import UsageError
    if text not in allowed:
        raise UsageError(f"--{what} {text!r}: choose one of {', '.join(allowed)}")
    return text


def _write(out: str | None, name: str, doc: dict, table: str) -> None:
    print(table)
    if out:
        d = Path(out)
        d.mkdir(parents=True, exist_ok=True)
        (d / f"{name}.json").write_text(json.dumps(doc, indent=2) + "\n")
        (d / f"{name}.md").write_text(table + "\n")
        print(f"\nwrote {d / (name + '.json')} and {d / (name + '.md')}")


def _seeds(args) -> int:
    from . import study
    from .control.cascade import KINDS
    doc = study.seeds_study(args.params, _names(args.controllers, tuple(KINDS), "controllers"),
                            _names(args.trajectories, ("circle", "infinity", "hover", "step"), "trajectories"),
                            parse_seeds(args.seeds), args.duration, args.workers)
    _write(args.out, "seeds", doc, study.seeds_table(doc))
    return 1 if any(r["diverged"] for r in doc["rows"] if r["controller"] == "c4") else 0


def _robustness(args) -> int:
    from . import study
    doc = study.robustness(args.params, args.controller, args.trajectory, parse_seeds(args.seeds), args.duration,
                           quick=args.quick, workers=args.workers, setpoint=args.setpoint)
    _write(args.out, "robustness", doc, study.robustness_table(doc))
    return 0


def _floor(args) -> int:
    from . import floor
    from .params import load
    doc = floor.study(load(args.params), flights=args.flights)
    _write(args.out, "floor", doc, floor.table(doc))
    return 0


def _oracle(args) -> int:
    from . import study
    from .cli import UsageError
    from .control.cascade import KINDS
    from .params import load
    controller = _one(args.controller, tuple(KINDS), "controller")
    trajectory = _one(args.trajectory, ("circle", "infinity", "hover", "step"), "trajectory")
    settle = load(args.params).scenario.settle
    if args.duration is not None and not args.duration > settle + 1.0:
        raise UsageError(f"--duration {args.duration:g}: give more than {settle + 1.0:g} s (the params file's "
                         f"scenario.settle of {settle:g} s, and a second of settled flight)")
    doc = study.oracle_study(args.params, controller, trajectory, parse_seeds(args.seeds), args.duration,
                             args.workers)
    _write(args.out, "oracle", doc, study.oracle_table(doc))
    return 0


def add_commands(sub) -> None:
    s = sub.add_parser("seeds", help="controllers x trajectories x seeds in process: mean settled errors")
    s.add_argument("--params", default="params/sitl.toml")
    s.add_argument("--controllers", default="c1,c2,c3,c4,px4")
    s.add_argument("--trajectories", default="infinity,circle")
    s.add_argument("--seeds", default="1-10")
    s.add_argument("--duration", type=float, default=None, help="s (default: the params file's)")
    s.add_argument("--workers", type=int, default=2)
    s.add_argument("--out", default=None)
    s.set_defaults(func=_seeds)

    r = sub.add_parser("robustness", help="c4's settled error over noise, latency, mass and delay kinds")
    r.add_argument("--params", default="params/sitl.toml")
    r.add_argument("--controller", default="c4")
    r.add_argument("--trajectory", default="infinity")
    r.add_argument("--seeds", default="1-3")
    r.add_argument("--duration", type=float, default=None)
    r.add_argument("--setpoint", choices=("attitude", "torque"), default="attitude",
                   help="setpoints of the flights over MAVLink (the latency rows)")
    r.add_argument("--quick", action="store_true", help="fewer conditions (the test's short version)")
    r.add_argument("--workers", type=int, default=2)
    r.add_argument("--out", default=None)
    r.set_defaults(func=_robustness)

    f = sub.add_parser("floor", help="the least settled error any linear controller could reach with "
                                     "a params file's sensors and airframe (LQG)")
    f.add_argument("--params", default="params/sitl.toml")
    f.add_argument("--flights", type=int, default=0, metavar="N",
                   help="also fly the LQG loop N times (seeds 1-N) with the world's GPS ages, each fix fused "
                        "as it arrives (about 1.5 s per flight and row)")
    f.add_argument("--out", default=None)
    f.set_defaults(func=_floor)

    o = sub.add_parser("oracle", help="what limits a controller: the same flights with the position law given "
                                      "the true velocity, position or both instead of the estimates")
    o.add_argument("--params", default="params/sitl.toml")
    o.add_argument("--controller", default="c4")
    o.add_argument("--trajectory", default="infinity")
    o.add_argument("--seeds", default="1-10")
    o.add_argument("--duration", type=float, default=None, help="s (default: the params file's)")
    o.add_argument("--workers", type=int, default=2)
    o.add_argument("--out", default=None)
    o.set_defaults(func=_oracle)

"""Subcommands `fly`, `report` and `demo` of the mavctl command line.

Every argument is checked before anything connects or starts: numbers are
finite and within the bounds below, the parameter file, the trajectory and the
connection string are read and checked, and `--out` is created (or found to
be a writable directory).  A bad one raises UsageError / ParamError /
FlightConfigError, which `mavctl` prints as one line with exit status 2.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
from pathlib import Path

from .control.reference import BUILTIN

DAY_S = 86400.0                 # longest flight or settle time accepted
MAX_WAIT_S = 3600.0             # longest --timeout / --link-timeout
MAX_PRESTREAM_S = 60.0
RATE_HZ = (1.0, 1000.0)         # --rate
MAX_ABS_TRAJECTORY = 1e6        # largest |value| in a trajectory CSV (m, rad, s)
MAX_TRAJECTORY_BYTES = 256 << 20
SEED_MAX = 2 ** 63 - 1


class UsageError(Exception):
    """A user mistake; str() is the line to print (`mavctl` exits with status 2)."""


def number(lo: float, hi: float, unit: str = "", lo_open: bool = False):
    """An argparse type: a finite number in [lo, hi], or (lo, hi] with lo_open."""
    interval = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]{' ' + unit if unit else ''}"

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number (must be in {interval})")
        if v < lo or (lo_open and v == lo) or v > hi:
            raise argparse.ArgumentTypeError(f"{text!r} is out of range (must be in {interval})")
        return v
    parse.__name__ = "number"
    return parse


def integer(lo: int, hi: int, what: str = "an integer"):
    """An argparse type: an integer in [lo, hi]."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{text!r} is out of range (must be in [{lo}, {hi}])")
        return v
    parse.__name__ = "integer"
    return parse


def seconds(hi: float, allow_zero: bool = False):
    return number(0.0, hi, "s", lo_open=not allow_zero)


seed_arg = integer(0, SEED_MAX)
port_arg = integer(1, 65535, "a port number")


def _target(text: str):
    try:
        a, b = text.split(",") if "," in text else text.split("/")
        sysid, compid = int(a), int(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected SYSTEM,COMPONENT, e.g. 1,1") from None
    if not (0 <= sysid <= 255 and 0 <= compid <= 255):
        raise argparse.ArgumentTypeError(f"{text!r}: SYSTEM and COMPONENT must be in [0, 255]")
    return sysid, compid


def prepare_out(path, option: str = "--out") -> Path:
    """Create the output directory (or check an existing one is writable)."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"{option} {path}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"{option} {path}: cannot create the directory: {e.strerror or e}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {path}: the directory is not writable")
    return out


def check_trajectory(spec: str, yaw: float = 0.0) -> None:
    """A trajectory CSV is a readable UTF-8 text file of sane finite numbers."""
    if spec in BUILTIN:
        return
    path = Path(spec)
    if path.is_dir():
        raise UsageError(f"--trajectory {spec}: is a directory, not a CSV file")
    if path.exists():
        if not path.is_file():
            raise UsageError(f"--trajectory {spec}: not a regular file")
        try:
            if path.stat().st_size > MAX_TRAJECTORY_BYTES:
                raise UsageError(f"--trajectory {spec}: larger than {MAX_TRAJECTORY_BYTES >> 20} MiB")
            data = path.read_bytes()
        except OSError as e:
            raise UsageError(f"--trajectory {spec}: cannot read: {e.strerror or e}") from None
        try:
            data.decode("utf-8")
        except UnicodeDecodeError:
            raise UsageError(f"--trajectory {spec}: not a text file (not UTF-8)") from None
        if b"\0" in data:
            raise UsageError(f"--trajectory {spec}: not a text file (contains NUL bytes)")
    import numpy as np
    from .fly import load_trajectory
    ref = load_trajectory(spec, yaw)             # FlightConfigError: one line
    for name in ("t", "p", "psi"):               # the columns of a Table
        a = getattr(ref, name, None)
        if a is not None and np.size(a):
            big = float(np.max(np.abs(a)))
            if not big <= MAX_ABS_TRAJECTORY:
                raise UsageError(f"--trajectory {spec}: values must be within +-{MAX_ABS_TRAJECTORY:g} "
                                 f"(got {big:g})")


def check_flight(args, connect: str | None = None) -> None:
    """Everything a flight needs, checked before anything connects or starts."""
    from .params import load as load_params
    params = load_params(args.params)            # ParamError: one line
    check_trajectory(args.trajectory, params.scenario.yaw)
    if getattr(args, "signing_key", None):
        from .fly import read_signing_key
        read_signing_key(args.signing_key)       # FlightConfigError: one line, before the simulator starts
    if connect is not None:
        from .mavlink import connstr
        connstr.parse(connect)                   # ConnectionStringError: one line
    if getattr(args, "truth", None):
        from .mavlink import connstr
        try:
            connstr.parse(args.truth)
        except ValueError as e:
            raise UsageError(f"--truth: {e}") from None
    if args.out:
        prepare_out(args.out)


def _flight_args(p: argparse.ArgumentParser, demo: bool = False) -> None:
    if not demo:
        p.add_argument("--connect", default="udp:127.0.0.1:14550",
                       help="udp:PORT (listen on all addresses), udp:HOST:PORT, udpin:HOST:PORT, udpout:HOST:PORT, "
                            "tcp:HOST:PORT, udpin://HOST:PORT, serial:///dev/ttyX:BAUD or /dev/ttyX,BAUD "
                            "(default udp:127.0.0.1:14550, where PX4 SITL and sim-bridge send)")
        p.add_argument("--target", type=_target, default=None, help="SYSTEM,COMPONENT (default: from the heartbeat)")
        p.add_argument("--timeout", type=seconds(MAX_WAIT_S), default=10.0, help="s to wait for the first heartbeat")
        p.add_argument("--truth", default=None, metavar="CONNECT",
                       help="a simulator's ground-truth link, e.g. PX4 SIH's HIL_STATE_QUATERNION on "
                            "udpin:127.0.0.1:19410 (instance N: 19410+N); the report then gives the true errors "
                            "beside those against the estimate, and the estimator's own error")
        p.add_argument("--ready-timeout", type=seconds(MAX_WAIT_S), default=60.0,
                       help="s of vehicle time to keep asking while it answers OFFBOARD or arming with "
                            "TEMPORARILY_REJECTED (PX4 until EKF2 has converged)")
    # the demo flies the realistic vehicle; the paper's ideal world is --params params/paper.toml
    p.add_argument("--params", default="params/sitl.toml" if demo else "params/paper.toml")
    p.add_argument("--trajectory", default="infinity",
                   help=f"{', '.join(BUILTIN)} or a CSV of t, x, y, z, psi (paper frame)")
    p.add_argument("--controller", default="c4", choices=("c1", "c2", "c3", "c4", "px4", "autopilot"),
                   help="c1-c4: the paper's controllers; px4: our emulation of PX4's position control; "
                        "autopilot: the vehicle's own position controller, given position, velocity, "
                        "acceleration and yaw in SET_POSITION_TARGET_LOCAL_NED")
    p.add_argument("--duration", type=seconds(DAY_S), default=60.0, help="s of trajectory (at most 24 h)")
    p.add_argument("--rate", type=number(*RATE_HZ, "Hz"), default=100.0, help="control rate, Hz (1-1000)")
    p.add_argument("--setpoint", default="attitude", choices=("attitude", "torque"))
    p.add_argument("--position-source", default="local", choices=("local", "gps_raw", "external"),
                   help="where the late positions come from: local = LOCAL_POSITION_NED (sim-bridge's paper "
                        "mode); gps_raw = GPS_RAW_INT, its stamp minus the vehicle's EKF2_GPS_DELAY (a real PX4, "
                        "or sim-bridge --estimator px4, whose LOCAL_POSITION_NED is current); external = "
                        "VISION_POSITION_ESTIMATE or a non-autopilot component's ODOMETRY on the vehicle's link, "
                        "stamped in vehicle time (a motion-capture bridge)")
    p.add_argument("--no-delay-observer", action="store_true",
                   help="feed the raw delayed positions into the position law (baseline)")
    p.add_argument("--link-timeout", type=seconds(MAX_WAIT_S), default=3.0, help="s without heartbeat = link lost")
    p.add_argument("--silent-wait", type=seconds(MAX_WAIT_S), default=10.0,
                   help="after a failure in the air: s of silence from the vehicle before giving up commanding Land")
    p.add_argument("--force", action="store_true", help="write into an --out that already holds a flight")
    p.add_argument("--param-link", default=None, metavar="CONNECT",
                   help="serve the client's gains over MAVLink there (udpin:0.0.0.0:14560): live tuning "
                        "from a ground station")
    p.add_argument("--save-params", default=None, metavar="FILE",
                   help="write the final values as a params file that extends the one flown")
    p.add_argument("--kick", type=seconds(60.0), default=0.25,
                   help="s without an answer before the last setpoint is sent again (a lockstep vehicle waits for it)")
    p.add_argument("--prestream", type=seconds(MAX_PRESTREAM_S, allow_zero=True), default=1.0,
                   help="s of setpoints before OFFBOARD (0-60)")
    p.add_argument("--settle", type=seconds(DAY_S, allow_zero=True), default=None,
                   help="s left out of max_abs_error_settled")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing: a 32-byte key (raw, or 64 hex digits); sign everything we send and "
                        "accept only messages signed with it (HEARTBEAT may come unsigned, for discovery only)"
                        + ("; the simulator gets the same key" if demo else ""))
    p.add_argument("--out", default="out/demo" if demo else "out/fly", help="directory for logs and report")
    p.add_argument("--no-report", action="store_true")
    p.add_argument("-v", "--verbose", action="store_true")


def _config(args, connect: str, seed=None, spin_s: float = 0.0):
    from .fly import FlightConfig, SetpointKind
    return FlightConfig(
        connect=connect, params_path=args.params, trajectory=args.trajectory, controller=args.controller,
        duration_s=args.duration, rate_hz=args.rate, setpoint=SetpointKind(args.setpoint),
        delay_observer=not args.no_delay_observer, out=args.out,
        timeout_s=getattr(args, "timeout", 10.0), target=getattr(args, "target", None),
        link_timeout_s=args.link_timeout, prestream_s=args.prestream, settle_s=args.settle,
        silent_wait_s=args.silent_wait, force=args.force, kick_s=args.kick,
        param_link=args.param_link, save_params=args.save_params,
        seed=seed, report=not args.no_report, signing_key=args.signing_key,
        position_source=args.position_source, spin_s=spin_s,
        truth=getattr(args, "truth", None), ready_timeout_s=getattr(args, "ready_timeout", 60.0))


def _logging(args) -> None:
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)


class _Signals:
    """SIGINT/SIGTERM ask the flight to end safely (Hold, Land); a second one
    lands at once; a third sends Land and exits without waiting (the logs
    are written either way)."""

    def __init__(self, flight):
        self.flight = flight
        self.count = 0

    def __enter__(self):
        self.old = {s: signal.signal(s, self._on) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def _on(self, signum, frame):
        self.count += 1
        if self.count > 2:
            raise KeyboardInterrupt
        if self.count == 2:
            print("mavctl: again: landing now (once more: send Land and exit)", file=sys.stderr)
            self.flight.request_land_now()
            return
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
    s = getattr(flight, "session", None)
    if cfg.signing_key and s is not None:
        rej = s.signing_rejects
        print(f"signing: on; ignored {s.unsigned_rejected} messages not signed with the key "
              f"({', '.join(f'{k} {n}' for k, n in rej.items())})")
    ps = flight.position_report()
    sg, tr = ps["sigma_s"], ps["true_sigma_s"]
    print(f"position source: {ps['source']}, {ps['message']}"
          + (f", EKF2_GPS_DELAY {ps['ekf2_gps_delay_ms']:g} ms" if ps["ekf2_gps_delay_ms"] is not None else "")
          + f"; {ps['samples']} samples; delay compensated sigma mean {sg['mean']:.3f} s, max {sg['max']:.3f} s"
          + (f" (true delay of the samples mean {tr['mean']:.3f} s, max {tr['max']:.3f} s)" if tr["steps"] else ""))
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
    tl = flight.truth_summary()
    if tl is not None:
        print(truth_lines(tl))
    return res.exit_code


def truth_lines(tl: dict) -> str:
    """The errors of a flight flown with --truth, settled, x / y / z (m)."""
    def f(v):
        return " / ".join(f"{x:.3f}" for x in v)
    e, t, r, k = tl["estimate"], tl["true"], tl["true_raw"], tl["estimator"]
    return (f"against the estimate: max {f(e['max'])}, RMS {f(e['rms'])}\n"
            f"against the truth (estimator's mean offset {f(k['mean'])} removed): max {f(t['max'])}, "
            f"RMS {f(t['rms'])}\n"
            f"against the truth as it is: max {f(r['max'])}, RMS {f(r['rms'])}\n"
            f"estimator's own error (truth - estimate): RMS {f(k['rms'])}, about its mean {f(k['std'])}\n"
            f"the vehicle's own estimate's error (truth - LOCAL_POSITION_NED): RMS "
            f"{f(tl['vehicle_estimator']['rms'])}\n"
            f"({tl['samples']} steps after the settle time)")


def _fly(args) -> int:
    check_flight(args, args.connect)
    _logging(args)
    return run_flight(_config(args, args.connect))


def _report(args) -> int:
    from . import metrics, report
    doc = report.build(Path(args.dir), figures=not args.no_figures)     # ReportError: one line
    print(metrics.summary(doc))
    print(f"\nerrors against {doc['errors_against']}; wrote {Path(args.dir) / 'metrics.json'}, "
          f"{Path(args.dir) / 'report.md'}")
    return 0


def _demo(args) -> int:
    args.force = True                  # a demo replaces the last demo's logs (fly never does, unless --force)
    check_flight(args)
    from .mavlink import simulator
    _logging(args)
    out = prepare_out(args.out)
    extra = ["--signing-key", str(Path(args.signing_key).resolve())] if args.signing_key else []
    with simulator.start(args.params, port=args.port, seed=args.seed, lockstep=not args.real_time,
                         extra=extra, log_path=out / "sim_bridge.log") as sim:
        spin = 0.0 if args.real_time else simulator.LOCKSTEP_SPIN_S
        code = run_flight(_config(args, sim.connect, seed=args.seed, spin_s=spin))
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

    d = sub.add_parser("demo", help="start the built-in simulator (params/sitl.toml: a realistic vehicle) and fly the paper's infinity with c4")
    _flight_args(d, demo=True)
    d.add_argument("--port", type=port_arg, default=None,
                   help="UDP port the client listens on (default: a free one, so that demos can run side by side)")
    d.add_argument("--seed", type=seed_arg, default=1)
    d.add_argument("--real-time", action="store_true", help="run the simulator in real time, not lockstep")
    d.set_defaults(func=_demo)

"""`sim-bridge`: a MAVLink vehicle that behaves like PX4 SITL.

    sim-bridge --params params/paper.toml [--lockstep] [--seed N] ...

Bad arguments or a bad params file give one line and exit status 2.
Ctrl-C and SIGTERM end the run cleanly with a summary line.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys

from mavctl import params as mparams
from mavctl.mavlink.keyfile import SigningKeyError, read_signing_key
from mavctl.mavlink.simulator import LOCKSTEP_SPIN_S
from mavctl.sim.sensors import DelayKind, EstimatorKind

from .bridge import Bridge
from .clock import Clock
from .link import Link, LinkError
from .params import INNER_NFTSMC, INNER_PX4, ParamRefused, ParamTable, overrides_from_params

log = logging.getLogger("sim_bridge")


class _Parser(argparse.ArgumentParser):
    def error(self, message):          # one line naming the option, status 2
        self.exit(2, f"sim-bridge: error: {' '.join(str(message).split())}\n")


def _hostport(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "127.0.0.1", text
    try:
        p = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not HOST:PORT: {text!r}") from None
    if not 0 <= p <= 65535:
        raise argparse.ArgumentTypeError(f"port out of range: {p}")
    return host or "127.0.0.1", p


def _port(text: str) -> int:
    try:
        p = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 1 <= p <= 65535:
        raise argparse.ArgumentTypeError(f"port out of range: {p}")
    return p


def _port_or_off(text: str):
    return None if text.lower() == "off" else _port(text)


def _number(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite: {text!r}")
    return v


def _positive(text: str) -> float:
    v = _number(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be positive and finite: {text!r}")
    return v


def _positive_upto(hi: float, unit: str = ""):
    """A positive finite number at most hi."""
    def parse(text: str) -> float:
        v = _positive(text)
        if v > hi:
            raise argparse.ArgumentTypeError(f"must be at most {hi:g}{' ' + unit if unit else ''}: {text!r}")
        return v
    parse.__name__ = "positive"
    return parse


def _nonneg(text: str) -> float:
    v = _number(text)
    if not v >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 and finite: {text!r}")
    return v


# The real PX4 SIH armed at 3.6-3.8 s of vehicle time after its start, refusing before
# (docs/px4-fidelity.md); sim-bridge is ready that long after its boot by default.
READY_AFTER_S = 3.7
DEFAULT_SPIN_MS = LOCKSTEP_SPIN_S * 1e3       # the client's poll too (mavctl.mavlink.simulator says why)


def _spin_ms(text: str) -> float:
    v = _nonneg(text)
    if v > 10.0:
        raise argparse.ArgumentTypeError(f"must be at most 10 ms: {text!r}")
    return v


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 0 <= v < 2 ** 63:
        raise argparse.ArgumentTypeError(f"must be in [0, 2^63): {text!r}")
    return v


def _assignment(text: str):
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"not NAME=VALUE: {text!r}")
    try:
        return name.strip().upper(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}: not a number: {value!r}") from None


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="sim-bridge", description="A MAVLink quadrotor (eq. 1) that behaves like PX4 SITL.")
    ap.add_argument("--params", default="params/paper.toml", help="vehicle and scenario file (default %(default)s)")
    ap.add_argument("--bind", type=_hostport, default=("127.0.0.1", 18570), metavar="HOST:PORT",
                    help="ground-station link: own address (default 127.0.0.1:18570; port 0 = any free)")
    ap.add_argument("--gcs-port", type=_port_or_off, default=14550, metavar="PORT|off",
                    help="ground-station link: send to 127.0.0.1:PORT until a peer talks (default 14550), or off")
    ap.add_argument("--api-bind", type=_hostport, default=("127.0.0.1", 14580), metavar="HOST:PORT",
                    help="offboard-API link: own address (default 127.0.0.1:14580)")
    ap.add_argument("--api-port", type=_port_or_off, default=14540, metavar="PORT|off",
                    help="offboard-API link: send to 127.0.0.1:PORT until a peer talks (default 14540), or off")
    ap.add_argument("--seed", type=_seed, default=1, help="seed of the one random generator (default 1)")
    ap.add_argument("--lockstep", action="store_true",
                    help="advance one ATTITUDE interval per setpoint received (docs/link.md)")
    ap.add_argument("--lockstep-timeout", type=_positive_upto(3600.0, "s"), default=0.5, metavar="S",
                    help="lockstep: run in real time after S wall seconds without a setpoint (default 0.5)")
    ap.add_argument("--lockstep-spin", type=_spin_ms, default=DEFAULT_SPIN_MS, metavar="MS",
                    help="lockstep: once the next tick's steps are run ahead, look for the tick for up to MS "
                         f"before sleeping (default {DEFAULT_SPIN_MS:g} on this machine: 2 with two cores or "
                         "more, 0 on one, where it would take the client's CPU; 0: sleep at once; docs/link.md)")
    ap.add_argument("--no-lookahead", dest="lookahead", action="store_false",
                    help="lockstep with latency: wait for each setpoint before stepping (the same flight, "
                         "slower; docs/link.md)")
    ap.add_argument("--speed", type=_positive_upto(1000.0), default=1.0, metavar="N", help="real time x N (default 1)")
    ap.add_argument("--duration", type=_positive_upto(86400.0, "s"), default=None, metavar="S",
                    help="stop after S seconds of simulated time, at most 24 h (default: run until stopped)")
    ap.add_argument("--gps-delay", choices=[k.label for k in DelayKind], default=None,
                    help="GPS delay model (default: the params file's scenario.delay_model)")
    ap.add_argument("--gps-delay-min", type=_nonneg, default=None, metavar="S")
    ap.add_argument("--gps-delay-max", type=_nonneg, default=None, metavar="S", help="bound of the delay")
    ap.add_argument("--gps-noise", type=_nonneg, default=None, metavar="M", help="position noise std (m)")
    ap.add_argument("--gps-dropout", type=_nonneg, default=None, metavar="P",
                    help="probability that a position sample is lost")
    ap.add_argument("--gps-vel-noise", type=_nonneg, default=None, metavar="M/S",
                    help="velocity noise std of a position sample (m/s)")
    ap.add_argument("--vel-noise", type=_nonneg, default=None, metavar="M/S", help="velocity white noise std (m/s)")
    ap.add_argument("--vel-bias", type=_nonneg, default=None, metavar="M/S",
                    help="std of the velocity's wandering bias (m/s)")
    ap.add_argument("--att-noise", type=_nonneg, default=None, metavar="RAD", help="attitude noise std (rad)")
    ap.add_argument("--rate-noise", type=_nonneg, default=None, metavar="RAD/S", help="rate noise std (rad/s)")
    ap.add_argument("--acc-noise", type=_nonneg, default=None, metavar="M/S2",
                    help="accelerometer noise std (m/s^2, HIGHRES_IMU)")
    ap.add_argument("--latency", type=_nonneg, default=None, metavar="S",
                    help="one-way latency of each link direction, in vehicle time (default: the params file's [link])")
    ap.add_argument("--jitter", type=_nonneg, default=None, metavar="S", help="uniform jitter on that latency")
    ap.add_argument("--dist-att", type=_nonneg, default=None, help="amplitude of d1..d3 (rad/s^2)")
    ap.add_argument("--dist-pos", type=_nonneg, default=None, help="amplitude of d4..d6 (m/s^2)")
    ap.add_argument("--inner-loop", choices=("nftsmc", "px4"), default=None,
                    help="inner loop for attitude and rate setpoints: px4 = PX4's mc_att_control and "
                         "mc_rate_control with its MC_* defaults, nftsmc = the paper's c4 (default: the params "
                         "file's autopilot.inner_loop, px4 unless the file is the paper's airframe; "
                         "docs/px4-fidelity.md); torque setpoints bypass it")
    ap.add_argument("--estimator", choices=[k.label for k in EstimatorKind], default=None,
                    help="paper: LOCAL_POSITION_NED carries the late samples (the reproduction); px4: as PX4 "
                         "publishes, the EKF's current estimate there and in ODOMETRY, the raw fixes in "
                         "GPS_RAW_INT, EKF2_GPS_DELAY late (default: the params file's sensors.estimator)")
    ap.add_argument("--ready-after", type=_nonneg, default=READY_AFTER_S, metavar="S",
                    help="refuse to arm (TEMPORARILY_REJECTED, \"Resolve system health failures first\") for the "
                         f"first S seconds of vehicle time, as PX4 until EKF2 has converged (default {READY_AFTER_S:g}, "
                         "as measured on PX4 SIH; 0: ready at once; SIM_READY_T)")
    ap.add_argument("--param", type=_assignment, action="append", default=[], metavar="NAME=VALUE",
                    help="set a vehicle PARAM at start (repeatable)")
    ap.add_argument("--signing-key", default=None, metavar="FILE",
                    help="MAVLink 2 signing: a 32-byte key (raw, or 64 hex digits); sign everything sent and "
                         "ignore commands, setpoints and parameter changes not signed with it")
    ap.add_argument("-v", "--verbose", action="store_true", help="debug log output")
    ap.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        params = mparams.load(args.params)
    except mparams.ParamError as e:
        print(f"sim-bridge: error: {e}", file=sys.stderr)
        return 2
    try:
        key = read_signing_key(args.signing_key) if args.signing_key is not None else None
    except SigningKeyError as e:
        print(f"sim-bridge: error: {e}", file=sys.stderr)
        return 2
    over = overrides_from_params(params)
    flag_params = {"SIM_GPS_DLY_MODE": None if args.gps_delay is None else int(DelayKind.from_label(args.gps_delay)),
                   "SIM_GPS_DLY_MAX": args.gps_delay_max, "SIM_GPS_DLY_MIN": args.gps_delay_min,
                   "SIM_GPS_NOISE": args.gps_noise, "SIM_VEL_NOISE": args.vel_noise,
                   "SIM_GPS_DROP": args.gps_dropout, "SIM_GPS_VNOISE": args.gps_vel_noise,
                   "SIM_VEL_BIAS": args.vel_bias,
                   "SIM_ATT_NOISE": args.att_noise, "SIM_RATE_NOISE": args.rate_noise,
                   "SIM_ACC_NOISE": args.acc_noise,
                   "SIM_LINK_LAT": args.latency, "SIM_LINK_JIT": args.jitter,
                   "SIM_READY_T": args.ready_after,
                   "SIM_DIST_ATT": args.dist_att, "SIM_DIST_POS": args.dist_pos,
                   "SIM_EST_MODE": None if args.estimator is None else int(EstimatorKind[args.estimator.upper()]),
                   "SIM_INNER_LOOP": None if args.inner_loop is None else
                   (INNER_PX4 if args.inner_loop == "px4" else INNER_NFTSMC)}
    over.update({k: v for k, v in flag_params.items() if v is not None})
    over.update(dict(args.param))
    try:
        table = ParamTable()
        # max before min so that min <= max holds on the way
        for name in sorted(over, key=lambda n: n != "SIM_GPS_DLY_MAX"):
            table.set(name, over[name])
        clock = Clock(lockstep=args.lockstep, speed=args.speed, timeout_s=args.lockstep_timeout)
    except (ParamRefused, ValueError) as e:
        print(f"sim-bridge: error: {e}", file=sys.stderr)
        return 2
    if args.gcs_port is None and args.api_port is None:
        print("sim-bridge: error: --gcs-port off and --api-port off leave no link", file=sys.stderr)
        return 2
    links = []
    try:
        if args.gcs_port is not None:
            links.append(Link("gcs", args.bind, ("127.0.0.1", args.gcs_port), signing_key=key, link_id=0))
        if args.api_port is not None:
            links.append(Link("api", args.api_bind, ("127.0.0.1", args.api_port), signing_key=key, link_id=1))
    except LinkError as e:
        for lk in links:
            lk.close()
        print(f"sim-bridge: error: {e}", file=sys.stderr)
        return 1
    try:
        bridge = Bridge(params, links, clock, seed=args.seed, table=table, duration_s=args.duration,
                        lookahead=args.lookahead, spin_s=args.lockstep_spin * 1e-3)
    except ValueError as e:
        print(f"sim-bridge: error: {e}", file=sys.stderr)
        return 2

    def _stop(signum, frame):
        bridge.stop = True
    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    signal.set_wakeup_fd(bridge.wake_w.fileno(), warn_on_full_buffer=False)
    for lk in links:
        log.info("%s link on %s:%d, sending to %s:%d%s", lk.name, *lk.local, *lk.peer,
                 ", MAVLink 2 signing on" if lk.signing is not None else "")
    try:
        bridge.run()
    finally:
        for lk in links:
            lk.close()
    print(bridge.summary(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

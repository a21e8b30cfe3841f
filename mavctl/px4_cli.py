"""`mavctl px4 run`: a real PX4 SITL (SIH quadrotor x, headless) until Ctrl-C.

    mavctl px4 run --px4-dir ../shared/px4-sih [--instance N] [--speed F] [--workdir W]
                   [--param NAME=VALUE ...] [--client-port P] [--ready-timeout S]

Starts PX4 (mavctl.px4sitl.Px4Sitl), prints its ports and the --connect string
a client uses once it is ready for takeoff, and stops it on Ctrl-C or SIGTERM
(exit 0).  PX4 ending by itself is exit 1; a bad --px4-dir, --instance,
--speed or --param is one line on stderr and exit 2.  --px4-dir defaults to
$PX4_SITL_DIR.

PX4 keeps the first address that talks to its offboard link as its partner
there.  It sends to 14540+N at first (to 14549 for every N > 9), so clients
listening there (`--connect udpin:127.0.0.1:14540+N`) may come and go; with
--client-port P the link is claimed for 127.0.0.1:P at start (0: a free port)
and clients listen on P instead.  Otherwise `--connect udpout:127.0.0.1:14580+N`
talks first, and only the first such client of a run is heard.
"""

from __future__ import annotations

import os
import signal
import sys
import time

from .fly_cli import UsageError, integer, number, seconds


_instance = integer(0, 255, "a PX4 instance number (0..255)")
_speed = number(0.01, 100.0)          # PX4_SIM_SPEED_FACTOR


def _port(text: str) -> int:
    import argparse
    if not text.isdigit() or not 0 <= int(text) <= 65535 or int(text) == 14550:
        raise argparse.ArgumentTypeError(f"{text!r}: a UDP port 0..65535 (0: a free one), not 14550 "
                                         "(every PX4's GCS link sends there)")
    return int(text)


def _param(text: str) -> tuple[str, str]:
    import argparse
    name, sep, value = text.partition("=")
    if not sep or not name.strip() or not value.strip():
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=VALUE (e.g. EKF2_GPS_DELAY=200)")
    return name.strip(), value.strip()


def _run(args) -> int:
    from .px4sitl import Px4Sitl
    build = args.px4_dir or os.environ.get("PX4_SITL_DIR")
    if not build:
        raise UsageError("px4 run: give --px4-dir DIR (a PX4 build directory) or set PX4_SITL_DIR")
    params = dict(args.param or [])
    px4 = Px4Sitl(build, workdir=args.workdir, instance=args.instance, speed_factor=args.speed,
                  ready_timeout_s=args.ready_timeout, params=params,
                  client_port=args.client_port)                          # Px4BuildDirError: one line, exit 2

    stopping = []
    ready = []

    def on_signal(signum, frame):
        stopping.append(signum)
        raise KeyboardInterrupt

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        print(f"starting PX4 instance {args.instance} from {px4.build_dir} ...", flush=True)
        px4.start()
        ready.append(True)
        print(px4.describe())
        if params:
            print("  parameters:    " + ", ".join(f"{k}={v}" for k, v in params.items()))
        url = px4.listen_url if px4.client_port or px4.instance <= 9 else px4.client_url
        print(f"ready for takeoff after {px4.ready_after_s:.1f} s; fly it with e.g.\n"
              f"  mavctl fly --connect {url} --params params/px4_sih.toml --position-source gps_raw\n"
              f"Ctrl-C stops PX4.", flush=True)
        while px4.running:
            time.sleep(0.2)
        code = px4.proc.returncode
        print(f"mavctl: PX4 (PID {px4.pid}) ended by itself with status {code}; console {px4.console_path}",
              file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if px4.proc is not None:
            pid = px4.pid
            code = px4.stop()
            if ready:
                print(f"stopped PX4 (PID {pid}, status {code}); its working directory {px4.workdir} "
                      f"holds the console and {len(px4.ulogs())} flight log(s)", flush=True)


def add_commands(sub) -> None:
    """Register `px4` and its subcommand `run` on the mavctl parser's subparsers."""
    p = sub.add_parser("px4", help="run a real PX4 SITL (SIH, headless) to fly against",
                       description=__doc__.splitlines()[0])
    ps = p.add_subparsers(dest="px4_cmd", required=True, metavar="{run,table}")
    r = ps.add_parser("run", help="start PX4, print its ports, stop it on Ctrl-C",
                      description=__doc__.splitlines()[0])
    r.add_argument("--px4-dir", default=None, metavar="DIR",
                   help="PX4 build directory (bin/px4, etc/): a `make px4_sitl` build/px4_sitl_default, "
                        "or ../shared/px4-sih (default $PX4_SITL_DIR)")
    r.add_argument("--instance", type=_instance, default=0,
                   help="PX4 instance N: every port shifts by N, MAV_SYS_ID is N+1 (default 0)")
    r.add_argument("--speed", type=_speed, default=1.0, help="PX4_SIM_SPEED_FACTOR: times real time (default 1)")
    r.add_argument("--workdir", default=None, metavar="W",
                   help="PX4's working directory, wiped at start (default: a new temporary one)")
    r.add_argument("--param", type=_param, action="append", metavar="NAME=VALUE",
                   help="a PX4 parameter set at start, before any module runs (repeatable)")
    r.add_argument("--client-port", type=_port, default=None, metavar="P",
                   help="claim PX4's offboard link for 127.0.0.1:P at start (0: a free port): clients listen "
                        "there (udpin), one after another")
    r.add_argument("--ready-timeout", type=seconds(600.0), default=60.0, metavar="S",
                   help="s to wait for 'Ready for takeoff!' (default 60)")
    r.set_defaults(func=_run)
    from . import px4_table
    t = ps.add_parser("table", help="fly the controllers on fresh PX4s and tabulate their errors against SIH's truth",
                      description=px4_table.__doc__.splitlines()[0])
    px4_table.add_arguments(t, _param)
    t.set_defaults(func=px4_table.run)

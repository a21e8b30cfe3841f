"""Start the built-in simulator (sim_bridge) as a child process for `mavctl
demo`, `compare --over-mavlink` and the integration tests.

The simulator's offboard-API link binds a free local port and sends to the
port we listen on (as PX4 SITL sends to 14540), so several runs can share a
machine; its ground-station link is off (nothing would listen to it, and
streaming to it would double the simulator's work in lockstep).
"""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("mavctl.simulator")

# How long each side of a lockstep flight polls for the other's answer
# before it sleeps: the client (FlightConfig.spin_s, where it started the
# simulator itself) and the simulator (sim-bridge --lockstep-spin's default).
# The answer to a tick comes after 0.12 ms (median), after 0.5 ms one time
# in ten, after 2 ms one in fifty; a sleep and wake-up cost more than that on
# this VM, and in its slow phases they feed each other.  60 s lockstep
# flight, side by side: no poll 2.4-2.6 s, 0.5 ms 1.9-2.1 s; in a slow phase
# 0.5 ms on both sides 3.1-3.8 s, 2 ms 2.1-3.3 s.  None on a single core,
# where one side's poll would take the other's CPU.
LOCKSTEP_SPIN_S = 0.002 if (os.cpu_count() or 1) >= 2 else 0.0


class SimulatorError(RuntimeError):
    """The simulator could not be started; str() says why."""


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
    finally:
        s.close()


@dataclass
class Simulator:
    proc: subprocess.Popen
    port: int
    argv: list

    @property
    def connect(self) -> str:
        return f"udpin:127.0.0.1:{self.port}"

    def alive(self) -> bool:
        return self.proc.poll() is None


def command(params_path: str, port: int, seed: int = 1, lockstep: bool = True, extra=(),
            ready_after: float | None = 0.0) -> list:
    """sim-bridge's command line.  ready_after: its --ready-after (s of vehicle time before it
    may arm, as PX4 for its first seconds); 0 by default, since these flights study the
    controller, not PX4's boot; None: sim-bridge's own default (PX4's)."""
    argv = [sys.executable, "-m", "sim_bridge", "--params", str(params_path), "--seed", str(int(seed)),
            "--bind", "127.0.0.1:0", "--gcs-port", "off",      # nobody listens there: don't stream to it
            "--api-bind", "127.0.0.1:0", "--api-port", str(port), "-q"]
    if ready_after is not None:
        argv += ["--ready-after", f"{float(ready_after):g}"]
    if lockstep:
        argv.append("--lockstep")
    return argv + [str(a) for a in extra]


@contextmanager
def start(params_path: str, port: int | None = None, seed: int = 1, lockstep: bool = True, extra=(),
          log_path: Path | None = None):
    port = free_udp_port() if port is None else int(port)
    argv = command(params_path, port, seed, lockstep, extra)
    out = open(log_path, "w") if log_path is not None else subprocess.DEVNULL
    try:
        proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT if log_path else subprocess.PIPE)
    except OSError as e:
        raise SimulatorError(f"cannot start the simulator ({' '.join(argv[:3])}): {e.strerror}") from None
    sim = Simulator(proc, port, argv)
    log.info("simulator started: %s", " ".join(argv))
    try:
        yield sim
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        if log_path is not None:
            out.close()
        elif proc.returncode not in (0, -15, None) and proc.stderr is not None:
            err = proc.stderr.read().decode(errors="replace").strip().splitlines()
            if err:
                log.warning("simulator exited with %s: %s", proc.returncode, err[-1])

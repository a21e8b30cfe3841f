"""Wall time of a 60 s lockstep flight: sim-bridge alone with a client that
answers every step (a pymavlink peer parsing every message it receives).

    python benchmarks/bench_lockstep.py [--duration 60] [--kind actuator|attitude|both]

Prints one line per kind: simulated seconds, wall seconds, real-time factor.
The target (issue 3) is 60 s simulated in under 6 s of wall time.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from sim_bridge.peer import Peer  # noqa: E402

ROOT = os.path.join(os.path.dirname(__file__), "..")


def run(kind: str, duration: float) -> tuple[float, float]:
    peer = Peer()
    try:
        peer.start_vehicle("--lockstep", "--lockstep-timeout", "5", cwd=ROOT)
        peer.command(400, 1)
        hover = 0.52          # a little above m g / thrust_max_n = 0.5: the vehicle flies (climbs)
        sp = peer.actuator(thrust=hover) if kind == "actuator" else peer.attitude_target(thrust=hover)
        att = peer.step(sp)
        t0_ms = att.time_boot_ms
        wall0 = time.perf_counter()
        offboard = False
        while att.time_boot_ms - t0_ms < duration * 1000:
            att = peer.step(sp)
            if not offboard and att.time_boot_ms - t0_ms >= 1000:
                peer.command(176, 1, 6, 0)
                offboard = True
        wall = time.perf_counter() - wall0
        return (att.time_boot_ms - t0_ms) / 1000.0, wall
    finally:
        peer.close()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--kind", choices=("actuator", "attitude", "both"), default="both")
    a = ap.parse_args()
    kinds = ("actuator", "attitude") if a.kind == "both" else (a.kind,)
    for k in kinds:
        sim, wall = run(k, a.duration)
        print(f"lockstep {k:9s}: {sim:.2f} s simulated in {wall:.2f} s wall "
              f"({sim / wall:.1f}x real time; target 60 s in < 6 s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

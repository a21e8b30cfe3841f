"""Compile every numba kernel once on this machine: `python -m mavctl.warm`.

numba caches the kernels on disk (mavctl.jit), so the first process that
uses them compiles them, about 4 s on an idle core.  A vehicle that compiles
them while it starts answers late (a cold start under load took over 10 s),
so `make` runs this after installing: two in-process flights of 0.2 s, in
the ideal and the realistic world, load every kernel the controllers, the
world and the simulated vehicle use.
"""

from __future__ import annotations

import time
from pathlib import Path

from . import inprocess, jit, params

PARAMS = Path(__file__).resolve().parent.parent / "params"


def main() -> int:
    t0 = time.monotonic()
    for name in ("paper.toml", "sitl.toml"):
        p = params.load(PARAMS / name)
        for controller in ("c4", "px4"):
            inprocess.fly(p, controller, "infinity", duration=0.2)
    print(f"kernels ready ({jit.status()}) in {time.monotonic() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""`mavctl compare`: the four controllers of section 4 on the same scenario and
the same random draws, in process; tables like Tables 3-6, metrics.json and
figures like Figs. 3-12."""

from __future__ import annotations

import json
import math
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from . import inprocess, metrics, params as params_mod, plots

# the paper's four, and the baseline a PX4 user would pick (PX4's position
# control on the same estimates, control/px4.py)
CONTROLLERS = ("c1", "c2", "c3", "c4", "px4")


class CompareError(RuntimeError):
    """A flight of the comparison failed (diverged) or its results could not be
    written; str() is one line naming the controller or the file."""


def _fly(args):
    path, name, trajectory, duration, seed = args
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):   # a diverging flight is reported once
        return inprocess.fly(params_mod.load(path), name, trajectory, duration, seed)


def run(params_path: str, trajectory: str, duration: float, seed: int, out: Path | None,
        settle: float, controllers=CONTROLLERS, workers: int = 2, figures: bool = True) -> dict:
    params_mod.load(params_path)          # fail early, in this process, with a clear message
    jobs = [(params_path, c, trajectory, duration, seed) for c in controllers]
    if not (math.isfinite(duration) and duration > 0):
        raise CompareError(f"duration {duration!r}: must be a positive finite number of seconds")
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            futures = {c: ex.submit(_fly, j) for c, j in zip(controllers, jobs)}
            logs = {c: _result(c, f.result, params_path) for c, f in futures.items()}
    else:
        logs = {c: _result(c, lambda j=j: _fly(j), params_path) for c, j in zip(controllers, jobs)}
    doc = metrics.document(trajectory, duration, seed, settle,
                           {c: metrics.compute(log, settle) for c, log in logs.items()},
                           errors_against="ground truth", mode="in-process")
    if out is not None:
        out = Path(out)
        try:
            out.mkdir(parents=True, exist_ok=True)
            (out / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
            if figures:
                plots.all_figures(logs, out, settle=settle)
        except OSError as e:
            raise CompareError(f"{e.filename or out}: cannot write the results: {e.strerror or e}") from None
    return doc


def _result(controller: str, get, params_path):
    """One flight's log; a flight that blew up becomes one line naming it."""
    try:
        return get()
    except params_mod.ParamError:
        raise
    except (ArithmeticError, ValueError) as e:          # NaN/inf state, eq. 4 given a NaN U_z, ...
        msg = " ".join(str(e).split())
        if "diverged" not in msg:
            msg = f"the flight diverged: {msg}"
        if not msg.startswith(controller):
            msg = f"{controller}: {msg}"
        raise CompareError(f"{msg} (are the gains in {params_path} too high for its scenario.control_rate?)") \
            from None

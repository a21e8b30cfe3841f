"""`mavctl compare`: the four controllers of section 4 on the same scenario and
the same random draws, in process; tables like Tables 3-6, metrics.json and
figures like Figs. 3-12."""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from . import inprocess, metrics, params as params_mod, plots

CONTROLLERS = ("c1", "c2", "c3", "c4")


def _fly(args):
    path, name, trajectory, duration, seed = args
    return inprocess.fly(params_mod.load(path), name, trajectory, duration, seed)


def run(params_path: str, trajectory: str, duration: float, seed: int, out: Path | None,
        settle: float, controllers=CONTROLLERS, workers: int = 2, figures: bool = True) -> dict:
    params_mod.load(params_path)          # fail early, in this process, with a clear message
    jobs = [(params_path, c, trajectory, duration, seed) for c in controllers]
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            logs = dict(zip(controllers, ex.map(_fly, jobs)))
    else:
        logs = {c: _fly(j) for c, j in zip(controllers, jobs)}
    doc = metrics.document(trajectory, duration, seed, settle,
                           {c: metrics.compute(log, settle) for c, log in logs.items()},
                           errors_against="ground truth", mode="in-process")
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
        if figures:
            plots.all_figures(logs, out, settle=settle)
    return doc

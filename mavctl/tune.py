"""`mavctl tune`: gains found by search on the batched simulator, judged on
held-out seeds.

    mavctl tune --params params/sitl.toml --gains 'position.K[xy,z],position.lambda[xy,z]' \\
                --seeds 1-20 --holdout 21-40 --budget 200 --out out/tune

The user-facing page is docs/tuning.md; this is how it works.

- The search space (`--gains`, parse_gains): each name is a params key of
  the controller's sections (CONTROLLER_SECTIONS).  A per-axis key tunes as
  one value for its three axes (`position.K`), or as groups of axes that
  share a value (`position.K[xy,z]`: x and y one value, z another;
  `position.K[y]`: y alone, x and z kept).  The range is the key's declared
  one (mavctl.paramdecl; an open lower bound at 0 starts at 1e-4 of the upper
  one), narrowed by `KEY=LO:HI` or by `--span F` ([hand/F, hand*F]); a
  range over 20:1 is searched on a log scale.  Values are rounded to 4
  significant digits before they are flown, so the file says exactly what
  was flown.
- A candidate is the base file with those keys set, in each world
  (`--worlds`: the base file's world and each named perturbed one, read_worlds).
  The params check (mavctl.params.check_raw: ranges and paramdecl.RULES) runs
  first; a refused candidate is never flown, is counted, and is told to the
  optimiser with the value REFUSED_J.
- Every candidate is flown on the batched simulator (mavctl.batch, via
  mavctl.sweep's tasks, process pool and Dask) over the training seeds, on
  every trajectory and world.  Its objective J (score): for each world,
  trajectory, axis and metric of `--objective` (settled max, RMS or IAE), the
  mean over the seeds divided by the hand gains' on the same seeds; those
  ratios averaged over the worlds (by their weights); then half their mean plus half their
  largest over (trajectory, axis, metric).  J = 1 is the hand gains; below 1
  is better, and the worst axis counts.  A candidate with any diverged flight
  (the simulation blew up, or the true settled error passed guard.max_error:
  mavctl.study.summarize) is a failure: J = PENALTY x (1 + the share of its
  flights that diverged), plus at most 0.02 from the errors of the flights
  that did not (so that among failures the search still leans toward the
  better ones); never a figure that merely happens to be large.
- The optimiser is Optuna's TPE (or its CMA-ES, `--sampler cmaes`), asked
  for `--generation` candidates at a time (flown together: the batch's cost
  per vehicle falls with its size), its first candidate the hand gains.
  The sampler of generation g is seeded with (--seed, g), so a run, and an
  interrupted run resumed, give the same trials (on the same number of
  workers: the batches are cut per worker, and a batch of another size may
  differ in the last bit).
- DIR holds tune.json (the arguments; another tune in DIR is refused),
  trials.journal (Optuna's journal: every trial asked and told) and
  flights.csv (every flight flown, appended as tasks finish).  A rerun with
  the same arguments continues: a trial asked but not told is finished from
  the flights it has, and nothing already in flights.csv is flown again.  A
  larger --budget continues a finished search.
- After the search: the best trial by training J is flown on the held-out
  seeds beside the hand gains, in every world; a one-at-a-time sensitivity
  (each gain x0.8 and x1.2 around the best, scored as the search scores)
  and Optuna's PED-ANOVA importance say which gains mattered.  DIR gets
  tuned.toml (extends the base by a relative path, only the tuned keys, a
  comment with the command, seeds and objective), report.md and
  convergence.png.
- Exit status: 0 when the tuned file did not diverge on any held-out flight,
  in any world, and its held-out J is at most the hand gains' (1, or the
  penalty where the hand gains diverged); 1 otherwise (the file is still
  written, and its comment and the report say it lost); 2 for bad input.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import re
import shlex
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .fly_cli import UsageError
from .sweep import csv_value

OBJECTIVES = ("max", "rms", "iae")
AXES = "xyz"
PENALTY = 10.0          # J of a candidate with diverged flights: PENALTY * (1 + the share diverged)
REFUSED_J = 3 * PENALTY  # J told for a candidate the params check refuses (never flown)
CONTROLLER_SECTIONS = ("position", "position_dob", "delay_observer", "attitude", "attitude_dob", "command_filter")
WORLD_SECTIONS = ("plant", "sensors", "scenario")
WORLD_SCENARIO_KEYS = ("dist_att", "dist_pos", "delay_min", "delay_max", "delay_model")
TRAJECTORIES = ("circle", "infinity", "hover", "step")
FLIGHT_COLUMNS = ("cand", "world", "trajectory", "seed", *(f"{m}_{a}" for m in OBJECTIVES for a in AXES),
                  "diverged", "detail")
BASE_WORLD = "base"


class TuneError(UsageError):
    """Bad arguments or a DIR holding another tune; str() is the one line
    `mavctl` prints (exit status 2)."""


# ------------------------------------------------------------ the search space
@dataclass(frozen=True)
class Gain:
    key: str                    # "section.key"
    axes: tuple | None          # vec3: the components this value sets; None: a scalar key
    name: str                   # the trial's parameter name: key, or key[xy]
    lo: float
    hi: float
    log: bool
    integer: bool
    hand: float                 # the base file's value (the mean over `axes`)


_GAIN = re.compile(r"^(?P<key>[a-z_]+\.[A-Za-z_]+)(?:\[(?P<axes>[^\]]*)\])?(?:=(?P<lo>[^:]*):(?P<hi>.*))?$")


def _split_names(text: str) -> list[str]:
    """'a,b[xy,z],c' -> ['a', 'b[xy,z]', 'c']: commas inside brackets stay."""
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [s.strip() for s in out if s.strip()]


def _number(text: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise TuneError(f"--gains {what}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise TuneError(f"--gains {what}: {text!r} is not finite")
    return v


def parse_gains(text: str, hand_values: dict, span: float | None = None) -> list[Gain]:
    """--gains -> the search space, one Gain per searched value."""
    from .paramdecl import bounds
    from .params import SPECS
    names = _split_names(text or "")
    if not names:
        raise TuneError("--gains: name at least one params key, e.g. position.K,position.lambda")
    gains: list[Gain] = []
    seen: set = set()
    for item in names:
        m = _GAIN.match(item)
        if not m:
            raise TuneError(f"--gains {item!r}: expected section.key, section.key[axes] or section.key=LO:HI")
        key = m["key"]
        spec = SPECS.get(key)
        if spec is None:
            raise TuneError(f"--gains {key!r}: not a params key (section.key of params/README.md)")
        if key.split(".")[0] not in CONTROLLER_SECTIONS:
            raise TuneError(f"--gains {key!r}: not a controller gain (the world's keys go in --worlds); "
                            f"tunable sections: {', '.join(CONTROLLER_SECTIONS)}")
        if spec.kind not in ("float", "vec3", "int"):
            raise TuneError(f"--gains {key!r}: a {spec.kind}, not a number to search")
        if key not in hand_values:
            raise TuneError(f"--gains {key!r}: the base file does not set it (it is derived from other keys)")
        letters = spec.axes.lower()
        if m["axes"] is not None:
            if spec.kind != "vec3":
                raise TuneError(f"--gains {item!r}: {key} has one value, not axes")
            groups = [g.strip() for g in m["axes"].split(",")]
            flat = "".join(groups)
            if not all(groups) or any(c not in letters for c in flat) or len(set(flat)) != len(flat):
                raise TuneError(f"--gains {item!r}: axes are groups of {', '.join(letters)}, each axis at most once "
                                f"(e.g. {key}[{letters[:2]},{letters[2]}])")
        else:
            groups = [letters] if spec.kind == "vec3" else [None]
        lo, hi = bounds(spec, SPECS)
        if lo is None or hi is None:
            raise TuneError(f"--gains {key!r}: its declared range is unbounded; give {key}=LO:HI")
        lo = float(lo)
        hi = float(hi)
        if spec.lo_open:
            lo = hi * 1e-4 if lo == 0.0 else lo * (1 + 1e-9)
        if spec.hi_open:
            hi = hi * (1 - 1e-9)
        full = f"[{spec.lo if spec.lo is not None else lo:g}, {hi:g}]"
        for g in groups:
            idx = None if g is None else tuple(letters.index(c) for c in g)
            name = key if g is None or len(groups) == 1 and g == letters else f"{key}[{g}]"
            covered = {(key, i) for i in (idx if idx is not None else (None,))}
            if covered & seen:
                raise TuneError(f"--gains {item!r}: {key} is named twice (an axis in two values)")
            seen |= covered
            v = hand_values[key]
            hand = float(np.mean(np.asarray(v, float)[list(idx)])) if idx is not None else float(v)
            a, b = lo, hi
            if m["lo"] is not None:
                a, b = _number(m["lo"], item), _number(m["hi"], item)
                if not (lo <= a < b <= hi):
                    raise TuneError(f"--gains {item!r}: {a:g}:{b:g} must lie within {key}'s declared range {full}, "
                                    "LO < HI")
            elif span is not None:
                if hand <= 0:
                    raise TuneError(f"--span: {name}'s hand value {hand:g} is not positive; give {key}=LO:HI")
                a, b = max(lo, hand / span), min(hi, hand * span)
            integer = spec.kind == "int"
            if integer:
                a, b = math.ceil(a), math.floor(b)
                if a >= b:
                    raise TuneError(f"--gains {item!r}: no integers to search in that range")
            log = (not integer) and a > 0 and b / a >= 20.0
            gains.append(Gain(key, idx, name, float(a), float(b), log, integer, hand))
    return gains


def seeds_text(seeds) -> str:
    """[1, 2, 3, 7] -> "1-3, 7"."""
    s = sorted({int(x) for x in seeds})
    parts, i = [], 0
    while i < len(s):
        j = i
        while j + 1 < len(s) and s[j + 1] == s[j] + 1:
            j += 1
        parts.append(f"{s[i]}" if i == j else f"{s[i]}-{s[j]}")
        i = j + 1
    return ", ".join(parts)


def _round(x: float) -> float:
    return float(f"{x:.4g}")


def gain_overrides(gains: list[Gain], values: dict, hand_values: dict) -> dict:
    """A candidate's values {gain name: value} -> {"section.key": value} (a
    vec3 as its three numbers, the axes it does not set as in the base)."""
    out: dict = {}
    for g in gains:
        v = values[g.name]
        if g.integer:
            out[g.key] = int(round(v))
        elif g.axes is None:
            out[g.key] = _round(v)
        else:
            cur = out.get(g.key) or [float(x) for x in np.asarray(hand_values[g.key], float) * np.ones(3)]
            for i in g.axes:
                cur[i] = _round(v)
            out[g.key] = cur
    return out


# ------------------------------------------------------------ worlds
@dataclass(frozen=True)
class World:
    name: str
    overrides: dict             # "section.key" -> a value, or {"scale": x}: x times the base file's value
    weight: float = 1.0         # its share of the objective's average; 0: flown only to fail what diverges there


def read_worlds(path) -> list[World]:
    """WORLDS.toml: one table per world, each a set of world keys,

        [light]
        "plant.mass_scale" = 0.88          # a value
        [noisy]
        "sensors.vel_noise" = { scale = 2.0 }   # the base file's value times 2

    (or dotted keys, `plant.mass_scale = 0.88`).  Only the world's sections
    (WORLD_SECTIONS, and of [scenario] the disturbances and the delay): a
    world changes what is flown, not the controller.  `weight = w` (default
    1, the base file's world has 1) is the world's share of the objective's
    average; a world of weight 0 is flown only so that a candidate that
    diverges there fails."""
    from .params import SPECS
    from .sweep import read_toml
    raw = read_toml(path, TuneError, f"--worlds {path}")
    if not raw:
        raise TuneError(f"--worlds {path}: no worlds (one table per world: [name] \"section.key\" = value)")
    worlds = []
    for name, body in raw.items():
        if not isinstance(body, dict) or not body:
            raise TuneError(f"--worlds {path}: {name!r} must be a non-empty table of \"section.key\" = value")
        if name == BASE_WORLD:
            raise TuneError(f"--worlds {path}: {BASE_WORLD!r} is the base file's own world; give another name")
        flat: dict = {}
        body = dict(body)
        weight = body.pop("weight", 1.0)
        if not isinstance(weight, (int, float)) or isinstance(weight, bool) or not (math.isfinite(weight)
                                                                                    and weight >= 0):
            raise TuneError(f"--worlds {path}: [{name}] weight must be a number >= 0, got {weight!r}")
        if not body:
            raise TuneError(f"--worlds {path}: {name!r} sets no world key")
        for k, v in body.items():
            if isinstance(v, dict) and set(v) != {"scale"}:
                flat.update({f"{k}.{k2}": v2 for k2, v2 in v.items()})
            else:
                flat[k] = v
        for k, v in flat.items():
            sec, _, short = k.partition(".")
            if k not in SPECS:
                raise TuneError(f"--worlds {path}: [{name}] {k!r}: not a params key")
            if sec == "link":
                raise TuneError(f"--worlds {path}: [{name}] {k}: the in-process world has no link "
                                "(mavctl.inprocess); fly link latency over MAVLink with sim-bridge")
            if sec not in WORLD_SECTIONS or (sec == "scenario" and short not in WORLD_SCENARIO_KEYS):
                raise TuneError(f"--worlds {path}: [{name}] {k}: not a world key (plant.*, sensors.*, scenario."
                                f"{{{','.join(WORLD_SCENARIO_KEYS)}}})")
            if isinstance(v, dict):
                s = v["scale"]
                if not isinstance(s, (int, float)) or isinstance(s, bool) or not (math.isfinite(s) and s >= 0):
                    raise TuneError(f"--worlds {path}: [{name}] {k}: scale must be a number >= 0, got {s!r}")
                if SPECS[k].kind not in ("float", "vec3"):
                    raise TuneError(f"--worlds {path}: [{name}] {k}: a {SPECS[k].kind} cannot be scaled")
        worlds.append(World(name, flat, float(weight)))
    return worlds


def world_values(world: World, base_values: dict) -> dict:
    """A world's overrides with each scale resolved against the base file
    (a [plant] *_scale the base does not set scales 1)."""
    out = {}
    for k, v in world.overrides.items():
        if isinstance(v, dict):
            have = base_values.get(k)
            if have is None:
                have = 1.0 if k.endswith("_scale") else None
            if have is None:
                raise TuneError(f"--worlds: [{world.name}] {k}: the base file does not set it, nothing to scale")
            arr = np.asarray(have, float) * float(v["scale"])
            out[k] = [float(x) for x in arr] if arr.ndim else float(arr)
        else:
            out[k] = v
    return out


def with_overrides(raw: dict, overrides: dict) -> dict:
    """The sections of a params file (read_raw) with {"section.key": value} set."""
    out = {s: dict(b) if isinstance(b, dict) else b for s, b in raw.items()}
    for k, v in overrides.items():
        sec, key = k.split(".", 1)
        out.setdefault(sec, {})[key] = v
    return json.loads(json.dumps(out, default=_json_default))


def _json_default(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(type(v))


# ------------------------------------------------------------ flying (in the workers)
def _settled(t, e, settle):
    keep = t >= t[0] + settle
    t, e = t[keep], e[keep]
    if e.size < 2:
        return math.nan, math.nan, math.nan
    a = np.abs(e)
    return float(np.max(a)), float(np.sqrt(np.mean(e ** 2))), float(np.sum(a) * (t[-1] - t[0]) / (len(t) - 1))


def _metrics(log, p, ctl, traj, seed) -> dict:
    """A flight's settled max, RMS and IAE per axis, and whether it diverged
    (mavctl.study.summarize's rule: not finite, or past guard.max_error)."""
    from .study import summarize
    s = summarize(log, p.scenario.settle, p.guard.max_error, ctl, traj, seed)
    t = np.asarray(log["t"], float)
    row = {}
    for a in AXES:
        e = np.asarray(log[a], float) - np.asarray(log[a + "_ref"], float)
        ok = np.isfinite(e)
        mx, rms, iae = _settled(t[ok], e[ok], p.scenario.settle) if ok.all() else (math.nan,) * 3
        row[f"max_{a}"], row[f"rms_{a}"], row[f"iae_{a}"] = mx, rms, iae
    row["diverged"] = bool(s.diverged)
    row["detail"] = s.detail
    return row


def fly_task(task: dict) -> list[dict]:
    """One chunk of flights, as mavctl.sweep.fly_task takes it (the tasks of
    sweep._tasks), with each flight's IAE too: rows {"setting", "seed",
    "trajectory", max_/rms_/iae_ x y z, "diverged", "detail"}."""
    from . import inprocess
    from . import params as params_mod
    ctl, traj, dur = task["controller"], task["trajectory"], task["duration"]
    cache: dict = {}

    def params_of(st):
        if st["index"] not in cache:
            cache[st["index"]] = params_mod.from_dict(json.loads(json.dumps(st["raw"])), st["path"])
        return cache[st["index"]]

    nan = {f"{m}_{a}": math.nan for m in OBJECTIVES for a in AXES}
    rows = []
    items = task["items"]
    if task["engine"] == "batch":
        from . import batch
        ps = [params_of(st) for st, _ in items]
        b = batch.fly_batch(ps, [s for _, s in items], ctl, traj, dur, record="position")
        for i, ((st, seed), p) in enumerate(zip(items, ps)):
            if math.isfinite(b.diverged[i]):
                r = {**nan, "diverged": True, "detail": f"the simulation diverged at t = {b.diverged[i]:.2f} s"}
            else:
                r = _metrics(b.flight(i), p, ctl, b.trajectory, seed)
            rows.append({"setting": st["index"], "seed": seed, "trajectory": b.trajectory, **r})
        return rows
    for st, seed in items:
        p = params_of(st)
        try:
            log = inprocess.fly(p, ctl, traj, dur, seed)
            r = _metrics(log, p, ctl, log.trajectory, seed)
        except (FloatingPointError, ValueError, ArithmeticError) as e:
            r = {**nan, "diverged": True, "detail": str(e)}
        rows.append({"setting": st["index"], "seed": seed, "trajectory": traj, **r})
    return rows


# ------------------------------------------------------------ the flights table
def read_flights(path: Path) -> dict:
    """flights.csv -> {(cand, world, trajectory, seed): row}; a torn line
    (an interrupted write) is left out."""
    out: dict = {}
    if not path.exists():
        return out
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            try:
                if None in r or any(r.get(c) is None for c in FLIGHT_COLUMNS) or r["diverged"] not in ("true",
                                                                                                     "false"):
                    continue
                row = {"cand": r["cand"], "world": r["world"], "trajectory": r["trajectory"], "seed": int(r["seed"]),
                       "diverged": r["diverged"] == "true", "detail": r["detail"]}
                for m in OBJECTIVES:
                    for a in AXES:
                        row[f"{m}_{a}"] = float(r[f"{m}_{a}"])
            except (ValueError, TypeError):
                continue
            out[(row["cand"], row["world"], row["trajectory"], row["seed"])] = row
    return out


class Flights:
    """Every flight of a tune (flights.csv), and the flying of those missing."""

    def __init__(self, path: Path, base_path: str, controller: str, duration: float, workers: int,
                 scheduler: str | None, progress):
        self.path, self.base_path, self.controller, self.duration = path, base_path, controller, duration
        self.workers, self.scheduler, self.progress = workers, scheduler, progress
        self.rows = read_flights(path)
        self.flown = 0
        with open(path, "w", newline="") as f:          # rewritten clean: a torn last line goes
            w = csv.writer(f)
            w.writerow(FLIGHT_COLUMNS)
            for r in self.rows.values():
                w.writerow([csv_value(r[c]) for c in FLIGHT_COLUMNS])
        self.fh = open(path, "a", newline="")
        self.pool = self.client = None
        self.on_chunk = None                # a test's hook: called after each chunk is written

    def close(self) -> None:
        self.fh.close()
        if self.pool is not None:
            procs = list(getattr(self.pool, "_processes", {}).values())
            self.pool.shutdown(wait=False, cancel_futures=True)
            for pr in procs:                # a chunk in flight when stopped is flown again on resume
                if pr.is_alive():
                    pr.terminate()
        if self.client is not None:
            self.client.close()

    def fly(self, jobs: list) -> None:
        """jobs: (cand, world, raw, trajectories, seeds); flies what is not
        in the table yet."""
        from . import sweep
        sets, todo, meta = [], [], {}
        for cand, world, raw, trajs, seeds in jobs:
            for traj in trajs:
                missing = [s for s in seeds if (cand, world, traj, s) not in self.rows]
                if not missing:
                    continue
                st = sweep.Setting(len(sets), {}, self.controller, traj, f"{cand}@{world}", raw, self.base_path)
                meta[st.index] = (cand, world, traj)
                sets.append(st)
                todo += [(st, s, self.duration) for s in missing]
        if not todo:
            return
        n_workers = self.workers
        # one task per worker and trajectory, up to 256 vehicles (the batch's cost per vehicle falls with its size)
        per_traj = max(len([t for t in todo if t[0].trajectory == tr]) for tr in {t[0].trajectory for t in todo})
        chunk = max(1, min(256, math.ceil(per_traj / max(1, n_workers))))
        tasks = sweep._tasks(sets, todo, "batch", chunk, n_workers)

        def on_rows(rows):
            buf = io.StringIO()
            w = csv.writer(buf)
            for r in rows:
                cand, world, traj = meta[r["setting"]]
                row = {"cand": cand, "world": world, **{k: v for k, v in r.items() if k != "setting"},
                       "trajectory": traj}
                self.rows[(cand, world, traj, int(r["seed"]))] = row
                w.writerow([csv_value(row[c]) for c in FLIGHT_COLUMNS])
            self.fh.write(buf.getvalue())
            self.fh.flush()
            self.flown += len(rows)
            if self.progress is not None:
                self.progress.update(len(rows))
            if self.on_chunk is not None:
                self.on_chunk(self)

        if self.scheduler:
            if self.client is None:
                self.client = sweep._distributed().Client(self.scheduler, timeout="30s")
            sweep._run_dask(tasks, self.scheduler, on_rows, fn=fly_task, client=self.client)
        elif n_workers <= 1 or len(tasks) <= 1:
            sweep._run_local(tasks, 1, on_rows, fn=fly_task)
        else:
            if self.pool is None:
                from concurrent.futures import ProcessPoolExecutor
                self.pool = ProcessPoolExecutor(max_workers=n_workers)
            sweep._run_local(tasks, n_workers, on_rows, fn=fly_task, pool=self.pool)


# ------------------------------------------------------------ the objective
@dataclass
class Score:
    J: float
    status: str                 # "ok", "diverged", "refused"
    flights: int = 0
    diverged: int = 0
    detail: str = ""
    means: dict = field(default_factory=dict)     # (world, trajectory, metric, axis) -> mean over the seeds


def means_of(rows: dict, cand: str, worlds, trajs, seeds, metrics) -> tuple[dict, int, int, str]:
    """(means over the non-diverged seeds per (world, trajectory, metric,
    axis), flights, diverged, the first divergence's detail)."""
    means, n, bad, detail = {}, 0, 0, ""
    for w in worlds:
        for tr in trajs:
            fs = [rows[(cand, w, tr, s)] for s in seeds if (cand, w, tr, s) in rows]
            n += len(fs)
            div = [f for f in fs if f["diverged"]]
            bad += len(div)
            if div and not detail:
                detail = f"{w}, {tr}, seed {div[0]['seed']}: {div[0]['detail']}"
            ok = [f for f in fs if not f["diverged"]]
            for m in metrics:
                for a in AXES:
                    v = [f[f"{m}_{a}"] for f in ok]
                    means[(w, tr, m, a)] = float(np.mean(v)) if v else math.nan
    return means, n, bad, detail


def score(rows: dict, cand: str, norm: dict, worlds, trajs, seeds, metrics, weights: dict | None = None) -> Score:
    """J of a flown candidate (the module's docstring): the ratios to the
    hand gains' means `norm`, averaged over worlds (by `weights`, name ->
    weight, default 1 each), half mean half worst."""
    means, n, bad, detail = means_of(rows, cand, worlds, trajs, seeds, metrics)
    if n == 0:                          # refused: nothing was flown
        return Score(REFUSED_J, "refused", 0, 0, "refused by the params check", means)
    wt = np.array([(weights or {}).get(w, 1.0) for w in worlds], float)
    if wt.sum() <= 0:
        wt = np.ones(len(worlds))
    ratios = []
    for tr in trajs:
        for m in metrics:
            for a in AXES:
                r = np.array([means[(w, tr, m, a)] / norm[(w, tr, m, a)] for w in worlds])
                use = np.isfinite(r) & (wt > 0)     # a world and trajectory where every flight diverged: none
                ratios.append(float(np.sum(wt[use] * r[use]) / np.sum(wt[use])) if use.any() else math.nan)
    ratios = np.array(ratios)
    ok = np.isfinite(ratios)
    J = 0.5 * (float(np.mean(ratios[ok])) + float(np.max(ratios[ok]))) if ok.any() else math.nan
    if bad:
        # a failure: the penalty by the share diverged; the errors of the rest only break ties (at most 0.02)
        tie = min(J, 2.0) if math.isfinite(J) else 2.0
        return Score(PENALTY * (1.0 + bad / n) + tie / 100.0, "diverged", n, bad, detail, means)
    return Score(J, "ok", n, 0, "", means)


def normalizer(rows, worlds, trajs, seeds, metrics) -> dict:
    """The hand gains' means, the objective's units (1 m where every flight
    of theirs diverged in a world and trajectory, which the report says)."""
    means, *_ = means_of(rows, "hand", worlds, trajs, seeds, metrics)
    return {k: (v if math.isfinite(v) and v > 0 else 1.0) for k, v in means.items()}


# ------------------------------------------------------------ the search
def _optuna():
    try:
        import optuna
    except ImportError:
        raise TuneError("mavctl tune needs Optuna, which is not installed: pip install optuna") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    return optuna


def distributions(gains: list[Gain]) -> dict:
    optuna = _optuna()
    D = optuna.distributions
    return {g.name: (D.IntDistribution(int(g.lo), int(g.hi)) if g.integer else
                     D.FloatDistribution(g.lo, g.hi, log=g.log)) for g in gains}


def make_sampler(kind: str, seed: int, generation: int, index: int):
    """The sampler of generation `index`: seeded with (seed, index), so that a
    resumed run asks what an uninterrupted one would."""
    optuna = _optuna()
    s = int(np.random.SeedSequence([seed, index]).generate_state(1)[0])
    if kind == "cmaes":
        try:
            import cmaes  # noqa: F401
        except ImportError:
            raise TuneError("--sampler cmaes needs the cmaes package: pip install cmaes") from None
        return optuna.samplers.CmaEsSampler(seed=s, popsize=max(2, generation), n_startup_trials=0)
    return optuna.samplers.TPESampler(seed=s, n_startup_trials=generation, multivariate=True, constant_liar=True)


def open_study(journal: Path, sampler_kind: str, seed: int, generation: int, first: dict | None):
    """The study in DIR's journal (created, with `first` enqueued, if new)."""
    optuna = _optuna()
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend
    storage = JournalStorage(JournalFileBackend(str(journal)))
    new = not optuna.study.get_all_study_names(storage)
    study = optuna.create_study(storage=storage, study_name="tune", direction="minimize", load_if_exists=True,
                                sampler=make_sampler(sampler_kind, seed, generation, 0))
    if new and first is not None:
        study.enqueue_trial(first)
    return study


def search(study, gains: list[Gain], evaluate, budget: int, generation: int, sampler_kind: str = "tpe",
           seed: int = 0, on_told=None) -> None:
    """Ask, evaluate and tell until `budget` trials are told: `generation`
    candidates at a time; evaluate([(trial number, {name: value})]) -> [J].
    A trial asked but not told (an interrupted run) is evaluated first."""
    optuna = _optuna()
    TS = optuna.trial.TrialState
    dists = distributions(gains)
    running = study.get_trials(deepcopy=False, states=(TS.RUNNING,))
    if running:
        for t, J in zip(running, evaluate([(t.number, dict(t.params)) for t in running])):
            study.tell(t.number, J)
            if on_told:
                on_told(study)
    while True:
        trials = study.get_trials(deepcopy=False)
        n = len(trials)
        if n >= budget:
            return
        g = 1 + max((t.user_attrs.get("generation", 0) for t in trials), default=-1)
        study.sampler = make_sampler(sampler_kind, seed, generation, g)
        asked = []
        for _ in range(min(generation, budget - n)):
            t = study.ask(dists)
            t.set_user_attr("generation", g)
            asked.append(t)
        for t, J in zip(asked, evaluate([(t.number, dict(t.params)) for t in asked])):
            study.tell(t, J)
        if on_told:
            on_told(study)


# ------------------------------------------------------------ the run
@dataclass
class Tuner:
    """What a tune flies and how it scores it (run() builds it)."""
    base: str
    base_raw: dict
    hand_values: dict
    gains: list
    worlds: list                # [World]: the base world first (no overrides)
    trajs: list
    seeds: list
    holdout: list
    metrics: list
    flights: Flights
    refused: dict = field(default_factory=dict)     # cand -> the check's reason

    @property
    def weights(self) -> dict:
        return {w.name: w.weight for w in self.worlds}

    def raw(self, overrides: dict, world: World) -> dict:
        return with_overrides(self.base_raw, {**overrides, **world_values(world, self.hand_values)})

    def jobs(self, cand: str, overrides: dict, seeds, worlds=None) -> list | None:
        """The candidate in each world, checked; None (and the reason kept) if refused."""
        from .params import check_raw
        out = []
        for w in worlds or self.worlds:
            raw = self.raw(overrides, w)
            problems = check_raw(raw, f"{cand}" + ("" if w.name == BASE_WORLD else f" in world {w.name}"))
            if problems:
                self.refused[cand] = problems[0]
                return None
            out.append((cand, w.name, raw, self.trajs, seeds))
        return out

    def evaluate(self, cands: list, norm: dict, seeds, worlds=None) -> list[Score]:
        """[(cand, overrides)] -> their scores, flying what they need."""
        jobs, ok = [], []
        for cand, over in cands:
            j = self.jobs(cand, over, seeds, worlds)
            ok.append(j is not None)
            if j is not None:
                jobs += j
            elif self.flights.progress is not None:
                pr = self.flights.progress
                pr.total = max(pr.done, pr.total - len(self.trajs) * len(seeds) * len(worlds or self.worlds))
        self.flights.fly(jobs)
        names = [w.name for w in (worlds or self.worlds)]
        return [score(self.flights.rows, cand, norm, names, self.trajs, seeds, self.metrics, self.weights) if good
                else Score(REFUSED_J, "refused", detail=self.refused[cand]) for (cand, _), good in zip(cands, ok)]


def _bar(total: int, enabled: bool):
    """sweep.Progress over the flights to fly, with the search's state after it."""
    from .sweep import Progress

    class Bar(Progress):
        extra = ""

        def line(self) -> str:
            return super().line() + self.extra

    return Bar(total, enabled=enabled, name="tune", unit="flights")


@dataclass
class TuneResult:
    out: Path
    tuned_path: Path
    report_path: Path
    best: dict                  # the best trial: number, J (training), values, overrides
    hand_holdout: Score
    tuned_holdout: Score
    worlds_holdout: dict        # world -> (hand Score, tuned Score) on the held-out seeds, that world alone
    trials: int
    refused: int
    diverged: int
    flown: int
    wall_s: float
    workers: int
    ok: bool
    verdict: str
    sensitivity: list = field(default_factory=list)
    importance: dict = field(default_factory=dict)


def _spec(args: dict) -> dict:
    base = Path(args["params"])
    spec = {k: v for k, v in args.items() if k not in ("budget", "workers", "scheduler", "out", "progress")}
    spec["params"] = str(base.resolve())
    spec["params_sha1"] = hashlib.sha1(base.read_bytes()).hexdigest()
    if args.get("worlds"):
        spec["worlds"] = str(Path(args["worlds"]).resolve())
        spec["worlds_sha1"] = hashlib.sha1(Path(args["worlds"]).read_bytes()).hexdigest()
    return json.loads(json.dumps(spec))


def check_seeds(seeds, holdout) -> None:
    if not seeds:
        raise TuneError("--seeds: give at least one seed")
    if not holdout:
        raise TuneError("--holdout: give at least one seed")
    common = sorted(set(seeds) & set(holdout))
    if common:
        shown = ", ".join(str(s) for s in common[:5]) + (", ..." if len(common) > 5 else "")
        raise TuneError(f"--holdout: seeds {shown} are also in --seeds; held-out seeds must not be trained on")


def run(params: str, gains: str, seeds, holdout, budget: int = 200, objective: str = "max,rms",
        worlds: str | None = None, workers: int | None = None, scheduler: str | None = None,
        trajectory: str = "infinity,circle", duration: float | None = None, controller: str = "c4",
        generation: int = 16, sampler: str = "tpe", seed: int = 0, span: float | None = None,
        out: str | Path = "out/tune", progress: bool = True, command: str = "", on_chunk=None) -> TuneResult:
    """The tune: search, held-out check, outputs (the module's docstring)."""
    from . import params as params_mod
    from .control.cascade import KINDS
    t0 = time.monotonic()
    base_p = params_mod.load(params)                     # a bad base fails here, in one line
    hand_values = base_p.values
    seeds, holdout = [int(s) for s in seeds], [int(s) for s in holdout]
    check_seeds(seeds, holdout)
    metrics = [m.strip() for m in objective.split(",") if m.strip()]
    if not metrics or any(m not in OBJECTIVES for m in metrics) or len(set(metrics)) != len(metrics):
        raise TuneError(f"--objective {objective!r}: one or more of {', '.join(OBJECTIVES)}, comma-separated")
    trajs = [t.strip() for t in trajectory.split(",") if t.strip()]
    if not trajs or any(t not in TRAJECTORIES for t in trajs) or len(set(trajs)) != len(trajs):
        raise TuneError(f"--trajectory {trajectory!r}: one or more of {', '.join(TRAJECTORIES)}, comma-separated")
    if controller not in KINDS:
        raise TuneError(f"--controller {controller!r}: choose from {', '.join(KINDS)}")
    if not (isinstance(budget, int) and budget >= 1):
        raise TuneError(f"--budget {budget!r}: a number of candidates, at least 1")
    if not (isinstance(generation, int) and generation >= 1):
        raise TuneError(f"--generation {generation!r}: candidates per generation, at least 1")
    if sampler not in ("tpe", "cmaes"):
        raise TuneError(f"--sampler {sampler!r}: choose tpe or cmaes")
    if workers is not None and not (isinstance(workers, int) and workers >= 1):
        raise TuneError(f"--workers {workers!r}: a number of processes, at least 1")
    if span is not None and not (math.isfinite(span) and span > 1.0):
        raise TuneError(f"--span {span!r}: a factor above 1")
    if duration is None:
        duration = float(base_p.scenario.duration)
    if not (math.isfinite(duration) and duration > base_p.scenario.settle):
        raise TuneError(f"--duration {duration!r}: must be longer than scenario.settle ({base_p.scenario.settle:g} s)")
    space = parse_gains(gains, hand_values, span)
    world_list = [World(BASE_WORLD, {})] + (read_worlds(worlds) if worlds else [])
    _optuna()
    out = Path(out)
    from .fly_cli import prepare_out
    prepare_out(out)
    spec = _spec({"params": params, "gains": gains, "seeds": seeds, "holdout": holdout, "objective": metrics,
                  "worlds": worlds, "trajectory": trajs, "duration": duration, "controller": controller,
                  "generation": generation, "sampler": sampler, "seed": seed, "span": span})
    spec_path = out / "tune.json"
    if spec_path.exists():
        try:
            old = json.loads(spec_path.read_text())
        except (OSError, ValueError):
            old = None
        if old is not None and {k: old.get(k) for k in spec} != spec:
            diff = sorted(k for k in spec if old.get(k) != spec[k])
            raise TuneError(f"--out {out}: holds another tune ({', '.join(diff)} differ); give another --out")
    spec_path.write_text(json.dumps(spec, indent=2) + "\n")

    if scheduler:
        from .sweep import dask_workers
        n_workers = workers or dask_workers(scheduler)
    else:
        n_workers = workers or os.cpu_count() or 1
    per_cand = len(world_list) * len(trajs) * len(seeds)
    journal = out / "trials.journal"
    first = {g.name: (int(round(g.hand)) if g.integer else min(max(g.hand, g.lo), g.hi)) for g in space}
    study = open_study(journal, sampler, seed, generation, first)
    told = len([t for t in study.get_trials(deepcopy=False) if t.state.is_finished()])
    have = len(read_flights(out / "flights.csv"))
    # what is left to fly, as far as it is known now (a refused candidate takes its share off)
    todo = (max(0, budget - told) + 1) * per_cand + 2 * len(world_list) * len(trajs) * len(holdout) \
        + 2 * len(space) * per_cand
    bar = _bar(max(0, todo - (have if told == 0 else 0)), progress)
    if have and progress:
        print(f"tune: resuming: {have} flights and {told} trials already in {out}", file=sys.stderr)
    fl = Flights(out / "flights.csv", str(Path(params).resolve()), controller, duration, n_workers, scheduler, bar)
    fl.on_chunk = on_chunk
    tuner = Tuner(params, params_mod.read_raw(params), hand_values, space, world_list, trajs, seeds, holdout, metrics,
                  fl)
    try:
        # the hand gains: the objective's units and the first trial's figure
        hand_jobs = tuner.jobs("hand", {}, seeds)
        if hand_jobs is None:
            raise TuneError(f"{params}: {tuner.refused['hand']}")
        fl.fly(hand_jobs)
        norm = normalizer(fl.rows, [w.name for w in world_list], trajs, seeds, metrics)
        hand_train = score(fl.rows, "hand", norm, [w.name for w in world_list], trajs, seeds, metrics, tuner.weights)
        hand_ref = tuner.jobs("hand-values", gain_overrides(space, first, hand_values), seeds)
        if hand_ref is None:
            raise TuneError(f"--gains: the hand values as searched are refused: {tuner.refused['hand-values']}")
        best = [math.inf]
        hand_over = gain_overrides(space, first, hand_values)
        exact = all(np.allclose(np.asarray(v, float), np.asarray(hand_values[k], float)) for k, v in hand_over.items())

        def cand_of(number: int, over: dict) -> str:
            """A trial's name in flights.csv: the hand gains' flights serve the trial that is them."""
            return "hand" if exact and over == hand_over else _trial_cand(number)

        def evaluate(cands):
            overs = [(i, gain_overrides(space, v, hand_values)) for i, v in cands]
            sc = tuner.evaluate([(cand_of(i, o), o) for i, o in overs], norm, seeds)
            return [s.J for s in sc]

        def on_told(st):
            ts = [t for t in st.get_trials(deepcopy=False) if t.state.is_finished() and t.value is not None]
            if ts:
                best[0] = min(t.value for t in ts)
            bar.extra = f"  trial {len(ts)}/{budget}  best J {best[0]:.3f}"

        search(study, space, evaluate, budget, generation, sampler, seed, on_told)

        # the best by training J, then the held-out check beside the hand gains
        trials = [t for t in study.get_trials(deepcopy=False) if t.state.is_finished() and t.value is not None]
        bt = min(trials, key=lambda t: (t.value, t.number))
        best_over = gain_overrides(space, dict(bt.params), hand_values)
        best_cand = cand_of(bt.number, best_over)
        names = [w.name for w in world_list]
        fl.fly(tuner.jobs("hand", {}, holdout) + ((tuner.jobs(best_cand, best_over, holdout) or [])
                                                  if best_cand != "hand" else []))
        norm_h = normalizer(fl.rows, names, trajs, holdout, metrics)
        hand_h = score(fl.rows, "hand", norm_h, names, trajs, holdout, metrics, tuner.weights)
        tuned_h = score(fl.rows, best_cand, norm_h, names, trajs, holdout, metrics, tuner.weights)
        per_world = {w: (score(fl.rows, "hand", norm_h, [w], trajs, holdout, metrics),
                         score(fl.rows, best_cand, norm_h, [w], trajs, holdout, metrics)) for w in names}
        sens = sensitivity(tuner, space, best_cand, dict(bt.params), norm, seeds) if bt.value < PENALTY else []
        imp = importance(study)
    except KeyboardInterrupt:
        bar.close()
        print(f"tune: interrupted: {len(fl.rows)} flights are in {fl.path} and the trials in {journal}; "
              "the same command resumes", file=sys.stderr)
        raise
    finally:
        fl.close()
    bar.close()
    n_ref = sum(1 for t in trials if t.value >= REFUSED_J)
    n_div = sum(1 for t in trials if PENALTY <= t.value < REFUSED_J)
    ok, verdict = judge(hand_h, tuned_h, best_cand == "hand")
    best = {"number": bt.number, "J": bt.value, "values": dict(bt.params), "overrides": best_over,
            "hand_train_J": hand_train.J}
    tuned_path = write_tuned(out, params, best_over, command, seeds, holdout, metrics, trajs, controller, duration,
                             worlds, bt, tuned_h, verdict)
    best["cand"] = best_cand
    res = TuneResult(out, tuned_path, out / "report.md", best, hand_h, tuned_h, per_world, len(trials), n_ref, n_div,
                     fl.flown, time.monotonic() - t0, n_workers, ok, verdict, sens, imp)
    convergence_plot(trials, out / "convergence.png")
    res.report_path.write_text(report_markdown(res, tuner, command, space, hand_h, tuned_h))
    return res


def judge(hand_h: Score, tuned_h: Score, is_hand: bool = False) -> tuple[bool, str]:
    """The held-out verdict: accepted when the tuned gains did not diverge on
    any held-out flight and their J is at most the hand gains'."""
    ok = tuned_h.status == "ok" and tuned_h.J <= hand_h.J + 1e-12
    if tuned_h.status == "refused":
        verdict = "REJECTED: every candidate was refused by the params check"
    elif tuned_h.status != "ok":
        verdict = (f"REJECTED: the tuned gains diverged on {tuned_h.diverged} of {tuned_h.flights} held-out "
                   f"flights ({tuned_h.detail})")
    elif not ok:
        verdict = (f"REJECTED: the tuned gains are worse than the hand gains on the held-out seeds "
                   f"(J = {tuned_h.J:.3f}, the hand gains {hand_h.J:.3f})")
    else:
        verdict = (f"accepted: held-out J = {tuned_h.J:.3f} (the hand gains: {hand_h.J:.3f}), no held-out flight of "
                   "the tuned gains diverged")
    if is_hand:
        verdict += "; no candidate beat the hand gains on the training seeds, so tuned.toml repeats them"
    return ok, verdict


def _trial_cand(number: int) -> str:
    return f"t{number:04d}"


def sensitivity(tuner: Tuner, space: list, best_cand: str, best_values: dict, norm: dict, seeds) -> list:
    """One gain at a time x0.8 and x1.2 around the best (clipped to its
    range; an integer +-2), scored as the search scores (the training seeds,
    every world): each (gain, J at -, J at the best, J at +, statuses)."""
    cands = [(best_cand, gain_overrides(space, best_values, tuner.hand_values))]
    for g in space:
        for sign, f in (("-", 0.8), ("+", 1.2)):
            v = dict(best_values)
            v[g.name] = (min(max(v[g.name] + (2 if sign == "+" else -2), g.lo), g.hi) if g.integer
                         else min(max(v[g.name] * f, g.lo), g.hi))
            cands.append((f"s{sign}{g.name}@{best_cand}", gain_overrides(space, v, tuner.hand_values)))
    sc = tuner.evaluate(cands, norm, seeds)
    j0 = sc[0].J
    return [(g.name, sc[1 + 2 * i].J, j0, sc[2 + 2 * i].J, sc[1 + 2 * i].status, sc[2 + 2 * i].status)
            for i, g in enumerate(space)]


def importance(study) -> dict:
    """Optuna's PED-ANOVA importance of each gain over the feasible trials
    ({} when there are too few)."""
    optuna = _optuna()
    warnings.filterwarnings("ignore", message="PedAnovaImportanceEvaluator computes")
    try:
        return dict(optuna.importance.get_param_importances(
            study, evaluator=optuna.importance.PedAnovaImportanceEvaluator(),
            target=lambda t: t.value if t.value is not None and t.value < PENALTY else PENALTY))
    except (RuntimeError, ValueError, ZeroDivisionError):
        return {}


# ------------------------------------------------------------ outputs
def write_tuned(out: Path, base: str, overrides: dict, command: str, seeds, holdout, metrics, trajs, controller,
                duration, worlds, bt, tuned_h: Score, verdict: str) -> Path:
    """DIR/tuned.toml: extends the base (relative path) with the tuned keys
    only (mavctl.params_cli.toml_text), its comment saying what made it."""
    from .params_cli import toml_text
    path = out / "tuned.toml"
    sections: dict = {}
    for k, v in overrides.items():
        sec, key = k.split(".", 1)
        sections.setdefault(sec, {})[key] = v
    header = "\n".join([
        f"Written by `mavctl tune` (trial {bt.number}); {verdict}.",
        f"Command: {command or '(mavctl.tune.run)'}",
        f"Trained on seeds {seeds_text(seeds)}, held out {seeds_text(holdout)}; {controller}, "
        f"{', '.join(trajs)}, {duration:g} s; worlds: the base file's" + (f" and {worlds}" if worlds else "") + ".",
        f"Objective ({', '.join(metrics)}; 1 = the hand gains): training {bt.value:.4f} (biased low), "
        f"held-out {tuned_h.J:.4f}.",
    ])
    extends = os.path.relpath(os.path.abspath(base), os.path.abspath(out))
    path.write_text(toml_text(sections, header, extends))
    return path


def convergence_plot(trials, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = np.array([t.number for t in trials])
    J = np.array([t.value for t in trials], float)
    order = np.argsort(n)
    n, J = n[order], J[order]
    ok = J < PENALTY
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    if ok.any():
        ax.plot(n[ok], J[ok], ".", ms=4, alpha=0.6, color="tab:blue", label="candidate (training J)")
        top = float(np.max(J[ok])) * 1.05
    else:
        top = 2.0
    best = np.minimum.accumulate(np.where(ok, J, np.inf))
    if np.isfinite(best).any():
        ax.step(n, best, where="post", color="tab:orange", label="best so far")
    div, ref = (J >= PENALTY) & (J < REFUSED_J), J >= REFUSED_J
    if div.any():
        ax.plot(n[div], np.full(div.sum(), top), "x", color="tab:red", ms=4, label="diverged (penalty)")
    if ref.any():
        ax.plot(n[ref], np.full(ref.sum(), top), "|", color="gray", ms=6, label="refused by the params check")
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="J = 1: the hand gains' errors")
    ax.set_xlabel("trial")
    ax.set_ylabel("training objective J (lower is better)")
    ax.set_title("mavctl tune: convergence (training seeds; biased low)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _value_text(v) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_value_text(x) for x in v) + "]"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _fmt(x) -> str:
    return "-" if not (isinstance(x, float) and math.isfinite(x)) else f"{x:.4f}"


def holdout_table(rows: dict, hand: str, tuned: str, world: str, trajs, seeds) -> str:
    """Held-out, one world: settled max and RMS per axis (mean over the seeds
    that did not diverge) and the diverged count, hand against tuned."""
    lines = ["| trajectory | gains | max x / y / z (m) | RMS x / y / z (m) | diverged |", "|---|---|---|---|---|"]
    for tr in trajs:
        ms = {}
        for who, cand in (("hand", hand), ("tuned", tuned)):
            m, n, bad, _ = means_of(rows, cand, [world], [tr], seeds, ["max", "rms"])
            ms[who] = m
            lines.append(f"| {tr} | {who} | " + " / ".join(_fmt(m[(world, tr, 'max', a)]) for a in AXES) + " | "
                         + " / ".join(_fmt(m[(world, tr, 'rms', a)]) for a in AXES) + f" | {bad}/{n} |")
        ch = []
        for met in ("max", "rms"):
            ch.append(" / ".join(
                f"{100 * (ms['tuned'][(world, tr, met, a)] / ms['hand'][(world, tr, met, a)] - 1):+.1f} %"
                if ms['hand'][(world, tr, met, a)] > 0 and math.isfinite(ms['tuned'][(world, tr, met, a)]) else "-"
                for a in AXES))
        lines.append(f"| {tr} | change | {ch[0]} | {ch[1]} | |")
    return "\n".join(lines)


def report_markdown(res: TuneResult, tuner: Tuner, command: str, space, hand_h: Score, tuned_h: Score) -> str:
    best_cand = res.best["cand"]
    L = ["# mavctl tune: report", "",
         f"Command: `{command or '(mavctl.tune.run)'}`", "",
         f"Base file: `{tuner.base}`; controller flown in process on the batched simulator (mavctl.batch); "
         f"trajectories {', '.join(tuner.trajs)}; {tuner.flights.duration:g} s flights, scenario.settle "
         f"left out; training seeds {seeds_text(tuner.seeds)}, held-out seeds {seeds_text(tuner.holdout)}; "
         f"worlds: {', '.join(w.name for w in tuner.worlds)}.", "",
         "**The held-out figure is the one that counts.** The best training figure is biased low: it is the "
         "smallest of many noisy estimates on the same seeds, so part of its gain is luck on those seeds. "
         "The held-out seeds were never flown during the search.", "",
         f"**Verdict: {res.verdict}.**", "",
         "## The objective", "",
         f"J: for each world, trajectory, axis and metric ({', '.join(tuner.metrics)}; settled, after "
         "scenario.settle), the candidate's mean over the seeds divided by the hand gains' mean on the same "
         "seeds; averaged over the worlds (by their weights); J is half the mean plus half the largest of "
         f"those ratios. J = 1 is the hand gains, lower is better. A candidate with a diverged flight scores "
         f"{PENALTY:g} x (1 + the share diverged), plus at most 0.02 from its other flights' errors (a "
         f"tie-break); one the params check refuses is not flown and scores {REFUSED_J:g}.", "",
         "| | J |", "|---|---|",
         f"| hand gains, training seeds | {res.best['hand_train_J']:.4f} |",
         f"| best trial ({res.best['number']}), training seeds (biased low) | {res.best['J']:.4f} |",
         f"| best trial, held-out seeds | {tuned_h.J:.4f}{' (diverged)' if tuned_h.status != 'ok' else ''} |",
         f"| hand gains, held-out seeds | {hand_h.J:.4f} |", "",
         f"Trials: {res.trials} ({res.refused} refused by the params check and never flown, {res.diverged} with "
         f"a diverged flight); {res.flown} flights flown by this run; {res.wall_s:.0f} s wall on {res.workers} "
         "workers.", "",
         "## The gains", "",
         "| gain | searched range | hand | tuned |", "|---|---|---|---|"]
    for g in space:
        L.append(f"| {g.name} | [{g.lo:.4g}, {g.hi:.4g}]{' log' if g.log else ''} | {g.hand:.4g} | "
                 f"{res.best['values'][g.name]:.4g} |")
    L += ["", "## Held-out seeds: hand against tuned", "",
          "Mean over the held-out seeds of the settled max and RMS error per axis (of the flights that did not "
          "diverge), and the diverged count.", ""]
    for w in tuner.worlds:
        what = "the base file's world" if w.name == BASE_WORLD else \
            ", ".join(f"{k} = {_value_text(v)}" for k, v in world_values(w, tuner.hand_values).items())
        hw, tw = res.worlds_holdout[w.name]
        role = "" if w.weight == 1.0 else (f"; weight {w.weight:g}" if w.weight else
                                            "; weight 0: a divergence here fails a candidate, its errors do not count")
        L += [f"### World `{w.name}` ({what}{role})", "", holdout_table(tuner.flights.rows, "hand", best_cand, w.name,
                                                                   tuner.trajs, tuner.holdout), "",
              f"J in this world alone: tuned {tw.J:.4f}, hand {hw.J:.4f}"
              f"{' (the hand gains diverged: penalty)' if hw.status != 'ok' else ''}.", ""]
    L += ["## Convergence", "", "![convergence](convergence.png)", "",
          "Each candidate's training J, the best so far, diverged candidates (penalty) and refused ones on the top "
          "line.", "",
          "## Which gains mattered", ""]
    if res.sensitivity:
        L += ["One at a time around the best, scored as the search scores (training seeds, every world): J with "
              "the gain x0.8 and x1.2 (clipped to its range; an integer -2 and +2). A J above 10 is a candidate "
              "that diverged somewhere.", "",
              "| gain | J at x0.8 | J at the best | J at x1.2 |", "|---|---|---|---|"]
        for name, jm, j0, jp, sm, sp in res.sensitivity:
            L.append(f"| {name} | {jm:.4f}{' (' + sm + ')' if sm != 'ok' else ''} | {j0:.4f} | "
                     f"{jp:.4f}{' (' + sp + ')' if sp != 'ok' else ''} |")
        L.append("")
    if res.importance:
        L += ["Optuna's PED-ANOVA importance over the trials (diverged and refused ones at the penalty):", "",
              "| gain | importance |", "|---|---|"]
        L += [f"| {k} | {v:.3f} |" for k, v in sorted(res.importance.items(), key=lambda kv: -kv[1])]
        L.append("")
    L += ["## Files", "", "- `tuned.toml`: extends the base file with the tuned keys; its comment gives the command.",
          "- `flights.csv`: every flight flown (cand `hand`, `tNNNN` a trial, `s-GAIN@tNNNN`/`s+GAIN@tNNNN` the "
          "sensitivity around that trial).",
          "- `trials.journal`: Optuna's journal of the trials; `tune.json`: the arguments.", ""]
    return "\n".join(L)


# ------------------------------------------------------------ the command
def _cmd(args) -> int:
    import signal

    def stop(signum, frame):            # a kill stops as Ctrl-C does: the workers too, the tables kept
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, stop)
    seeds = _seeds(args.seeds, "--seeds")
    holdout = _seeds(args.holdout, "--holdout")
    command = "mavctl " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["tune"] else \
        "mavctl tune " + " ".join(f"--{k.replace('_', '-')} {shlex.quote(str(v))}" for k, v in vars(args).items()
                                  if k not in ("func", "cmd", "quiet") and v is not None)
    res = run(args.params, args.gains, seeds, holdout, args.budget, args.objective, args.worlds, args.workers,
              args.scheduler, args.trajectory, args.duration, args.controller, args.generation, args.sampler,
              args.seed, args.span, args.out, progress=not args.quiet, command=command)
    print(f"held-out seeds (the tables per world are in {res.report_path}):")
    for w in res.worlds_holdout:
        hw, tw = res.worlds_holdout[w]
        print(f"  world {w}: J tuned {tw.J:.4f}, hand {hw.J:.4f}; diverged: tuned {tw.diverged}/{tw.flights}, "
              f"hand {hw.diverged}/{hw.flights}")
    print(f"best trial {res.best['number']}: training J {res.best['J']:.4f} (biased low), held-out J "
          f"{res.tuned_holdout.J:.4f}; {res.trials} trials, {res.refused} refused, {res.diverged} diverged; "
          f"{res.flown} flights flown now in {res.wall_s:.0f} s on {res.workers} workers")
    print(f"{res.verdict}; wrote {res.tuned_path}, {res.report_path} and convergence.png in {res.out}")
    return 0 if res.ok else 1


def _seeds(text: str, option: str) -> list[int]:
    from .study_cli import parse_seeds
    try:
        return parse_seeds(text)
    except UsageError as e:
        raise TuneError(str(e).replace("--seeds", option, 1)) from None


def _budget(text: str) -> int:
    import argparse
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: a whole number of candidates") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: at least 1")
    return v


def add_commands(sub) -> None:
    from .fly_cli import number
    s = sub.add_parser("tune", help="search gains on the batched simulator; judge them on held-out seeds",
                       description="Search the named gains (Optuna) over training seeds on the batched "
                                   "simulator, fly the best on held-out seeds beside the hand gains, and write "
                                   "tuned.toml, report.md and convergence.png in --out (docs/tuning.md).")
    s.add_argument("--params", default="params/sitl.toml", help="the base params file (the hand gains)")
    s.add_argument("--gains", required=True,
                   help="keys to search: section.key (one value for a per-axis key), section.key[xy,z] (groups "
                        "of axes), section.key=LO:HI (a narrower range); comma-separated, quoted")
    s.add_argument("--seeds", default="1-20", help="training seeds: N, N-M or a comma-separated list")
    s.add_argument("--holdout", default="21-40", help="held-out seeds (none of --seeds)")
    s.add_argument("--budget", type=_budget, default=200, help="candidates to try (a rerun with more continues)")
    s.add_argument("--objective", default="max,rms", help="max, rms and/or iae (settled, per axis), comma-separated")
    s.add_argument("--worlds", default=None, help="WORLDS.toml: perturbed worlds the objective is averaged over")
    s.add_argument("--trajectory", default="infinity,circle", help="comma-separated (default: both of the paper's)")
    s.add_argument("--duration", type=number(0.0, 86400.0, "s", lo_open=True), default=None,
                   help="s (default: the params file's)")
    s.add_argument("--controller", default="c4")
    s.add_argument("--generation", type=_budget, default=16, help="candidates asked and flown together")
    s.add_argument("--sampler", choices=("tpe", "cmaes"), default="tpe")
    s.add_argument("--seed", type=int, default=0, help="the optimiser's seed")
    s.add_argument("--span", type=float, default=None,
                   help="search [hand/F, hand*F] within the declared range (default: the declared range)")
    s.add_argument("--workers", type=int, default=None, help="processes (default: every core)")
    s.add_argument("--scheduler", default=None, help="a Dask distributed scheduler's address (tcp://host:8786)")
    s.add_argument("--out", default="out/tune")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd)

"""`mavctl sweep`: a grid of gains or conditions flown over many seeds, in
process, on every core or on a Dask cluster, resumable.

    mavctl sweep --params params/sitl.toml --grid grid.toml --seeds 1-100 --workers 2 --out out/sweep

The grid file names params keys (mavctl/params.py) and the values to try;
every combination is a setting, flown once per seed:

    [grid]
    "position.K" = [2.2, 2.6, 3.0]
    "sensors.vel_noise" = [0.02, 0.05]
    controller = ["c1", "c4"]          # optional: also a grid dimension (as is trajectory)

    [fixed]                            # optional: overrides of every setting
    "scenario.delay_model" = "paper"

Each setting is a params file that extends --params with its overrides
(`mavctl.study.variant`, kept in DIR/settings/); a setting the params check
refuses is reported as refused, with the reason, and not flown.  Flights are
flown in chunks by the batched simulator (`mavctl.batch`, c1-c4) or one by one
(`--engine single`, and for px4); each chunk is one task for a local process
pool (--workers) or for Dask distributed (--scheduler ADDRESS: a running
scheduler whose workers have this package installed; the tasks carry the
parameters, not file names).

DIR gets flights.csv and flights.json (one row per flight), summary.csv and
summary.json (one row per setting: mean, median, 90th percentile and max of
each metric over the flights that did not diverge) and one figure per metric
with its distribution per setting.  flights.csv is appended as chunks finish:
an interrupted sweep, run again with the same arguments, flies only what is
missing, and more seeds can be added the same way (flights.csv keeps every
flight flown in DIR; the JSON, the summary and the figures cover --seeds).
A DIR that holds another sweep (params, grid, controller, trajectory or
duration) is refused.

The flights of a setting do not depend on how they were chunked or where
they were flown: a sweep on Dask gives the table of the local run, byte for
byte (tests/test_sweep.py).
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

METRICS = ("max_abs_x", "max_abs_y", "max_abs_z", "rms_x", "rms_y", "rms_z")
SPECIAL = ("controller", "trajectory")
FLIGHT_COLUMNS = ("setting", "label", "controller", "trajectory", "duration_s", "seed", *METRICS, "worst",
                  "diverged", "detail")
SUMMARY_STATS = ("mean", "median", "p90", "max")


from .fly_cli import UsageError


class SweepError(UsageError):
    """A grid or output directory that cannot be swept; str() is the one line
    `mavctl` prints (exit status 2)."""


# ------------------------------------------------------------ the grid
@dataclass(frozen=True)
class Setting:
    index: int
    overrides: dict            # params key -> value
    controller: str
    trajectory: str | None     # None: the params file's
    label: str
    raw: dict | None = None    # the merged params file, as read_raw gives it (None: refused)
    path: str = ""
    refused: str = ""


def _fmt(v) -> str:
    return json.dumps(v, separators=(",", ":")) if not isinstance(v, str) else v


def read_toml(path, error, where: str, what: str = "file") -> dict:
    """A TOML file as a dict; a missing, unreadable or invalid one raises
    `error` with one line that starts with `where`."""
    import tomllib
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise error(f"{where}: no such {what}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"{where}: cannot read: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise error(f"{where}: not valid TOML: {e}") from None


def read_grid(path) -> tuple[dict, dict]:
    """GRID.toml -> (grid {key: [values]}, fixed {key: value})."""
    from .params import SPECS
    raw = read_toml(path, SweepError, f"{path}", "grid file")
    unknown = set(raw) - {"grid", "fixed"}
    if unknown:
        raise SweepError(f"{path}: unknown table(s) {', '.join(sorted(unknown))}; a grid file has [grid] and [fixed]")
    grid, fixed = raw.get("grid", {}), raw.get("fixed", {})
    if not isinstance(grid, dict) or not grid:
        raise SweepError(f"{path}: [grid] is missing or empty: give \"section.key\" = [values, ...]")
    for table, body in (("grid", grid), ("fixed", fixed)):
        for k, v in body.items():
            if k not in SPECS and k not in SPECIAL:
                raise SweepError(f"{path}: [{table}] {k!r}: not a params key (section.key of mavctl/params.py) "
                                 f"nor one of {', '.join(SPECIAL)}")
            if table == "grid" and (not isinstance(v, list) or not v):
                raise SweepError(f"{path}: [grid] {k!r}: must be a non-empty list of values, got {v!r}")
    return grid, fixed


def settings(base: str, grid: dict, fixed: dict, controller: str, trajectory: str | None, directory: Path) -> list:
    """Every combination of the grid, each written as a variant of base and
    checked; refused ones keep the params check's reason."""
    from . import params as params_mod
    from .control.cascade import KINDS
    from .study import variant
    keys = list(grid)
    out = []
    for i, combo in enumerate(itertools.product(*(grid[k] for k in keys))):
        over = {**fixed, **dict(zip(keys, combo))}
        ctl = over.pop("controller", controller)
        traj = over.pop("trajectory", trajectory)
        if ctl not in KINDS:
            raise SweepError(f"controller {ctl!r}: choose from {', '.join(KINDS)}")
        if traj is not None and traj not in ("circle", "infinity", "hover", "step"):
            raise SweepError(f"trajectory {traj!r}: choose from circle, infinity, hover, step")
        label = " ".join(f"{k}={_fmt(v)}" for k, v in zip(keys, combo)) or "base"
        d = directory / f"s{i:04d}"
        d.mkdir(parents=True, exist_ok=True)
        path = variant(base, over, d)
        try:
            params_mod.load(path)
            raw, why = params_mod.read_raw(path), ""
        except params_mod.ParamError as e:
            raw, why = None, str(e).split(": ", 1)[-1]
        out.append(Setting(i, over, ctl, traj, label, raw, path, why))
    return out


# ------------------------------------------------------------ flying (in the workers)
def _row(st: dict, summary, duration: float) -> dict:
    row = {"setting": st["index"], "label": st["label"], "controller": summary.controller,
           "trajectory": summary.trajectory, "duration_s": duration, "seed": summary.seed}
    for a, v in zip("xyz", summary.max_abs):
        row[f"max_abs_{a}"] = v
    for a, v in zip("xyz", summary.rms):
        row[f"rms_{a}"] = v
    row.update(worst=summary.worst, diverged=bool(summary.diverged), detail=summary.detail)
    return row


def fly_task(task: dict) -> list[dict]:
    """One chunk of flights: {"engine", "controller", "trajectory",
    "duration", "items": [(setting dict with raw params, seed), ...]} -> rows.
    Importable and picklable: the unit of work of the pool and of Dask."""
    from . import inprocess
    from . import params as params_mod
    from .study import FlightSummary, summarize
    ctl, traj, dur = task["controller"], task["trajectory"], task["duration"]
    cache: dict = {}

    def params_of(st):
        if st["index"] not in cache:
            cache[st["index"]] = params_mod.from_dict(json.loads(json.dumps(st["raw"])), st["path"])
        return cache[st["index"]]

    items = task["items"]
    rows = []
    if task["engine"] == "batch":
        from . import batch
        ps = [params_of(st) for st, _ in items]
        b = batch.fly_batch(ps, [s for _, s in items], ctl, traj, dur, record="position")
        for i, ((st, seed), p) in enumerate(zip(items, ps)):
            if math.isfinite(b.diverged[i]):
                s = FlightSummary(ctl, b.trajectory, seed, (math.nan,) * 3, (math.nan,) * 3, True,
                                  f"{ctl}: the simulation diverged at t = {b.diverged[i]:.2f} s")
            else:
                s = summarize(b.flight(i), p.scenario.settle, p.guard.max_error, ctl, b.trajectory, seed)
            rows.append(_row(st, s, dur))
        return rows
    for st, seed in items:                          # as mavctl.study.fly_inprocess, from the params themselves
        p = params_of(st)
        try:
            log = inprocess.fly(p, ctl, traj, dur, seed)
            s = summarize(log, p.scenario.settle, p.guard.max_error, ctl, log.trajectory, seed)
        except (FloatingPointError, ValueError, ArithmeticError) as e:
            s = FlightSummary(ctl, traj or p.scenario.trajectory, seed, (math.nan,) * 3, (math.nan,) * 3, True,
                              str(e))
        rows.append(_row(st, s, dur))
    return rows


# ------------------------------------------------------------ the table
def csv_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _parse_row(r: dict) -> dict:
    out = dict(r)
    out["setting"], out["seed"] = int(r["setting"]), int(r["seed"])
    out["duration_s"] = float(r["duration_s"])
    for k in (*METRICS, "worst"):
        out[k] = float(r[k])
    if r["diverged"] not in ("true", "false"):
        raise ValueError("diverged")
    out["diverged"] = r["diverged"] == "true"
    return out


def read_flights(path: Path) -> list[dict]:
    """The rows of a flights.csv; a torn or foreign line (an interrupted
    write) is left out."""
    if not path.exists():
        return []
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            try:
                if None in r or any(r.get(c) is None for c in FLIGHT_COLUMNS):
                    continue
                rows.append(_parse_row(r))
            except (ValueError, TypeError):
                continue
    return rows


def _write_csv(path: Path, columns, rows) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow([csv_value(r.get(c, "")) for c in columns])
    os.replace(tmp, path)


def _json_safe(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, np.generic):
        return _json_safe(v.item())
    return v


def summarize_settings(sets: list, rows: list) -> list[dict]:
    """One row per setting: flights, diverged and the statistics of each
    metric over the flights that did not diverge."""
    by = {}
    for r in rows:
        by.setdefault(r["setting"], []).append(r)
    out = []
    for st in sets:
        fs = by.get(st.index, [])
        ok = [r for r in fs if not r["diverged"]]
        s = {"setting": st.index, "label": st.label, "controller": st.controller,
             "trajectory": fs[0]["trajectory"] if fs else (st.trajectory or ""),
             "duration_s": fs[0]["duration_s"] if fs else math.nan,
             "flights": len(fs), "diverged": len(fs) - len(ok), "refused": st.refused}
        for m in METRICS:
            v = np.array([r[m] for r in ok], dtype=float)
            v = v[np.isfinite(v)]
            stats = (float(np.mean(v)), float(np.median(v)), float(np.percentile(v, 90)), float(np.max(v))) \
                if v.size else (math.nan,) * 4
            for name, x in zip(SUMMARY_STATS, stats):
                s[f"{m}_{name}"] = x
        s["worst"] = max((r["worst"] for r in fs), default=math.nan)
        out.append(s)
    return out


SUMMARY_COLUMNS = ("setting", "label", "controller", "trajectory", "duration_s", "flights", "diverged", "refused",
                   *(f"{m}_{s}" for m in METRICS for s in SUMMARY_STATS), "worst")


def summary_table(summary: list) -> str:
    lines = ["| setting | flights | diverged | mean settled max abs x / y / z (m) | mean RMS x / y / z (m) |",
             "|---|---|---|---|---|"]
    for s in summary:
        if s["refused"]:
            lines.append(f"| {s['label']} | refused | - | params check: {s['refused']} | - |")
            continue
        lines.append(f"| {s['label']} ({s['controller']}) | {s['flights']} | {s['diverged']} | "
                     + " / ".join(f"{s[f'max_abs_{a}_mean']:.4f}" for a in "xyz") + " | "
                     + " / ".join(f"{s[f'rms_{a}_mean']:.4f}" for a in "xyz") + " |")
    return "\n".join(lines)


def figures(sets: list, rows: list, out: Path) -> list[Path]:
    """One figure per metric: its distribution over the seeds, per setting."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    flown = [st for st in sets if not st.refused]
    paths = []
    for m in METRICS:
        data = [np.array([r[m] for r in rows if r["setting"] == st.index and not r["diverged"]
                          and math.isfinite(r[m])]) for st in flown]
        fig, ax = plt.subplots(figsize=(max(6.0, 0.6 * len(flown) + 2.0), 4.0))
        pos = np.arange(1, len(flown) + 1)
        nonempty = [(p, d) for p, d in zip(pos, data) if d.size]
        if nonempty:
            ax.boxplot([d for _, d in nonempty], positions=[p for p, _ in nonempty], widths=0.6, showfliers=False)
            rng = np.random.default_rng(0)
            for p, d in nonempty:
                ax.plot(p + rng.uniform(-0.18, 0.18, d.size), d, ".", ms=3, alpha=0.5, color="tab:blue")
        ax.set_xticks(pos)
        ax.set_xticklabels([f"{st.index}" for st in flown])
        ax.set_xlabel("setting (summary.csv)")
        ax.set_ylabel(f"{m} (m)")
        ax.set_title(f"{m}: settled error per setting, over the seeds (diverged flights left out)", fontsize=9)
        if len(flown) <= 12:
            ax.set_xticklabels([st.label.replace(" ", "\n") or "base" for st in flown], fontsize=7)
        fig.tight_layout()
        p = out / f"{m}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths


# ------------------------------------------------------------ progress
class Progress:
    """A progress bar with an ETA on stderr (one line now and then when
    stderr is not a terminal)."""

    def __init__(self, total: int, already: int = 0, stream=None, enabled: bool = True, name: str = "sweep",
                 unit: str = "flights"):
        self.total, self.done, self.already = total, 0, already
        self.name, self.unit = name, unit
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled and total > 0
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.monotonic()
        self._last = -1.0
        if self.enabled and already:
            print(f"{name}: resuming: {already} {unit} already in the table, {total} to fly", file=self.stream)

    def line(self) -> str:
        el = time.monotonic() - self.t0
        frac = self.done / self.total if self.total else 1.0
        eta = el / self.done * (self.total - self.done) if self.done else math.nan
        bar = "#" * int(round(30 * frac))
        eta_s = f"ETA {eta:5.0f} s" if math.isfinite(eta) else "ETA    ? s"
        return (f"{self.name} [{bar:<30}] {self.done}/{self.total} {self.unit} {100 * frac:3.0f}%  {el:5.0f} s  "
                f"{eta_s}")

    def update(self, n: int) -> None:
        self.done += n
        if not self.enabled:
            return
        now = time.monotonic()
        if self.tty:
            print("\r" + self.line(), end="", file=self.stream, flush=True)
        elif now - self._last >= 5.0 or self.done >= self.total:
            print(self.line(), file=self.stream, flush=True)
            self._last = now

    def close(self) -> None:
        if self.enabled and self.tty:
            print(file=self.stream, flush=True)


# ------------------------------------------------------------ running
@dataclass
class SweepResult:
    out: Path
    settings: list
    rows: list
    summary: list
    flown: int
    wall_s: float
    workers: int
    figures: list = field(default_factory=list)


def _spec(base: str, grid: dict, fixed: dict, controller: str, trajectory, duration) -> dict:
    text = Path(base).read_bytes()
    return {"params": str(Path(base).resolve()), "params_sha1": hashlib.sha1(text).hexdigest(), "grid": grid,
            "fixed": fixed, "controller": controller, "trajectory": trajectory, "duration_s": duration}


def _tasks(sets, todo, engine: str, chunk: int, workers: int) -> list[dict]:
    from .batch import batch_key
    from .control.cascade import kind
    from .params import from_dict
    groups: dict = {}
    keys: dict = {}
    for st, seed, dur in todo:
        if st.index not in keys:
            eng = engine
            if eng == "batch" and kind(st.controller).outer != "smc":
                eng = "single"                          # px4: the batch flies c1-c4
            p = from_dict(json.loads(json.dumps(st.raw)), st.path)
            keys[st.index] = (eng, st.controller, st.trajectory, dur, batch_key(p, st.trajectory, dur))
        groups.setdefault(keys[st.index], []).append((st, seed))
    tasks = []
    for (eng, ctl, traj, dur, _), items in groups.items():
        # the batch's cost per vehicle falls with its size up to a few hundred: one chunk per worker,
        # at most 256 vehicles each (so that a long sweep still reports progress and can resume)
        size = chunk or max(1, min(256, math.ceil(len(items) / max(1, workers))))
        if not chunk and eng == "batch" and size < 8:
            eng = "single"                  # a batch of a few vehicles is slower than flying them one by one
        if not chunk and eng == "single":
            size = max(1, min(16, math.ceil(len(items) / (3 * max(1, workers)))))
        for i in range(0, len(items), size):
            part = items[i:i + size]
            tasks.append({"engine": eng, "controller": ctl, "trajectory": traj, "duration": dur,
                          "items": [({"index": st.index, "label": st.label, "raw": st.raw, "path": st.path}, seed)
                                    for st, seed in part]})
    return tasks


def _run_local(tasks, workers: int, on_rows, fn=None, pool=None) -> None:
    """Each task through fn (fly_task) on `workers` processes, on_rows(its
    rows) as each finishes.  pool: a ProcessPoolExecutor to use (and keep
    open) instead of one for this call (mavctl.tune runs many in a row)."""
    fn = fn or fly_task
    if pool is None and (workers <= 1 or len(tasks) <= 1):
        for t in tasks:
            on_rows(fn(t))
        return
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    ex = pool or ProcessPoolExecutor(max_workers=workers)
    pending = set()
    try:
        pending = {ex.submit(fn, t) for t in tasks}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                on_rows(f.result())
    except BaseException:
        if pool is None:
            ex.shutdown(wait=False, cancel_futures=True)
        else:
            for f in pending:
                f.cancel()
        raise
    if pool is None:
        ex.shutdown(wait=True)


def _distributed():
    try:
        import dask.distributed
    except ImportError:
        raise SweepError("--scheduler needs Dask distributed, which is not installed: "
                         "pip install 'dask[distributed]'") from None
    return dask.distributed


def _run_dask(tasks, address: str, on_rows, fn=None, client=None) -> None:
    """As _run_local on a Dask cluster; client: one to use (and keep open)."""
    dd = _distributed()
    fn = fn or fly_task
    own = client is None
    if own:
        client = dd.Client(address, timeout="30s")
    futures = []
    try:
        futures = [client.submit(fn, t, pure=False) for t in tasks]
        for fut in dd.as_completed(futures):
            on_rows(fut.result())
    except BaseException:
        client.cancel(futures)
        raise
    finally:
        if own:
            client.close()


def dask_workers(address: str) -> int:
    """How many threads the cluster's workers have in all."""
    with _distributed().Client(address, timeout="30s") as c:
        return max(1, sum(c.nthreads().values()))


def run(base: str, grid: dict, fixed: dict | None = None, seeds=(1,), controller: str = "c4",
        trajectory: str | None = None, duration: float | None = None, workers: int | None = None,
        out: str | Path = "out/sweep", scheduler: str | None = None, engine: str = "batch", chunk: int = 0,
        progress: bool = True, make_figures: bool = True) -> SweepResult:
    """The sweep: settings x seeds, resuming what DIR already holds."""
    from . import params as params_mod
    t0 = time.monotonic()
    fixed = dict(fixed or {})
    if engine not in ("batch", "single"):
        raise SweepError(f"--engine {engine!r}: choose batch or single")
    params_mod.load(base)                           # a bad base fails here, in one line
    if duration is not None:
        duration = float(duration)
        if not (duration > 0 and math.isfinite(duration)):
            raise SweepError(f"--duration {duration!r}: must be a positive number of seconds")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    spec = _spec(base, grid, fixed, controller, trajectory, duration)
    spec_path = out / "sweep.json"
    if spec_path.exists():
        try:
            old = json.loads(spec_path.read_text())
        except (OSError, ValueError):
            old = None
        if old is not None and {k: old.get(k) for k in spec} != json.loads(json.dumps(spec)):
            raise SweepError(f"--out {out}: holds another sweep ({spec_path} differs: params, grid, controller, "
                             "trajectory or duration); give another --out")
    sets = settings(base, grid, fixed, controller, trajectory, out / "settings")
    spec_path.write_text(json.dumps({**spec, "settings": [{"setting": s.index, "label": s.label,
                                                           "overrides": s.overrides, "controller": s.controller,
                                                           "refused": s.refused} for s in sets]},
                                    indent=2) + "\n")
    flights_csv = out / "flights.csv"
    # each setting's flight time: --duration, or its own scenario.duration (which the grid may vary)
    durs = {st.index: duration if duration is not None else float(st.raw.get("scenario", {}).get(
        "duration", params_mod.SPECS["scenario.duration"].default)) for st in sets if not st.refused}
    have = [r for r in read_flights(flights_csv) if r["setting"] in durs and sets[r["setting"]].label == r["label"]
            and r["duration_s"] == durs[r["setting"]]]
    done = {(r["setting"], r["seed"]) for r in have}
    seeds = [int(s) for s in seeds]
    todo = [(st, s, durs[st.index]) for st in sets if not st.refused for s in seeds if (st.index, s) not in done]
    if scheduler:
        n_workers = workers or dask_workers(scheduler)
    else:
        n_workers = workers or os.cpu_count() or 1
    tasks = _tasks(sets, todo, engine, chunk, n_workers)

    # the table so far, rewritten clean (a torn last line goes), then appended chunk by chunk
    _write_csv(flights_csv, FLIGHT_COLUMNS, sorted(have, key=lambda r: (r["setting"], r["seed"])))
    bar = Progress(len(todo), already=len(done), enabled=progress)
    new_rows: list = []
    fh = open(flights_csv, "a", newline="")

    def on_rows(rows):
        buf = io.StringIO()
        w = csv.writer(buf)
        for r in rows:
            w.writerow([csv_value(r.get(c, "")) for c in FLIGHT_COLUMNS])
        fh.write(buf.getvalue())
        fh.flush()
        new_rows.extend(rows)
        bar.update(len(rows))

    try:
        if scheduler:
            _run_dask(tasks, scheduler, on_rows)
        else:
            _run_local(tasks, n_workers, on_rows)
    except KeyboardInterrupt:
        bar.close()
        print(f"sweep: interrupted: {len(done) + len(new_rows)} of {len(done) + len(todo)} flights are in "
              f"{flights_csv}; the same command resumes", file=sys.stderr)
        raise
    finally:
        fh.close()
    bar.close()

    # the final tables: the rows in (setting, seed) order, whichever worker flew them
    rows = sorted(have + [_parse_row({k: csv_value(v) for k, v in r.items()}) for r in new_rows],
                  key=lambda r: (r["setting"], r["seed"]))
    wanted = set(seeds)
    rows_now = [r for r in rows if r["seed"] in wanted]
    _write_csv(flights_csv, FLIGHT_COLUMNS, rows)
    summary = summarize_settings(sets, rows_now)
    (out / "flights.json").write_text(json.dumps(_json_safe(
        {"params": spec["params"], "controller": controller, "duration_s": duration, "seeds": seeds,
         "flights": rows_now}), indent=1) + "\n")
    _write_csv(out / "summary.csv", SUMMARY_COLUMNS, summary)
    (out / "summary.json").write_text(json.dumps(_json_safe(
        {"params": spec["params"], "controller": controller, "duration_s": duration, "seeds": seeds,
         "settings": summary}), indent=1) + "\n")
    figs = figures(sets, rows_now, out) if make_figures else []
    return SweepResult(out, sets, rows_now, summary, len(new_rows), time.monotonic() - t0, n_workers, figs)


def compare_seeds(base: str, controllers, trajectory: str, duration: float | None, seeds, workers: int | None = None,
                  out: str | Path = "out/compare-seeds", fixed: dict | None = None, **kw) -> SweepResult:
    """Controllers over seeds on one scenario: the sweep with controller as
    its only grid dimension (what `compare --seeds` runs)."""
    return run(base, {"controller": list(controllers)}, fixed or {}, seeds, controllers[0], trajectory, duration,
               workers, out, **kw)


# ------------------------------------------------------------ the command
def _cmd(args) -> int:
    from .study_cli import parse_seeds
    grid, fixed = read_grid(args.grid)
    res = run(args.params, grid, fixed, parse_seeds(args.seeds), args.controller, args.trajectory, args.duration,
              args.workers, args.out, args.scheduler, args.engine, args.chunk, progress=not args.quiet,
              make_figures=not args.no_figures)
    print(summary_table(res.summary))
    n = len(res.rows)
    print(f"\n{n} flights ({res.flown} flown now, {res.wall_s:.1f} s wall, {res.workers} workers); wrote "
          f"{res.out / 'flights.csv'}, flights.json, summary.csv, summary.json"
          + (f" and {len(res.figures)} figures" if res.figures else "") + f" in {res.out}")
    return 0


def add_commands(sub) -> None:
    s = sub.add_parser("sweep", help="a grid of gains or conditions over many seeds, in process, resumable",
                       description="Fly every setting of a grid (GRID.toml: [grid] \"section.key\" = [values]) "
                                   "over seeds; write flights.csv/json, summary.csv/json and figures in --out.")
    s.add_argument("--params", default="params/sitl.toml", help="the base params file")
    s.add_argument("--grid", required=True, help="GRID.toml: [grid] \"section.key\" = [values, ...], optional [fixed]")
    s.add_argument("--seeds", default="1-10", help="N, N-M or a comma-separated list of them")
    s.add_argument("--controller", default="c4")
    s.add_argument("--trajectory", default=None, choices=("circle", "infinity", "hover", "step"),
                   help="default: the params file's")
    s.add_argument("--duration", type=float, default=None, help="s (default: the params file's)")
    s.add_argument("--workers", type=int, default=None, help="processes (default: every core)")
    s.add_argument("--scheduler", default=None, help="a Dask distributed scheduler's address (tcp://host:8786)")
    s.add_argument("--engine", choices=("batch", "single"), default="batch",
                   help="batch: many flights at once on numpy arrays (c1-c4); single: one by one")
    s.add_argument("--chunk", type=int, default=0, help="flights per task (default: from the sweep's size)")
    s.add_argument("--out", default="out/sweep")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--no-figures", action="store_true")
    s.set_defaults(func=_cmd)

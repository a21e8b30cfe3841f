"""The logs of a flight, written as it goes: flight.csv gets its rows as
they come (flushed every second of wall time), flight.json is rewritten
atomically at the start and at the end, so that any ending (a kill
included) leaves logs that `mavctl report` can read."""

from __future__ import annotations

import csv
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from .inprocess import COLUMNS

EXTRA_COLUMNS = ("t_vehicle", "phase", "phi_meas", "theta_meas", "psi_meas",
                 "vx_meas", "vy_meas", "vz_meas", "late_s", "compute_s", "lead_s")
CSV_COLUMNS = COLUMNS + EXTRA_COLUMNS
LOG_FILES = ("flight.csv", "flight.json", "flight.tlog")
_CODES = {float: "%.9g", np.float64: "%.9g", int: "%d"}     # row(): value type -> its format


def _json_default(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


def write_json(path: Path, doc: dict) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2, default=_json_default) + "\n")
    os.replace(tmp, path)


class FlightLogger:
    def __init__(self, out: Path, flush_s: float = 1.0):
        self.out = out
        self._f = open(out / "flight.csv", "w", newline="")
        self._w = csv.writer(self._f)
        self._w.writerow(CSV_COLUMNS)
        self._fmts: dict = {}
        self._f.flush()
        self.flush_s = flush_s
        self._t_flush = time.monotonic()
        self.rows = 0

    def row(self, values) -> None:
        values = tuple(values)
        # one format string per sequence of value types: the row csv.writer
        # would write (floats as %.9g, ints as they are, nothing to quote);
        # any other type goes through csv.writer
        kinds = tuple(map(type, values))
        fmt = self._fmts.get(kinds)
        if fmt is None:
            codes = [_CODES.get(k) for k in kinds]
            fmt = self._fmts[kinds] = None if None in codes else ",".join(codes) + self._w.dialect.lineterminator
        if fmt is None:
            self._w.writerow([f"{v:.9g}" if isinstance(v, float) else v for v in values])
        else:
            self._f.write(fmt % values)
        self.rows += 1
        now = time.monotonic()
        if now - self._t_flush >= self.flush_s:
            self._t_flush = now
            self._f.flush()

    def info(self, doc: dict) -> None:
        write_json(self.out / "flight.json", doc)

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


def nan3():
    return (math.nan,) * 3

"""Tracking metrics of a flight log: IAE, ISE and maximum absolute errors
(Tables 3-6 of the paper), in SI units, against the true state."""

from __future__ import annotations

import numpy as np

from .control.util import wrap_pi

AXES = ("x", "y", "z", "phi", "theta", "psi")


def errors(log) -> dict:
    """Position errors against the reference, attitude errors against the
    attitude the outer loop asked for (psi against psi_d)."""
    return {
        "x": log["x"] - log["x_ref"],
        "y": log["y"] - log["y_ref"],
        "z": log["z"] - log["z_ref"],
        "phi": wrap_pi(log["phi"] - log["phi_sp"]),
        "theta": wrap_pi(log["theta"] - log["theta_sp"]),
        "psi": wrap_pi(log["psi"] - log["psi_ref"]),
    }


def _integral(t, y):
    """Trapezoidal integral; works for uneven steps (MAVLink logs)."""
    if len(t) < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def compute(log, settle_s: float) -> dict:
    t = np.asarray(log["t"], dtype=float)
    e = errors(log)
    settled = t >= t[0] + settle_s
    out = {"iae": {}, "ise": {}, "max_abs_error": {}, "max_abs_error_settled": {}}
    for a in AXES:
        v = np.asarray(e[a], dtype=float)
        ok = np.isfinite(v)
        out["iae"][a] = _integral(t[ok], np.abs(v[ok]))
        out["ise"][a] = _integral(t[ok], v[ok] ** 2)
        out["max_abs_error"][a] = float(np.max(np.abs(v[ok]))) if ok.any() else float("nan")
        s = ok & settled
        out["max_abs_error_settled"][a] = float(np.max(np.abs(v[s]))) if s.any() else float("nan")
    return out


def document(trajectory: str, duration_s: float, seed: int, settle_s: float, per_controller: dict,
             **extra) -> dict:
    doc = {"trajectory": trajectory, "duration_s": duration_s, "seed": seed, "settle_s": settle_s,
           "controllers": per_controller}
    doc.update(extra)
    return doc


def table(doc: dict, key: str, fmt: str = "{:>11.5f}") -> str:
    """One of the paper's tables: a row per controller, a column per axis."""
    head = f"{'':<6}" + "".join(f"{a:>11}" for a in AXES)
    rows = [head]
    for name, m in doc["controllers"].items():
        rows.append(f"{name:<6}" + "".join(fmt.format(m[key][a]) for a in AXES))
    return "\n".join(rows)


def summary(doc: dict) -> str:
    units = "m for x, y, z; rad for phi, theta, psi; integrals over s"
    parts = [f"trajectory {doc['trajectory']}, {doc['duration_s']:g} s, seed {doc['seed']} ({units})"]
    for key, title in (("iae", "IAE"), ("ise", "ISE"), ("max_abs_error", "max |e|"),
                       ("max_abs_error_settled", f"max |e| after {doc['settle_s']:g} s")):
        parts.append(f"\n{title}\n" + table(doc, key))
    return "\n".join(parts)

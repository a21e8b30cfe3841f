"""Figures like the paper's Figs. 3-12, from flight logs.  Files only: the
Agg backend, no screen needed."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .metrics import errors  # noqa: E402


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def delay(log, out: Path) -> Path:
    """Fig. 3: the delay of the position sample in use."""
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(log["t"], log["sigma_true"], ".", ms=2, label="delay of each sample (truth)")
    ax.plot(log["t"], log["sigma_meas"], lw=0.8, label="age of the sample in use (observer)")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("sigma (s)")
    ax.legend(loc="upper right")
    return _save(fig, out / "delay.png")


def disturbances(log, out: Path) -> Path:
    """Fig. 4: real and estimated d1..d6."""
    fig, axs = plt.subplots(3, 2, figsize=(10, 7), sharex=True)
    units = ["rad/s^2"] * 3 + ["m/s^2"] * 3
    for k in range(6):
        ax = axs[k % 3, k // 3]
        ax.plot(log["t"], log[f"d{k + 1}"], "k", lw=1.2, label="real")
        ax.plot(log["t"], log[f"d{k + 1}_hat"], "r--", lw=1, label="estimated")
        ax.set_ylabel(f"d{k + 1} ({units[k]})")
        ax.set_ylim(-0.3, 0.3)
    axs[0, 0].legend(loc="upper right")
    axs[2, 0].set_xlabel("t (s)")
    axs[2, 1].set_xlabel("t (s)")
    return _save(fig, out / "disturbances.png")


def positions(log, out: Path) -> Path:
    """Fig. 5: real, measured (delayed) and estimated positions."""
    fig, axs = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for ax, a in zip(axs, "xyz"):
        ax.plot(log["t"], log[a], "k", lw=1.2, label="real")
        ax.plot(log["t"], log[f"{a}_meas"], "b", lw=0.8, alpha=0.7, label="measured (delayed)")
        ax.plot(log["t"], log[f"{a}_hat"], "r--", lw=1, label="estimated")
        ax.set_ylabel(f"{a} (m)")
    axs[0].legend(loc="upper right")
    axs[-1].set_xlabel("t (s)")
    return _save(fig, out / "positions.png")


def paths(logs: dict, out: Path) -> Path:
    """Figs. 6 and 10: 2D and 3D paths of every controller against the reference."""
    fig = plt.figure(figsize=(12, 5))
    ax2 = fig.add_subplot(1, 2, 1)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    first = next(iter(logs.values()))
    ax2.plot(first["x_ref"], first["y_ref"], "k", lw=2, label="reference")
    ax3.plot(first["x_ref"], first["y_ref"], first["z_ref"], "k", lw=2, label="reference")
    for name, log in logs.items():
        ax2.plot(log["x"], log["y"], lw=1, label=name)
        ax3.plot(log["x"], log["y"], log["z"], lw=1, label=name)
    ax2.set_xlabel("x (m)")
    ax2.set_ylabel("y (m)")
    ax2.axis("equal")
    ax2.legend()
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    return _save(fig, out / "paths.png")


def _per_axis(logs: dict, axes, ylabels, out: Path, name: str, settle: float | None) -> Path:
    fig, axs = plt.subplots(len(axes), 1, figsize=(9, 2.4 * len(axes)), sharex=True)
    for ax, a, lab in zip(axs, axes, ylabels):
        lo = hi = 0.0
        for cname, log in logs.items():
            e = errors(log)[a] if a in ("x", "y", "z", "phi", "theta", "psi") else log[a]
            ax.plot(log["t"], e, lw=0.9, label=cname)
            if settle is not None:
                s = log["t"] >= settle
                if s.any():
                    lo, hi = min(lo, np.nanmin(e[s])), max(hi, np.nanmax(e[s]))
        if settle is not None and hi > lo:
            pad = 0.25 * (hi - lo)
            ax.set_ylim(lo - pad, hi + pad)
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axs[0].legend(loc="upper right", ncol=len(logs))
    axs[-1].set_xlabel("t (s)")
    return _save(fig, out / name)


def position_errors(logs, out, settle=None):
    """Figs. 7 and 11 (axis range chosen on t >= settle, when given)."""
    return _per_axis(logs, ("x", "y", "z"), ("e_x (m)", "e_y (m)", "e_z (m)"), out,
                     "position_errors.png", settle)


def attitude_errors(logs, out, settle=None):
    """Figs. 8 and 12."""
    return _per_axis(logs, ("phi", "theta", "psi"), ("e_phi (rad)", "e_theta (rad)", "e_psi (rad)"), out,
                     "attitude_errors.png", settle)


def inputs(logs, out, settle=None):
    """Fig. 9: U1..U4."""
    return _per_axis(logs, ("U1", "U2", "U3", "U4"), ("U1 (N m)", "U2 (N m)", "U3 (N m)", "U4 (N)"), out,
                     "inputs.png", settle)


def all_figures(logs: dict, out: Path, main: str | None = None, settle: float = 5.0) -> list[Path]:
    """Every figure; the single-controller ones use `main` (default: c4, else the first)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    main = main or ("c4" if "c4" in logs else next(iter(logs)))
    m = logs[main]
    return [delay(m, out), disturbances(m, out), positions(m, out), paths(logs, out),
            position_errors(logs, out, settle), attitude_errors(logs, out, settle), inputs(logs, out, settle)]

"""`mavctl fly` against the real PX4 SITL (SIH), judged on SIH's ground truth.

Each test starts a PX4 of its own (tests/conftest.py: px4_sitl, through
PX4_SITL_DIR; skipped without it) faster than real time, and flies it with
the real command line in a process of its own, as a user does.  The
figures of the real-time table come from `mavctl px4 table` (README).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.px4, pytest.mark.network, pytest.mark.slow]
ROOT = Path(__file__).resolve().parent.parent
SPEED = 3.0                    # PX4_SIM_SPEED_FACTOR: the client keeps up at this rate on 2 busy cores


def fly(px4, out: Path, *args, duration: float = 12.0, timeout: float = 150.0):
    """`mavctl fly` against px4 with its truth link; returns (exit code, output, flight.json or None)."""
    cmd = [sys.executable, "-m", "mavctl", "fly", "--connect", px4.listen_url, "--truth", px4.truth_url,
           "--params", str(ROOT / "params" / "px4_sih.toml"), "--duration", f"{duration:g}",
           "--out", str(out), "--no-report", *args]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    info = json.loads((out / "flight.json").read_text()) if (out / "flight.json").exists() else None
    return p.returncode, p.stdout + p.stderr, info


def test_c4_flies_px4_sih_and_is_judged_on_the_truth(px4_sitl, tmp_path):
    px4 = px4_sitl(speed_factor=SPEED)
    rc, out, info = fly(px4, tmp_path / "c4")
    assert rc == 0, out
    assert info["ending"]["reason"] == "completed"
    assert info["ending"]["actions"][-2:] == ["landed", "disarmed"]
    assert info["free_running"] is True           # PX4 runs on its own clock: ATTITUDE asked for faster
    tl = info["truth_link"]
    assert tl["samples"] > 100                    # HIL_STATE_QUATERNION at 25 Hz of vehicle time
    s = tl["settled"]
    bound = 1.0                                   # px4_sih.toml's guard.max_error
    assert all(0.0 < v < bound for v in s["true"]["max"]), s
    # the true error and the estimator's own: both there, and the vehicle's EKF2 is not exact
    assert all(0.005 < v < 1.0 for v in s["vehicle_estimator"]["rms"]), s
    assert "against the truth (estimator's mean offset" in out


def test_unflyable_gains_end_in_hold_then_land_with_a_nonzero_exit(px4_sitl, tmp_path):
    """Reaching gains a tenth of px4_sih.toml's cannot follow the trajectory:
    the guard ends the flight, PX4 is asked for Hold, then Land, and disarms."""
    bad = tmp_path / "unflyable.toml"
    bad.write_text(f'extends = "{ROOT / "params" / "px4_sih.toml"}"\n'
                   "[position]\nlambda = [0.2, 0.2, 0.2]\nK = [0.2, 0.2, 0.2]\nlight_lambda = [0.0, 0.0, 0.0]\n"
                   "light_K = [0.0, 0.0, 0.0]\n[guard]\nmax_error = 0.3\n")
    px4 = px4_sitl(speed_factor=SPEED)
    cmd_out = tmp_path / "bad"
    p = subprocess.run([sys.executable, "-m", "mavctl", "fly", "--connect", px4.listen_url,
                        "--truth", px4.truth_url, "--params", str(bad), "--duration", "20", "--out", str(cmd_out),
                        "--no-report"], capture_output=True, text=True, timeout=150, cwd=ROOT)
    info = json.loads((cmd_out / "flight.json").read_text())
    assert p.returncode == 1, p.stdout + p.stderr
    e = info["ending"]
    assert e["reason"] == "diverged", e
    assert "asked for Hold (guard)" in e["actions"] and "asked for Land" in e["actions"]
    assert e["final_mode"].startswith(("AUTO.LAND", "AUTO.LOITER")), e
    assert "disarmed" in " ".join(e["actions"]), e


def test_the_autopilot_flies_the_same_trajectory_from_position_setpoints(px4_sitl, tmp_path):
    px4 = px4_sitl(speed_factor=SPEED)
    rc, out, info = fly(px4, tmp_path / "ap", "--controller", "autopilot")
    assert rc == 0, out
    assert info["controller"] == "autopilot" and info["ending"]["reason"] == "completed"
    s = info["truth_link"]["settled"]
    # PX4's own position controller lags the infinity (0.3-0.6 m against its estimate), within the guard
    assert all(0.02 < v < 1.0 for v in s["estimate"]["rms"][:2]), s


def test_gps_raw_flies_on_the_late_fixes_with_the_origin_and_the_local_height(px4_sitl, tmp_path):
    px4 = px4_sitl(speed_factor=SPEED)
    rc, out, info = fly(px4, tmp_path / "gps", "--position-source", "gps_raw")
    assert rc == 0, out
    ps = info["position_source"]
    assert ps["source"] == "gps_raw" and ps["ekf2_gps_delay_ms"] is not None
    assert ps["samples"] > 50                     # PX4 SIH's GPS: 5-10 Hz
    # the fixes' age compensated: positive and finite (it was NaN)
    assert 0.0 < ps["sigma_s"]["mean"] < 0.5, ps
    assert info["ending"]["reason"] == "completed"


def test_torque_setpoints_are_refused_before_arming(px4_sitl, tmp_path):
    px4 = px4_sitl(speed_factor=SPEED)
    rc, out, info = fly(px4, tmp_path / "tq", "--setpoint", "torque", timeout=60)
    assert rc == 2, out
    lines = [ln for ln in out.splitlines() if ln.startswith("mavctl:")]
    assert len(lines) == 1 and "SET_ACTUATOR_CONTROL_TARGET" in lines[0] and "v1.14" in lines[0], out
    assert "Traceback" not in out
    assert "Armed by" not in px4.console()        # PX4 never armed


def test_px4_table_flies_fresh_px4s_and_tabulates_against_the_truth(tmp_path):
    """The short version of the README's table (`mavctl px4 table`)."""
    from conftest import _worker_instances, px4_build_dir
    build = px4_build_dir()
    inst = _worker_instances()[-1] - 10          # a number of this worker's, below 10 (its own ports)
    p = subprocess.run([sys.executable, "-m", "mavctl", "px4", "table", "--px4-dir", build,
                        "--params", str(ROOT / "params" / "px4_sih.toml"), "--controllers", "c4,autopilot",
                        "--trajectories", "hover", "--flights", "1", "--duration", "4", "--speed", f"{SPEED:g}",
                        "--instance", str(inst), "--out", str(tmp_path / "t")],
                       capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert p.returncode == 0, p.stdout + p.stderr
    md = (tmp_path / "t" / "table.md").read_text()
    rows = [ln for ln in md.splitlines() if ln.startswith("| hover |")]
    assert len(rows) == 2 and all("| 1/1 |" in r for r in rows), md
    assert "c4 true RMS" in md and "x autopilot's" in md
    assert not _processes_under(tmp_path), "a PX4 of the table was left running"


def _processes_under(path) -> list:
    """PIDs whose command line names a path under `path` (a PX4 with its -w there)."""
    import os
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if str(path).encode() in f.read():
                    found.append(int(pid))
        except OSError:
            pass
    return found

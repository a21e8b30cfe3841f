"""`mavctl params pull` (mavctl.params_pull): SIH's airframe parameters read
from a live vehicle, mapped onto [vehicle], written as a params file that
passes `mavctl params check`.  Against the real PX4 (marker px4) and against
sim-bridge, which has no SIH_* parameters (a clear one-line refusal)."""

from __future__ import annotations

import math
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from mavctl import params as P
from mavctl.params_pull import AIRFRAME, OMEGA_MAX_RAD_S, PullError, pull_text, sih_vehicle

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "params" / "x500_sitl.toml"
# PX4's defaults for airframe 10040 (../shared/px4-sih/README.md)
SIH = {"SIH_MASS": 1.0, "SIH_IXX": 0.025, "SIH_IYY": 0.025, "SIH_IZZ": 0.03, "SIH_IXY": 0.0, "SIH_IXZ": 0.0,
       "SIH_IYZ": 0.0, "SIH_T_MAX": 5.0, "SIH_Q_MAX": 0.1, "SIH_L_ROLL": 0.2, "SIH_L_PITCH": 0.2, "SIH_KDV": 1.0,
       "SIH_KDW": 0.025}


def _mavctl(*argv, timeout=60):
    return subprocess.run([sys.executable, "-m", "mavctl", *argv], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def test_the_mapping_keeps_sih_forces_and_torques():
    v = sih_vehicle(SIH)
    veh = P.from_dict({"vehicle": v, **{k: b for k, b in P.read_raw(BASE).items() if k != "vehicle"}},
                      "<t>").vehicle
    assert veh.mass_kg == 1.0 and veh.gravity_m_s2 == 9.80665 and veh.omega_max_rad_s == OMEGA_MAX_RAD_S
    assert veh.thrust_max_n == pytest.approx(4 * SIH["SIH_T_MAX"])                  # four rotors at full command
    # two rotors full, two stopped: SIH's 2 L_ROLL T_MAX and 2 Q_MAX
    assert veh.torque_max_nm == pytest.approx([2 * 0.2 * 5.0, 2 * 0.2 * 5.0, 2 * 0.1])
    # rotational damping k l = SIH_KDW, linear drag SIH_KDV
    assert [k * veh.arm_m for k in veh.drag_rot] == pytest.approx([0.025] * 3)
    assert veh.drag_lin == (1.0, 1.0, 1.0) and veh.inertia_kg_m2 == (0.025, 0.025, 0.03)
    assert veh.hover_thrust_norm == pytest.approx(9.80665 / 20.0)                   # MPC_THR_HOVER 0.5


@pytest.mark.parametrize("change, needle", [
    ({"SIH_IXY": 0.001}, "diagonal inertia; the vehicle has SIH_IXY = 0.001"),
    ({"SIH_L_PITCH": 0.25}, "one arm length"),
    ({"SIH_MASS": 0.0}, "SIH_MASS = 0: must be positive"),
    ({"SIH_KDW": -1.0}, "must not be negative"),
])
def test_an_airframe_the_model_cannot_hold_is_refused(change, needle):
    with pytest.raises(PullError, match=needle):
        sih_vehicle({**SIH, **change})


def test_the_file_passes_check_and_documents_itself(tmp_path):
    out = tmp_path / "pulled.toml"
    out.write_text(pull_text({**SIH, "MPC_THR_HOVER": 0.5}, "udpin:127.0.0.1:1", str(BASE), str(out)))
    assert P.check(out) == []
    text = out.read_text()
    assert "SIH_L_ROLL" in text and "MPC_THR_HOVER = 0.5" in text
    assert (out.parent / tomllib.loads(text)["extends"]).resolve() == BASE.resolve()   # relative to the file
    assert P.load(out).vehicle.mass_kg == 1.0
    with pytest.raises(PullError, match="give --extends BASE"):
        pull_text(SIH, "x", None, str(out))


@pytest.mark.px4
def test_pull_from_the_real_px4(px4_sitl, tmp_path):
    px4 = px4_sitl(speed_factor=3.0, params={"SIH_MASS": 1.25})        # a changed airframe comes back changed
    out = tmp_path / "px4_sih.toml"
    r = _mavctl("params", "pull", "--connect", px4.listen_url, "--out", str(out), "--extends", str(BASE))
    print("\n" + r.stderr + out.read_text())
    assert r.returncode == 0, r.stderr
    assert _mavctl("params", "check", str(out)).returncode == 0
    raw = tomllib.loads(out.read_text())
    v = raw["vehicle"]
    assert v["mass"] == 1.25 and v["inertia"] == [0.025, 0.025, 0.03]
    assert v["arm_length"] == pytest.approx(math.sqrt(2) * 0.2) and v["k_thrust"] == pytest.approx(5.0 / 1e6)
    assert "MPC_THR_HOVER = 0.5" in out.read_text()
    for name in AIRFRAME:
        assert name in out.read_text()


def test_sim_bridge_has_no_sih_airframe(tmp_path):
    from mavctl.mavlink.simulator import free_udp_port
    from test_sim_px4_fidelity import Truth, start_vehicle, stop_vehicle
    port, truth = free_udp_port(), Truth()
    proc = start_vehicle(port, truth)
    try:
        import time
        end = time.monotonic() + 30
        while truth.mode is None and time.monotonic() < end:              # sim-bridge is up
            time.sleep(0.05)
        r = _mavctl("params", "pull", "--connect", f"udpin:127.0.0.1:{port}", "--out", str(tmp_path / "x.toml"),
                    "--extends", str(BASE), "--timeout", "3")
    finally:
        truth.close()
        stop_vehicle(proc)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "did not answer for SIH_MASS" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x.toml").exists()


@pytest.mark.parametrize("argv, needle", [
    (["--connect", "nonsense", "--out", "/tmp/x.toml"], "unknown transport"),
    (["--connect", "udpout:127.0.0.1:9", "--out", "/no/such/dir/x.toml"], "no such directory"),
    (["--connect", "udpout:127.0.0.1:9", "--out", "/tmp/x.toml", "--extends", "/no/such.toml"], "no such file"),
    (["--connect", "udpout:127.0.0.1:9", "--out", "/tmp/x.toml", "--timeout", "0.5"], "no HEARTBEAT"),
    (["--out", "/tmp/x.toml"], "--connect"),
])
def test_bad_input_is_one_line(argv, needle):
    r = _mavctl("params", "pull", *argv)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and needle in r.stderr, r.stderr

"""The conformance harness (mavctl.conformance) against both vehicles: one real
PX4 SITL (SIH) and one sim-bridge (params/px4_sih.toml) for the module, both
from their boot, both at speed 5 (PX4_SIM_SPEED_FACTOR and --speed), side by
side; the scenarios run once and each test reads its part of the diff.

Every scenario's outcome (modes, COMMAND_ACKs, landed, disarmed, its own
items) must be the same on both, and its timings and rates within 25 %.  A
difference that is measured and explained in docs/conformance.md
(mavctl.conformance.KNOWN) is xfail with its reason, once everything else in
that scenario was checked; any other difference fails.  RTL from a goto is
left to `mavctl conformance` (the mission ends with RTL here); the module
takes about 30 s of wall time.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from mavctl import conformance as C

SPEED = 5.0
SCENARIOS = ("readiness", "takeoff_land", "offboard", "mission", "params", "streams")


@pytest.fixture(scope="module")
def diffed(px4_sitl_module, tmp_path_factory):
    out = tmp_path_factory.mktemp("conformance")
    px4 = px4_sitl_module.new(speed_factor=SPEED, client_port=None)     # C talks to it from its boot
    rows, px4_rec, sim_rec = C.conform(px4.build_dir, SPEED, list(SCENARIOS), out, px4=px4)
    return rows, px4_rec, sim_rec, out


def _check(rows, scenario, kinds):
    mine = [r for r in rows if r["scenario"] == scenario and r["kind"] in kinds]
    assert mine, f"{scenario}: nothing recorded"
    bad = [r for r in mine if not r["ok"] and not r["known"]]
    assert not bad, "; ".join(f"{r['item']}: PX4 {C._fmt(r['px4'])} / sim-bridge {C._fmt(r['sim'])} ({r['verdict']})"
                              for r in bad)
    known = [r for r in mine if not r["ok"] and r["known"]]
    if known:
        pytest.xfail("; ".join(f"{r['item']}: PX4 {C._fmt(r['px4'])}, sim-bridge {C._fmt(r['sim'])}: "
                               f"{C.KNOWN[(scenario, r['item'])]}" for r in known))


@pytest.mark.px4
@pytest.mark.network
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_outcomes_are_the_same_on_both(diffed, scenario):
    rows, px4_rec, sim_rec, _ = diffed
    assert px4_rec[scenario].error is None and sim_rec[scenario].error is None, \
        (px4_rec[scenario].error, sim_rec[scenario].error)
    _check(rows, scenario, ("outcome",))


@pytest.mark.px4
@pytest.mark.network
@pytest.mark.parametrize("scenario", [s for s in SCENARIOS if s != "params"])
def test_timings_and_rates_within_25_percent(diffed, scenario):
    _check(diffed[0], scenario, ("timing", "rate"))


@pytest.mark.px4
@pytest.mark.network
def test_the_mission_with_rtl_is_down_and_disarmed_within_30_s_of_its_last_waypoint_on_both(diffed):
    _, px4_rec, sim_rec, _ = diffed
    for name, rec in (("PX4", px4_rec["mission"]), ("sim-bridge", sim_rec["mission"])):
        t = rec.timings.get("last waypoint to disarmed")
        assert t is not None and t <= 30.0, (name, rec.timings, rec.modes)
        assert rec.modes[-2:] == ["AUTO.RTL", "AUTO.LOITER"] and rec.armed_end is False and rec.landed == "ON_GROUND"


@pytest.mark.px4
@pytest.mark.network
def test_the_report_is_written(diffed):
    rows, _, _, out = diffed
    md = (out / "conformance.md").read_text()
    assert "| scenario | item | PX4 | sim-bridge | verdict |" in md
    assert all(f"| {s} |" in md for s in SCENARIOS)
    import json
    doc = json.loads((out / "conformance.json").read_text())
    assert doc["outcomes_differ"] == len(C.failures(rows)) and set(doc["px4"]) == set(SCENARIOS)


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    for argv in (["--px4-dir", str(tmp_path / "none"), "--out", str(tmp_path)],
                 ["--px4-dir", str(tmp_path), "--scenarios", "readiness,warp", "--out", str(tmp_path)],
                 ["--px4-dir", str(tmp_path), "--speed", "0", "--out", str(tmp_path)]):
        r = subprocess.run([sys.executable, "-m", "mavctl", "conformance", *argv], capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 2, (argv, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr

"""The guard: pure bounds first, then over MAVLink against an unflyable
plant, and the lead estimator the link-latency compensation rests on."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from mavctl.control.guard import Guard, tilt_of
from mavctl.mavlink.timesync import LeadEstimator


def test_a_bound_counts_only_when_exceeded_for_persist_seconds():
    g = Guard(max_error=0.5, max_tilt=0.8, max_innovation=1.0, persist=0.3)
    g.start(0.0)
    ok = np.zeros(3)
    assert g.update(0.0, np.array([0.6, 0, 0]), 0.1, ok) is None        # crossed, not yet for long
    assert g.update(0.2, np.array([0.4, 0, 0]), 0.1, ok) is None        # back within: the clock restarts
    assert g.update(0.3, np.array([0.0, -0.7, 0]), 0.1, ok) is None
    b = g.update(0.6, np.array([0.0, -0.7, 0]), 0.1, ok)
    assert b is not None and b.what == "tracking error" and b.t == pytest.approx(0.3) and "y 0.70 m" in str(b)
    assert g.update(0.7, ok, math.nan, ok).what == "non-finite estimate"


def test_tilt_and_innovation_bounds():
    g = Guard(max_error=0.5, max_tilt=0.8, max_innovation=1.0, persist=0.0)
    assert tilt_of(0.3, 0.4) == pytest.approx(math.acos(math.cos(0.3) * math.cos(0.4)))
    assert g.update(0.0, None, 0.9, np.zeros(3)).what == "tilt"
    assert g.update(0.1, None, 0.1, np.array([0, 0, 1.5])).what == "innovation"
    assert g.update(0.2, None, 0.1, np.zeros(3)) is None


def test_lead_is_the_median_round_trip_from_stamp_to_arrival():
    lead = LeadEstimator(window=5)
    assert lead.lead_s == 0.0
    for k, d_ms in enumerate([50, 52, 48, 300, 51]):           # one outlier
        tc1, ts1 = lead.request(int(1e9 * k))
        assert tc1 == 0
        assert lead.on_reply(ts1 + int(d_ms * 1e6), ts1)
    assert lead.lead_s == pytest.approx(0.051)
    assert not lead.on_reply(123, 456)                          # not one of ours
    t0, ts1 = lead.request(10**10)
    assert not lead.on_reply(ts1 - 1, ts1) and lead.rejected == 1  # negative: refused


@pytest.mark.network
@pytest.mark.slow
def test_an_unflyable_plant_ends_in_hold_saying_diverged_with_a_nonzero_exit(tmp_path):
    """Plant mass x3: the rotors cannot lift it.  The guard must see the
    estimated error cross its bound during the climb and ask for Hold; the
    vehicle must show Hold within 2 s of the crossing; exit status 1."""
    import subprocess
    import sys
    base = os.path.abspath("params/sitl.toml")
    f = tmp_path / "heavy.toml"
    f.write_text(f'extends = "{base}"\n[plant]\nmass_scale = 3.0\n')
    out = tmp_path / "fly"
    r = subprocess.run([sys.executable, "-m", "mavctl", "demo", "--params", str(f), "--out", str(out),
                        "--duration", "20"], capture_output=True, text=True, timeout=240)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "flight ended: diverged" in r.stdout and "Traceback" not in r.stderr
    info = json.loads((out / "flight.json").read_text())
    assert info["ending"]["reason"] == "diverged"
    assert "asked for Hold (guard)" in info["ending"]["actions"]
    # the first step whose estimated error crossed the bound, from the log
    import csv
    rows = list(csv.DictReader(open(out / "flight.csv")))
    bound = info["guard"]["bounds"]["max_error"]
    cross = next(float(r["t_vehicle"]) for r in rows if r["x_ref"] != "nan" and
                 max(abs(float(r[a + "_hat"]) - float(r[a + "_ref"])) for a in "xyz") > bound)
    t_hold = info["ending"]["t_hold"]
    print(f"bound crossed at {cross:.2f} s, vehicle in Hold at {t_hold:.2f} s")
    assert t_hold is not None and 0.0 < t_hold - cross <= 2.0


def test_no_flight_whose_true_settled_error_exceeds_the_bound_completes():
    """The guard watches estimates; the simulator's ground truth has the last word."""
    from mavctl.fly import Ending, Flight, FlightConfig
    f = Flight(FlightConfig(connect="udpin:127.0.0.1:9", params_path="params/sitl.toml"))
    f.ending = Ending(reason="completed", detail="60 s of infinity")
    f.true_settled_max = f.params.guard.max_error * 0.99
    f._check_truth()
    assert f.ending.ok
    f.true_settled_max = f.params.guard.max_error * 1.01
    f._check_truth()
    assert not f.ending.ok and f.ending.reason == "diverged" and "true tracking error" in f.ending.detail

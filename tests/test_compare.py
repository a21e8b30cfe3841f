"""The paper's claims, reproduced in process (section 4, SPEC.md section 1)."""

import json

import numpy as np
import pytest

from mavctl import compare, inprocess
from mavctl.params import load

XYZ = ("x", "y", "z")


@pytest.fixture(scope="module")
def infinity(tmp_path_factory):
    out = tmp_path_factory.mktemp("infinity")
    doc = compare.run("params/paper.toml", "infinity", 60.0, 1, out, 5.0)
    return doc, out


@pytest.fixture(scope="module")
def circle():
    return compare.run("params/paper.toml", "circle", 60.0, 1, None, 5.0, figures=False)


def test_metrics_json_has_the_schema_and_the_figures_exist(infinity):
    doc, out = infinity
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["trajectory"] == "infinity" and on_disk["seed"] == 1
    assert on_disk["duration_s"] == 60.0 and on_disk["settle_s"] == 5.0
    assert set(on_disk["controllers"]) == {"c1", "c2", "c3", "c4", "px4"}
    for m in on_disk["controllers"].values():
        for key in ("iae", "ise", "max_abs_error", "max_abs_error_settled"):
            assert set(m[key]) == {"x", "y", "z", "phi", "theta", "psi"}
            assert all(np.isfinite(v) for v in m[key].values())
    for name in ("delay", "disturbances", "positions", "paths", "position_errors", "attitude_errors", "inputs"):
        assert (out / f"{name}.png").stat().st_size > 10_000


def test_controller_4_meets_the_papers_max_x_error_on_the_infinity_path(infinity):
    doc, _ = infinity
    assert doc["controllers"]["c4"]["max_abs_error_settled"]["x"] <= 0.0081


@pytest.mark.parametrize("path", ["infinity", "circle"])
def test_controller_4_beats_controllers_1_and_3_on_iae_and_ise(path, infinity, circle):
    doc = infinity[0] if path == "infinity" else circle
    c = doc["controllers"]
    for key in ("iae", "ise"):
        for a in XYZ:
            assert c["c4"][key][a] < c["c1"][key][a], (path, key, a)
            assert c["c4"][key][a] < c["c3"][key][a], (path, key, a)
    # without disturbance observers the error is an order of magnitude larger
    assert c["c3"]["iae"]["x"] > 10 * c["c4"]["iae"]["x"]


@pytest.mark.parametrize("path", ["infinity", "circle"])
def test_controller_2_is_within_a_quarter_of_controller_4(path, infinity, circle):
    # Not the paper's ordering: the terminal surface without eq. 30's switch
    # (Controller 2) tracks as well as the NFTSMC here; see the issue note.
    c = (infinity[0] if path == "infinity" else circle)["controllers"]
    for a in XYZ:
        assert abs(c["c2"]["iae"][a] - c["c4"]["iae"][a]) < 0.25 * c["c4"]["iae"][a]


def test_disturbance_estimates_converge_within_0_8_s():
    log = inprocess.fly(load("params/paper.toml"), "c4", "infinity", 10.0, 1)
    t = log["t"]
    for k in range(1, 7):
        err = np.abs(log[f"d{k}_hat"] - log[f"d{k}"])
        assert err[0] > 0.05 or k <= 3          # d4..d6 start at 0.1 while the estimate starts at 0
        assert np.max(err[t >= 0.8]) < 0.01, k  # 10 % of the amplitude from 0.8 s on


def test_same_seed_same_flight_other_seed_other_delays():
    P = load("params/paper.toml")
    a = inprocess.fly(P, "c4", "circle", 3.0, 7)
    b = inprocess.fly(P, "c4", "circle", 3.0, 7)
    c = inprocess.fly(P, "c4", "circle", 3.0, 8)
    np.testing.assert_array_equal(a["x"], b["x"])
    assert not np.array_equal(a["sigma_true"], c["sigma_true"], equal_nan=True)


def test_with_delayed_positions_only_it_still_flies_and_says_how_much_it_loses(infinity):
    # SPEC.md 5: eq. 8 needs the current velocity; without it the position
    # disturbance observer is bypassed and the disturbance goes uncompensated
    from mavctl import metrics
    log = inprocess.fly(load("params/paper.toml"), "c4", "infinity", 60.0, 1, current_velocity=False)
    m = metrics.compute(log, 5.0)["max_abs_error_settled"]
    full = infinity[0]["controllers"]["c4"]["max_abs_error_settled"]
    worst, worst_full = max(m[a] for a in XYZ), max(full[a] for a in XYZ)
    print(f"delayed positions only: {worst:.4f} m, with the current velocity {worst_full:.4f} m "
          f"({worst / worst_full:.0f} times worse)")
    assert np.isfinite(worst) and worst < 0.3          # it flies
    assert worst > 10 * worst_full                      # and loses the disturbance rejection


def test_the_papers_controller_beats_the_px4_baseline_on_both_paths(infinity, circle):
    for doc in (infinity[0], circle):
        c = doc["controllers"]
        for a in "xyz":
            assert c["c4"]["iae"][a] < c["px4"]["iae"][a]
            assert c["c4"]["max_abs_error_settled"][a] < c["px4"]["max_abs_error_settled"][a]

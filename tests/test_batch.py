"""The batched simulator (mavctl.batch) is the single-vehicle path
(mavctl.inprocess.fly) N times over: given the same seeds, the same
trajectories to 1e-9, each vehicle with its own gains and world."""

from __future__ import annotations

import numpy as np
import pytest

from mavctl import batch, inprocess, study
from mavctl.params import load

STATE = ("x", "y", "z", "phi", "theta", "psi", "vx", "vy", "vz")
ALSO = ("U1", "U2", "U3", "U4", "x_hat", "y_hat", "z_hat", "vx_hat", "vy_hat", "vz_hat")


def _worst(single, batched) -> dict:
    return {c: float(np.max(np.abs(np.asarray(single[c]) - np.asarray(batched[c])))) for c in STATE + ALSO}


def test_three_vehicles_with_their_own_seeds_and_gains_match_the_single_path_for_10_s(tmp_path):
    # the realistic world: sensor noise and bias, plant errors, motor lag, the paper's delay
    paths = ["params/sitl.toml",
             study.variant("params/sitl.toml", {"position.K": 2.0, "attitude.K": [8.0, 8.0, 4.0]}, tmp_path),
             "params/sitl.toml"]
    ps = [load(p) for p in paths]
    seeds = [1, 2, 3]
    b = batch.fly_batch(ps, seeds, "c4", None, 10.0)
    assert b.state.shape == (3, 1001, 12) and b.pos.shape == (3, 1001, 3)
    assert np.all(np.isnan(b.diverged))
    for i, (p, s) in enumerate(zip(ps, seeds)):
        single = inprocess.fly(p, "c4", None, 10.0, s)
        assert np.array_equal(single["t"], b.t)
        worst = _worst(single, b.flight(i))
        assert max(worst.values()) < 1e-9, (i, {k: v for k, v in worst.items() if v >= 1e-9})
    # and the vehicles are not copies of one another: seeds and gains matter
    assert np.max(np.abs(b.pos[0] - b.pos[2])) > 1e-4
    assert np.max(np.abs(b.pos[0] - b.pos[1])) > 1e-4


@pytest.mark.parametrize("controller", ["c4", "c1"])
def test_every_delay_kind_sensor_and_plant_option_matches_in_one_mixed_batch(tmp_path, controller):
    over = [("params/sitl.toml", {"scenario.delay_model": "constant", "scenario.delay_max": 0.5}),
            ("params/sitl.toml", {"scenario.delay_model": "random_walk", "sensors.gps_dropout": 0.3,
                                  "sensors.vel_noise": 0.0}),
            ("params/sitl.toml", {"scenario.delay_model": "none", "sensors.att_noise": 0.0, "position_dob.filter": 0.0,
                                  "scenario.dist_att": 0.0, "scenario.dist_pos": 0.0}),
            ("params/paper.toml", {"sensors.rate_noise": 0.02, "plant.motor_tau": 0.02,
                                   "command_filter.omega": [30.0, 35.0, 40.0], "attitude.p": 5, "attitude.q": 7}),
            ("params/sitl.toml", {"sensors.vel_bias": 0.0, "vehicle.mass": 2.3})]
    ps = [load(study.variant(base, o, tmp_path)) for base, o in over]
    seeds = [5, 6, 7, 8, 9]
    b = batch.fly_batch(ps, seeds, controller, None, 3.0)
    for i, (p, s) in enumerate(zip(ps, seeds)):
        worst = _worst(inprocess.fly(p, controller, None, 3.0, s), b.flight(i))
        assert max(worst.values()) < 1e-9, (i, worst)


def test_a_batch_refuses_what_it_cannot_fly_together(tmp_path):
    p = load("params/sitl.toml")
    other = load(study.variant("params/sitl.toml", {"scenario.control_rate": 50.0}, tmp_path))
    with pytest.raises(ValueError, match="share"):
        batch.fly_batch([p, other], [1, 2], "c4", None, 1.0)
    with pytest.raises(ValueError, match="c1-c4"):
        batch.fly_batch([p], [1], "px4", None, 1.0)
    with pytest.raises(ValueError, match="one seed"):
        batch.fly_batch([p, p], [1], "c4", None, 1.0)

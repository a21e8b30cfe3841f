"""The one frame conversion (paper <-> NED/FRD)."""

import math

import numpy as np
import pytest

from mavctl.control.position import attitude_to_virtual
from mavctl.frames import (body_to_euler_rates, euler_rates_to_body, euler_to_quat, flip, quat_to_euler,
                           rotation_zyx)


def test_flip_is_its_own_inverse_and_turns_psi_d_into_minus_60_degrees():
    v = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(flip(flip(v)), v)
    np.testing.assert_allclose(flip([0.0, 0.0, math.pi / 3]), [0.0, 0.0, -math.pi / 3])
    np.testing.assert_allclose(flip([1.0, 1.0, 1.0]), [1.0, -1.0, -1.0])        # north, west, up -> N, E, D


def test_thrust_direction_agrees_between_frames():
    # eq. 3 in the paper frame, flipped, equals the NED thrust direction of the flipped attitude
    rng = np.random.default_rng(2)
    for _ in range(100):
        phi, theta, psi = rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-3, 3)
        a_paper = attitude_to_virtual(phi, theta, psi, 1.0, 1.0)
        r, p, y = flip([phi, theta, psi])
        w, x, yq, z = euler_to_quat(r, p, y)
        # body -z (FRD) in NED: third column of R, negated
        R = np.array([[1 - 2 * (yq * yq + z * z), 2 * (x * yq - w * z), 2 * (x * z + w * yq)],
                      [2 * (x * yq + w * z), 1 - 2 * (x * x + z * z), 2 * (yq * z - w * x)],
                      [2 * (x * z - w * yq), 2 * (yq * z + w * x), 1 - 2 * (x * x + yq * yq)]])
        np.testing.assert_allclose(flip(a_paper), -R[:, 2], atol=1e-12)


def test_the_attitude_rotation_is_a_rotation_with_eq3s_thrust_axis():
    rng = np.random.default_rng(8)
    for roll, pitch, yaw in rng.uniform(-3.0, 3.0, (50, 3)):
        R = rotation_zyx(roll, pitch, yaw)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(R[:, 2], attitude_to_virtual(roll, pitch, yaw, 2.0, 2.0), atol=1e-12)
    np.testing.assert_allclose(rotation_zyx(0.0, 0.0, math.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


def test_quaternion_and_rate_conversions_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(200):
        e = (rng.uniform(-3, 3), rng.uniform(-1.4, 1.4), rng.uniform(-3, 3))
        np.testing.assert_allclose(quat_to_euler(euler_to_quat(*e)), e, atol=1e-9)
        rates = rng.normal(size=3)
        np.testing.assert_allclose(body_to_euler_rates(e[0], e[1], euler_rates_to_body(e[0], e[1], rates)),
                                   rates, atol=1e-9)
    with pytest.raises(ValueError, match="quaternion"):
        quat_to_euler((0, 0, 0, 0))

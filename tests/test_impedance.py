"""The impedance law (section II): gravity and the foot wrench compensated,
the spring-damper scaled by the platform's mass and inertia. The law as the
cycle commands it (ClosedLoopPredictor.command), about a desired pose at rest:
the gait about that pose before its trial begins."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from cdli_hil.control.dynamics import ClosedLoopPredictor
from cdli_hil.control.gait import GRAVITY, GaitTrajectory


def _state(pose) -> np.ndarray:
    """Rows pose, velocity, acceleration, jerk of a platform at rest at ``pose``."""
    rows = np.zeros((4, 6))
    rows[0] = pose
    return rows


def _commanded_wrench(config, estimate, desired_pose, foot, gains=None) -> np.ndarray:
    """The wrench commanded from ``estimate`` (4, 6) with the platform desired at rest at ``desired_pose``."""
    gait = GaitTrajectory(config.gait, desired_pose, 0.0, 1.0, config.trial.duration_s)
    predictor = ClosedLoopPredictor(config.control.period_s, 1, gains or config.impedance)
    body = config.body
    desired, wrench, _ = predictor.command(gait, -1.0, estimate, foot, body.mass_kg,
                                           np.ascontiguousarray(body.inertia_kg_m2, dtype=float))
    np.testing.assert_array_equal(desired, _state(desired_pose))
    return wrench


def test_at_rest_on_the_path_the_cables_carry_the_weight_and_the_foot(config):
    """No tracking error, at rest: f = m g up minus the foot force, n = minus
    the foot moment, both measured in the platform frame and turned into the
    frame axes by the platform's orientation."""
    body = config.body
    rotvec = np.array([0.1, -0.2, np.pi / 2])
    pose = np.r_[0.1, 0.2, 0.3, rotvec]
    foot = np.array([30.0, -40.0, -500.0, 5.0, -3.0, 2.0])  # sensor frame
    wrench = _commanded_wrench(config, _state(pose), pose, foot)
    rot = Rotation.from_rotvec(rotvec).as_matrix()
    expected = np.r_[np.array([0.0, 0.0, body.mass_kg * GRAVITY]) - rot @ foot[:3], -rot @ foot[3:]]
    np.testing.assert_allclose(wrench, expected, atol=1e-9)


def test_a_position_error_pulls_back_with_the_configured_stiffness(config):
    """K = m w_p^2 on a position error, D = 2 z m w_p on a velocity error."""
    body, gains = config.body, config.impedance
    w_p = 2 * np.pi * gains.translation_natural_hz
    estimate = _state(np.r_[0.01, -0.02, 0.005, 0.0, 0.0, 0.0])
    estimate[1, :3] = [0.1, 0.0, -0.2]
    wrench = _commanded_wrench(config, estimate, np.zeros(6), np.zeros(6), gains)
    spring = -body.mass_kg * w_p**2 * estimate[0, :3]
    damper = -2 * gains.translation_damping_ratio * w_p * body.mass_kg * estimate[1, :3]
    np.testing.assert_allclose(wrench[:3], spring + damper + [0.0, 0.0, body.mass_kg * GRAVITY], rtol=1e-12)
    np.testing.assert_allclose(wrench[3:], 0.0, atol=1e-12)


def test_the_holding_wrench_is_the_law_at_rest_on_its_desired_pose():
    """Fig. 3's step 1 in haptic mode judges a release at the wrench that holds the
    platform: the impedance law's with estimate and desired equal and every rate
    zero, the weight and the measured foot wrench balanced, turned into frame axes."""
    from cdli_hil.control.impedance import holding_wrench, impedance_into

    pose = np.array([0.02, -0.15, 0.5, 0.05, -0.1, 0.2])
    rows = np.zeros((4, 6))
    rows[0] = pose
    foot = np.array([30.0, -12.0, -700.0, 4.0, 9.0, -2.0])  # a stance foot in the platform frame
    mass, inertia = 15.0, np.diag([0.06, 0.1, 0.12])
    law = np.empty(6)
    impedance_into(rows, rows, foot, mass, inertia, 50.0, 0.7, 50.0, 0.7, law)
    np.testing.assert_allclose(holding_wrench(foot, pose[3:], mass), law, atol=1e-9)
    rot = Rotation.from_rotvec(pose[3:]).as_matrix()
    np.testing.assert_allclose(holding_wrench(foot, pose[3:], mass)[:3], -rot @ foot[:3] + [0, 0, mass * GRAVITY])

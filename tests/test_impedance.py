"""The impedance law (section II): gravity and the foot wrench compensated,
the spring-damper scaled by the platform's mass and inertia."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from cdli_hil.control.gait import GRAVITY
from cdli_hil.control.impedance import impedance_wrench


def _state(pose) -> np.ndarray:
    """Rows pose, velocity, acceleration, jerk of a platform at rest at ``pose``."""
    rows = np.zeros((4, 6))
    rows[0] = pose
    return rows


def test_at_rest_on_the_path_the_cables_carry_the_weight_and_the_foot(config):
    """No tracking error, at rest: f = m g up minus the foot force, n = minus
    the foot moment, both measured in the platform frame and turned into the
    frame axes by the platform's orientation."""
    body = config.body
    rotvec = np.array([0.1, -0.2, np.pi / 2])
    pose = np.r_[0.1, 0.2, 0.3, rotvec]
    foot = np.array([30.0, -40.0, -500.0, 5.0, -3.0, 2.0])  # sensor frame
    wrench = impedance_wrench(_state(pose), _state(pose), foot, body.mass_kg, body.inertia_kg_m2, config.impedance)
    rot = Rotation.from_rotvec(rotvec).as_matrix()
    expected = np.r_[np.array([0.0, 0.0, body.mass_kg * GRAVITY]) - rot @ foot[:3], -rot @ foot[3:]]
    np.testing.assert_allclose(wrench, expected, atol=1e-9)


def test_a_position_error_pulls_back_with_the_configured_stiffness(config):
    """K = m w_p^2 on a position error, D = 2 z m w_p on a velocity error."""
    body, gains = config.body, config.impedance
    w_p = 2 * np.pi * gains.translation_natural_hz
    desired = _state(np.zeros(6))
    estimate = _state(np.r_[0.01, -0.02, 0.005, 0.0, 0.0, 0.0])
    estimate[1, :3] = [0.1, 0.0, -0.2]
    wrench = impedance_wrench(estimate, desired, np.zeros(6), body.mass_kg, body.inertia_kg_m2, gains)
    spring = -body.mass_kg * w_p**2 * estimate[0, :3]
    damper = -2 * gains.translation_damping_ratio * w_p * body.mass_kg * estimate[1, :3]
    np.testing.assert_allclose(wrench[:3], spring + damper + [0.0, 0.0, body.mass_kg * GRAVITY], rtol=1e-12)
    np.testing.assert_allclose(wrench[3:], 0.0, atol=1e-12)

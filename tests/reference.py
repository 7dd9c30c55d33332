"""Straightforward numpy formulas of what the product computes in compiled
kernels, for the tests that compare the kernels' public paths against them."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from cdli_hil.config import ImpedanceConfig
from cdli_hil.control.gait import GRAVITY


def _left_jacobian(r: np.ndarray) -> np.ndarray:
    """J(r) of SO(3): the angular velocity J(r) r' of the rotation vector's rate."""
    angle = np.linalg.norm(r)
    k = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    if angle < 1e-6:
        return np.eye(3) + 0.5 * k + k @ k / 6.0
    return np.eye(3) + (1.0 - np.cos(angle)) / angle**2 * k + (angle - np.sin(angle)) / angle**3 * k @ k


def impedance_wrench(estimate: np.ndarray, desired: np.ndarray, foot_platform: np.ndarray, mass: float,
                     inertia_body: np.ndarray, gains: ImpedanceConfig) -> np.ndarray:
    """The impedance law of section II (cdli_hil/control/impedance.py's equations), ``[f, n]``
    in frame axes, from rows pose, velocity, acceleration of the ``estimate`` and the
    ``desired`` trajectory and the foot wrench measured in the platform frame:

        f = m (a_d + w_p^2 e_p + 2 z_p w_p e_v) - m g - f_foot
        n = I_w (alpha_d + w_r^2 e_r + 2 z_r w_r e_w) + w x (I_w w) - n_foot
    """
    w_p, z_p = 2 * np.pi * gains.translation_natural_hz, gains.translation_damping_ratio
    w_r, z_r = 2 * np.pi * gains.rotation_natural_hz, gains.rotation_damping_ratio
    rot = Rotation.from_rotvec(estimate[0, 3:]).as_matrix()
    rot_d = Rotation.from_rotvec(desired[0, 3:]).as_matrix()
    foot = np.r_[rot @ foot_platform[:3], rot @ foot_platform[3:]]
    error = desired[:, :3] - estimate[:, :3]
    force = mass * (desired[2, :3] + w_p**2 * error[0] + 2 * z_p * w_p * error[1]) + [0.0, 0.0, mass * GRAVITY]
    omega = _left_jacobian(estimate[0, 3:]) @ estimate[1, 3:]
    jac_d = _left_jacobian(desired[0, 3:])
    orientation_error = Rotation.from_matrix(rot_d @ rot.T).as_rotvec()
    inertia = rot @ inertia_body @ rot.T
    moment = inertia @ (jac_d @ desired[2, 3:] + w_r**2 * orientation_error
                        + 2 * z_r * w_r * (jac_d @ desired[1, 3:] - omega)) + np.cross(omega, inertia @ omega)
    return np.r_[force - foot[:3], moment - foot[3:]]

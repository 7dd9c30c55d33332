"""Cartesian impedance control of one platform (the paper's section II).

The wrench the cables must apply is the platform's desired dynamics plus a
spring-damper on the tracking error, scaled by the platform's mass and inertia
so that every axis gets the configured natural frequency and damping, with gravity and the measured foot wrench
compensated:

    f = m (a_d + w_p^2 e_p + 2 z_p w_p e_v) - m g - f_foot
    n = I_w (alpha_d + w_r^2 e_r + 2 z_r w_r e_w) + w x (I_w w) - n_foot

e_r = log(R_d R^T) is the orientation error and w = J(r) r' the angular velocity
of the rotation-vector coordinates r (J the left Jacobian of SO(3)). The angular
acceleration feed-forward uses J(r_d) r_d'' (the J' term is neglected).
"""

from __future__ import annotations

import numpy as np

from .gait import GRAVITY
from .config import ImpedanceConfig
from .kinematics import angular_velocity_map, cross3, rotation_matrix, rotation_vector


def impedance_wrench(
    estimate: np.ndarray,
    desired: np.ndarray,
    foot_wrench_world: np.ndarray,
    mass_kg: float,
    inertia_body: np.ndarray,
    gains: ImpedanceConfig,
) -> np.ndarray:
    """Commanded cable wrench ``[f, n]`` (frame axes, moment about the platform origin).

    ``estimate`` and ``desired`` hold rows pose, velocity, acceleration (at least 3).
    """
    pose, vel = estimate[0], estimate[1]
    pose_d, vel_d, acc_d = desired[0], desired[1], desired[2]
    w_p = 2 * np.pi * gains.translation_natural_hz
    w_r = 2 * np.pi * gains.rotation_natural_hz
    force = (
        mass_kg * (acc_d[:3] + w_p**2 * (pose_d[:3] - pose[:3]) + 2 * gains.translation_damping_ratio * w_p * (vel_d[:3] - vel[:3]))
        - mass_kg * np.array([0.0, 0.0, -GRAVITY])
        - foot_wrench_world[:3]
    )
    rot = rotation_matrix(pose[3:])
    rot_d = rotation_matrix(pose_d[3:])
    omega = angular_velocity_map(pose[3:]) @ vel[3:]
    jac_d = angular_velocity_map(pose_d[3:])
    inertia = rot @ inertia_body @ rot.T
    moment = (
        inertia @ (
            jac_d @ acc_d[3:]
            + w_r**2 * rotation_vector(rot_d @ rot.T)
            + 2 * gains.rotation_damping_ratio * w_r * (jac_d @ vel_d[3:] - omega)
        )
        + cross3(omega, inertia @ omega)
        - foot_wrench_world[3:]
    )
    return np.concatenate((force, moment))

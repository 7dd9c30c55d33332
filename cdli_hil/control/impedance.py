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

The foot wrench is measured in the platform frame (the sensor sits on the
platform) and turned into the frame axes by the estimated orientation R. The
law is compiled (numba), rotation included: a few dozen 3-vector operations,
which as numpy calls cost more than their arithmetic.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..kinematics.geometry import angular_velocity_map_into, rodrigues_into, rotation_vector_into
from .admittance import frame_wrench
from .gait import GRAVITY


@njit(cache=True)
def impedance_into(estimate, desired, foot_platform, mass, inertia_body, w_p, z_p, w_r, z_r, out):
    """The commanded cable wrench ``[f, n]`` (frame axes, moment about the platform
    origin) into ``out`` (6,): ``estimate`` and ``desired`` hold rows pose,
    velocity, acceleration (at least 3), ``foot_platform`` is the sensor's
    ``[f, n]`` in the platform frame, the gains in rad/s and ratios. The cycle
    runs it inside :meth:`~cdli_hil.control.dynamics.ClosedLoopPredictor.command`."""
    pose, vel = estimate[0], estimate[1]
    pose_d, vel_d, acc_d = desired[0], desired[1], desired[2]
    rot, rot_d = np.empty((3, 3)), np.empty((3, 3))
    rodrigues_into(pose[3], pose[4], pose[5], rot)
    foot = np.empty(6)
    for a in range(3):
        foot[a] = rot[a, 0] * foot_platform[0] + rot[a, 1] * foot_platform[1] + rot[a, 2] * foot_platform[2]
        foot[3 + a] = rot[a, 0] * foot_platform[3] + rot[a, 1] * foot_platform[4] + rot[a, 2] * foot_platform[5]
    for a in range(3):
        out[a] = (mass * (acc_d[a] + w_p**2 * (pose_d[a] - pose[a]) + 2 * z_p * w_p * (vel_d[a] - vel[a]))
                  - foot[a])
    out[2] += mass * GRAVITY  # - m g, g pointing down
    rodrigues_into(pose_d[3], pose_d[4], pose_d[5], rot_d)
    jac, jac_d = np.empty((3, 3)), np.empty((3, 3))
    angular_velocity_map_into(pose[3:], jac)
    angular_velocity_map_into(pose_d[3:], jac_d)
    omega = jac @ np.ascontiguousarray(vel[3:])
    error = np.empty(3)
    rotation_vector_into(rot_d @ rot.T, error)
    inertia = rot @ inertia_body @ rot.T
    accel = (jac_d @ np.ascontiguousarray(acc_d[3:]) + w_r**2 * error
             + 2 * z_r * w_r * (jac_d @ np.ascontiguousarray(vel_d[3:]) - omega))
    moment = inertia @ accel
    spin = inertia @ omega
    moment[0] += omega[1] * spin[2] - omega[2] * spin[1]  # + w x (I_w w)
    moment[1] += omega[2] * spin[0] - omega[0] * spin[2]
    moment[2] += omega[0] * spin[1] - omega[1] * spin[0]
    for a in range(3):
        out[3 + a] = moment[a] - foot[3 + a]


def holding_wrench(foot_platform: np.ndarray, rotvec: np.ndarray, mass: float) -> np.ndarray:
    """The law's wrench with its motion left out (desired acceleration, errors
    and angular velocity all zero): ``[f, n]`` = ``[-m g - f_foot, -n_foot]``,
    what the cables must balance to hold the platform where it is against its
    weight and the measured foot wrench ``foot_platform`` (platform frame, turned
    by ``rotvec``)."""
    wrench = -frame_wrench(foot_platform, rotvec)
    wrench[2] += mass * GRAVITY
    return wrench

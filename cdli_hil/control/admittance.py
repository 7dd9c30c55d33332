"""Admittance control of one platform: the desired motion of the haptic loop (Fig. 1).

The walker's action wrench h_a (the foot wrench the sensor measures, in frame
axes) and the virtual environment's reaction h_r drive a virtual mass-damper,
per frame axis (the paper's ref. [1], hybrid impedance/admittance control):

    M x'' + D x' = h_a + h_r

and the impedance law (:mod:`cdli_hil.control.impedance`) tracks its state, pose,
velocity, acceleration and jerk, as it tracks the prescribed gait. In swing
h_r = 0 and the platform follows the foot: the walker feels the virtual mass and
damper, m a + d v. In stance the environment's floor answers the foot's load
and holds the virtual platform (moving with the belt); the impedance law, which
compensates the measured foot wrench, holds the real one there.

The state is integrated between cycles in substeps at most ``substep_s`` apart,
the environment answering at each, with the measured action held over the
period (the sensor is read once a cycle): semi-implicit Euler, the own damping
implicit (stable for any D), so a floor much stiffer than the virtual mass
could hold at the control period stays stable. Rotations: the angular velocity
omega in frame axes, the pose's rotation vector r updated by exp(omega h) R, the
desired rows in the rotation-vector rates the impedance law takes
(omega = J(r) r', J the left Jacobian of SO(3); alpha = J(r) r'', the J' term
neglected as there).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..kinematics.geometry import angular_velocity_map, rotation_matrix, rotation_vector

# The environment's answer at one substep: (time, the (2, 6) poses and velocities) -> the (2, 6) reaction
# wrenches (frame axes, moment about the platform origin).
Reaction = Callable[[float, np.ndarray, np.ndarray], np.ndarray]


class Admittance:
    """The virtual mass-damper of both platforms, state in frame axes: poses
    (2, 6) position and rotation vector, velocities (2, 6) linear and angular
    (omega, frame axes)."""

    def __init__(self, mass: np.ndarray, damping: np.ndarray, period_s: float, substep_s: float,
                 poses: np.ndarray):
        self.mass = np.asarray(mass, float)  # (6,) per frame axis: kg, kg m^2
        self.damping = np.asarray(damping, float)  # (6,) N s/m, N m s/rad
        self.substeps = max(1, int(np.ceil(period_s / substep_s - 1e-9)))
        self.h = period_s / self.substeps
        self.poses = np.array(poses, float)
        self.velocities = np.zeros_like(self.poses)

    def restart(self, platform: int, pose: np.ndarray) -> None:
        """Platform ``platform``'s virtual body at rest at ``pose`` (where the rig is)."""
        self.poses[platform] = pose
        self.velocities[platform] = 0.0

    def acceleration(self, wrench: np.ndarray) -> np.ndarray:
        """(2, 6) x'' = (h - D x') / M under the total ``wrench`` (2, 6)."""
        return (wrench - self.damping * self.velocities) / self.mass

    def desired(self, wrench: np.ndarray) -> np.ndarray:
        """(2, 4, 6): each platform's desired pose, velocity, acceleration and jerk
        now, under the total ``wrench`` (2, 6) (action plus reaction), held: the
        jerk is the damper's, -D/M x''. Translations as they are; rotations in
        rotation-vector rates, J(r)^-1 omega and J(r)^-1 alpha."""
        acc = self.acceleration(wrench)
        jerk = -self.damping / self.mass * acc
        rows = np.empty((len(self.poses), 4, 6))
        for p, pose in enumerate(self.poses):
            jac = angular_velocity_map(pose[3:])
            rows[p, 0] = pose
            for row, value in ((1, self.velocities[p]), (2, acc[p]), (3, jerk[p])):
                rows[p, row, :3] = value[:3]
                rows[p, row, 3:] = np.linalg.solve(jac, value[3:])
        return rows

    def advance(self, t: float, action: np.ndarray, reaction: Reaction, first: np.ndarray) -> np.ndarray:
        """Integrate one control period from ``t`` under the measured ``action``
        (2, 6) held and the environment's ``reaction``, called at each substep
        but the first, whose answer ``first`` (2, 6) the caller has (at ``t``,
        the present state). Returns the last answer."""
        answer = first
        for j in range(self.substeps):
            if j:
                answer = reaction(t + j * self.h, self.poses, self.velocities)
            self._substep(action + answer)
        return answer

    def _substep(self, wrench: np.ndarray) -> None:
        h, m = self.h, self.mass
        # v+ = v + h (F - D v+) / M: the own damping implicit, unconditionally stable
        self.velocities = (self.velocities + h * wrench / m) / (1.0 + h * self.damping / m)
        self.poses[:, :3] += h * self.velocities[:, :3]
        for p in range(len(self.poses)):
            turned = rotation_matrix(h * self.velocities[p, 3:]) @ rotation_matrix(self.poses[p, 3:])
            self.poses[p, 3:] = rotation_vector(turned)


def frame_wrench(platform_wrench: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """A wrench ``[f, n]`` measured in the platform frame (the sensor's) in frame
    axes, by the platform's orientation ``rotvec``: as the impedance law turns it."""
    rot = rotation_matrix(rotvec)
    return np.concatenate((rot @ platform_wrench[:3], rot @ platform_wrench[3:]))

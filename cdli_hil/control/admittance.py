"""Admittance control of one platform: the desired motion of the haptic loop (Fig. 1).

The walker's action wrench h_a (the foot wrench the sensor measures, in frame
axes) and the virtual environment's reaction h_r drive a virtual mass-damper,
per frame axis (the paper's ref. [1], hybrid impedance/admittance control):

    M x'' + D x' = h_a + h_r

and the impedance law (:mod:`cdli_hil.control.impedance`) tracks its state, pose,
velocity, acceleration and jerk, as it tracks the prescribed gait. In swing
h_r = 0 and the platform follows the foot: the walker feels the virtual mass and
damper, M a + D v. The law commands the platform's own mass times the virtual
body's acceleration, m (h_a + h_r - D x') / M: a force feedback of gain m / M on
a sensor read one cycle late, through the winches' lag, which the strap's and
the foot's stiffness close into a loop; M is the lightest the loop keeps stable
(``config/cdli.toml``). Held (the environment's contact carrying at least
``hold_load_n``) the virtual body takes the platform's own mass and inertia,
the gain falls to one, and the floor holds it (moving with the belt) as stiff
as the environment makes it: a light mass on a stiff floor would ring far
above what the winches follow. Between no load and that load the inverse
masses blend in proportion, so that the body lightens as the foot unloads the
floor at lift-off rather than at the contact's end: a contact within the
engine's margin carries nothing, and a body held at 15 kg while the foot
already pulls would lag it, then, let go, ask the cables for fifteen times the
strap's force within a cycle. The impedance law, which compensates the
measured foot wrench, holds the real platform where the virtual one is.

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

    def __init__(self, mass: np.ndarray, damping: np.ndarray, contact_mass: np.ndarray, period_s: float,
                 substep_s: float, poses: np.ndarray, hold_load_n: float):
        self.mass = np.asarray(mass, float)  # (6,) per frame axis: kg, kg m^2
        self.hold_load_n = hold_load_n  # a contact carrying this much holds the body at contact_mass
        self.contact_mass = np.asarray(contact_mass, float)  # (6,) in contact: the platform's own
        self.damping = np.asarray(damping, float)  # (6,) N s/m, N m s/rad
        self.substeps = max(1, int(np.ceil(period_s / substep_s - 1e-9)))
        self.h = period_s / self.substeps
        self.poses = np.array(poses, float)
        self.velocities = np.zeros_like(self.poses)

    def restart(self, platform: int, pose: np.ndarray) -> None:
        """Platform ``platform``'s virtual body at rest at ``pose`` (where the rig is)."""
        self.poses[platform] = pose
        self.velocities[platform] = 0.0

    def held(self, reaction: np.ndarray) -> np.ndarray:
        """(2,) how far each body is held, 0 (free) to 1: the force of the
        environment's ``reaction`` (2, 6) over ``hold_load_n``, at most 1."""
        load = np.linalg.norm(np.asarray(reaction)[:, :3], axis=1)
        return np.minimum(load / self.hold_load_n, 1.0)

    def masses(self, held: np.ndarray) -> np.ndarray:
        """(2, 6) each platform's virtual mass and inertia, ``held`` (2,) that far:
        the inverse masses blend, 1 / M = (1 - held) / M_free + held / M_contact."""
        share = np.asarray(held, float)[:, None]
        return 1.0 / ((1.0 - share) / self.mass + share / self.contact_mass)

    def desired(self, wrench: np.ndarray, held: np.ndarray) -> np.ndarray:
        """(2, 4, 6): each platform's desired pose, velocity, acceleration and jerk
        now, under the total ``wrench`` (2, 6) (action plus reaction), held
        ``held`` (2, :meth:`held`) that far: x'' = (h - D x') / M, the jerk the damper's,
        -D/M x''. Translations as they are; rotations in rotation-vector rates,
        J(r)^-1 omega and J(r)^-1 alpha."""
        mass = self.masses(held)
        acc = (wrench - self.damping * self.velocities) / mass
        jerk = -self.damping / mass * acc
        rows = np.empty((len(self.poses), 4, 6))
        for p, pose in enumerate(self.poses):
            jac = angular_velocity_map(pose[3:])
            rows[p, 0] = pose
            for row, value in ((1, self.velocities[p]), (2, acc[p]), (3, jerk[p])):
                rows[p, row, :3] = value[:3]
                rows[p, row, 3:] = np.linalg.solve(jac, value[3:])
        return rows

    def advance(self, t: float, action: np.ndarray, reaction: Reaction, first: np.ndarray) -> None:
        """Integrate one control period from ``t`` under the measured ``action``
        (2, 6) held and the environment's ``reaction``, called at each substep
        but the first, whose answer ``first`` (the wrench) the caller has
        (at ``t``, the present state)."""
        wrench = first
        for j in range(self.substeps):
            if j:
                wrench = reaction(t + j * self.h, self.poses, self.velocities)
            self._substep(action + wrench, self.masses(self.held(wrench)))

    def _substep(self, wrench: np.ndarray, m: np.ndarray) -> None:
        h = self.h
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

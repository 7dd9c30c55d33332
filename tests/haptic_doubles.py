"""Test doubles of the haptic loop's surroundings, in numpy: a flat floor behind
the virtual environment's interface, and a plant of both platforms (rigid
bodies on their cables, the winches' tension loops) with a point foot strapped
to each, which the walker's leg pulls along a path. Not products: the
environment of the product is ``cdli_hil/environment`` (MuJoCo), the simulator's
walker ``firmware_sim``'s."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cdli_hil.config import Config
from cdli_hil.control.gait import GRAVITY
from cdli_hil.cycle.data import CycleInputs
from cdli_hil.kinematics.geometry import cable_lengths, rotation_matrix, rotation_vector, wrench_matrix_at


@dataclass(frozen=True)
class Answer:
    """The environment's answer, as the interface's ``EnvironmentAnswer``."""

    wrench: np.ndarray  # (2, 6)
    in_contact: np.ndarray  # (2,) bool
    objects: dict = field(default_factory=dict)


class FlatFloor:
    """A floor at ``height`` (the soles' z) as a spring-damper, with viscous
    friction towards the belt's motion (backwards at the belt speed) up to
    ``mu`` times the normal force: the interface of ``VirtualEnvironment``."""

    def __init__(self, height: float, stiffness: float = 2.0e5, damping: float = 3.0e3, friction: float = 400.0,
                 mu: float = 1.0):
        self.height, self.stiffness, self.damping, self.friction, self.mu = height, stiffness, damping, friction, mu
        self.calls: list[float] = []  # the times it was stepped at
        self.belt: list[float] = []

    def reset(self, poses: np.ndarray) -> None:
        self.calls.clear()

    def step(self, t: float, poses: np.ndarray, velocities: np.ndarray, belt_speed_m_s: float) -> Answer:
        self.calls.append(t)
        self.belt.append(belt_speed_m_s)
        depth = self.height - poses[:, 2]
        touching = depth > 0
        normal = np.where(touching, np.maximum(self.stiffness * depth - self.damping * velocities[:, 2], 0.0), 0.0)
        wrench = np.zeros((len(poses), 6))
        wrench[:, 2] = normal
        for axis, floor_speed in ((0, -belt_speed_m_s), (1, 0.0)):
            drag = -self.friction * (velocities[:, axis] - floor_speed)
            wrench[:, axis] = np.clip(drag, -self.mu * normal, self.mu * normal)
        return Answer(wrench, touching)


class StrappedFeet:
    """Both platforms, their cables' winches and a point foot strapped to each
    platform's origin, at the physics step ``dt``. Each winch's tension follows
    its setpoint, ``latency_s`` late, as a second-order loop (the simulator's
    parameters, ``[firmware]``); each platform is a rigid body under its cables,
    gravity and the strap; each foot a point mass under the strap and the leg,
    a spring-damper to the walker's intended path ``path(t) -> (2, 3)``
    (positions, frame axes). The wrench sensor reads the strap's pull on the
    platform, in the platform frame."""

    def __init__(self, config: Config, path, foot_kg: float = 1.2, strap: tuple[float, float] = (2.0e4, 150.0),
                 leg: tuple[float, float] = (3.0e3, 100.0), dt: float = 1e-3):
        fw = config.firmware
        self.config, self.path, self.dt = config, path, dt
        self.anchors = [p.anchors for p in config.platforms]
        self.attachments = [p.attachments for p in config.platforms]
        self.mass, self.inertia = config.body.mass_kg, config.body.inertia_kg_m2
        self.position = np.array([p.home[:3] for p in config.platforms])
        self.rotation = np.array([rotation_matrix(p.home[3:]) for p in config.platforms])
        self.velocity, self.omega = np.zeros((2, 3)), np.zeros((2, 3))
        self.wn, self.zeta = 2 * np.pi * fw.winch_natural_hz, fw.winch_damping_ratio
        self.in_flight = [None] * max(1, round(fw.winch_latency_s / dt))
        self.tension = np.stack([self._holding(p) for p in range(2)])
        self.tension_rate = np.zeros((2, 8))
        self.setpoint = self.tension.copy()
        self.foot = np.array(path(0.0), float)
        self.foot_velocity = np.zeros((2, 3))
        self.foot_kg, self.strap, self.leg = foot_kg, strap, leg
        self.t = 0.0

    def _holding(self, p: int) -> np.ndarray:
        """Tensions that hold platform ``p`` at rest against gravity, near 150 N."""
        w = wrench_matrix_at(self.pose(p), self.anchors[p], self.attachments[p])
        need = np.array([0, 0, self.mass * GRAVITY, 0, 0, 0.0])
        base = np.full(8, 150.0)
        return base + np.linalg.lstsq(w, need - w @ base, rcond=None)[0]

    def pose(self, p: int) -> np.ndarray:
        return np.concatenate((self.position[p], rotation_vector(self.rotation[p])))

    def strap_force(self) -> np.ndarray:
        """(2, 3) the strap's pull on each platform, frame axes."""
        k, c = self.strap
        return k * (self.foot - self.position) + c * (self.foot_velocity - self.velocity)

    def inputs(self, cycle: int) -> CycleInputs:
        """What the rig reports at the start of ``cycle``: lengths, tensions and the sensor's wrench."""
        lengths = np.array([cable_lengths(self.pose(p), self.anchors[p], self.attachments[p]) for p in range(2)])
        force = self.strap_force()
        wrench = np.array([np.concatenate((self.rotation[p].T @ force[p], np.zeros(3))) for p in range(2)])
        none = np.zeros((2, 8), bool)
        return CycleInputs(cycle, lengths, np.ones((2, 8), bool), self.tension.copy(), none, none, wrench,
                           np.zeros(2, bool), np.full((2, 6), np.nan), (), 0)

    def run(self, setpoints: np.ndarray, duration: float) -> np.ndarray:
        """Advance ``duration`` under ``setpoints`` (2, 8); the strap's force at each step (n, 2, 3)."""
        forces = []
        for _ in range(round(duration / self.dt)):
            self.in_flight.append(np.asarray(setpoints, float))
            arrived = self.in_flight.pop(0)
            if arrived is not None:
                self.setpoint = arrived
            accel = self.wn**2 * (self.setpoint - self.tension) - 2 * self.zeta * self.wn * self.tension_rate
            self.tension_rate += accel * self.dt
            self.tension += self.tension_rate * self.dt
            strap = self.strap_force()
            forces.append(strap)
            k, c = self.leg
            intent = np.asarray(self.path(self.t), float)
            intent_velocity = (np.asarray(self.path(self.t + self.dt), float) - intent) / self.dt
            leg = k * (intent - self.foot) + c * (intent_velocity - self.foot_velocity)
            self.foot_velocity += (leg - strap) / self.foot_kg * self.dt
            self.foot += self.foot_velocity * self.dt
            for p in range(2):
                w = wrench_matrix_at(self.pose(p), self.anchors[p], self.attachments[p])
                cables = w @ self.tension[p]
                force = cables[:3] + strap[p] - np.array([0, 0, self.mass * GRAVITY])
                inertia = self.rotation[p] @ self.inertia @ self.rotation[p].T
                spin = inertia @ self.omega[p]
                self.velocity[p] += force / self.mass * self.dt
                self.omega[p] += np.linalg.solve(inertia, cables[3:] - np.cross(self.omega[p], spin)) * self.dt
                self.position[p] += self.velocity[p] * self.dt
                self.rotation[p] = rotation_matrix(self.omega[p] * self.dt) @ self.rotation[p]
            self.t += self.dt
        return np.array(forces)

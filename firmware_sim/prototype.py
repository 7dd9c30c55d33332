"""The simulated prototype: two 15 kg platforms, 16 winches, two wrench sensors
and a 67 kg walker, integrated at a fixed step (semi-implicit Euler).

Winch tension loop: a second-order response of natural frequency ``wn`` and
damping ratio ``zeta`` to the setpoint delayed by the drive latency, saturated
to [0, max]. A winch is pretensioned to its first setpoint (the commissioning
step before a trial), so the loop starts from equilibrium. An engaged reel brake
locks the drum: the cable then acts as a stiff spring, starting at the
tension it had.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from cdli_hil.config import Config
from cdli_hil.gait import GRAVITY, GaitTrajectory
from cdli_hil.kinematics import cable_geometry, cross3, cross_rows, rotation_matrix, rotation_vector

CABLE_STIFFNESS_N_M = 4.0e5  # 4 mm Dyneema, EA ~ 1.2 MN over ~3 m
CABLE_DAMPING_NS_M = 2.0e3


@dataclass
class PlatformState:
    position: np.ndarray
    velocity: np.ndarray
    rotation: np.ndarray  # 3 x 3
    omega: np.ndarray  # frame axes

    @property
    def pose(self) -> np.ndarray:
        return np.concatenate((self.position, rotation_vector(self.rotation)))


@dataclass(frozen=True)
class Sample:
    """What the prototype's sensors read at one instant (before CAN encoding)."""

    lengths: np.ndarray  # (2, 8) quantised encoder lengths
    tensions: np.ndarray  # (2, 8)
    brakes: np.ndarray  # (2, 8) bool
    foot_wrench: np.ndarray  # (2, 6) sensor reading, platform frame
    saturated: np.ndarray  # (2,) bool
    true_poses: np.ndarray  # (2, 6)


class Prototype:
    """Physics of both platforms and their winches."""

    def __init__(self, config: Config):
        fw = config.firmware
        self.config = config
        self.dt = fw.physics_dt_s
        self.mass = config.body.mass_kg
        self.inertia = config.body.inertia_kg_m2
        self.inertia_inv = np.linalg.inv(self.inertia)
        self.anchors = [p.anchors for p in config.platforms]
        self.attachments = [p.attachments for p in config.platforms]
        self.states = [
            PlatformState(p.home[:3].copy(), np.zeros(3), rotation_matrix(p.home[3:]), np.zeros(3))
            for p in config.platforms
        ]
        self.walker = [
            GaitTrajectory(config.gait, p.home, phase_offset=0.5 * i, lateral_sign=1.0 if p.name == "left" else -1.0)
            for i, p in enumerate(config.platforms)
        ]
        self.time = 0.0
        shape = (2, 8)
        self.tension = np.zeros(shape)
        self.tension_rate = np.zeros(shape)
        self.pretensioned = np.zeros(shape, bool)
        self.setpoint = np.zeros(shape)
        self.brake = np.zeros(shape, bool)
        self.broken = np.zeros(shape, bool)  # injected faults: a cable that snapped ...
        self.stuck = np.zeros(shape, bool)  # ... a winch that stopped following its setpoint
        self.locked_length = np.zeros(shape)
        self._latency = deque([None] * max(int(round(fw.winch_latency_s / self.dt)), 0))
        self._wn = 2 * np.pi * fw.winch_natural_hz
        self._rng = np.random.default_rng(fw.seed)
        self._noise = np.array([fw.force_noise_n] * 3 + [fw.torque_noise_nm] * 3)
        self._range = np.array([fw.force_range_n] * 3 + [fw.torque_range_nm] * 3)

    def apply_setpoint(self, platform: int, cable: int, tension: float) -> None:
        if not self.pretensioned[platform, cable]:
            self.tension[platform, cable] = tension
            self.pretensioned[platform, cable] = True
        self.setpoint[platform, cable] = tension

    def engage_brakes(self, mask: np.ndarray | None = None) -> None:
        mask = np.ones((2, 8), bool) if mask is None else mask
        for p in range(2):
            lengths = cable_geometry(self.states[p].position, self.states[p].rotation, self.anchors[p], self.attachments[p])[1]
            newly = mask[p] & ~self.brake[p]
            # The drum locks with the cable's stretch in it: tension carries on unchanged.
            self.locked_length[p, newly] = lengths[newly] - self.tension[p, newly] / CABLE_STIFFNESS_N_M
        self.brake |= mask

    def advance(self, duration: float) -> None:
        """Integrate ``duration`` seconds (a whole number of physics steps)."""
        for _ in range(int(round(duration / self.dt))):
            self._step()

    def _step(self) -> None:
        fw = self.config.firmware
        self._latency.append(self.setpoint.copy())
        command = self._latency.popleft()
        if command is None:
            command = self.setpoint
        accel = self._wn**2 * (command - self.tension) - 2 * fw.winch_damping_ratio * self._wn * self.tension_rate
        driven = self.pretensioned & ~self.brake & ~self.stuck
        self.tension_rate = np.where(driven, self.tension_rate + accel * self.dt, 0.0)
        self.tension = np.where(driven, self.tension + self.tension_rate * self.dt, self.tension)
        clipped = (self.tension < 0) | (self.tension > fw.winch_max_tension_n)
        self.tension = np.clip(self.tension, 0.0, fw.winch_max_tension_n)
        self.tension_rate[clipped] = 0.0
        self.tension[self.broken] = 0.0
        for p, state in enumerate(self.states):
            r, lengths, units = cable_geometry(state.position, state.rotation, self.anchors[p], self.attachments[p])
            if self.brake[p].any():
                speed = -(units @ state.velocity + np.einsum("ij,ij->i", cross_rows(r, units), np.broadcast_to(state.omega, r.shape)))
                spring = CABLE_STIFFNESS_N_M * (lengths - self.locked_length[p]) + CABLE_DAMPING_NS_M * speed
                self.tension[p] = np.where(self.brake[p], np.maximum(spring, 0.0), self.tension[p])
            foot = self.walker[p].foot_wrench(self.time, state.rotation)
            force = units.T @ self.tension[p] + np.array([0.0, 0.0, -self.mass * GRAVITY]) + state.rotation @ foot[:3]
            moment = cross_rows(r, units).T @ self.tension[p] + state.rotation @ foot[3:]
            rot = state.rotation
            gyroscopic = cross3(state.omega, rot @ (self.inertia @ (rot.T @ state.omega)))
            alpha = rot @ (self.inertia_inv @ (rot.T @ (moment - gyroscopic)))
            state.velocity = state.velocity + force / self.mass * self.dt
            state.position = state.position + state.velocity * self.dt
            state.omega = state.omega + alpha * self.dt
            state.rotation = rotation_matrix(state.omega * self.dt) @ state.rotation
        self.time += self.dt

    def sample(self) -> Sample:
        res = self.config.firmware.encoder_resolution_m
        lengths = np.empty((2, 8))
        wrench = np.empty((2, 6))
        saturated = np.zeros(2, bool)
        for p, state in enumerate(self.states):
            true_lengths = cable_geometry(state.position, state.rotation, self.anchors[p], self.attachments[p])[1]
            lengths[p] = np.round(true_lengths / res) * res
            reading = self.walker[p].foot_wrench(self.time, state.rotation) + self._rng.normal(0.0, 1.0, 6) * self._noise
            saturated[p] = bool(np.any(np.abs(reading) >= self._range))
            wrench[p] = np.clip(reading, -self._range, self._range)
        return Sample(
            lengths=lengths,
            tensions=self.tension.copy(),
            brakes=self.brake.copy(),
            foot_wrench=wrench,
            saturated=saturated,
            true_poses=np.array([s.pose for s in self.states]),
        )

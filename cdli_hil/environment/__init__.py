"""The virtual environment of Fig. 1: what the walker's feet touch in the virtual world.

The haptic loop drives each platform by the walker's action wrench; the
environment answers each platform's pose with the reaction wrench of what its
foot touches: the floor in stance, an object (a ball to kick, a step). The
floor moves backward at the belt speed, as a self-paced treadmill's belt: the
controller recentres the walker by it. The interface is the engine's only
surface: the controller knows :class:`VirtualEnvironment`, never the engine.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from ..config import Config

__all__ = ["EnvironmentAnswer", "VirtualEnvironment", "make_environment", "mujoco_scene"]


@dataclass(frozen=True)
class EnvironmentAnswer:
    """The environment's answer at one cycle, per platform (rows in platform order)."""

    # (2, 6) reaction wrench of the environment on each platform's foot, frame axes:
    # force (N), then moment (N m) about the platform origin (as the controller's foot wrench)
    wrench: np.ndarray
    in_contact: np.ndarray  # (2,) bool: the foot touches the floor or an object
    objects: dict[str, float]  # the objects' states for the log (frame axes, m and m/s), by column name


class VirtualEnvironment(ABC):
    """A virtual world the platforms' feet stand in, stepped once per control cycle."""

    @abstractmethod
    def reset(self, poses: np.ndarray) -> None:
        """The world at its start (time 0, the objects where the config puts
        them, the belt at rest), each foot on its platform at ``poses`` (2, 6)."""

    @abstractmethod
    def step(self, t: float, poses: np.ndarray, velocities: np.ndarray, belt_speed_m_s: float) -> EnvironmentAnswer:
        """Advance the world to time ``t`` (s since the reset), the feet moving
        with ``velocities`` (2, 6: d/dt of the pose coordinates) to reach
        ``poses`` (2, 6) at ``t``, the floor moving backward (-x) at
        ``belt_speed_m_s`` meanwhile; the answer at ``t``."""


def make_environment(config: Config) -> VirtualEnvironment:
    """The virtual environment ``[haptic] environment`` names (``config.ENVIRONMENTS``:
    MuJoCo's scene, the one engine), built from its tables."""
    from .mujoco_scene import MujocoEnvironment  # imported on use: the prescribed gait needs no engine

    return MujocoEnvironment(config.environment, config.control.period_s)

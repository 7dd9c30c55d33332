"""The simulated prototype driven directly, without its CAN nodes: one winch's
setpoint and every sensor's reading now, through its public calls (the nodes'
batch ``apply_setpoints`` and ``sample_into``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware_sim.prototype import SAMPLE_AT, SAMPLE_SIZE, Prototype


@dataclass(frozen=True)
class Sample:
    """What the prototype's sensors read at one instant (before CAN encoding)."""

    lengths: np.ndarray  # (2, 8) quantised encoder lengths
    tensions: np.ndarray  # (2, 8)
    brakes: np.ndarray  # (2, 8) bool
    foot_wrench: np.ndarray  # (2, 6) sensor reading, platform frame
    saturated: np.ndarray  # (2,) bool
    true_poses: np.ndarray  # (2, 6)
    # (2, 5) per platform the deepest contact in progress (physics.deepest_into): the released and the
    # support cable's numbers (from 1; 0 0 for none), the depth (m), the released cable's tension (N)
    # and the time since the touch (s)
    contacts: np.ndarray


def read_sensors(proto: Prototype) -> Sample:
    """The sensors' readings now (drawing the wrench sensors' next noise, as an answer does)."""
    r = np.empty(SAMPLE_SIZE)
    proto.sample_into(r, np.array(SAMPLE_AT, np.int64))
    lengths, tensions, brakes, wrench, saturated, poses, contacts = (
        r[a:b] for a, b in zip(SAMPLE_AT, (*SAMPLE_AT[1:], SAMPLE_SIZE)))
    return Sample(lengths.reshape(2, 8), tensions.reshape(2, 8), brakes.reshape(2, 8) != 0, wrench.reshape(2, 6),
                  saturated != 0, poses.reshape(2, 6), contacts.reshape(2, 5))


def set_setpoint(proto: Prototype, platform: int, cable: int, tension: float) -> None:
    """Winch (``platform``, ``cable``)'s setpoint is ``tension`` (pretensioned to it if not yet)."""
    proto.apply_setpoints(np.array([platform]), np.array([cable]), np.array([float(tension)]))


def set_setpoints(proto: Prototype, tensions: np.ndarray | float) -> None:
    """Every winch's setpoint at once: ``tensions`` (2, 8), or one for all."""
    platforms, cables = np.divmod(np.arange(16), 8)
    proto.apply_setpoints(platforms, cables, np.broadcast_to(np.asarray(tensions, float), (2, 8)).ravel())

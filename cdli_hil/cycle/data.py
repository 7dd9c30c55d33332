"""The data of one control cycle, as they pass between the rig and the update.

Neutral ground: a :class:`~cdli_hil.cycle.rig.Rig` produces
:class:`CycleInputs` and consumes the setpoints of a :class:`CycleUpdate`; the
controller turns the one into the other; the watchdog, the run log and the
harness read both. Nothing here knows CAN or a clock.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import SIDES
from ..control.otd import OtdResult
from ..interference.manager import ManagementResult
from ..kinematics.dkp import DkpResult

__all__ = ["CONTACT_FIELDS", "FOOT_FIELDS", "REJECTIONS", "CycleInputs", "CycleUpdate", "PlatformCycle", "no_contacts",
           "no_feet"]

# A platform's deepest cable-cable contact as the simulator reports it (truth, never
# a control input): the released and the support cable's numbers (0: none; a support
# 9-16 is cable 1-8 of the other platform), the straight released cable's depth
# inside the touching distance (m), its tension (N) and the time since the cables
# touched (s).
CONTACT_FIELDS = ("released", "support", "depth_m", "tension_n", "age_s")

# The walker's foot on each platform as the simulator moves it (truth for scoring,
# never a control input): its sole centre's pose (frame axes, m and rotation
# vector), 1 while it bears weight on its platform (0 in swing), and the walker's
# pelvis position along x (m, frame axes: how far it drifted).
POSE_AXES = ("x", "y", "z", "rx", "ry", "rz")  # a pose's six, as the log and the messages name them
FOOT_FIELDS = (*POSE_AXES, "stance", "walker_x")

# Why a frame of the rig was rejected: stamped for an earlier cycle (within half
# the alive counter's range: it came after its cycle's deadline), its CRC (or
# another message's data ID), its length (DLC), or an alive counter of no
# earlier cycle (ahead, or a heartbeat repeating its predecessor's).
REJECTIONS = ("late", "crc", "length", "counter")


def no_contacts() -> np.ndarray:
    """The contacts of a rig that reports none: NaN, (platforms, fields)."""
    return np.full((len(SIDES), len(CONTACT_FIELDS)), np.nan)


def no_feet() -> np.ndarray:
    """The feet of a rig that reports none: NaN, (platforms, fields)."""
    return np.full((len(SIDES), len(FOOT_FIELDS)), np.nan)


@dataclass(frozen=True)
class CycleInputs:
    """Everything the rig reported for cycle k (last values where a frame was missing)."""

    cycle: int
    lengths: np.ndarray  # (2, 8) m
    lengths_fresh: np.ndarray  # (2, 8) bool: the length came in this cycle (else it is the last one held)
    tensions: np.ndarray  # (2, 8) N
    brakes: np.ndarray  # (2, 8) bool
    winch_faults: np.ndarray  # (2, 8) bool
    foot_wrench: np.ndarray  # (2, 6) sensor frame [f, m]
    wrench_saturated: np.ndarray  # (2,) bool
    true_poses: np.ndarray  # (2, 6), NaN unless a simulator reports them
    missing: tuple[str, ...]  # required messages not received for this cycle
    rejected: int  # frames that failed their E2E check or were stale
    silent_nodes: tuple[str, ...] = ()  # nodes whose heartbeat is overdue
    bus_off: bool = False  # an error frame reported the controller's bus off
    heartbeat_gaps: int = 0  # heartbeats that repeated or skipped alive counters
    contacts: np.ndarray = field(default_factory=no_contacts)  # (2, 5) CONTACT_FIELDS, NaN unless a simulator reports them
    rejections: tuple[tuple[str, str], ...] = ()  # (message, one of REJECTIONS) per rejected frame, where the rig tells
    feet: np.ndarray = field(default_factory=no_feet)  # (2, 8) FOOT_FIELDS, NaN unless a simulator reports them


@dataclass(frozen=True)
class PlatformCycle:
    """What one platform's update computed in one cycle."""

    dkp: DkpResult
    estimate: np.ndarray  # (4, 6) pose, velocity, acceleration, jerk
    desired: np.ndarray  # (4, 6)
    wrench: np.ndarray  # (6,) commanded cable wrench
    otd: OtdResult
    setpoints: np.ndarray  # (8,)
    equilibrium_yielded: bool = False  # equilibrium gave way (slack above tolerance) while a release ramp ran


@dataclass(frozen=True)
class CycleUpdate:
    """One cycle's update (Fig. 1): each platform's computation and the
    interference management's result, which the watchdog judges."""

    platforms: list[PlatformCycle]
    management: ManagementResult

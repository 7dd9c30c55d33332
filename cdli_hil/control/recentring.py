"""Stance recentring: the speed of the virtual floor, a self-paced treadmill's belt.

The walker walks forward on the virtual floor; the floor runs backward at the
belt speed and carries the stance foot (its platform) with it, so that the
walker stays in the frame at whatever speed it walks. The controller knows
nothing of the walker's gait, so the law estimates the walker from what it
measures: the platforms' poses, the foot wrench's vertical load and the
environment's contact. At each touchdown (a foot comes into stance: in contact
and bearing ``stance_load_fraction`` of the operator-entered body weight, the
other foot still in stance) the walker is taken to be midway between its feet,
as at the start of double support, and to walk one step length (leading minus
trailing platform, along x) per step time (since the last touchdown); between
touchdowns it moves at that speed less the belt's. The speed estimate holds while the step takes no longer than the last
one, then decays as L / (time since the touchdown): a walker who stops is seen
to stop. The belt speed is that walking speed plus ``recentre_gain_per_s`` times
how far the walker is ahead of the frame's centre (a PD on the walker's
position: the walking speed is its rate with the belt's taken out), within
[0, ``belt_max_speed_m_s``] and reached at most at ``belt_max_accel_m_s2``.
"""

from __future__ import annotations

import numpy as np

from ..config import HapticConfig
from .gait import GRAVITY


class SelfPacedBelt:
    """The belt speed law of both feet, from the measured platforms."""

    def __init__(self, haptic: HapticConfig, centre_x: float):
        self.haptic = haptic
        self.centre_x = centre_x  # the frame's centre along x: the homes' mean
        self.stance_load_n = haptic.stance_load_fraction * haptic.body_mass_kg * GRAVITY
        self.speed = 0.0  # the belt's, m/s
        self.walker_x = centre_x  # the walker's position at the last touchdown
        self.step_length = 0.0
        self.step_s = np.inf
        self.touchdown_t: float | None = None
        self.in_stance = np.zeros(2, bool)

    def stance(self, in_contact: np.ndarray, load_n: np.ndarray) -> np.ndarray:
        """(2,) bool: a foot in the environment's contact bearing the stance load
        (``load_n`` its downward force on the platform, N)."""
        return np.asarray(in_contact, bool) & (np.asarray(load_n, float) >= self.stance_load_n)

    def walking_speed(self, t: float) -> float:
        """The walker's speed over the belt: the last step's length per step time,
        or less once this step has lasted longer."""
        if self.touchdown_t is None or not np.isfinite(self.step_s):
            return 0.0
        return self.step_length / max(self.step_s, t - self.touchdown_t)

    def update(self, t: float, period_s: float, x: np.ndarray, stance: np.ndarray) -> float:
        """The belt speed for the next period, from the platforms' positions ``x``
        (2,) along the frame's x and which feet are in ``stance`` (2,) now."""
        # between touchdowns the walker moves at its walking speed less the belt's
        self.walker_x += (self.walking_speed(t) - self.speed) * period_s
        for p in np.flatnonzero(stance & ~self.in_stance):
            other = 1 - p
            if self.in_stance[other] and stance[other]:  # a step, not both feet landing at once (standing)
                self.walker_x = 0.5 * (x[p] + x[other])
                if self.touchdown_t is not None and t > self.touchdown_t:
                    self.step_length, self.step_s = max(0.0, x[p] - x[other]), t - self.touchdown_t
                self.touchdown_t = t
        self.in_stance = stance.copy()
        target = self.walking_speed(t) + self.haptic.recentre_gain_per_s * (self.walker_x - self.centre_x)
        target = float(np.clip(target, 0.0, self.haptic.belt_max_speed_m_s))
        change = self.haptic.belt_max_accel_m_s2 * period_s
        self.speed += float(np.clip(target - self.speed, -change, change))
        return self.speed

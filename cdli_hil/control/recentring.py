"""Stance recentring: the speed of the virtual floor, a self-paced treadmill's belt.

The walker walks forward on the virtual floor; the floor runs backward at the
belt speed and carries the stance foot (its platform) with it, so that the
walker stays in the frame at whatever speed it walks. The controller knows
nothing of the walker's gait, so the law estimates the walker from what it
measures, the platforms' positions along x, continuously (no step to wait for):

- Over a stride each foot goes where the body goes, so the mean of the two
  platforms' x, averaged over a stride, is the walker's position in the frame,
  and its rate plus the belt's speed is the walker's speed over the belt. Within
  a stride both swing to and fro at the step frequency (a swing foot passes the
  stance foot at twice the walking speed); a critically damped low-pass of
  ``walking_filter_hz`` (two first-order stages) keeps their mean and lets the
  swing through little.
- The belt runs at the walking speed so estimated plus ``recentre_gain_per_s``
  times how far the walker is ahead of the frame's centre (a PD on the walker's
  position: the walking speed is its rate with the belt's taken out), within
  [0, ``belt_max_speed_m_s``] and reached at most at ``belt_max_accel_m_s2``.

A walker who starts is seen to speed up as soon as its feet move ahead of the
centre, one who stops as soon as they stand: both feet carried back at the
belt's speed is a walking speed of zero.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import HapticConfig


class SelfPacedBelt:
    """The belt speed law of both feet, from the measured platforms."""

    def __init__(self, haptic: HapticConfig, centre_x: float):
        self.haptic = haptic
        self.centre_x = centre_x  # the frame's centre along x: the homes' mean
        self.speed = 0.0  # the belt's, m/s
        self.walker_x = centre_x  # the walker's position, filtered (two stages)
        self.walking_speed = 0.0  # over the belt, filtered (two stages)
        self._stages = np.array([[centre_x, centre_x], [0.0, 0.0]])  # position and speed, first and second stage
        self._last_mean_x: float | None = None

    def update(self, period_s: float, x: np.ndarray) -> float:
        """The belt speed for the next period, from the platforms' positions ``x``
        (2,) along the frame's x now."""
        mean_x = float(np.mean(x))
        rate = 0.0 if self._last_mean_x is None else (mean_x - self._last_mean_x) / period_s
        self._last_mean_x = mean_x
        # the exact discrete first-order step: stable and rate-independent for any period
        blend = 1.0 - math.exp(-2.0 * math.pi * self.haptic.walking_filter_hz * period_s)
        raw = np.array([mean_x, rate + self.speed])
        self._stages[:, 0] += blend * (raw - self._stages[:, 0])
        self._stages[:, 1] += blend * (self._stages[:, 0] - self._stages[:, 1])
        self.walker_x, self.walking_speed = (float(v) for v in self._stages[:, 1])
        target = self.walking_speed + self.haptic.recentre_gain_per_s * (self.walker_x - self.centre_x)
        target = float(np.clip(target, 0.0, self.haptic.belt_max_speed_m_s))
        change = self.haptic.belt_max_accel_m_s2 * period_s
        self.speed += float(np.clip(target - self.speed, -change, change))
        return self.speed

"""The tension bounds the OTD of each platform meets in a cycle, with the
release ramps of section IV.

With IETA, every cable's change per step stays within the maximum tension
variation; a cable whose release is committed follows its ramp, linear to the
minimum tension a commit margin before the contact predicted anew each cycle,
never above its last setpoint (a monotone decrease); a released cable stays at
the minimum. Neither ever gives way: equilibrium does (the elastic slack of the
OTD). A ramp only pauses, never rising, while its platform's slack exceeds
``ramp_pause_slack_n``: beyond that the platform's control, not the ramp, would
be lost. A release is committed once the contact is nearer than the ramp needs
at the release ramp rate (gentler than the maximum tension variation, so that
the other cables can take over its load), plus the commit margin (the
predictor's error and the winch's settling): :meth:`ReleaseRamps.need`.
A cable whose commitment ended without a contact (it lapsed, or Fig. 3 chose
the other cable) ramps back up at the release ramp rate, so that the other
cables hand its load back as gently as they took it over, until it is back at
its setpoint of the commit or the OTD no longer presses against that bound;
but only while equilibrium holds (its platform's last slack within
``slack_tolerance_n``): where it gave way the platform needs the cable, which
then rises at the step limit. Without IETA a released cable drops to the minimum at once, as in the paper's Fig. 6.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..config import Config


@njit(cache=True)
def bounds_with_ramps(previous, released, ramped_cables, steps_left, returning, slacks, margin_steps, pause, held,
                      t_min, t_max, step, ramp_step):
    """The bounds per platform and cable: within ``step`` of the ``previous``
    setpoints and the tension limits, a released cable at the minimum, a
    ramped one (``ramped_cables``, stacked indices, the commitments in order,
    with their ``steps_left`` to the contact) at most at its ramp, a
    ``returning`` one (stacked indices) at most ``ramp_step`` above its last
    setpoint; per platform whether the step limit kept a cable above its ramp
    or its release, and whether a ramp (down or back) runs. The ramp is linear
    to the minimum ``margin_steps`` before the predicted contact, never above
    the last setpoint; held where it is while the platform's ``slacks``
    (equilibrium given way) exceed ``pause``. A returning cable keeps to its
    ramp step only while the slack is within ``held`` (equilibrium held)."""
    platforms, cables = previous.shape
    ramp = np.full((platforms, cables), np.inf)
    ramped = np.zeros(platforms, np.bool_)
    for k in range(len(ramped_cables)):
        p, c = ramped_cables[k] // cables, ramped_cables[k] % cables
        prev = previous[p, c]
        steps = max(steps_left[k] - margin_steps, 1.0)
        ramp[p, c] = prev if slacks[p] > pause else prev - (prev - t_min) / steps
        ramped[p] = True
    for k in range(len(returning)):
        p, c = returning[k] // cables, returning[k] % cables
        if slacks[p] <= held:
            ramp[p, c] = min(ramp[p, c], previous[p, c] + ramp_step)
            ramped[p] = True
    lower, upper = np.empty_like(previous), np.empty_like(previous)
    limited = np.zeros(platforms, np.bool_)
    for p in range(platforms):
        for c in range(cables):
            low = max(t_min, previous[p, c] - step)
            wanted = min(t_min if released[p, c] else min(t_max, previous[p, c] + step), ramp[p, c])
            limited[p] |= wanted < low - 1e-9
            lower[p, c], upper[p, c] = low, max(wanted, low)
    return lower, upper, limited, ramped


@dataclass(frozen=True)
class ReleaseRamps:
    """Section IV's bounds as the config sets them."""

    ieta: bool  # IETA on: ramps and the step limit; off: a released cable at the minimum at once
    t_min: float
    t_max: float
    step: float  # N per control step: the maximum tension variation
    ramp_step: float  # N per control step at the release ramp rate
    margin_steps: float  # the commit margin, in control steps
    pause_slack: float  # N: a ramp pauses while its platform's equilibrium slack exceeds it
    held_slack: float  # N: equilibrium holds within this slack; a cable ramps back only then

    @classmethod
    def of(cls, config: Config) -> ReleaseRamps:
        i, period = config.interference, config.control.period_s
        return cls(i.ieta_enabled, config.tension.min_n, config.tension.max_n, i.max_tension_rate_n_s * period,
                   i.release_ramp_rate_n_s * period, i.commit_margin_s * config.control.rate_hz, i.ramp_pause_slack_n,
                   i.slack_tolerance_n)

    def need(self, tension: float) -> float:
        """The steps a cable's ramp needs from its last setpoint ``tension`` to the minimum, plus the commit margin."""
        return (tension - self.t_min) / self.ramp_step + self.margin_steps

    def bounds(self, previous: np.ndarray, released: np.ndarray, ramped_cables: np.ndarray, steps_left: np.ndarray,
               returning: np.ndarray, slacks: np.ndarray):
        """Lower and upper bounds (P, 8) from the ``previous`` setpoints, the
        ``released`` cables (P, 8), the committed releases' cables (stacked
        indices) with their ``steps_left`` to the contact and the cables
        ``returning`` from a commitment that ended untouched (stacked indices);
        per platform whether the step limit kept a cable above its ramp or its
        release, and whether a ramp runs (:func:`bounds_with_ramps`).
        ``slacks``: each platform's last equilibrium slack."""
        if not self.ieta:
            n = len(previous)
            return np.full(previous.shape, self.t_min), np.where(released, self.t_min, self.t_max), np.zeros(n, bool), \
                np.zeros(n, bool)
        return bounds_with_ramps(previous, released, ramped_cables, steps_left, returning, slacks, self.margin_steps,
                                 self.pause_slack, self.held_slack, self.t_min, self.t_max, self.step, self.ramp_step)

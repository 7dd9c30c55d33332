"""A rig held by its brakes, and when it is fit to have them released.

A rig powers up, and is left after every run, with its reel brakes engaged: a
held brake is then the commanded state, not a cause. Before the release the
rig must be fit: every input as a running controller would judge it, DKP
converged to a pose inside the safe box (the watchdog's judgement of the
update), and every cable pretensioned, its tension read back between
``safety.pretension_min_n`` and ``tension.max_n``. ``cdli-hil run`` releases the brakes on the first such cycle,
``cdli-hil reset`` judges the same before it clears a latch.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..config import cable_label
from ..cycle.data import CycleInputs
from .watchdog import Reason, Trip, Watchdog


def unheld(inputs: CycleInputs, held: np.ndarray | bool = True) -> CycleInputs:
    """``inputs`` with the brakes of the ``held`` winches (a (platforms, cables)
    mask, or all) left out of the judgement."""
    return replace(inputs, brakes=inputs.brakes & ~np.asarray(held, bool))


def judge_pretension(watchdog: Watchdog, inputs: CycleInputs) -> Trip | None:
    """Latch and return a trip unless every cable that reported this cycle reads
    back a tension within the limits: a slack cable (or one overloaded) does not
    hold the platform as the controller's first setpoints assume."""
    low, high = watchdog.config.safety.pretension_min_n, watchdog.config.tension.max_n
    off = inputs.lengths_fresh & ((inputs.tensions < low) | (inputs.tensions > high))
    if not off.any():
        return watchdog.trip
    cables = [f"{cable_label(c)} {inputs.tensions.flat[c]:.0f} N" for c in np.flatnonzero(off)]
    return watchdog.latch(inputs.cycle, Reason.TENSION_DEVIATION,
                          f"not pretensioned (limits {low:g}..{high:g} N): {', '.join(cables[:4])}")


def converged(update) -> bool:
    """Every platform's pose is known: DKP converged this cycle (none skipped)."""
    return all(r.dkp.converged for r in update.platforms)

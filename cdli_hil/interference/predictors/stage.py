"""IETA of one cycle (Fig. 1's IETA box; section IV): the configured predictor
on every pair within eps_r (its steps drive the releases), the logged
predictors on each platform's closest pair of its own cables (the log, for
section V's comparison: every one, or with ``[interference] log_predictors =
"chosen"`` the configured one alone), and eq. (6) on the end of each
interference in progress.

The predictors, by the names ``[interference] ieta_method`` takes, in the log's
order: :data:`PREDICTORS`.
"""

from __future__ import annotations

from functools import partial
from math import isfinite

import numpy as np
from numba import njit

from ...config import IETA_METHODS, Config
from ...kinematics.geometry import TaylorFit
from .base import Approach, Cables, Predictor
from .coplanar import CoplanarPredictor
from .distance import DistancePredictor
from .model import ModelPredictor
from .stride import StridePredictor

PREDICTORS = {  # name -> (config, cables, estimate order) -> Predictor
    "distance": DistancePredictor,  # eq. (6)
    "quartic": partial(CoplanarPredictor, order=2),  # eq. (11), degree 2n
    "sextic": partial(CoplanarPredictor, order=3),
    "model": ModelPredictor,  # eqs (1)-(5) along the model's poses (the known gait: the prescribed mode's oracle)
    "stride": StridePredictor,  # eqs (1)-(5) along the poses the strides already walked predict
}
METHODS = IETA_METHODS  # config's names of them, which it checks ieta_method against: the log's order
_NO_CONTACTS = (np.zeros(0, dtype=np.int64), np.zeros(0))  # pairs and sides of no interference in progress


@njit(cache=True)
def closest_rows(near, l_md, pair_platform, platforms):
    """Per platform the row of ``near`` of its closest pair of its own cables
    (least |L_md|, the first of equals), -1 for none."""
    closest = np.full(platforms, -1)
    for r in range(len(near)):
        p = pair_platform[near[r]]
        if p >= 0 and (closest[p] < 0 or abs(l_md[near[r]]) < abs(l_md[near[closest[p]]])):
            closest[p] = r
    return closest


class IetaStage:
    """The predictors of :data:`METHODS` on the rig's cables, the configured one
    ``chosen``; ``logged`` those the cycle runs (and lets observe): all of them, or
    ``chosen`` alone (``[interference] log_predictors``)."""

    def __init__(self, config: Config, cables: Cables, estimate_order: int):
        self.cables = cables
        self.estimate_order = estimate_order
        self.pose_fit = TaylorFit.build(estimate_order)  # the estimate's derivatives -> attachment points' (eq. 9)
        self.predictors: tuple[Predictor, ...] = tuple(PREDICTORS[m](config, cables, estimate_order) for m in METHODS)
        self.chosen = self.predictors[METHODS.index(config.interference.ieta_method)]
        self.distance = self.predictors[METHODS.index("distance")]  # eq. (6) also predicts the ends
        every = config.interference.log_predictors == "all"
        self.logged = tuple((m, p) for m, p in enumerate(self.predictors) if every or p is self.chosen)

    def observe(self, estimates: np.ndarray) -> None:
        """The cycle's platform ``estimates`` (P, n+1, 6) for the logged
        predictors that learn from the past (:meth:`Predictor.observe`), every cycle."""
        for _, predictor in self.logged:
            predictor.observe(estimates)

    def approach(self, l_md: np.ndarray, estimates: np.ndarray, future: np.ndarray | None) -> Approach:
        """What the predictors see: the platforms' ``estimates`` (P, n+1, 6), and
        eq. (9) on them once, if a predictor asks."""
        return Approach(l_md, estimates, future, self.cables, self.pose_fit)

    def cycle(self, near: np.ndarray, l_md: np.ndarray, estimates: np.ndarray, future: np.ndarray,
              ending: tuple[np.ndarray, np.ndarray] = _NO_CONTACTS):
        """The cycle's IETA: the chosen predictor's steps to the contact for
        every pair of ``near``; per platform each logged predictor's for its
        closest pair of its own cables, (P, len(METHODS)) NaN where none or not
        logged; and per
        platform the steps until the first of its interferences ``ending``
        (pairs, and the sides of L_md before their contacts) ends (eq. 6)."""
        approach = self.approach(l_md, estimates, future)
        platforms = len(estimates)
        steps = self.chosen.steps(approach, near) if len(near) else np.zeros(0)
        ieta = np.full((platforms, len(METHODS)), np.nan)
        closest = closest_rows(near, l_md, self.cables.pair_platform, platforms)
        found = np.flatnonzero(closest >= 0)
        if len(found):
            rows = closest[found]
            logged = near[rows]
            for m, predictor in self.logged:
                ieta[found, m] = steps[rows] if predictor is self.chosen else predictor.steps(approach, logged)
        ends = [np.nan] * platforms
        pairs, sides = ending
        if len(pairs):
            for p, value in zip(self.cables.pair_platform[pairs].tolist(),
                                self.distance.end_steps(approach, pairs, sides).tolist()):
                if isfinite(value) and not value >= ends[p]:  # NaN compares false: the first finite value is taken
                    ends[p] = value
        return steps, ieta, np.array(ends)

    def all_methods(self, pairs: np.ndarray, estimates: np.ndarray, future: np.ndarray | None = None) -> np.ndarray:
        """Steps to the contact at eps_e of each of ``pairs`` by every predictor,
        (len(pairs), len(METHODS)) in the order of METHODS (NaN: none
        predicted), on the platforms' ``estimates`` (P, n+1, 6) and the model's
        predicted poses ``future`` (P, S+1, 6; the model predicts nothing
        without them). The cycle runs the chosen one on every pair within eps_r
        and all of them only on the logged ones; this is all of them on any
        pairs, to compare or time them."""
        pairs = np.asarray(pairs, dtype=np.int64)
        approach = self.approach(np.zeros(len(self.cables.pairs)), np.ascontiguousarray(estimates, dtype=float),
                                 None if future is None else np.ascontiguousarray(future, dtype=float))
        return np.column_stack([predictor.steps(approach, pairs) for predictor in self.predictors])

"""What an IETA predictor is given and what it answers (section IV).

Each cycle the predictors see an :class:`Approach`: L_md of every pair now, the
platforms' estimates (pose and derivatives), the cables' vector derivatives of
eq. (9) from them (computed once for all, at the first predictor that asks: the
model's alone needs none), and the poses the rigid-body model predicts over the
horizon. A :class:`Predictor` answers, for the pairs asked,
the control steps until their cables come within eps_e (the contact); and, for
Fig. 3, a platform's pose predicted that many steps ahead.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import cached_property
from math import factorial

import numpy as np
from numba import njit

from ...config import CABLES_PER_PLATFORM, Config
from ...kinematics.geometry import TaylorFit, attachment_derivatives_into
from ..distances import CablePairs


@dataclass(frozen=True)
class Cables:
    """Both platforms' stacked cables and their pairs, as the kernels take them."""

    attachments: np.ndarray  # (P, m, 3) platform frame
    anchors: np.ndarray  # (P m, 3) stacked
    platform_of: np.ndarray  # (P m,) the platform of each stacked cable
    pairs: CablePairs
    pair_platform: np.ndarray  # (pairs,) the platform of a pair of its own cables, -1 for a pair across platforms

    @classmethod
    def of(cls, config: Config) -> Cables:
        anchors = np.vstack([p.anchors for p in config.platforms])
        platform_of = np.repeat(np.arange(len(config.platforms)), CABLES_PER_PLATFORM)
        pairs = CablePairs.build(anchors, platform_of)
        first, second = platform_of[pairs.first], platform_of[pairs.second]
        return cls(np.array([p.attachments for p in config.platforms]), anchors, platform_of, pairs,
                   np.where(first == second, first, -1))


@njit(cache=True)
def cable_derivatives(estimates, attachments, anchors, extrapolate, fit):
    """Eq. (9): the vectors P_pf - P_m of the stacked cables and their time
    derivatives, (P m, n+1, 3), from the platforms' ``estimates`` (P, n+1, 6)
    through their attachment points' (the Taylor fit's ``extrapolate`` and ``fit``)."""
    platforms, rows, m = estimates.shape[0], estimates.shape[1], attachments.shape[1]
    points = np.empty((platforms, rows, m, 3))
    attachment_derivatives_into(estimates, attachments, extrapolate, fit, points)
    g = np.empty((platforms * m, rows, 3))
    for p in range(platforms):
        for j in range(rows):
            for c in range(m):
                for a in range(3):
                    g[p * m + c, j, a] = points[p, j, c, a] - anchors[p * m + c, a] if j == 0 else points[p, j, c, a]
    return g


@dataclass(frozen=True)
class Approach:
    """One cycle as the predictors see it."""

    l_md: np.ndarray  # (pairs,) L_md of every pair now (eq. 2)
    estimates: np.ndarray  # (P, n+1, 6) the platforms' poses and their derivatives
    future: np.ndarray | None  # (P, S+1, 6) the model's predicted poses, Config.model_stride steps apart; None: not given
    cables: Cables
    pose_fit: TaylorFit  # the estimate's derivatives -> the attachment points' (eq. 9)

    @cached_property
    def g(self) -> np.ndarray:
        """(P m, n+1, 3) the cables' vectors and their derivatives (eq. 9), from
        ``estimates``: once a cycle, when a predictor first asks."""
        return cable_derivatives(self.estimates, self.cables.attachments, self.cables.anchors,
                                 self.pose_fit.extrapolate, self.pose_fit.fit)


class Predictor(ABC):
    """One IETA method. A new one is a subclass in its own module of this
    package, registered by its name in :data:`~.stage.PREDICTORS` (and in
    ``config.IETA_METHODS``, which checks ``[interference] ieta_method``)."""

    def __init__(self, config: Config, cables: Cables, estimate_order: int):
        self.cables = cables
        self.eps_e = config.interference.eps_e_m
        self.fe = config.control.rate_hz
        self._factorials = np.array([factorial(k) for k in range(estimate_order + 1)], dtype=float)

    @abstractmethod
    def steps(self, approach: Approach, pairs: np.ndarray) -> np.ndarray:
        """The control steps until each of ``pairs`` (pair indices) first comes
        within eps_e, its contact, (len(pairs),); NaN where none is predicted."""

    def observe(self, estimates: np.ndarray) -> None:  # noqa: B027 (a hook: the stateless predictors keep nothing)
        """Every cycle, the platforms' ``estimates`` (P, n+1, 6), whether or not
        a pair is near: a predictor that learns from the past keeps them; the
        others predict from the present alone, and keep nothing."""

    def pose(self, estimate: np.ndarray, future: np.ndarray, steps: float) -> np.ndarray:
        """One platform's pose predicted ``steps`` ahead, where Fig. 3 judges a
        release: eq. (14), the Taylor series of its ``estimate`` (n+1, 6)."""
        t_hat = steps / self.fe
        powers = t_hat ** np.arange(len(self._factorials)) / self._factorials  # Taylor weights t^k / k!
        return powers @ estimate

"""IETA method 1: the first root of the Taylor series of L_md (eq. 6).

L_md and its first two derivatives are fitted to the distance of the cables
extrapolated from their vectors' derivatives (eq. 9) over +-2 ms; the root is
the contact at eps_e. The same series, on the side a contact came from, says
when an interference in progress ends: the cables clear by eps_e again.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ...config import Config
from ...kinematics.geometry import TaylorFit
from ..distances import pair_distances_into
from ..ieta import INVERSE_FACTORIALS, distance_steps_into
from .base import Approach, Cables, Predictor


@njit(cache=True)
def _distance_coefficients(anchors, g, first, second, sides, eps_e, extrapolate, fit):
    """Eq. (6)'s Taylor coefficients for k pairs (k, len(fit)): L_md and its
    first derivatives, fitted to the distance of the cables extrapolated from
    their vectors' derivatives ``g`` (cables, n+1, 3) at the fit's instants, then
    shifted so that the root is the contact at eps_e (side 0: approaching, the
    sign of L_md now) or the cables clearing by eps_e on ``side`` (+-1)."""
    k, nodes = len(first), extrapolate.shape[0]
    p1, p2 = np.empty((k * nodes, 3)), np.empty((k * nodes, 3))
    f1, f2 = np.empty((k * nodes, 3)), np.empty((k * nodes, 3))
    for pair in range(k):
        i, j = first[pair], second[pair]
        for s in range(nodes):
            row = pair * nodes + s
            for a in range(3):
                v1, v2 = 0.0, 0.0
                for order in range(extrapolate.shape[1]):  # the fit's orders: g's first rows
                    v1 += extrapolate[s, order] * g[i, order, a]
                    v2 += extrapolate[s, order] * g[j, order, a]
                p1[row, a], p2[row, a] = anchors[i, a], anchors[j, a]
                f1[row, a], f2[row, a] = anchors[i, a] + v1, anchors[j, a] + v2
    distances = np.empty((3, k * nodes))
    pair_distances_into(p1, f1, p2, f2, distances)
    out = np.zeros((k, fit.shape[0]))
    for pair in range(k):
        for j in range(fit.shape[0]):
            for s in range(nodes):
                out[pair, j] += fit[j, s] * distances[2, pair * nodes + s]
        if sides[pair] == 0.0:
            out[pair, 0] -= np.sign(out[pair, 0]) * eps_e
        else:
            for j in range(fit.shape[0]):
                out[pair, j] *= sides[pair]
            out[pair, 0] -= eps_e
    return out


@njit(cache=True)
def distance_steps(anchors, g, first, second, pairs, sides, eps_e, extrapolate, fit, fe):
    """Eq. (6) for ``pairs``, of the stacked cables (``first``, ``second``)
    each: the steps to the first root of :func:`_distance_coefficients`'
    series, NaN where none."""
    coef = _distance_coefficients(anchors, g, first[pairs], second[pairs], sides, eps_e, extrapolate, fit)
    out = np.full(len(pairs), np.nan)
    distance_steps_into(coef, INVERSE_FACTORIALS[:coef.shape[1]], fe, out)
    return out


class DistancePredictor(Predictor):
    """Method 1 (eq. 6) on the estimator's derivatives."""

    def __init__(self, config: Config, cables: Cables, estimate_order: int):
        super().__init__(config, cables, estimate_order)
        self.fit = TaylorFit.build(2)  # L_md over +-2 ms -> its first two derivatives

    def steps(self, approach: Approach, pairs: np.ndarray) -> np.ndarray:
        return self._steps(approach, pairs, np.zeros(len(pairs)))

    def end_steps(self, approach: Approach, pairs: np.ndarray, sides: np.ndarray) -> np.ndarray:
        """The steps until each of ``pairs``, in contact, clears by eps_e on
        the side it came from (``sides``, the sign of L_md before the contact):
        its interference ends. NaN where not predicted."""
        return self._steps(approach, pairs, sides)

    def _steps(self, approach: Approach, pairs: np.ndarray, sides: np.ndarray) -> np.ndarray:
        c = self.cables
        return distance_steps(c.anchors, approach.g, c.pairs.first, c.pairs.second, pairs, sides, self.eps_e,
                              self.fit.extrapolate, self.fit.fit, self.fe)

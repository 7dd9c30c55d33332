"""IETA method 2: the first time the extrapolated cables become coplanar with
the meeting point on both (eqs 7-11).

Eq. (11) is a polynomial of degree 2n in t for a Taylor order n of the cables'
vectors (eq. 9): the quartic (n = 2) and the sextic (n = 3) are the paper's two
variants, each a :class:`CoplanarPredictor`. Asked for the contact at eps_e
rather than the meeting (``contact_distance`` of
:func:`~cdli_hil.interference.ieta.ieta_coplanar_batch`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ...config import Config
from ..ieta import INVERSE_FACTORIALS, coplanar_steps_into
from .base import Approach, Cables, Predictor


@njit(cache=True)
def coplanar_steps(anchors, g, first, second, pairs, order, eps_e, fe):
    """Eq. (11) at Taylor ``order`` (at most that of ``g``) for ``pairs``, of
    the stacked cables (``first``, ``second``) each: the steps to the contact
    at eps_e inside both segments, NaN where none."""
    i, j = first[pairs], second[pairs]
    rows = g.shape[1]
    orders = np.full(len(pairs), min(order, rows - 1))
    out = np.full(len(pairs), np.nan)
    coplanar_steps_into(anchors[j] - anchors[i], g[i], g[j], orders, INVERSE_FACTORIALS[:rows], eps_e, fe, out)
    return out


class CoplanarPredictor(Predictor):
    """Method 2 (eq. 11) of Taylor ``order`` n on the estimator's derivatives."""

    def __init__(self, config: Config, cables: Cables, estimate_order: int, order: int):
        super().__init__(config, cables, estimate_order)
        self.order = order

    def steps(self, approach: Approach, pairs: np.ndarray) -> np.ndarray:
        c = self.cables
        return coplanar_steps(c.anchors, approach.g, c.pairs.first, c.pairs.second, pairs, self.order, self.eps_e,
                              self.fe)

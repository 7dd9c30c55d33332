"""IETA's "model" method: eqs (1)-(5) along the poses the rigid-body model
under the impedance law predicts over the horizon
(:class:`~cdli_hil.control.dynamics.ClosedLoopPredictor`), ``Config.model_stride``
control steps apart: the first sample at which a pair comes within eps_e,
interpolated linearly between the samples. Fig. 3 then judges a release at the
model's pose of the contact, not eq. (14)'s.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ...config import Config
from ..distances import cables_into, pairs_into
from .base import Approach, Cables, Predictor


@njit(cache=True)
def model_steps(future, attachments, anchors, first, second, pairs, eps_e, stride):
    """Eqs (1)-(5) along the poses the model predicts, ``future`` (P, S+1, 6),
    ``stride`` control steps apart: for each of ``pairs``, of the stacked
    cables (``first``, ``second``) each, the steps until |L_md| first comes
    within eps_e on the side it has now (or changes sign), both feet of the
    perpendicular on the cables; linear between the samples, NaN if not within
    the horizon."""
    first, second = first[pairs], second[pairs]
    horizon, k = future.shape[1], len(first)
    out = np.full(k, np.nan)
    if k == 0:
        return out
    poses = np.empty((future.shape[0], future.shape[2]))
    points, directions, lengths = np.empty((len(anchors), 3)), np.empty((len(anchors), 3)), np.empty(len(anchors))
    needed = np.zeros(len(anchors), np.bool_)  # the pairs' cables: the others' geometry is not used
    needed[first], needed[second] = True, True
    l_md, inside = np.empty(k), np.empty(k, np.bool_)
    before, side = np.empty(k), np.empty(k)
    pending = k  # the pairs still without a contact: once none is left, the later steps change nothing
    for j in range(horizon):
        poses[:, :] = future[:, j]
        cables_into(poses, attachments, anchors, needed, points, directions, lengths)
        pairs_into(anchors, directions, lengths, first, second, l_md, inside)
        for q in range(k):
            if j == 0:
                side[q] = 1.0 if l_md[q] >= 0.0 else -1.0
            elif out[q] != out[q]:
                now = side[q] * l_md[q]
                if now <= eps_e and inside[q]:
                    out[q] = stride * (j - 1 + (before[q] - eps_e) / (before[q] - now) if before[q] > eps_e
                                       else j - 1.0)
                    pending -= 1
            before[q] = side[q] * l_md[q]
        if pending == 0:
            break
    return out


class ModelPredictor(Predictor):
    """The rigid-body model's predicted poses (:func:`model_steps`)."""

    def __init__(self, config: Config, cables: Cables, estimate_order: int):
        super().__init__(config, cables, estimate_order)
        self.stride = config.model_stride  # control steps between the model's predicted poses

    def steps(self, approach: Approach, pairs: np.ndarray) -> np.ndarray:
        if approach.future is None:
            return np.full(len(pairs), np.nan)  # without the model's poses it predicts nothing
        c = self.cables
        return model_steps(approach.future, c.attachments, c.anchors, c.pairs.first, c.pairs.second, pairs,
                           self.eps_e, self.stride)

    def pose(self, estimate: np.ndarray, future: np.ndarray, steps: float) -> np.ndarray:
        """The model's pose ``steps`` ahead, linear between its samples."""
        samples = steps / self.stride
        whole = min(int(samples), len(future) - 2)
        frac = samples - whole
        return (1.0 - frac) * future[whole] + frac * future[whole + 1]

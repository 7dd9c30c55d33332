"""Wrench-closure and wrench-feasibility tests (the paper's WCW box of Fig. 1).

A pose is in the wrench-closure workspace when the cables can balance any wrench:
W has full rank 6 and some strictly positive tension vector lies in its null space
(Gouttefarde et al., the paper's ref. [6]). Cable selection (Fig. 3, step 1) asks
the same question with a cable removed, hence the ``active`` mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog


@dataclass(frozen=True)
class ClosureResult:
    """Outcome of a wrench-closure test.

    ``margin`` is the largest s such that W t = 0 with s <= t_i <= 1 for every
    active cable: 0 (or below) means no closure, 1 is the unreachable ideal.
    ``sigma_min`` is W's smallest singular value (rank and conditioning).
    """

    closed: bool
    margin: float
    sigma_min: float


def closure_margin(wrench: np.ndarray, active: np.ndarray | None = None, eps: float = 1e-6) -> ClosureResult:
    """Wrench-closure test with a margin, by one linear programme.

    Variables ``(t, s)``: maximise s subject to W t = 0, s <= t_i <= 1.
    Closure holds when W (active columns) has rank 6 and the optimum s >= eps.
    """
    w = wrench if active is None else wrench[:, active]
    m = w.shape[1]
    sigma = np.linalg.svd(w, compute_uv=False)
    sigma_min = float(sigma[-1]) if m >= 6 else 0.0
    if m < 7 or sigma_min < 1e-9:
        return ClosureResult(False, 0.0, sigma_min)
    cost = np.zeros(m + 1)
    cost[-1] = -1.0
    a_eq = np.hstack((w, np.zeros((6, 1))))
    a_ub = np.hstack((-np.eye(m), np.ones((m, 1))))  # s - t_i <= 0
    res = linprog(
        cost,
        A_ub=a_ub,
        b_ub=np.zeros(m),
        A_eq=a_eq,
        b_eq=np.zeros(6),
        bounds=[(0.0, 1.0)] * m + [(None, None)],
        method="highs",
    )
    margin = float(-res.fun) if res.status == 0 else 0.0
    return ClosureResult(margin >= eps, margin, sigma_min)


def wrench_feasible(
    wrench: np.ndarray, target: np.ndarray, t_min: float, t_max: float, active: np.ndarray | None = None
) -> bool:
    """Whether some t in [t_min, t_max] (active cables) gives W t = target."""
    w = wrench if active is None else wrench[:, active]
    res = linprog(
        np.zeros(w.shape[1]),
        A_eq=w,
        b_eq=target,
        bounds=[(t_min, t_max)] * w.shape[1],
        method="highs",
    )
    return res.status == 0


def wrench_set_feasible(
    wrench: np.ndarray, targets: np.ndarray, t_min: float, t_max: float, active: np.ndarray | None = None
) -> bool:
    """Whether every wrench of ``targets`` (k, 6) is feasible: one LP over k
    independent tension vectors (block-diagonal), cheaper than k LPs."""
    w = wrench if active is None else wrench[:, active]
    k, m = len(targets), w.shape[1]
    res = linprog(
        np.zeros(k * m),
        A_eq=sp.block_diag([w] * k, format="csc"),
        b_eq=np.asarray(targets, float).ravel(),
        bounds=[(t_min, t_max)] * (k * m),
        method="highs",
    )
    return res.status == 0

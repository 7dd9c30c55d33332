"""Wrench-closure and wrench-feasibility tests (the paper's WCW box of Fig. 1).

A pose is in the wrench-closure workspace when the cables can balance any wrench:
W has full rank 6 and some strictly positive tension vector lies in its null space
(Gouttefarde et al., the paper's ref. [6]). Cable selection (Fig. 3, step 1) asks
the same question with a cable removed, hence the ``active`` mask.

Cable selection runs inside the control cycle, so :func:`wrench_set_feasible`
solves its usual case, 6 or 7 active cables of full rank, in closed form: the
tensions balancing a wrench are then one point or a line, and a line meets the
tension box in an interval that is read off directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.optimize import linprog

__all__ = [
    "ClosureResult", "FEASIBILITY_TOL_N", "closed_form_feasible", "closure_margin",
    "wrench_feasible", "wrench_set_feasible",
]

# Tension slack (N) still counted as within the bounds: HiGHS's default primal
# feasibility tolerance, so the closed form answers as the LP does.
FEASIBILITY_TOL_N = 1e-7
_RANK_TOL = 1e-9  # smallest singular value of W relative to its largest still counted as full rank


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
    """Whether every wrench of ``targets`` (k, 6) is feasible.

    For W of rank 6 with m <= 7 active columns, exactly and without an LP: from
    the SVD, t = t_p + lambda n with t_p = W^+ w and n spanning the null space
    (none for m = 6); cable i bounds lambda to [t_min - t_p_i, t_max - t_p_i] / n_i,
    and w is feasible iff the intersection of these intervals is not empty. Any
    other W (rank-deficient, or more than one redundant cable) falls back to one
    LP per target.
    """
    w = np.ascontiguousarray(wrench if active is None else wrench[:, active], dtype=float)
    targets = np.ascontiguousarray(targets, dtype=float)
    if 6 <= w.shape[1] <= 7:
        verdict = closed_form_feasible(w, targets, float(t_min), float(t_max))
        if verdict >= 0:
            return bool(verdict)
    return all(wrench_feasible(w, target, t_min, t_max) for target in targets)


@njit(cache=True)
def closed_form_feasible(w, targets, t_min, t_max):
    """:func:`wrench_set_feasible` for 6 or 7 columns, compiled (callable from
    other kernels): 1 feasible, 0 not, -1 undecided (rank-deficient W)."""
    m = w.shape[1]
    u, sigma, vt = np.linalg.svd(w)
    if not sigma[5] > _RANK_TOL * sigma[0]:
        return -1
    for k in range(len(targets)):
        # W^+ w = V_6 diag(1/sigma) U^T w: the particular solution.
        coords = np.empty(6)
        for r in range(6):
            acc = 0.0
            for a in range(6):
                acc += u[a, r] * targets[k, a]
            coords[r] = acc / sigma[r]
        lo, hi = -np.inf, np.inf
        for i in range(m):
            particular = 0.0
            for r in range(6):
                particular += vt[r, i] * coords[r]
            below = t_min - FEASIBILITY_TOL_N - particular  # room below and above each bound
            above = t_max + FEASIBILITY_TOL_N - particular
            null = vt[6, i] if m == 7 else 0.0
            if null == 0.0:  # no null direction, or one that does not move this cable: its own bounds decide
                if below > 0.0 or above < 0.0:
                    return 0
            elif null > 0.0:
                lo, hi = max(lo, below / null), min(hi, above / null)
            else:
                lo, hi = max(lo, above / null), min(hi, below / null)
        if not lo <= hi:
            return 0
    return 1

"""Optimal tension distribution (Fig. 1, OTD) as a quadratic programme solved by OSQP.

    minimise  |t - t_ref|^2   subject to   W t = w,   t_min <= t <= t_max

The problem is set up once per platform with the dense sparsity pattern of W,
then each cycle only the values of W, the reference and the bounds are updated
in place and OSQP re-solves warm from the previous solution. Solution polishing
gives an active-set-accurate answer, so equilibrium holds to round-off.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

_SOLVED = (osqp.SolverStatus.OSQP_SOLVED,)


@dataclass(frozen=True)
class OtdResult:
    """Tensions (valid only when ``solved``), the solver status and the
    equilibrium residual |W t - w|."""

    tensions: np.ndarray
    solved: bool
    status: str
    residual: float
    iterations: int


class TensionDistributor:
    """One OSQP problem for one platform with ``cables`` cables and 6 DOF."""

    def __init__(self, cables: int, t_min: float, t_max: float, eps: float = 1e-7, max_iter: int = 10000):
        self.cables = cables
        self.t_min = np.full(cables, float(t_min))
        self.t_max = np.full(cables, float(t_max))
        n = cables
        # A = [W; I] in CSC with every W entry stored, so updates keep the pattern.
        rows = np.concatenate([np.r_[np.arange(6), 6 + j] for j in range(n)])
        indptr = np.arange(0, 7 * n + 1, 7)
        self._ax = np.ones(7 * n)
        a = sp.csc_matrix((self._ax.copy(), rows, indptr), shape=(6 + n, n))
        self._w_slots = np.concatenate([np.arange(7 * j, 7 * j + 6) for j in range(n)])
        self._lower = np.concatenate((np.zeros(6), self.t_min))
        self._upper = np.concatenate((np.zeros(6), self.t_max))
        self._solver = osqp.OSQP()
        self._solver.setup(
            sp.identity(n, format="csc"), -np.full(n, (t_min + t_max) / 2), a, self._lower, self._upper,
            eps_abs=eps, eps_rel=eps, polishing=True, polish_refine_iter=5, max_iter=max_iter,
            warm_starting=True, verbose=False,
        )

    def solve(
        self,
        wrench_matrix: np.ndarray,
        wrench: np.ndarray,
        reference: np.ndarray,
        lower: np.ndarray | None = None,
        upper: np.ndarray | None = None,
    ) -> OtdResult:
        """Tensions with ``W t = wrench`` closest to ``reference``.

        ``lower``/``upper`` narrow the tension bounds per cable for this cycle
        (defaults: the configured limits).
        """
        self._ax[self._w_slots] = wrench_matrix.T.ravel()
        self._lower[:6] = wrench
        self._upper[:6] = wrench
        self._lower[6:] = self.t_min if lower is None else lower
        self._upper[6:] = self.t_max if upper is None else upper
        self._solver.update(q=-np.asarray(reference, float), l=self._lower, u=self._upper, Ax=self._ax)
        res = self._solver.solve(raise_error=False)
        status = osqp.SolverStatus(res.info.status_val)
        tensions = np.array(res.x, dtype=float)
        solved = status in _SOLVED and bool(np.all(np.isfinite(tensions)))
        residual = float(np.linalg.norm(wrench_matrix @ tensions - wrench)) if solved else float("inf")
        return OtdResult(tensions, solved, status.name, residual, int(res.info.iter))

"""Optimal tension distribution (Fig. 1, OTD) as a quadratic programme solved by OSQP.

    minimise  |t - t_ref|^2   subject to   W t = w,   lower <= t <= upper

The problem is set up once per platform with the dense sparsity pattern of W,
then each cycle only the values of W, the reference and the bounds are updated
in place and OSQP re-solves warm from the previous solution. Solution polishing
gives an active-set-accurate answer, so equilibrium holds to round-off.

ADMM runs up a ladder of tolerances, eps 1e-3, 1e-4, 1e-5 and 1e-7, warm from
one rung to the next, and polishes at each. A polished answer that meets the
optimality conditions (bounds kept, equilibrium to 1e-6 N, every bound's
multiplier of the sign its active side needs) is the optimum of this convex
problem, so the first rung that gives one ends the solve; at the last rung the
answer stands as it is (polishing can fail; it is then as accurate as ADMM's
own). On the gait trial nearly every solve ends on the first rung, with the
tensions of eps 1e-7 alone (docs/performance.md); the termination test skips
OSQP's duality-gap check, which the certificate makes redundant.

With ``elastic_penalty`` the equilibrium becomes elastic (section IV: continuity
may win over the optimum): W t + s = w with the cost rho |s|^2 added. When the
bounds allow equilibrium the slack is only the tension gradient over 2 rho
(below 1e-2 N for rho = 1e6); otherwise it measures by how much equilibrium gave
way to the bounds. (An exact L1 penalty made ADMM stall at its iteration limit.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp
from numba import njit

__all__ = ["CERTIFICATE_TOL_N", "OtdResult", "TensionDistributor", "slack_lower_bound"]

_SOLVED = (osqp.SolverStatus.OSQP_SOLVED,)
CERTIFICATE_TOL_N = 1e-6  # N (and N m): bound and equilibrium tolerance of an accepted first answer


@dataclass(frozen=True)
class OtdResult:
    """Tensions (valid only when ``solved``), the solver status, the equilibrium
    residual |W t - w| and, for an elastic problem, the slack |s|."""

    tensions: np.ndarray
    solved: bool
    status: str
    residual: float
    iterations: int
    slack: float = 0.0


def slack_lower_bound(wrench_matrix: np.ndarray, wrench: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                      direction: np.ndarray) -> float:
    """A lower bound on |w - W t| over the box lower <= t <= upper, hence on the
    slack of any elastic OTD within it: for a unit ``direction`` d,
    |w - W t| >= d . (w - W t) >= d . w - sum_i max(c_i lower_i, c_i upper_i)
    with c = W^T d. Exact when d is the direction of the smallest residual."""
    d = direction / math.sqrt(direction @ direction)
    c = wrench_matrix.T @ d
    return float(d @ wrench - np.maximum(c * lower, c * upper).sum())


class TensionDistributor:
    """One OSQP problem for one platform with ``cables`` cables and 6 DOF."""

    def __init__(self, cables: int, t_min: float, t_max: float, eps_ladder: tuple[float, ...] = (1e-3, 1e-4, 1e-5, 1e-7),
                 max_iter: int = 10000, elastic_penalty: float | None = None):
        self.cables = n = cables
        self.t_min = np.full(n, float(t_min))
        self.t_max = np.full(n, float(t_max))
        self.elastic = elastic_penalty is not None
        slack = 6 if self.elastic else 0
        # A = [W, I6; I_n, 0] in CSC with every W entry stored, so updates keep
        # the pattern; the W values sit first in each of t's columns.
        columns = [np.r_[np.arange(6), 6 + j] for j in range(n)] + [np.array([i]) for i in range(slack)]
        rows = np.concatenate(columns)
        indptr = np.concatenate(([0], np.cumsum([len(c) for c in columns])))
        a = sp.csc_matrix((np.ones(len(rows)), rows, indptr), shape=(6 + n, n + slack))
        self._ax = a.data.copy()
        self._w_slots = np.concatenate([np.arange(7 * j, 7 * j + 6) for j in range(n)])
        self._lower = np.concatenate((np.zeros(6), self.t_min))
        self._upper = np.concatenate((np.zeros(6), self.t_max))
        self._q = np.concatenate((-np.full(n, (t_min + t_max) / 2), np.zeros(slack)))
        p = sp.diags(np.r_[np.ones(n), np.full(slack, elastic_penalty or 0.0)], format="csc")
        solver = osqp.OSQP()
        # adaptive_rho_tolerance 1.5 (default 5): rho follows the residuals more
        # closely. When the step limit makes equilibrium give way (slack > 0) ADMM
        # crawls; this takes far fewer iterations there (docs/performance.md)
        # and the polished tensions are the same.
        self._ladder = eps_ladder
        solver.setup(
            p, self._q.copy(), a, self._lower, self._upper,
            eps_abs=eps_ladder[0], eps_rel=eps_ladder[0], polishing=True, polish_refine_iter=5, max_iter=max_iter,
            warm_starting=True, verbose=False, adaptive_rho_tolerance=1.5, check_dualgap=False,
        )
        # The extension's solver itself: the Python wrapper's update copies every
        # vector into a cache for derivatives and its solve gathers all the info
        # fields into a namespace, work the cycle never uses.
        self._settings = solver  # the wrapper, for the rare change of eps
        self._solver = solver._solver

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
        n = self.cables
        self._ax[self._w_slots] = wrench_matrix.T.ravel()
        self._lower[:6] = wrench
        self._upper[:6] = wrench
        self._lower[6:6 + n] = self.t_min if lower is None else lower
        self._upper[6:6 + n] = self.t_max if upper is None else upper
        self._q[:n] = -np.asarray(reference, float)
        self._solver.update_data_vec(q=self._q, l=self._lower, u=self._upper)
        self._solver.update_data_mat(P_x=None, P_i=None, A_x=self._ax, A_i=None)
        self._solver.solve()
        iterations = self._solver.info.iter
        rung = 0
        while rung + 1 < len(self._ladder) and not self._certified(wrench_matrix, wrench):
            rung += 1
            self._settings.update_settings(eps_abs=self._ladder[rung], eps_rel=self._ladder[rung])
            self._solver.solve()  # warm from the rung below
            iterations += self._solver.info.iter
        if rung:
            self._settings.update_settings(eps_abs=self._ladder[0], eps_rel=self._ladder[0])
        info = self._solver.info
        status = osqp.SolverStatus(info.status_val)
        x = np.array(self._solver.solution.x, dtype=float)
        tensions = x[:n]
        solved = bool(np.isfinite(x).all()) and (
            status in _SOLVED
            # An elastic problem is always feasible: an inaccurate answer that
            # keeps the bounds is still usable, its slack tells the rest.
            or (self.elastic and status == osqp.SolverStatus.OSQP_SOLVED_INACCURATE
                and bool(np.all(tensions >= self._lower[6:6 + n] - 1e-3) and np.all(tensions <= self._upper[6:6 + n] + 1e-3)))
        )
        # |.| as sqrt(v . v), as np.linalg.norm computes it, without its overhead.
        error = wrench_matrix @ tensions - wrench
        residual = math.sqrt(error @ error) if solved else float("inf")
        slack = math.sqrt(x[n:] @ x[n:]) if solved and self.elastic else 0.0
        return OtdResult(tensions, solved, status.name, residual, int(iterations), slack)

    def _certified(self, wrench_matrix: np.ndarray, wrench: np.ndarray) -> bool:
        """The optimality conditions of the polished answer (:func:`_kkt_holds`)."""
        return self._solver.info.status_polish == 1 and _kkt_holds(
            self._solver.solution.x, self._solver.solution.y, np.ascontiguousarray(wrench_matrix, dtype=float),
            np.ascontiguousarray(wrench, dtype=float), self._lower, self._upper, self.elastic)


@njit(cache=True)
def _kkt_holds(x, y, wrench_matrix, wrench, lower, upper, elastic):
    """Bounds kept and equilibrium (with the slack, if elastic) to
    CERTIFICATE_TOL_N; a bound's multiplier positive only at its upper bound,
    negative only at its lower (OSQP's sign convention). With the stationarity
    that polishing solves for, these are the KKT conditions of the QP."""
    n = wrench_matrix.shape[1]
    tiny = 1.0
    for i in range(n):
        tiny = max(tiny, abs(y[6 + i]))
    tiny *= 1e-9
    for i in range(n):
        t, lo, hi, dual = x[i], lower[6 + i], upper[6 + i], y[6 + i]
        if t < lo - CERTIFICATE_TOL_N or t > hi + CERTIFICATE_TOL_N:
            return False
        if (dual > tiny and t < hi - CERTIFICATE_TOL_N) or (dual < -tiny and t > lo + CERTIFICATE_TOL_N):
            return False
    for a in range(6):
        error = -wrench[a] + (x[n + a] if elastic else 0.0)
        for i in range(n):
            error += wrench_matrix[a, i] * x[i]
        if abs(error) > CERTIFICATE_TOL_N:
            return False
    return True

"""Optimal tension distribution (Fig. 1, OTD) as a quadratic programme solved by OSQP.

    minimise  |t - t_ref|^2   subject to   W t = w,   lower <= t <= upper

The problem is set up once per platform with the dense sparsity pattern of W,
then each cycle only the values of W, the reference and the bounds are updated
in place and OSQP re-solves warm from the previous solution. Solution polishing
gives an active-set-accurate answer, so equilibrium holds to round-off.

Each solve first stops ADMM early (eps 1e-2) and polishes. A polished answer
that meets the optimality conditions (bounds kept, equilibrium to 1e-6 N, every
bound's multiplier of the sign its active side needs) is the optimum of this
convex problem; only when that certificate fails does ADMM go on to eps 1e-7
(polishing can fail: the answer is then as accurate as ADMM's own). On the
gait trial the tensions are those of eps 1e-7 alone, bit for bit, at about half
the time per solve.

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


class TensionDistributor:
    """One OSQP problem for one platform with ``cables`` cables and 6 DOF."""

    def __init__(self, cables: int, t_min: float, t_max: float, eps: float = 1e-7, max_iter: int = 10000,
                 elastic_penalty: float | None = None, eps_first: float = 1e-2):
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
        # crawls; this halves the iterations there (trial p99 2800 -> 1400, max
        # 10000 -> 4000) and the polished tensions are the same.
        self._eps, self._eps_first = eps, eps_first
        solver.setup(
            p, self._q.copy(), a, self._lower, self._upper,
            eps_abs=eps_first, eps_rel=eps_first, polishing=True, polish_refine_iter=5, max_iter=max_iter,
            warm_starting=True, verbose=False, adaptive_rho_tolerance=1.5,
        )
        # The extension's solver itself: the Python wrapper's update copies every
        # vector into a cache for derivatives and its solve gathers all the info
        # fields into a namespace, which costs as much as a warm solve here.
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
        if not self._certified(wrench_matrix, wrench):
            self._settings.update_settings(eps_abs=self._eps, eps_rel=self._eps)
            self._solver.solve()  # warm from the first answer
            iterations += self._solver.info.iter
            self._settings.update_settings(eps_abs=self._eps_first, eps_rel=self._eps_first)
        info = self._solver.info
        status = osqp.SolverStatus(info.status_val)
        x = np.array(self._solver.solution.x, dtype=float)
        tensions = x[:n]
        solved = bool(np.all(np.isfinite(x))) and (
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
        """The KKT conditions of the polished answer: bounds kept and
        equilibrium (with the slack, if elastic) to 1e-6 N; a bound's
        multiplier positive only at its upper bound, negative only at its lower."""
        if self._solver.info.status_polish != 1:
            return False
        n = self.cables
        x, y = self._solver.solution.x, self._solver.solution.y
        t, dual = x[:n], y[6:6 + n]
        lower, upper = self._lower[6:6 + n], self._upper[6:6 + n]
        error = wrench_matrix @ t - wrench
        if self.elastic:
            error += x[n:]
        tiny = 1e-9 * max(float(np.abs(dual).max()), 1.0)
        return bool(np.all(t >= lower - CERTIFICATE_TOL_N) and np.all(t <= upper + CERTIFICATE_TOL_N)
                    and np.all(np.abs(error) <= CERTIFICATE_TOL_N)
                    and np.all((dual <= tiny) | (t >= upper - CERTIFICATE_TOL_N))
                    and np.all((dual >= -tiny) | (t <= lower + CERTIFICATE_TOL_N)))

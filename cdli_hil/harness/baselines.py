"""Comparison implementations for ``cdli-hil bench``: what the controller's
solvers are measured against. Not used by the controller.

- :func:`pott_closed_form`: A. Pott, "An improved force distribution algorithm
  for over-constrained cable-driven parallel robots", Computational Kinematics
  (CK2013), pp. 139-146, Springer 2014. With Pott's structure matrix A and
  applied wrench w (A f + w = 0) the closed form is f = f_m - A^+ (w + A f_m),
  f_m the mean of the tension bounds; here W t = w_cable with W = A and
  w_cable = -w, so t = f_m + W^+ (w_cable - W f_m), the point of equilibrium
  closest to f_m. Pott's improved variant fixes the cable that violates its
  bounds most at that bound and recomputes with the remaining cables, until the
  tensions are feasible or fewer than 6 cables are left.
- :class:`SlsqpDistributor`: the OTD QP of :mod:`cdli_hil.control.otd`
  (min |t - t_ref|^2, W t = w, bounds) by scipy's SLSQP, warm-started from its
  previous solution, as one would write it with scipy alone.
- :class:`QuadprogDistributor`: the same QP by ``quadprog`` (Goldfarb-Idnani
  dual active set, GPL), from cold every time: an exact reference.
- :func:`dkp_least_squares`: the DKP of :mod:`cdli_hil.kinematics.dkp` by
  ``scipy.optimize.least_squares`` on the pose [p, rotation vector] with the
  analytic Jacobian.
- :func:`pair_check_loop`: eqs (1)-(2) for the cable pairs one pair at a time
  with numpy's vector operations.

Pott's objective differs from the OTD's unless t_ref = f_m: the two solve
different problems on the same W, wrench and bounds.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import quadprog
from scipy.optimize import Bounds, least_squares, minimize

from ..control.otd import OtdResult
from ..kinematics.geometry import angular_velocity_map, cable_vectors, wrench_matrix

DOF = 6
BOUND_TOLERANCE_N = 1e-6  # a tension this far outside its bound is a violation


@dataclass(frozen=True)
class ClosedFormResult:
    """Pott's closed form: ``fixed`` cables were set to a bound on the way;
    ``solved`` when the tensions keep their bounds."""

    tensions: np.ndarray
    solved: bool
    fixed: int
    residual: float  # |W t - w|


def pott_closed_form(
    wrench_matrix: np.ndarray, wrench: np.ndarray, lower: np.ndarray, upper: np.ndarray, improved: bool = True
) -> ClosedFormResult:
    """Pott (2014): tensions with ``W t = wrench`` closest to the mean tension
    f_m = (lower + upper) / 2, by the pseudo-inverse W^+ = W^T (W W^T)^-1.

    ``improved``: while a tension is out of bounds, the most violating cable is
    fixed at its bound, its pull moved to the right-hand side, and the closed
    form repeated with the others; infeasible once fewer than 6 remain.
    """
    lower = np.asarray(lower, float)
    upper = np.asarray(upper, float)
    mean = 0.5 * (lower + upper)
    tensions = mean.copy()
    active = np.ones(len(mean), bool)
    target = np.asarray(wrench, float).copy()
    fixed = 0
    while True:
        a = wrench_matrix[:, active]
        try:
            tensions[active] = mean[active] + a.T @ np.linalg.solve(a @ a.T, target - a @ mean[active])
        except np.linalg.LinAlgError:
            break  # the remaining cables do not span the 6 DOF
        violation = np.maximum(lower - tensions, tensions - upper)
        violation[~active] = -np.inf
        worst = int(np.argmax(violation))
        if violation[worst] <= BOUND_TOLERANCE_N:
            return ClosedFormResult(tensions, True, fixed, _residual(wrench_matrix, tensions, wrench))
        if not improved or active.sum() - 1 < DOF:
            break
        tensions[worst] = lower[worst] if tensions[worst] < lower[worst] else upper[worst]
        target -= wrench_matrix[:, worst] * tensions[worst]
        active[worst] = False
        fixed += 1
    return ClosedFormResult(tensions, False, fixed, _residual(wrench_matrix, tensions, wrench))


def _residual(wrench_matrix: np.ndarray, tensions: np.ndarray, wrench: np.ndarray) -> float:
    return float(np.linalg.norm(wrench_matrix @ tensions - wrench))


class _Distributor(ABC):
    """The interface of :class:`~cdli_hil.control.otd.TensionDistributor`:
    ``solve(W, w, t_ref, lower, upper)``, the bounds defaulting to the limits."""

    def __init__(self, cables: int, t_min: float, t_max: float):
        self.t_min = np.full(cables, float(t_min))
        self.t_max = np.full(cables, float(t_max))

    def solve(
        self,
        wrench_matrix: np.ndarray,
        wrench: np.ndarray,
        reference: np.ndarray,
        lower: np.ndarray | None = None,
        upper: np.ndarray | None = None,
    ) -> OtdResult:
        lower = self.t_min if lower is None else np.asarray(lower, float)
        upper = self.t_max if upper is None else np.asarray(upper, float)
        return self._solve(wrench_matrix, wrench, np.asarray(reference, float), lower, upper)

    @abstractmethod
    def _solve(self, wrench_matrix, wrench, reference, lower, upper) -> OtdResult: ...


class SlsqpDistributor(_Distributor):
    """The OTD QP by SLSQP: min 1/2 |t - t_ref|^2 s.t. W t = w, lower <= t <= upper,
    gradients given, warm-started from the previous solution. scipy's default
    ``ftol`` already meets equilibrium to ~1e-8 N here (the constraints are
    linear); a tighter one ends in SLSQP's line-search failure at the optimum."""

    def __init__(self, cables: int, t_min: float, t_max: float, ftol: float = 1e-6, max_iter: int = 200):
        super().__init__(cables, t_min, t_max)
        self.ftol = ftol
        self.max_iter = max_iter
        self._last: np.ndarray | None = None

    def _solve(self, wrench_matrix, wrench, reference, lower, upper) -> OtdResult:
        start = np.clip(reference if self._last is None else self._last, lower, upper)
        res = minimize(
            lambda t: 0.5 * float((t - reference) @ (t - reference)),
            start,
            jac=lambda t: t - reference,
            method="SLSQP",
            bounds=Bounds(lower, upper),
            constraints=({"type": "eq", "fun": lambda t: wrench_matrix @ t - wrench, "jac": lambda t: wrench_matrix},),
            options={"ftol": self.ftol, "maxiter": self.max_iter},
        )
        tensions = np.asarray(res.x, float)
        solved = bool(res.success) and bool(np.all(np.isfinite(tensions)))
        if solved:
            self._last = tensions  # a failed solve is no warm start
        residual = _residual(wrench_matrix, tensions, wrench) if solved else float("inf")
        return OtdResult(tensions, solved, str(res.message), residual, int(res.nit))


class QuadprogDistributor(_Distributor):
    """The OTD QP by quadprog: min 1/2 t^T t - t_ref^T t s.t. C^T t >= b, the
    first columns of C equalities: W t = w and a pinned cable's t_i = lower_i
    (lower == upper; as two inequalities quadprog finds them inconsistent),
    then lower <= t <= upper for the others. No state: each solve starts from
    the unconstrained minimum."""

    def _solve(self, wrench_matrix, wrench, reference, lower, upper) -> OtdResult:
        pinned = lower == upper
        eye = np.eye(len(lower))
        constraints = np.hstack((wrench_matrix.T, eye[:, pinned], eye[:, ~pinned], -eye[:, ~pinned]))
        values = np.concatenate((wrench, lower[pinned], lower[~pinned], -upper[~pinned]))
        try:
            tensions, _, _, iterations, _, _ = quadprog.solve_qp(eye, reference, constraints, values,
                                                                 DOF + int(pinned.sum()))
        except ValueError as exc:  # "constraints are inconsistent, no solution"
            return OtdResult(np.full(len(lower), np.nan), False, str(exc), float("inf"), 0)
        return OtdResult(tensions, True, "optimal", _residual(wrench_matrix, tensions, wrench), int(iterations[0]))


@dataclass(frozen=True)
class LeastSquaresDkp:
    """A ``least_squares`` DKP: pose [p, rotation vector], function and
    Jacobian evaluations, RMS length residual."""

    pose: np.ndarray
    converged: bool
    nfev: int
    njev: int
    residual_rms_m: float


def dkp_least_squares(
    lengths: np.ndarray, anchors: np.ndarray, attachments: np.ndarray, start: np.ndarray, method: str = "lm",
    tolerance: float = 1e-8,
) -> LeastSquaresDkp:
    """The DKP by ``scipy.optimize.least_squares`` (``method`` "lm" or "trf").

    Residuals rho(x) - lengths; the Jacobian is -W^T (:mod:`cdli_hil.kinematics.dkp`)
    with the rotation columns mapped from the spatial small rotation to the
    rotation vector by the left Jacobian of SO(3), d_theta = J_l(r) d_r.
    ``tolerance`` (ftol, xtol, gtol; scipy's default) reaches the same
    least-squares optimum as the project's solver on the encoder lengths.
    """

    def fun(x):
        return cable_vectors(x, anchors, attachments)[1] - lengths

    def jac(x):
        r, _, units = cable_vectors(x, anchors, attachments)
        j = -wrench_matrix(r, units).T
        j[:, 3:] = j[:, 3:] @ angular_velocity_map(x[3:])
        return j

    res = least_squares(fun, np.asarray(start, float), jac=jac, method=method,
                        ftol=tolerance, xtol=tolerance, gtol=tolerance)
    rms = float(np.sqrt(np.mean(res.fun**2)))
    return LeastSquaresDkp(res.x, bool(res.success), int(res.nfev), int(res.njev or 0), rms)


def pair_check_loop(
    anchors: np.ndarray, points: np.ndarray, first: np.ndarray, second: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(L_c1, L_c2, L_md)`` of each pair (first[k], second[k]) of cables from
    ``anchors`` to ``points``: eq. (2) pair by pair with numpy's vector
    operations, as one would write it plainly (parallel pairs aside)."""
    out = np.empty((len(first), 3))
    for k, (i, j) in enumerate(zip(first, second)):
        n1 = (points[i] - anchors[i]) / np.linalg.norm(points[i] - anchors[i])
        n2 = (points[j] - anchors[j]) / np.linalg.norm(points[j] - anchors[j])
        d = anchors[j] - anchors[i]
        cross = np.cross(n2, n1)
        cross_sq = np.dot(cross, cross)
        b, d1, d2 = np.dot(n1, n2), np.dot(d, n1), np.dot(d, n2)
        out[k] = ((d1 - b * d2) / cross_sq, (b * d1 - d2) / cross_sq, np.dot(d, cross) / np.sqrt(cross_sq))
    return out[:, 0], out[:, 1], out[:, 2]

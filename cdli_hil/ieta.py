"""Interference Estimated Time of Arrival (the paper's section IV, eqs 6-11).

Both predictors extrapolate with a Taylor polynomial of order n built from the
estimator's derivatives and return IETA = Fe * t_hat, the estimated number of
control steps before two cables meet:

- :func:`ieta_distance`, method 1: the first positive root of the Taylor series
  of the minimal distance L_md (eq. 6; quadratic for n = 2).
- :func:`ieta_coplanar`, method 2: the first positive time at which the two
  extrapolated cables P_mi + u_i g_i(t) (eq. 9) become coplanar (eq. 11, a
  polynomial of degree 2n: quartic for n = 2, sextic for n = 3) with the meeting
  point inside both segments, 0 < u_i < 1 (eqs 7, 8).
"""

from __future__ import annotations

from math import factorial

import numpy as np
from numpy.polynomial import polynomial as P

from .kinematics import cross3

_IMAG_TOL = 1e-9  # relative size of an imaginary part still taken as a real root
_COEF_TOL = 1e-12  # relative size below which leading coefficients are dropped


def _taylor(derivs: np.ndarray) -> np.ndarray:
    """Coefficients (lowest first) of sum_j d_j t^j / j!, along the first axis."""
    derivs = np.asarray(derivs, dtype=float)
    scale = np.array([1.0 / factorial(j) for j in range(len(derivs))])
    return derivs * scale.reshape((-1,) + (1,) * (derivs.ndim - 1))


def _positive_real_roots(coefficients: np.ndarray) -> np.ndarray:
    """Sorted real roots t > 0 of a polynomial (lowest coefficient first).

    Leading coefficients that are round-off compared with the largest one are
    dropped first, so a degenerate polynomial gives no spurious huge roots; an
    identically zero one has none.
    """
    c = np.asarray(coefficients, dtype=float)
    size = float(np.max(np.abs(c))) if c.size else 0.0
    if size == 0.0 or not np.isfinite(size):
        return np.empty(0)
    keep = np.flatnonzero(np.abs(c) > _COEF_TOL * size)
    c = c[: keep[-1] + 1]
    if len(c) < 2:
        return np.empty(0)
    roots = P.polyroots(c)
    real = roots[np.abs(roots.imag) <= _IMAG_TOL * (1.0 + np.abs(roots.real))].real
    return np.sort(real[real > 0.0])


def ieta_distance(derivs, fe: float) -> float | None:
    """Method 1 (eq. 6): ``derivs[j]`` is the j-th time derivative of L_md now.

    Returns Fe * t_hat for the smallest real t_hat > 0 with
    sum_j derivs[j] t^j / j! = 0, or None when there is none.
    """
    roots = _positive_real_roots(_taylor(np.asarray(derivs, dtype=float)))
    return float(fe * roots[0]) if len(roots) else None


def ieta_coplanar(pm1, g1, pm2, g2, fe: float, *, contact_distance: float = 0.0) -> float | None:
    """Method 2 (eqs 7-11): ``g_i`` is an (n+1, 3) array, row j the j-th time
    derivative of the cable vector P_pfi - P_mi now (eq. 9).

    Returns Fe * t_hat for the smallest real t_hat > 0 at which the extrapolated
    cables meet inside both segments (0 < u_i < 1), or None. Cables that stay
    coplanar (eq. 11 vanishes identically) or that are parallel at a root give
    no meeting time there.

    ``contact_distance`` > 0 asks instead when their distance L_md first drops
    to that value (the contact at eps_e, eq. 5): eq. (11) is L_md times
    |g1 x g2|, so the right-hand side becomes that distance times |g1 x g2| now,
    which keeps the polynomial's degree (|g1 x g2| changes little over the
    horizon); the feet of the perpendicular must then lie on both segments.
    """
    pm1, pm2 = np.asarray(pm1, dtype=float), np.asarray(pm2, dtype=float)
    c1, c2 = _taylor(np.asarray(g1, dtype=float)), _taylor(np.asarray(g2, dtype=float))
    delta = pm2 - pm1  # eq. 12
    # Eq. 11: (g1 x g2) . delta, each cross component a product of polynomials.
    cross = [np.convolve(c1[:, b], c2[:, c]) - np.convolve(c1[:, c], c2[:, b]) for b, c in ((1, 2), (2, 0), (0, 1))]
    det = delta[0] * cross[0] + delta[1] * cross[1] + delta[2] * cross[2]
    if contact_distance > 0.0:
        normal = float(np.linalg.norm(cross3(c1[0], c2[0])))
        det = det.copy()
        det[0] -= np.sign(det[0]) * contact_distance * normal
    for t in _positive_real_roots(det):
        v1 = (t ** np.arange(len(c1))) @ c1
        v2 = (t ** np.arange(len(c2))) @ c2
        n = cross3(v1, v2)
        n_sq = float(n @ n)
        if n_sq <= 1e-24 * float(v1 @ v1) * float(v2 @ v2):
            continue  # parallel cables at t: no single meeting point
        # Eq. 7, u1 g1 - u2 g2 = delta, solved along g1 x g2 (the closest points
        # when the cables are contact_distance apart).
        u1 = float(cross3(delta, v2) @ n) / n_sq
        u2 = float(cross3(delta, v1) @ n) / n_sq
        if 0.0 < u1 < 1.0 and 0.0 < u2 < 1.0:  # eq. 8
            return float(fe * t)
    return None

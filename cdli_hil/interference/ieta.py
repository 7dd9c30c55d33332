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

Each has a batch form over k cable pairs (``*_batch``, NaN for no meeting), which
the cycle uses: one compiled loop over all the pairs.
"""

from __future__ import annotations

from math import factorial

import numpy as np
from numba import njit

__all__ = ["ieta_coplanar", "ieta_coplanar_batch", "ieta_distance", "ieta_distance_batch"]


_COEF_TOL = 1e-12  # relative size below which leading coefficients are dropped
INVERSE_FACTORIALS = np.array([1.0 / factorial(j) for j in range(21)])  # Taylor weights 1/j!, orders to 20
INVERSE_FACTORIALS.flags.writeable = False
_PARALLEL = 1e-24  # |g1 x g2|^2 / (|g1|^2 |g2|^2) below this: parallel cables, no single meeting point


@njit(cache=True)
def _horner(c, degree, t):
    value = c[degree]
    for i in range(degree - 1, -1, -1):
        value = value * t + c[i]
    return value


@njit(cache=True)
def _bracketed_root(c, dc, degree, lo, hi, f_lo):
    """The root of ``c`` (derivative ``dc``) in (lo, hi), where it changes
    sign once and is monotone: Newton's steps, bisection when a step would
    leave the bracket, to the last bit."""
    t = 0.5 * (lo + hi)
    for _ in range(200):
        f = _horner(c, degree, t)
        if f == 0.0:
            return t
        if (f < 0.0) == (f_lo < 0.0):
            lo, f_lo = t, f
        else:
            hi = t
        slope = _horner(dc, degree - 1, t)
        newton = t - f / slope if slope != 0.0 else lo
        nxt = newton if lo < newton < hi else 0.5 * (lo + hi)
        if nxt == t or not lo < nxt < hi:
            return t
        t = nxt
    return t


@njit(cache=True)
def _real_positive_roots_of(c, roots):
    """The real positive roots of one polynomial ``c`` (lowest coefficient
    first) into ``roots`` (NaN-filled, length len(c) - 1), ascending.

    Leading coefficients that are round-off next to the largest one are dropped
    first, so a degenerate polynomial gives no spurious huge roots; an
    identically zero one has none. A root is where the polynomial changes sign
    (or is exactly zero): a tangency that round-off lifts off the axis is not one.
    Linear and quadratic: closed form. Higher degrees: through the derivatives,
    from the linear one up. Between consecutive roots of p' the polynomial p is
    monotone, so each such interval of (0, B) holds at most one root of p, found
    by safeguarded Newton; B is Cauchy's bound on the roots' size, which by
    Gauss-Lucas bounds every derivative's roots too. For degree 6 this is a few
    hundred flops, far less than an eigenvalue call on the companion matrix
    (``np.roots``; docs/performance.md).
    """
    d = len(c) - 1
    top = 0.0
    for j in range(d + 1):
        top = max(top, abs(c[j]))
    if not (np.isfinite(top) and top > 0.0):
        return
    e = d
    while e > 0 and not abs(c[e]) > _COEF_TOL * top:
        e -= 1
    if e == 0:
        return
    if e == 1:
        if -c[0] / c[1] > 0.0:
            roots[0] = -c[0] / c[1]
        return
    if e == 2:
        disc = c[1] * c[1] - 4.0 * c[2] * c[0]
        if disc < 0.0:
            return
        # Without cancellation: q = -(b + sign(b) sqrt(disc)) / 2, roots q/a and c/q.
        q = -0.5 * (c[1] + np.sqrt(disc) if c[1] >= 0.0 else c[1] - np.sqrt(disc))
        r1 = q / c[2]
        r2 = c[0] / q if q != 0.0 else r1
        n = 0
        for r in (min(r1, r2), max(r1, r2)):
            if r > 0.0:
                roots[n] = r
                n += 1
        return
    bound = 0.0
    for i in range(e):
        bound = max(bound, abs(c[i] / c[e]))
    bound += 1.0
    # Row ``order``: the coefficients of that derivative, of degree e - order.
    derivs = np.zeros((e, e + 1))
    for order in range(e):
        for i in range(e - order + 1):
            falling = 1.0
            for q in range(i + 1, i + order + 1):
                falling *= q
            derivs[order, i] = c[i + order] * falling
    points = np.empty(e)  # the roots in (0, B) of the derivative one level up, ascending
    count = 0
    linear = -derivs[e - 1, 0] / derivs[e - 1, 1]
    if 0.0 < linear < bound:
        points[0] = linear
        count = 1
    found = np.empty(e)
    for order in range(e - 2, -1, -1):
        degree = e - order
        n = 0
        lo, f_lo = 0.0, _horner(derivs[order], degree, 0.0)
        for s in range(count + 1):
            hi = points[s] if s < count else bound
            f_hi = _horner(derivs[order], degree, hi)
            if f_hi == 0.0 and s < count:
                found[n] = hi
                n += 1
            elif f_lo != 0.0 and f_hi != 0.0 and (f_lo < 0.0) != (f_hi < 0.0):
                found[n] = _bracketed_root(derivs[order], derivs[order + 1], degree, lo, hi, f_lo)
                n += 1
            lo, f_lo = hi, f_hi
        points[:n] = found[:n]
        count = n
    roots[:count] = points[:count]


def ieta_distance_batch(derivs: np.ndarray, fe: float) -> np.ndarray:
    """Method 1 (eq. 6) for k pairs: ``derivs[p, j]`` is the j-th time
    derivative of pair p's L_md now. Returns (k,) Fe * t_hat for the smallest
    real t_hat > 0 with sum_j derivs[p, j] t^j / j! = 0, NaN where there is none."""
    derivs = np.ascontiguousarray(derivs, dtype=float)
    out = np.full(len(derivs), np.nan)
    distance_steps_into(derivs, INVERSE_FACTORIALS[:derivs.shape[1]], float(fe), out)
    return out



@njit(cache=True)
def distance_steps_into(derivs, inverse_factorials, fe, out):
    coefficients = np.empty(derivs.shape[1])
    roots = np.empty(derivs.shape[1] - 1)
    for k in range(len(derivs)):
        for j in range(len(coefficients)):
            coefficients[j] = derivs[k, j] * inverse_factorials[j]
        roots[:] = np.nan
        _real_positive_roots_of(coefficients, roots)
        if len(roots) and roots[0] == roots[0]:  # the roots come ascending: the first is the smallest
            out[k] = fe * roots[0]


def ieta_distance(derivs, fe: float) -> float | None:
    """:func:`ieta_distance_batch` for one pair: None when there is no root."""
    steps = ieta_distance_batch(np.asarray(derivs, dtype=float)[None], fe)[0]
    return None if np.isnan(steps) else float(steps)


def ieta_coplanar_batch(pm1, g1, pm2, g2, fe: float, *, contact_distance: float = 0.0,
                        orders: np.ndarray | None = None) -> np.ndarray:
    """Method 2 (eqs 7-11) for k pairs: ``pm_i`` (k, 3) anchors, ``g_i`` (k, n+1, 3),
    row j the j-th time derivative of the cable vector P_pfi - P_mi now (eq. 9).
    ``orders`` (k,): a Taylor order per pair up to n (a quartic is the sextic
    without the jerk rows); default n for all.

    Returns (k,) Fe * t_hat for the smallest real t_hat > 0 at which the
    extrapolated cables meet inside both segments (0 < u_i < 1), NaN where they
    do not. Cables that stay coplanar (eq. 11 vanishes identically) or that are
    parallel at a root give no meeting time there.

    ``contact_distance`` > 0 asks instead when their distance L_md first drops
    to that value (the contact at eps_e, eq. 5): eq. (11) is L_md times
    |g1 x g2|, so the right-hand side becomes that distance times |g1 x g2| now,
    which keeps the polynomial's degree (|g1 x g2| changes little over the
    horizon); the feet of the perpendicular must then lie on both segments.
    """
    delta = np.ascontiguousarray(np.asarray(pm2, dtype=float) - np.asarray(pm1, dtype=float))  # eq. 12
    g1, g2 = np.ascontiguousarray(g1, dtype=float), np.ascontiguousarray(g2, dtype=float)
    n = g1.shape[1] - 1
    orders = np.full(len(delta), n) if orders is None else np.minimum(np.asarray(orders, dtype=np.int64), n)
    out = np.full(len(delta), np.nan)
    coplanar_steps_into(delta, g1, g2, orders, INVERSE_FACTORIALS[:n + 1], float(contact_distance), float(fe), out)
    return out


@njit(cache=True)
def coplanar_steps_into(delta, g1, g2, orders, inverse_factorials, contact_distance, fe, out):
    """:func:`ieta_coplanar_batch` per pair, compiled."""
    n = g1.shape[1]
    c = np.empty((n, 2, 3))  # the pair's Taylor coefficients, both cables
    det = np.empty(2 * n - 1)
    roots = np.empty(2 * n - 2)
    v = np.empty((2, 3))
    for k in range(len(delta)):
        for j in range(n):
            scale = inverse_factorials[j] if j <= orders[k] else 0.0
            for a in range(3):
                c[j, 0, a] = g1[k, j, a] * scale
                c[j, 1, a] = g2[k, j, a] * scale
        d0, d1, d2 = delta[k, 0], delta[k, 1], delta[k, 2]
        # Eq. 11: (g1 x g2) . delta = sum over i + j = d of c1_i . (c2_j x delta) t^d.
        det[:] = 0.0
        for j in range(n):
            x0 = c[j, 1, 1] * d2 - c[j, 1, 2] * d1
            x1 = c[j, 1, 2] * d0 - c[j, 1, 0] * d2
            x2 = c[j, 1, 0] * d1 - c[j, 1, 1] * d0
            for i in range(n):
                det[i + j] += c[i, 0, 0] * x0 + c[i, 0, 1] * x1 + c[i, 0, 2] * x2
        if contact_distance > 0.0:
            a, b = c[0, 0], c[0, 1]
            m0, m1, m2 = a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]
            det[0] -= np.sign(det[0]) * contact_distance * np.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        roots[:] = np.nan
        _real_positive_roots_of(det, roots)
        first = np.inf
        for r in range(len(roots)):
            t = roots[r]
            if not t < first:  # NaN or later than a meeting already found
                continue
            for s in range(2):  # both cables at t
                for a in range(3):
                    acc, power = 0.0, 1.0
                    for j in range(n):
                        acc += c[j, s, a] * power
                        power *= t
                    v[s, a] = acc
            n0 = v[0, 1] * v[1, 2] - v[0, 2] * v[1, 1]
            n1 = v[0, 2] * v[1, 0] - v[0, 0] * v[1, 2]
            n2 = v[0, 0] * v[1, 1] - v[0, 1] * v[1, 0]
            n_sq = n0 * n0 + n1 * n1 + n2 * n2
            len_sq = (v[0, 0] ** 2 + v[0, 1] ** 2 + v[0, 2] ** 2) * (v[1, 0] ** 2 + v[1, 1] ** 2 + v[1, 2] ** 2)
            if not n_sq > _PARALLEL * len_sq:
                continue  # parallel at t: no single meeting point
            # Eq. 7, u1 g1 - u2 g2 = delta, solved along g1 x g2 (the closest points
            # when the cables are contact_distance apart): u1, u2 = (delta x g2, delta x g1) . n / |n|^2.
            u1 = ((d1 * v[1, 2] - d2 * v[1, 1]) * n0 + (d2 * v[1, 0] - d0 * v[1, 2]) * n1
                  + (d0 * v[1, 1] - d1 * v[1, 0]) * n2) / n_sq
            u2 = ((d1 * v[0, 2] - d2 * v[0, 1]) * n0 + (d2 * v[0, 0] - d0 * v[0, 2]) * n1
                  + (d0 * v[0, 1] - d1 * v[0, 0]) * n2) / n_sq
            if 0.0 < u1 < 1.0 and 0.0 < u2 < 1.0:  # eq. 8
                first = t
        if np.isfinite(first):
            out[k] = fe * first


def ieta_coplanar(pm1, g1, pm2, g2, fe: float, *, contact_distance: float = 0.0) -> float | None:
    """:func:`ieta_coplanar_batch` for one pair (``pm_i`` (3,), ``g_i`` (n+1, 3)):
    None when the cables do not meet."""
    steps = ieta_coplanar_batch(np.asarray(pm1, dtype=float)[None], np.asarray(g1, dtype=float)[None],
                                np.asarray(pm2, dtype=float)[None], np.asarray(g2, dtype=float)[None], fe,
                                contact_distance=contact_distance)[0]
    return None if np.isnan(steps) else float(steps)

"""A released cable folded over its support: the interference point of the
paper's section III-A, and the wrench matrix's column of the folded cable, for
the simulator and the controller alike; and the common perpendicular of two
straight cables (eqs 1-2), which both use to tell when cables touch.

In contact a released cable runs from its anchor A to an interference point C on
the support cable and on to its platform point B; the support stays straight.
The released cable is held at minimal tension, so it takes the shortest path the
support lets it: C is the absolute minimum of the released cable's length
function along the support (section III-A). The cables have a thickness: their
axes cannot come closer than the touching distance ``d`` (twice the cable
radius), so C lies on the support's cylinder of radius ``d``, on the side the
released cable came from, ``n``: the common perpendicular of the two cables
(the paper's eq. 1, n_md = n_c2 x n_c1), pointing from the support to the
released cable as it did before they touched. The depth ``d - h`` says how far
the straight released cable, at signed distance ``h`` along ``n``, is inside the
touching distance (past the support's axis when h < 0). A straight cable
(h >= d) does not reach the cylinder: its length is |A - B|.

On a generatrix of the cylinder (a line S + d r + s u: S the support's anchor,
u its direction, r a unit radius) the length |A - C(s)| + |C(s) - B| is least
where the two sections, unrolled about that line into one plane, are one
straight line (Heron's reflection): with za, zb the axial coordinates of A and B
and ra, rb their distances from the line,

    s = za + (zb - za) ra / (ra + rb),   length = sqrt((ra + rb)^2 + (zb - za)^2).

Which generatrix: the cable rests on the cylinder's crest, the radius r between
the tangent points of A and of B on the cylinder's cross-section where ra + rb,
and so that least length, is greatest (on either side of it the cable would cut
through the support). C is therefore the stationary point of |A - C| + |C - B|
on the cylinder, least along the support and greatest around it; both sections
then make equal angles with the support's surface, as a frictionless contact
force along the radius requires. The crest is found by safeguarded Newton on
the derivative of ra + rb, bracketed by the two tangent points.

A point contact. The released cable really wraps an arc of the cylinder of
angle alpha, its fold angle, about depth (1/|AC| + 1/|CB|): a few mrad to a few
tens of mrad here (11 mm deep, 0.22 m from the platform: 0.07 rad), an arc
d alpha <= 0.3 mm long. The exact shortest path outside the cylinder (tangent,
helix, tangent: its cross-section unrolled) is longer than the point contact's
by about d alpha^3 / 30 (5e-8 m at 0.07 rad and d = 4 mm), far below the
encoder's 5 um; the direction from B to C is the tangent's to within
d alpha^2 / |CB| (microradians).

In contact the released cable pulls its platform along its real direction,
from its attachment point B to C: its column of the wrench matrix W is that
direction and its moment about the platform's centre (:func:`wrapped_column_into`;
the controller's W of a platform with all its contacts, :func:`wrapped_into`).

The compiled functions (numba, no fastmath) take and return numpy arrays and
floats; :func:`interference_point` is the documented Python face.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .geometry import rodrigues_into

__all__ = ["cable_gap", "interference_point", "wrap_into", "wrapped_column_into", "wrapped_into"]

_PARALLEL = 1e-12  # |n_c2 x n_c1|^2 (unit directions) below this: the cables are parallel, no unique perpendicular
_MAX_ITERATIONS = 60  # Newton converges in a handful; bisection alone would need ~50
_ANGLE_TOLERANCE = 1e-15  # rad: d times this is far below a picometre


def interference_point(anchor: np.ndarray, attachment: np.ndarray, support_anchor: np.ndarray,
                       support_attachment: np.ndarray, touching: float, side: np.ndarray) -> tuple[np.ndarray, float, float]:
    """The released cable anchor -> C -> attachment folded over the straight
    support cable (module docstring): returns ``(C, length, depth)``.

    ``touching`` is the distance between the cables' axes when they touch (m),
    ``side`` any vector pointing from the support to the released cable as
    before the contact (only its sense is used: the common perpendicular is
    signed by it). ``depth = touching - h`` (m) is how far the straight released
    cable is inside the touching distance; where it is not (depth <= 0) the
    cable is straight: C is the foot of the common perpendicular on it (clamped
    to the cable) and the length |attachment - anchor|; so it is where the
    cable passes beside the support (the foot of the common perpendicular off
    the released cable) or an end of it lies within the touching distance of
    the support's axis (the cables meet at an attachment): no fold holds there.
    """
    points = [np.ascontiguousarray(v, dtype=float) for v in (anchor, attachment, support_anchor, support_attachment, side)]
    names = ("anchor", "attachment", "support_anchor", "support_attachment", "side")
    for name, v in zip(names, points):
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise ValueError(f"interference_point: {name} must be 3 finite numbers, got {v.tolist()}")
    if not touching > 0.0:
        raise ValueError(f"interference_point: touching must be a positive distance, got {touching}")
    point = np.empty(3)
    try:
        length, depth = wrap_into(*points[:4], float(touching), points[4], point)
    except ZeroDivisionError:
        raise ValueError("interference_point: a cable of zero length, or parallel cables and a side "
                         "along the support") from None
    return point, float(length), float(depth)


@njit(cache=True)
def cable_gap(anchors, directions, first, second):
    """The common perpendicular of the straight cables ``first`` and ``second``
    (the paper's eqs 1-2) of ``anchors`` and unit ``directions`` (anchor to
    attachment, n_c), (n, 3) each: ``(l1, l2, gap)`` with
    ``anchor1 + l1 n_c1 + gap n_md == anchor2 + l2 n_c2``, n_md = unit(n_c2 x n_c1).
    ``gap`` is signed: it changes sign when the cables pass through each other.
    Parallel cables have no unique perpendicular: the one through the first
    anchor (l1 = 0) with gap >= 0. Indices and directions given, not slices
    and attachments: a kernel's loop over pairs makes no array views and
    normalises each cable once. The one common perpendicular of the package:
    the controller's distances (:mod:`cdli_hil.interference.distances`) and the
    simulator's contacts."""
    a0, a1, a2 = directions[first, 0], directions[first, 1], directions[first, 2]
    b0, b1, b2 = directions[second, 0], directions[second, 1], directions[second, 2]
    d0 = anchors[second, 0] - anchors[first, 0]
    d1 = anchors[second, 1] - anchors[first, 1]
    d2 = anchors[second, 2] - anchors[first, 2]
    c0, c1, c2 = b1 * a2 - b2 * a1, b2 * a0 - b0 * a2, b0 * a1 - b1 * a0  # n_c2 x n_c1
    cross_sq = c0 * c0 + c1 * c1 + c2 * c2
    cos = a0 * b0 + a1 * b1 + a2 * b2
    dn1 = d0 * a0 + d1 * a1 + d2 * a2
    dn2 = d0 * b0 + d1 * b1 + d2 * b2
    if cross_sq < _PARALLEL:
        o0, o1, o2 = d0 - dn2 * b0, d1 - dn2 * b1, d2 - dn2 * b2
        return 0.0, -dn2, np.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
    return ((dn1 - cos * dn2) / cross_sq, (cos * dn1 - dn2) / cross_sq,
            (d0 * c0 + d1 * c1 + d2 * c2) / np.sqrt(cross_sq))


@njit(cache=True)
def wrap_into(anchor, attachment, support_anchor, support_attachment, touching, side, point):
    """:func:`interference_point` compiled: C into ``point`` (3,), returns
    ``(length, depth)``."""
    u0 = support_attachment[0] - support_anchor[0]
    u1 = support_attachment[1] - support_anchor[1]
    u2 = support_attachment[2] - support_anchor[2]
    norm = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    u0, u1, u2 = u0 / norm, u1 / norm, u2 / norm
    v0, v1, v2 = attachment[0] - anchor[0], attachment[1] - anchor[1], attachment[2] - anchor[2]
    straight = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    # n: the common perpendicular u x v, signed by ``side``; for parallel cables
    # the side itself, made normal to the support.
    n0, n1, n2 = u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
    norm_sq = n0 * n0 + n1 * n1 + n2 * n2
    if norm_sq < _PARALLEL * straight * straight:
        along = side[0] * u0 + side[1] * u1 + side[2] * u2
        n0, n1, n2 = side[0] - along * u0, side[1] - along * u1, side[2] - along * u2
        norm_sq = n0 * n0 + n1 * n1 + n2 * n2
    norm = np.sqrt(norm_sq)
    if n0 * side[0] + n1 * side[1] + n2 * side[2] < 0.0:
        norm = -norm
    n0, n1, n2 = n0 / norm, n1 / norm, n2 / norm
    # The cross-section: A and B relative to the support's axis, along n and
    # e = u x n (turned so that A lies at y < 0), and along the axis.
    e0, e1, e2 = u1 * n2 - u2 * n1, u2 * n0 - u0 * n2, u0 * n1 - u1 * n0
    w0, w1, w2 = anchor[0] - support_anchor[0], anchor[1] - support_anchor[1], anchor[2] - support_anchor[2]
    ax, ay, za = w0 * n0 + w1 * n1 + w2 * n2, w0 * e0 + w1 * e1 + w2 * e2, w0 * u0 + w1 * u1 + w2 * u2
    w0, w1, w2 = attachment[0] - support_anchor[0], attachment[1] - support_anchor[1], attachment[2] - support_anchor[2]
    bx, by, zb = w0 * n0 + w1 * n1 + w2 * n2, w0 * e0 + w1 * e1 + w2 * e2, w0 * u0 + w1 * u1 + w2 * u2
    if ay > 0.0:
        e0, e1, e2, ay, by = -e0, -e1, -e2, -ay, -by
    depth = touching - ax  # ax == bx: n is normal to the released cable
    ra, rb = np.sqrt(ax * ax + ay * ay), np.sqrt(bx * bx + by * by)
    if depth <= 0.0 or by <= 0.0 or ra <= touching or rb <= touching:
        # Straight: not reaching the cylinder, passing beside the support's end,
        # or an end of it within the touching distance of the support's axis
        # (they meet at an attachment: nothing to fold over). C is the foot of
        # the perpendicular on the released cable, on the cable.
        t = straight * min(max(-ay / (by - ay), 0.0), 1.0) if by > ay else 0.0
        point[0] = anchor[0] + t * v0 / straight
        point[1] = anchor[1] + t * v1 / straight
        point[2] = anchor[2] + t * v2 / straight
        return straight, depth
    # The crest: between the tangent points of A and of B on the circle of
    # radius d (angles from n towards e), where the sum of the distances to a
    # and b is greatest; safeguarded Newton on its derivative.
    low = np.arctan2(ay, ax) + np.arccos(touching / ra)
    high = np.arctan2(by, bx) - np.arccos(touching / rb)
    phi = 0.5 * (low + high)
    for _ in range(_MAX_ITERATIONS):
        c, s = np.cos(phi), np.sin(phi)
        pa, pb = s * ax - c * ay, s * bx - c * by  # -(a . tau), tau = (-sin, cos)
        qa, qb = c * ax + s * ay, c * bx + s * by  # a . c / d
        da = np.sqrt((touching * c - ax) ** 2 + (touching * s - ay) ** 2)
        db = np.sqrt((touching * c - bx) ** 2 + (touching * s - by) ** 2)
        slope = pa / da + pb / db  # the sum's derivative over d
        if slope > 0.0:
            low = phi
        else:
            high = phi
        curvature = qa / da - touching * pa * pa / da ** 3 + qb / db - touching * pb * pb / db ** 3
        step = -slope / curvature if curvature < 0.0 else np.inf
        if not low < phi + step < high:  # out of the bracket, or not a maximum's slope: bisect
            step = 0.5 * (low + high) - phi
        phi += step
        if abs(step) <= _ANGLE_TOLERANCE:
            break
    c, s = np.cos(phi), np.sin(phi)
    da = np.sqrt((touching * c - ax) ** 2 + (touching * s - ay) ** 2)
    db = np.sqrt((touching * c - bx) ** 2 + (touching * s - by) ** 2)
    # Along that generatrix, Heron: the sections unrolled into one straight line.
    z = za + (zb - za) * da / (da + db)
    for a in range(3):
        n_a = n0 if a == 0 else n1 if a == 1 else n2
        e_a = e0 if a == 0 else e1 if a == 1 else e2
        u_a = u0 if a == 0 else u1 if a == 1 else u2
        point[a] = support_anchor[a] + touching * (c * n_a + s * e_a) + z * u_a
    return np.sqrt((da + db) * (da + db) + (zb - za) * (zb - za)), depth


@njit(cache=True)
def wrapped_column_into(anchor, end, support_anchor, support_end, direction, support_direction, side, touching,
                        lever, point, w, column):
    """A released cable in contact, from ``anchor`` to its attachment point
    ``end``, folded over the straight support from ``support_anchor`` to
    ``support_end`` (:func:`wrap_into`): C into ``point``, and the cable's
    ``column`` of the wrench matrix ``w`` (6, m) along its real direction, from
    ``end`` to C, with its moment about the platform's centre (``lever``:
    ``end`` less the centre). Returns ``(length, depth)``.

    ``direction`` and ``support_direction`` are the two cables' directions
    (both from anchor to attachment, or both the reverse: the cross product is
    the same), ``side`` the sign of L_md (eq. 2) before the contact: the
    released cable came from the side ``side * direction x support_direction``
    of the support (L_md's direction n_c2 x n_c1 turns continuously through a
    crossing). ``direction`` may be a view of the column it writes: it is read first."""
    s = np.empty(3)
    s[0] = (direction[1] * support_direction[2] - direction[2] * support_direction[1]) * side
    s[1] = (direction[2] * support_direction[0] - direction[0] * support_direction[2]) * side
    s[2] = (direction[0] * support_direction[1] - direction[1] * support_direction[0]) * side
    length, depth = wrap_into(anchor, end, support_anchor, support_end, touching, s, point)
    u = point - end
    u = u / np.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])  # an array's division: C on B gives NaN, not an exception
    w[0, column], w[1, column], w[2, column] = u[0], u[1], u[2]
    w[3, column] = lever[1] * u[2] - lever[2] * u[1]
    w[4, column] = lever[2] * u[0] - lever[0] * u[2]
    w[5, column] = lever[0] * u[1] - lever[1] * u[0]
    return length, depth


@njit(cache=True)
def wrapped_into(pose, attachments, anchors, released, support, sides, touching, w):
    """W at ``pose`` (given in ``w``, changed in place) of a platform with
    ``attachments`` and ``anchors`` (m, 3), each released cable in contact
    (``released`` on ``support``, the platform's cable indices; ``sides`` the
    sign of L_md before each contact) pulling along its real direction, from
    its attachment point to the interference point on its straight support
    (:func:`wrapped_column_into`). The cables' directions and the moment arms
    are BLAS's products and norms (``@``, ``np.dot``), as numpy's."""
    rot_t = np.empty((3, 3))
    rodrigues_into(pose[3], pose[4], pose[5], rot_t)
    r = attachments @ np.ascontiguousarray(rot_t.T)
    points = r + pose[:3]
    point = np.empty(3)
    for k in range(len(released)):
        i, j = released[k], support[k]
        n_i, n_j = points[i] - anchors[i], points[j] - anchors[j]
        n_i, n_j = n_i / np.sqrt(np.dot(n_i, n_i)), n_j / np.sqrt(np.dot(n_j, n_j))
        wrapped_column_into(anchors[i], points[i], anchors[j], points[j], n_i, n_j, sides[k], touching, r[i], point, w, i)

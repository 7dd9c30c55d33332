"""Inverse kinematics and the wrench matrix of one cable-driven platform.

A pose is a 6-vector ``[x, y, z, rx, ry, rz]``: the platform origin in the frame
(m) and its orientation as a rotation vector (rad, axis times angle). Cable ``i``
runs from its frame anchor ``a_i`` (the paper's P_mi) to its platform attachment
point, ``p + R b_i`` in the frame (the paper's P_pfi).

Cable tension ``t_i`` pulls the platform towards the anchor along the unit vector
``u_i``, so the wrench the cables apply is ``W t`` with column
``[u_i; (R b_i) x u_i]`` (force, then moment about the platform origin).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = [
    "TaylorFit", "angular_velocity_map", "angular_velocity_map_into", "attachment_derivatives",
    "attachment_points", "cable_geometry", "cable_lengths", "cable_vectors", "cross3",
    "geometry_into", "rodrigues_into", "rotation_matrix", "rotation_vector", "rotation_vector_into",
    "skew", "wrench_matrix", "wrench_matrix_at",
]


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``skew(a) @ b == a x b``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rotation_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, written out in scalars (this runs several times a cycle)."""
    x, y, z = float(rotvec[0]), float(rotvec[1]), float(rotvec[2])
    angle_sq = x * x + y * y + z * z
    if angle_sq < 1e-16:
        a, b = 1.0 - angle_sq / 6.0, 0.5 - angle_sq / 24.0  # Taylor: sin(t)/t, (1-cos t)/t^2
    else:
        angle = math.sqrt(angle_sq)
        a, b = math.sin(angle) / angle, (1.0 - math.cos(angle)) / angle_sq
    return np.array([
        [1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y],
        [b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x],
        [b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y)],
    ])


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors in scalars: the generic np.cross costs
    far more than the six products (docs/performance.md)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[[0, 1, 2], [1, 2, 0], [2, 0, 1]] = 1.0
_LEVI_CIVITA[[0, 2, 1], [2, 1, 0], [1, 0, 2]] = -1.0
_LEVI_CIVITA.flags.writeable = False


def rotation_vector(rot: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rotation_matrix` for angles below pi (scalar arithmetic:
    numpy's scalar calls cost more than the work)."""
    cos_angle = min(max((rot[0, 0] + rot[1, 1] + rot[2, 2] - 1.0) / 2.0, -1.0), 1.0)
    angle = float(np.arccos(cos_angle))  # not math.acos: it differs from np.arccos in the last bit
    axis_times_sin = 0.5 * np.array(
        [rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]]
    )
    if angle < 1e-8:
        return axis_times_sin
    return axis_times_sin * (angle / math.sin(angle))


def angular_velocity_map(rotvec: np.ndarray) -> np.ndarray:
    """Left Jacobian J of SO(3): spatial angular velocity ``omega = J(r) @ dr/dt``."""
    angle = float(np.sqrt(rotvec @ rotvec))
    k = skew(rotvec)
    if angle < 1e-6:
        return np.eye(3) + 0.5 * k + (k @ k) / 6.0
    return (
        np.eye(3)
        + ((1.0 - np.cos(angle)) / angle**2) * k
        + ((angle - np.sin(angle)) / angle**3) * (k @ k)
    )


def attachment_points(pose: np.ndarray, attachments: np.ndarray) -> np.ndarray:
    """Platform attachment points P_pf in the frame, shape (m, 3)."""
    return pose[:3] + attachments @ rotation_matrix(pose[3:]).T


def cable_vectors(
    pose: np.ndarray, anchors: np.ndarray, attachments: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse kinematics.

    Returns ``(r, lengths, units)``: ``r`` the attachment points relative to the
    platform origin in frame axes (R b_i), the cable lengths |P_m - P_pf| and the
    unit vectors from P_pf towards P_m (the pulling directions).
    """
    return cable_geometry(pose[:3], rotation_matrix(pose[3:]), anchors, attachments)


def cable_geometry(
    position: np.ndarray, rot: np.ndarray, anchors: np.ndarray, attachments: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`cable_vectors` for a pose given as position and rotation matrix."""
    r = attachments @ rot.T
    vectors = anchors - (position + r)
    lengths = np.sqrt(np.einsum("ij,ij->i", vectors, vectors))
    return r, lengths, vectors / lengths[:, None]


def cable_lengths(pose: np.ndarray, anchors: np.ndarray, attachments: np.ndarray) -> np.ndarray:
    """Cable lengths at ``pose``, shape (m,)."""
    return cable_vectors(pose, anchors, attachments)[1]


def wrench_matrix(r: np.ndarray, units: np.ndarray) -> np.ndarray:
    """The 6 x m wrench matrix W: ``W @ t`` is the cables' wrench on the platform."""
    w = np.empty((6, len(r)))
    w[:3] = units.T
    w[3:] = np.einsum("ijk,mj,mk->im", _LEVI_CIVITA, r, units)  # (r_i x u_i) as columns
    return w


def wrench_matrix_at(pose: np.ndarray, anchors: np.ndarray, attachments: np.ndarray) -> np.ndarray:
    """W at ``pose`` in one compiled pass (:func:`geometry_into`)."""
    rot = np.empty((3, 3))
    rodrigues_into(float(pose[3]), float(pose[4]), float(pose[5]), rot)
    w = np.empty((6, len(anchors)))
    geometry_into(np.ascontiguousarray(pose[:3], dtype=float), rot, anchors, attachments, np.empty(len(anchors)), w)
    return w


@dataclass(frozen=True)
class TaylorFit:
    """Time derivatives 0..n at tau = 0 of a signal sampled at the 2n+1 instants
    ``taus`` within +-n*step_s, by a least-squares polynomial fit of degree n.
    Its matrices depend only on n and the step: build it once and reuse it."""

    taus: np.ndarray  # (2n+1,)
    extrapolate: np.ndarray  # (2n+1, n+1): derivatives -> Taylor values at taus (tau^j / j!)
    fit: np.ndarray  # (n+1, 2n+1): samples at taus -> derivatives

    @classmethod
    def build(cls, order: int, step_s: float = 1e-3) -> TaylorFit:
        taus = step_s * np.arange(-order, order + 1)
        powers = taus[:, None] ** np.arange(order + 1)
        factorials = np.array([math.factorial(j) for j in range(order + 1)], dtype=float)
        return cls(taus, powers / factorials, factorials[:, None] * np.linalg.pinv(powers))


def attachment_derivatives(pose_derivatives: np.ndarray, attachments: np.ndarray, step_s: float = 1e-3,
                           fit: TaylorFit | None = None) -> np.ndarray:
    """Time derivatives of the platform attachment points P_pf (eq. 9's inputs).

    ``pose_derivatives`` rows are the pose and its derivatives (orders 0..n) of
    the rotation-vector coordinates. P_pf(tau) = p(tau) + R(r(tau)) b is
    evaluated exactly along the Taylor extrapolation of the pose at 2n+1 instants
    within +-n*step_s and fitted by a degree-n polynomial, whose coefficients give
    the derivatives (the rotation makes closed forms long; the fit error is of
    order step_s^2 times the higher derivatives). ``fit``: that fit built once
    (``TaylorFit.build(n, step_s)``). Returns (n+1, m, 3); for P platforms,
    (P, n+1, 6) and (P, m, 3) give (P, n+1, m, 3).
    """
    if fit is None:
        fit = TaylorFit.build(pose_derivatives.shape[-2] - 1, step_s)
    single = pose_derivatives.ndim == 2
    derivs = np.ascontiguousarray(pose_derivatives, dtype=float).reshape((-1,) + pose_derivatives.shape[-2:])
    points = np.asarray(attachments, dtype=float).reshape((-1,) + attachments.shape[-2:])
    points = np.ascontiguousarray(np.broadcast_to(points, (len(derivs),) + points.shape[1:]))
    out = np.empty((len(derivs), derivs.shape[1], points.shape[1], 3))
    attachment_derivatives_into(derivs, points, fit.extrapolate, fit.fit, out)
    return out[0] if single else out


@njit(cache=True)
def attachment_derivatives_into(derivs, attachments, extrapolate, fit, out):
    """:func:`attachment_derivatives` for P platforms, compiled (``out`` (P, n+1, m, 3))."""
    rot = np.empty((3, 3))
    pose = np.empty(6)
    out[:] = 0.0
    for p in range(derivs.shape[0]):
        for s in range(extrapolate.shape[0]):
            for c in range(6):
                acc = 0.0
                for j in range(derivs.shape[1]):
                    acc += extrapolate[s, j] * derivs[p, j, c]
                pose[c] = acc
            rodrigues_into(pose[3], pose[4], pose[5], rot)
            for m in range(attachments.shape[1]):
                b = attachments[p, m]
                for a in range(3):
                    point = pose[a] + rot[a, 0] * b[0] + rot[a, 1] * b[1] + rot[a, 2] * b[2]
                    for j in range(fit.shape[0]):
                        out[p, j, m, a] += fit[j, s] * point


# -- compiled counterparts, for the kernels of the cycle (numba) ------------------------


@njit(cache=True)
def rodrigues_into(x, y, z, out):
    """:func:`rotation_matrix` of the rotation vector (x, y, z), written into ``out``."""
    angle_sq = x * x + y * y + z * z
    if angle_sq < 1e-16:
        a, b = 1.0 - angle_sq / 6.0, 0.5 - angle_sq / 24.0
    else:
        angle = np.sqrt(angle_sq)
        a, b = np.sin(angle) / angle, (1.0 - np.cos(angle)) / angle_sq
    out[0, 0] = 1.0 - b * (y * y + z * z)
    out[0, 1] = b * x * y - a * z
    out[0, 2] = b * x * z + a * y
    out[1, 0] = b * x * y + a * z
    out[1, 1] = 1.0 - b * (x * x + z * z)
    out[1, 2] = b * y * z - a * x
    out[2, 0] = b * x * z - a * y
    out[2, 1] = b * y * z + a * x
    out[2, 2] = 1.0 - b * (x * x + y * y)


@njit(cache=True)
def geometry_into(position, rot, anchors, attachments, lengths, w):
    """:func:`cable_geometry` and :func:`wrench_matrix` in one pass: cable
    lengths and W (whose first three rows are the pulling directions) at
    (``position``, ``rot``), into the given arrays."""
    for i in range(len(anchors)):
        r0 = rot[0, 0] * attachments[i, 0] + rot[0, 1] * attachments[i, 1] + rot[0, 2] * attachments[i, 2]
        r1 = rot[1, 0] * attachments[i, 0] + rot[1, 1] * attachments[i, 1] + rot[1, 2] * attachments[i, 2]
        r2 = rot[2, 0] * attachments[i, 0] + rot[2, 1] * attachments[i, 1] + rot[2, 2] * attachments[i, 2]
        v0 = anchors[i, 0] - (position[0] + r0)
        v1 = anchors[i, 1] - (position[1] + r1)
        v2 = anchors[i, 2] - (position[2] + r2)
        length = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        u0, u1, u2 = v0 / length, v1 / length, v2 / length
        lengths[i] = length
        w[0, i], w[1, i], w[2, i] = u0, u1, u2
        w[3, i] = r1 * u2 - r2 * u1
        w[4, i] = r2 * u0 - r0 * u2
        w[5, i] = r0 * u1 - r1 * u0


@njit(cache=True)
def rotation_vector_into(rot, out):
    """:func:`rotation_vector` of ``rot``, written into ``out`` (3,)."""
    cos_angle = min(max((rot[0, 0] + rot[1, 1] + rot[2, 2] - 1.0) / 2.0, -1.0), 1.0)
    angle = np.arccos(cos_angle)
    scale = 0.5 if angle < 1e-8 else 0.5 * angle / np.sin(angle)
    out[0] = scale * (rot[2, 1] - rot[1, 2])
    out[1] = scale * (rot[0, 2] - rot[2, 0])
    out[2] = scale * (rot[1, 0] - rot[0, 1])


@njit(cache=True)
def angular_velocity_map_into(r, out):
    """:func:`angular_velocity_map` of the rotation vector ``r``, into ``out`` (3, 3)."""
    angle = np.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    if angle < 1e-6:
        a, b = 0.5, 1.0 / 6.0
    else:
        a, b = (1.0 - np.cos(angle)) / angle**2, (angle - np.sin(angle)) / angle**3
    # I + a K + b K^2, K = skew(r): K^2 = r r^T - |r|^2 I
    sq = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    for i in range(3):
        for j in range(3):
            out[i, j] = b * r[i] * r[j]
        out[i, i] += 1.0 - b * sq
    out[0, 1] -= a * r[2]
    out[0, 2] += a * r[1]
    out[1, 0] += a * r[2]
    out[1, 2] -= a * r[0]
    out[2, 0] -= a * r[1]
    out[2, 1] += a * r[0]

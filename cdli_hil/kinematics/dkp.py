"""Direct kinematic problem: platform pose from measured cable lengths (Fig. 1, DKP).

Levenberg-Marquardt on the length residuals ``rho_measured - rho(pose)`` with the
analytic Jacobian. A small rotation ``d_theta`` (frame axes) and a translation
``d_p`` change cable i's length by ``-u_i . d_p - (r_i x u_i) . d_theta``, so the
Jacobian with respect to that twist is ``-W^T`` (W the wrench matrix), and the
orientation is updated multiplicatively, R <- exp(d_theta) R.

The iteration is one compiled kernel (numba): for eight cables each numpy call
would cost more than its arithmetic, and the cycle solves two platforms every
millisecond at 1 kHz.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .geometry import geometry_into, rodrigues_into, rotation_vector_into

__all__ = ["DkpResult", "solve_dkp"]


@dataclass(frozen=True)
class DkpResult:
    """A DKP solve. ``pose`` is only to be used when ``converged`` is True;
    ``wrench_matrix`` is W at that pose, computed on the way. ``skipped``: too
    few lengths came in this cycle to solve at all."""

    pose: np.ndarray
    wrench_matrix: np.ndarray
    converged: bool
    iterations: int
    residual_rms_m: float
    skipped: bool = False


@njit(cache=True)
def _levenberg_marquardt(lengths, anchors, attachments, start, max_iterations, step_tolerance, pose, w):
    """LM from the pose ``start``; ``pose`` receives the last accepted iterate
    and ``w`` W there. Returns (iterations, cost, last step size)."""
    m = len(lengths)
    position = start[:3].copy()
    rot = np.empty((3, 3))
    rodrigues_into(start[3], start[4], start[5], rot)
    model = np.empty(m)
    new_model = np.empty(m)
    new_w = np.empty((6, m))
    step_rot = np.empty((3, 3))
    new_rot = np.empty((3, 3))
    new_position = np.empty(3)
    normal = np.empty((6, 6))
    gradient = np.empty(6)
    geometry_into(position, rot, anchors, attachments, model, w)
    cost = 0.0
    for i in range(m):
        cost += (lengths[i] - model[i]) ** 2
    damping = 1e-9
    step_size = np.inf
    iteration = 0
    while iteration < max_iterations:
        iteration += 1
        # Normal equations, J = -W^T: (W W^T) step = -W (lengths - model), damped on the diagonal.
        for a in range(6):
            g = 0.0
            for i in range(m):
                g -= w[a, i] * (lengths[i] - model[i])
            gradient[a] = g
            for b in range(a, 6):
                s = 0.0
                for i in range(m):
                    s += w[a, i] * w[b, i]
                normal[a, b] = s
                normal[b, a] = s
        for a in range(6):
            normal[a, a] += damping * normal[a, a]
        step = np.linalg.solve(normal, gradient)
        step_size = 0.0
        for a in range(6):
            step_size = max(step_size, abs(step[a]))
        for a in range(3):
            new_position[a] = position[a] + step[a]
        rodrigues_into(step[3], step[4], step[5], step_rot)
        for a in range(3):
            for b in range(3):
                new_rot[a, b] = step_rot[a, 0] * rot[0, b] + step_rot[a, 1] * rot[1, b] + step_rot[a, 2] * rot[2, b]
        geometry_into(new_position, new_rot, anchors, attachments, new_model, new_w)
        new_cost = 0.0
        for i in range(m):
            new_cost += (lengths[i] - new_model[i]) ** 2
        if new_cost <= cost:
            position[:] = new_position
            rot[:, :] = new_rot
            model[:] = new_model
            w[:, :] = new_w
            cost = new_cost
            damping = max(damping * 0.1, 1e-12)
            if step_size < step_tolerance or cost == 0.0:
                break
        elif step_size < step_tolerance:
            break  # at the round-off floor: the last accepted iterate stands
        else:
            damping *= 10.0
            if damping > 1e6:
                break
    pose[:3] = position
    rotation_vector_into(rot, pose[3:])
    return iteration, cost, step_size


def solve_dkp(
    lengths: np.ndarray,
    anchors: np.ndarray,
    attachments: np.ndarray,
    start: np.ndarray,
    max_iterations: int = 20,
    step_tolerance: float = 1e-12,
    residual_limit_m: float = 1e-4,
) -> DkpResult:
    """Pose whose cable lengths match ``lengths``, warm-started from ``start``.

    Converged means the last step was below ``step_tolerance`` (m and rad), or
    the lengths are matched exactly, and the RMS length residual is below
    ``residual_limit_m``; anything else is
    reported as not converged, with the last iterate for diagnosis only.
    """
    pose, w = np.empty(6), np.empty((6, len(lengths)))
    iteration, cost, step_size = _levenberg_marquardt(
        np.ascontiguousarray(lengths, dtype=float), np.ascontiguousarray(anchors, dtype=float),
        np.ascontiguousarray(attachments, dtype=float), np.ascontiguousarray(start, dtype=float),
        int(max_iterations), float(step_tolerance), pose, w)
    rms = float(np.sqrt(cost / len(lengths)))
    converged = (step_size < step_tolerance or cost == 0.0) and rms < residual_limit_m
    return DkpResult(pose, w, converged, iteration, rms)

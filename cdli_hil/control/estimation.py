"""Pose estimation from DKP poses: pose, velocity, acceleration and jerk.

One filterpy Kalman filter over the six pose coordinates, each a constant-jerk
model (state q, q', q'', q''') driven by white noise on the jerk's derivative.
The derivatives feed the impedance controller (velocity) and, in IETA, the
Taylor extrapolations of eqs (6) and (9) (acceleration for n = 2, jerk for n = 3).

The model is time-invariant, so with a DKP pose every period the covariance
converges to the Riccati fixed point and the gain with it. Once the gain has
stopped changing, a step is the state alone: x <- (I - K H) F x + K z, one
product with a matrix built when the gain settled (filterpy's own
``predict_steadystate``/``update_steadystate`` do the same products but copy the
24 x 24 covariance twice a step; docs/performance.md). A period without
a pose, or skipped periods, return the filter to filterpy's full equations from
the covariance it had, until the gain settles again.
"""

from __future__ import annotations

from math import factorial

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from numba import njit
from scipy.linalg import block_diag

ORDER = 3  # highest derivative estimated (jerk)
GAIN_SETTLED_RTOL = 1e-12  # relative change of the gain below which it counts as converged


class PoseEstimator:
    """Kalman filter over [x, y, z, rx, ry, rz] with 4 derivatives each."""

    def __init__(self, dt: float, initial_pose: np.ndarray, jerk_noise_translation: float,
                 jerk_noise_rotation: float, measurement_std_m: float, measurement_std_rad: float):
        n = ORDER + 1
        kf = KalmanFilter(dim_x=6 * n, dim_z=6)
        # Taylor transition of one coordinate: q_i(t+dt) = sum_j q_j dt^(j-i)/(j-i)!
        step = np.array([[dt ** (j - i) / factorial(j - i) if j >= i else 0.0 for j in range(n)] for i in range(n)])
        kf.F = block_diag(*[step] * 6)
        kf.H = np.zeros((6, 6 * n))
        kf.H[np.arange(6), np.arange(6) * n] = 1.0
        kf.Q = block_diag(
            Q_discrete_white_noise(n, dt=dt, var=jerk_noise_translation, block_size=3),
            Q_discrete_white_noise(n, dt=dt, var=jerk_noise_rotation, block_size=3),
        )
        kf.R = np.diag([measurement_std_m**2] * 3 + [measurement_std_rad**2] * 3)
        self._kf = kf
        self._order = n
        self.restart(initial_pose)

    def restart(self, pose: np.ndarray) -> None:
        """Start afresh at rest at ``pose``, as a filter built there would: the
        state and its covariance anew, the settled gain forgotten (F, Q, R,
        which building them costs milliseconds, stay)."""
        kf, n = self._kf, self._order
        kf.x = np.zeros((6 * n, 1))
        kf.x[np.arange(6) * n, 0] = pose
        kf.P = np.diag(np.tile([1e-6, 1e-4, 1e-2, 1.0], 6))
        self._steady: tuple[np.ndarray, np.ndarray] | None = None  # ((I - K H) F, K) once the gain settled
        self._last_gain: np.ndarray | None = None

    def step(self, measured_pose: np.ndarray | None, periods: int = 1) -> np.ndarray:
        """Advance ``periods`` periods (more than one after skipped cycles) and
        fuse a DKP pose (None: predict only).

        Returns the estimate as rows: pose, velocity, acceleration, jerk (4, 6).
        """
        kf = self._kf
        if self._steady is not None and periods == 1 and measured_pose is not None:
            transition, gain = self._steady
            estimate = np.empty((self._order, 6))
            _steady_step(transition, gain, kf.x, np.ascontiguousarray(measured_pose, dtype=float), estimate)
            return estimate
        self._steady = None
        for _ in range(periods):
            kf.predict()
        if measured_pose is None:
            self._last_gain = None  # the covariance grew: the gain must settle anew
        else:
            kf.update(measured_pose)
            last, self._last_gain = self._last_gain, kf.K.copy()
            if last is not None and np.allclose(kf.K, last, rtol=GAIN_SETTLED_RTOL, atol=0.0):
                self._steady = ((np.eye(len(kf.x)) - kf.K @ kf.H) @ kf.F, kf.K.copy())
        return self.derivatives

    def warm_up(self) -> None:
        """Load the settled step's kernel now, on scratch arrays: it first runs
        some cycles in, when the gain has settled, and a cache load there (4 ms
        seen) would overrun a real-time cycle."""
        size = len(self._kf.x)
        _steady_step(np.eye(size), np.zeros((size, 6)), self._kf.x.copy(), np.zeros(6), np.empty((self._order, 6)))

    @property
    def derivatives(self) -> np.ndarray:
        """The current estimate: rows pose, velocity, acceleration, jerk (4, 6)."""
        return self._kf.x[:, 0].reshape(6, self._order).T.copy()


@njit(cache=True)
def _steady_step(transition, gain, x, pose, estimate):
    """x <- (I - K H) F x + K z in place (``x`` (6 (n+1), 1), coordinate-major),
    and its rows pose, velocity, ... into ``estimate`` (n+1, 6)."""
    size, order = x.shape[0], estimate.shape[0]
    new = np.empty(size)
    for i in range(size):
        acc = 0.0
        for j in range(size):
            acc += transition[i, j] * x[j, 0]
        for a in range(len(pose)):
            acc += gain[i, a] * pose[a]
        new[i] = acc
    for i in range(size):
        x[i, 0] = new[i]
        estimate[i % order, i // order] = new[i]

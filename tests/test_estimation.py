"""The pose estimator: its steady-state shortcut must not change the estimate."""

from __future__ import annotations

from math import factorial

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from scipy.linalg import block_diag

from cdli_hil.control.estimation import ORDER, PoseEstimator


def _estimator(config) -> PoseEstimator:
    e = config.estimator
    return PoseEstimator(config.control.period_s, config.platforms[0].home, e.jerk_noise_translation,
                         e.jerk_noise_rotation, e.measurement_std_m, e.measurement_std_rad)


def _full_filter(config) -> KalmanFilter:
    """The estimator's model as filterpy's full equations run it (estimation.py): per coordinate
    the constant-jerk Taylor transition, white noise on the jerk's derivative, the pose measured;
    at rest at home, the pose's variance 1e-6 and each derivative's 100 times the one below."""
    e, dt, n = config.estimator, config.control.period_s, ORDER + 1
    kf = KalmanFilter(dim_x=6 * n, dim_z=6)
    kf.F = block_diag(*[np.array([[dt ** (j - i) / factorial(j - i) if j >= i else 0.0 for j in range(n)]
                                  for i in range(n)])] * 6)
    kf.H = np.zeros((6, 6 * n))
    kf.H[np.arange(6), np.arange(6) * n] = 1.0
    kf.Q = block_diag(Q_discrete_white_noise(n, dt=dt, var=e.jerk_noise_translation, block_size=3),
                      Q_discrete_white_noise(n, dt=dt, var=e.jerk_noise_rotation, block_size=3))
    kf.R = np.diag([e.measurement_std_m**2] * 3 + [e.measurement_std_rad**2] * 3)
    kf.x = np.zeros((6 * n, 1))
    kf.x[np.arange(6) * n, 0] = config.platforms[0].home
    kf.P = np.diag(np.tile([1e-6, 1e-4, 1e-2, 1.0], 6))
    return kf


@pytest.fixture
def predicts(monkeypatch) -> list[KalmanFilter]:
    """The filters filterpy's predict ran on, call by call: the estimator's shortcut runs none."""
    calls, predict = [], KalmanFilter.predict

    def counted(kf, *args, **kwargs):
        calls.append(kf)
        return predict(kf, *args, **kwargs)

    monkeypatch.setattr(KalmanFilter, "predict", counted)
    return calls


def test_steady_state_steps_match_the_full_equations(config, predicts):
    """A walking pose with noise, a lost pose at 300 and two skipped periods at
    500: the shortcut takes over after the gain settles (filterpy's equations
    no longer run) and gives it up at the gaps, and the estimate stays that of
    the full Kalman equations."""
    rng = np.random.default_rng(3)
    home = config.platforms[0].home
    fast, full = _estimator(config), _full_filter(config)
    full_equations = []  # the cycles in which the estimator ran filterpy's equations
    for k in range(800):
        t = k * config.control.period_s
        pose = home + np.array([0.1 * np.sin(2 * t), 0.02 * np.cos(3 * t), 0.05 * np.sin(t), 0.05 * np.sin(t), 0.0, 0.0])
        pose = None if k == 300 else pose + rng.normal(0.0, 1e-5, 6)
        periods = 3 if k == 500 else 1
        before = len(predicts)
        got = fast.step(pose, periods)
        if len(predicts) > before:
            full_equations.append(k)
        for _ in range(periods):
            full.predict()
        if pose is not None:
            full.update(pose)
        want = full.x[:, 0].reshape(6, ORDER + 1).T
        scale = np.abs(want).max(axis=1, keepdims=True)
        assert np.all(np.abs(got - want) <= 1e-9 * scale), f"cycle {k}: {np.abs(got - want).max():.3e}"
    assert {300, 301, 500, 501} <= set(full_equations), "the gaps must return the filter to the full equations"
    assert len(full_equations) < 100  # the shortcut did run


def test_a_restarted_filter_steps_as_one_built_at_its_pose(config, predicts):
    """Restarted at a pose after 300 settled steps elsewhere, the filter gives,
    step for step and to the bit, what a filter built at that pose gives: the
    settled gain forgotten, its first step is filterpy's full equations."""
    e, dt = config.estimator, config.control.period_s
    start = config.platforms[0].home + np.array([0.03, -0.01, 0.02, 0.01, 0.0, -0.02])
    used = _estimator(config)
    for k in range(300):
        used.step(config.platforms[0].home + 1e-4 * np.sin(k * dt))
    settled = len(predicts)
    used.step(config.platforms[0].home)
    assert len(predicts) == settled  # the shortcut
    used.restart(start)
    fresh = PoseEstimator(dt, start, e.jerk_noise_translation, e.jerk_noise_rotation, e.measurement_std_m,
                          e.measurement_std_rad)
    for k in range(200):
        pose = start + np.array([0.01, 0.0, 0.005, 0.0, 0.002, 0.0]) * np.sin(3 * k * dt)
        before = len(predicts)
        np.testing.assert_array_equal(used.step(pose), fresh.step(pose))
        if k == 0:
            assert len(predicts) == before + 2  # both ran filterpy's predict: the restart forgot the gain

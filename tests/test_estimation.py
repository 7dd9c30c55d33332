"""The pose estimator: its steady-state shortcut must not change the estimate."""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from cdli_hil.control.estimation import PoseEstimator


def _estimator(config) -> PoseEstimator:
    e = config.estimator
    return PoseEstimator(config.control.period_s, config.platforms[0].home, e.jerk_noise_translation,
                         e.jerk_noise_rotation, e.measurement_std_m, e.measurement_std_rad)


def _full_equations(est: PoseEstimator, pose, periods: int) -> np.ndarray:
    """The same filter stepped by filterpy's full predict/update only."""
    kf: KalmanFilter = est.kalman_filter
    for _ in range(periods):
        kf.predict()
    if pose is not None:
        kf.update(pose)
    return est.derivatives


def test_steady_state_steps_match_the_full_equations(config):
    """A walking pose with noise, a lost pose at 300 and two skipped periods at
    500: the shortcut takes over after the gain settles and gives it up at the
    gaps, and the estimate stays that of the full Kalman equations."""
    rng = np.random.default_rng(3)
    home = config.platforms[0].home
    fast, full = _estimator(config), _estimator(config)
    steady_cycles = 0
    for k in range(800):
        t = k * config.control.period_s
        pose = home + np.array([0.1 * np.sin(2 * t), 0.02 * np.cos(3 * t), 0.05 * np.sin(t), 0.05 * np.sin(t), 0.0, 0.0])
        pose = None if k == 300 else pose + rng.normal(0.0, 1e-5, 6)
        periods = 3 if k == 500 else 1
        steady_cycles += fast.steady_state
        got = fast.step(pose, periods)
        want = _full_equations(full, pose, periods)
        scale = np.abs(want).max(axis=1, keepdims=True)
        assert np.all(np.abs(got - want) <= 1e-9 * scale), f"cycle {k}: {np.abs(got - want).max():.3e}"
        if k in (301, 501):
            assert not fast.steady_state, f"cycle {k}: the gap must return the filter to the full equations"
    assert steady_cycles > 700  # the shortcut did run


def test_a_restarted_filter_steps_as_one_built_at_its_pose(config):
    """Restarted at a pose after 300 settled steps elsewhere, the filter gives,
    step for step and to the bit, what a filter built at that pose gives."""
    e, dt = config.estimator, config.control.period_s
    start = config.platforms[0].home + np.array([0.03, -0.01, 0.02, 0.01, 0.0, -0.02])
    used = _estimator(config)
    for k in range(300):
        used.step(config.platforms[0].home + 1e-4 * np.sin(k * dt))
    assert used.steady_state
    used.restart(start)
    fresh = PoseEstimator(dt, start, e.jerk_noise_translation, e.jerk_noise_rotation, e.measurement_std_m,
                          e.measurement_std_rad)
    assert not used.steady_state
    for k in range(200):
        pose = start + np.array([0.01, 0.0, 0.005, 0.0, 0.002, 0.0]) * np.sin(3 * k * dt)
        np.testing.assert_array_equal(used.step(pose), fresh.step(pose))

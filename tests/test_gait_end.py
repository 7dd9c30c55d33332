"""The desired gait ends as it starts: the amplitude ramp mirrored over the
trial's last ``ramp_s``, so the pose arrives at home at rest (velocity,
acceleration and jerk zero) exactly at ``trial.duration_s`` and stays there;
the simulated walker's load dies out with it."""

from __future__ import annotations

import numpy as np
import pytest

from cdli_hil.control.gait import GaitTrajectory
from cdli_hil.harness.walker import Walker

ORDER = 3  # pose, velocity, acceleration, jerk


def _at_home_at_rest(gait: GaitTrajectory, t: float) -> None:
    d = gait.derivatives(t, ORDER)
    np.testing.assert_allclose(d[0], gait.home, rtol=0, atol=1e-15, err_msg=f"pose at t={t}")
    np.testing.assert_allclose(d[1:], 0.0, rtol=0, atol=1e-15, err_msg=f"derivatives at t={t}")


@pytest.mark.parametrize("duration_s", [10.0, 3.0, 1.2, 0.4])
@pytest.mark.parametrize("index", [0, 1], ids=["left", "right"])
def test_the_gait_ends_at_home_at_rest_and_stays_there(config, index, duration_s):
    config = config.with_duration(duration_s)
    gait = GaitTrajectory.of_platform(config, index)
    _at_home_at_rest(gait, duration_s)
    for after in (0.01, 0.37, 5.0):
        _at_home_at_rest(gait, duration_s + after)
    # A run started away from home ends at home too: the start offset fades with the rising ramp only.
    started = gait.starting_at(gait.home + np.array([0.03, -0.02, 0.01, 0.02, 0.0, -0.01]))
    _at_home_at_rest(started, duration_s)
    if duration_s >= 2 * config.gait.ramp_s:
        # It really walked in between: full amplitude from the rising ramp's end to the falling one's start.
        assert gait.amplitude(config.gait.ramp_s) == gait.amplitude(duration_s - config.gait.ramp_s) == 1.0
        assert np.linalg.norm(gait.derivatives(duration_s / 2, 1)[1, :3]) > 0.1  # m/s


@pytest.mark.parametrize("index", [0, 1], ids=["left", "right"])
def test_the_end_ramp_is_smooth_to_the_jerk(config, index):
    """Position to jerk continuous where the falling ramp begins and at the
    trial's end, each derivative the finite difference of the one before
    inside the ramp."""
    config = config.with_duration(3.0)
    gait = GaitTrajectory.of_platform(config, index)
    begin, end = config.trial.duration_s - config.gait.ramp_s, config.trial.duration_s
    eps = 1e-9
    for t in (begin, end):
        before, after = gait.derivatives(t - eps, ORDER), gait.derivatives(t + eps, ORDER)
        for j in range(ORDER + 1):
            scale = max(1.0, float(np.max(np.abs(gait.derivatives(t, ORDER)[j]))))
            np.testing.assert_allclose(before[j], after[j], rtol=0, atol=1e-6 * scale, err_msg=f"t={t} row {j}")
    h = 1e-5
    for t in np.linspace(begin, end, 9)[1:-1]:
        d, plus, minus = (gait.derivatives(x, ORDER) for x in (t, t + h, t - h))
        for j in range(ORDER):
            scale = max(1.0, float(np.max(np.abs(d[j + 1]))))
            np.testing.assert_allclose((plus[j] - minus[j]) / (2 * h), d[j + 1], rtol=0, atol=1e-6 * scale,
                                       err_msg=f"t={t} row {j + 1}")


def test_a_trial_shorter_than_two_ramps_overlaps_them_and_still_ends_at_rest(config):
    """1.2 s with 1 s ramps: the amplitude is the product of the two, peaking
    below 1 at mid-trial; at rest at both ends, smooth in between."""
    config = config.with_duration(1.2)
    gait = GaitTrajectory.of_platform(config, 0)
    assert config.gait.ramp_s == 1.0
    _at_home_at_rest(gait, 0.0)
    _at_home_at_rest(gait, 1.2)
    times = np.linspace(0.0, 1.2, 121)
    amplitude = gait.amplitude(times)
    assert 0.5 < amplitude.max() == gait.amplitude(0.6) < 1.0
    np.testing.assert_allclose(amplitude, amplitude[::-1], rtol=0, atol=1e-12)
    h = 1e-5
    for t in times[1:-1:10]:
        d, plus, minus = (gait.derivatives(x, ORDER) for x in (t, t + h, t - h))
        for j in range(ORDER):
            scale = max(1.0, float(np.max(np.abs(d[j + 1]))))
            np.testing.assert_allclose((plus[j] - minus[j]) / (2 * h), d[j + 1], rtol=0, atol=1e-6 * scale)


def test_the_walker_steps_off_with_the_end_ramp(config):
    """The simulated walker's load follows the gait's amplitude: full in
    mid-trial, falling over the last ramp, nothing from the trial's end on."""
    config = config.with_duration(3.0)
    walker = Walker(GaitTrajectory.of_platform(config, 0))
    times = np.arange(0.0, 4.0, 1e-3)
    force, _ = walker.foot_load(times)
    magnitude = np.linalg.norm(force, axis=1)
    assert magnitude[(times > 1.0) & (times < 2.0)].max() > 500.0  # N: the walker's weight and more in stance
    assert magnitude[times >= 3.0].max() == 0.0
    assert magnitude[(times > 2.9) & (times < 3.0)].max() < 0.01 * magnitude.max()

"""The prescribed gait's stride-to-stride variability (``[walker] variability``)
and IETA's learned predictor, "stride", which must learn the gait from the
poses already walked alone: scored against the gait's own truth, and a trial."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cdli_hil.control.gait import GaitTrajectory
from cdli_hil.harness.simulate import simulate
from cdli_hil.interference.predictors import METHODS, Cables, IetaStage
from cdli_hil.runtime.exitcode import ExitCode

VARIABILITY = 0.03  # healthy adults' stride-time variation, about 2-3 %


def _varied(config, variability=VARIABILITY, seed=5, duration_s=None):
    config = replace(config, gait=replace(config.gait, variability=variability, seed=seed))
    return config if duration_s is None else config.with_duration(duration_s)


def _lift_offs(gait: GaitTrajectory, duration_s: float, rate_hz: float = 1000.0) -> np.ndarray:
    """The times the foot leaves the platform's stance height (z rising through its stance level + 1 cm)."""
    times = np.arange(0.0, duration_s, 1.0 / rate_hz)
    z = gait.poses(times)[:, 2] - gait.home[2]
    level = np.median(z) + 0.01  # the stance, most of the stride, sits at the median
    return times[1:][(z[:-1] < level) & (z[1:] >= level)]


def test_no_variability_is_the_periodic_gait_and_a_seed_reproduces_its_strides(config):
    assert config.gait.variability == 0.0  # the default trial's gait: its log is unchanged
    periodic = GaitTrajectory.of_platform(config, 0)
    assert periodic.variation.shape[0] == 0
    duration = 60.0
    strides = {}
    for seed in (5, 5, 6):
        gait = GaitTrajectory.of_platform(_varied(config, seed=seed, duration_s=duration), 0)
        strides.setdefault(seed, []).append(np.diff(_lift_offs(gait, duration))[2:-2])  # off the ramps
    nominal = config.gait.stride_s
    periodic = GaitTrajectory.of_platform(config.with_duration(duration), 0)
    np.testing.assert_allclose(np.diff(_lift_offs(periodic, duration))[2:-2], nominal, atol=2e-3)
    same, other = strides[5], strides[6][0]
    np.testing.assert_array_equal(same[0], same[1])  # the same seed, the same strides
    assert not np.allclose(same[0][:len(other)], other[:len(same[0])], atol=2e-3)
    # The stride time varies by about the coefficient asked for, about the nominal stride.
    cv = np.std(same[0]) / nominal
    assert 0.5 * VARIABILITY < cv < 2.0 * VARIABILITY
    assert abs(np.mean(same[0]) - nominal) < 0.02 * nominal


def test_the_varied_gait_is_smooth_to_the_jerk(config):
    """Its derivatives are those of its poses (central differences), as the impedance law needs them."""
    gait = GaitTrajectory.of_platform(_varied(config, variability=0.1), 1)
    h = 1e-4
    for t in np.linspace(1.5, 8.5, 23):
        d = gait.derivatives(t, 3)
        ahead, back = gait.derivatives(t + h, 3), gait.derivatives(t - h, 3)
        for j in range(3):
            scale = max(1.0, float(np.abs(d[j + 1]).max()))
            np.testing.assert_allclose((ahead[j] - back[j]) / (2 * h), d[j + 1], atol=2e-4 * scale)
        np.testing.assert_allclose(d[0], gait.poses(np.array([t]))[0], atol=1e-12)


def _walk(config, until_s: float, every_s: float = 0.05):
    """The stage fed the varied gait's truth each cycle (pose and derivatives,
    as the estimator gives them) up to ``until_s``; at every ``every_s`` the
    learned predictor's and the quartic's poses over the horizon (eq. 14)
    against the gait's, and whether the learned one fell back."""
    cables = Cables.of(config)
    stage = IetaStage(config, cables, 3)
    stride, quartic = (stage.predictors[METHODS.index(m)] for m in ("stride", "quartic"))
    gaits = [GaitTrajectory.of_platform(config, p) for p in range(2)]
    fe, horizon = config.control.rate_hz, config.horizon_steps
    pairs = np.arange(len(cables.pairs), dtype=np.int64)
    out = []
    for k in range(int(until_s * fe)):
        t = k / fe
        estimates = np.array([g.derivatives(t, 3) for g in gaits])
        stage.observe(estimates)
        if k % round(every_s * fe):
            continue
        approach = stage.approach(np.zeros(len(pairs)), estimates, None)
        learned = stride.steps(approach, pairs)
        fell_back = bool(np.array_equal(learned, quartic.steps(approach, pairs), equal_nan=True))
        truth = np.array([g.poses(np.array([t + horizon / fe]))[0] for g in gaits])
        errors = [[np.linalg.norm(pr.pose(estimates[p], None, horizon)[:3] - truth[p, :3]) for p in range(2)]
                  for pr in (stride, quartic)]
        out.append((t, fell_back, np.max(errors[0]), np.max(errors[1])))
    return out


def test_the_learned_predictor_falls_back_to_the_quartic_until_it_has_strides_to_learn_from(config):
    walked = _walk(_varied(config), until_s=2.5)
    stride_s = config.gait.stride_s
    early = [w for w in walked if w[0] < stride_s]  # not one stride behind it yet
    assert early and all(fell_back for _, fell_back, _, _ in early)
    assert all(e_stride == e_quartic for _, _, e_stride, e_quartic in early)  # eq. (14) too


def test_the_learned_predictor_predicts_a_varied_gait_better_than_the_quartic_after_a_few_strides(config):
    ramp = config.gait.ramp_s
    walked = _walk(_varied(config), until_s=config.trial.duration_s - ramp)  # the walk, not its ending
    later = [w for w in walked if w[0] > ramp + 3 * config.gait.stride_s]
    learned = [w for w in later if not w[1]]
    assert len(learned) > 0.5 * len(later)  # it has learned the gait: mostly its own predictions
    stride_error = np.array([w[2] for w in learned])
    quartic_error = np.array([w[3] for w in learned])
    # At the horizon (0.2 s: the swing's fastest), against the gait's own truth.
    assert np.median(stride_error) < 0.5 * np.median(quartic_error)
    assert np.percentile(stride_error, 90) < np.percentile(quartic_error, 90)


def test_the_present_state_corrects_a_learned_contact_the_quartic_sees_nearer(config):
    """Within the quartic's reach (the paper: best below 7 steps) the present state
    corrects the strides: where the quartic sees a pair's contact nearer than the
    strides do, its contact is taken; beyond that reach, or where the strides see it
    nearer, the strides' own. A stride aligned a few steps off its phase (the
    campaign's misses: 6 steps late) otherwise commits too late to unload the cable."""
    config = _varied(config)
    cables = Cables.of(config)
    stage = IetaStage(config, cables, 3)
    stride, quartic = (stage.predictors[METHODS.index(m)] for m in ("stride", "quartic"))
    reach = stride.present_steps
    assert reach == pytest.approx(0.07 * config.control.rate_hz)
    gaits = [GaitTrajectory.of_platform(config, p) for p in range(2)]
    pairs = np.arange(len(cables.pairs), dtype=np.int64)
    corrected = kept = 0
    for k in range(int((config.trial.duration_s - config.gait.ramp_s) * config.control.rate_hz)):
        estimates = np.array([g.derivatives(k / config.control.rate_hz, 3) for g in gaits])
        stage.observe(estimates)
        approach = stage.approach(np.zeros(len(pairs)), estimates, None)
        answer, present = stride.steps(approach, pairs), quartic.steps(approach, pairs)
        stride.present_steps = 0.0  # the strides' own contacts, uncorrected
        own = stride.steps(approach, pairs)
        stride.present_steps = reach
        if np.array_equal(own, present, equal_nan=True):
            continue  # not learned yet: the quartic itself
        near = present < np.minimum(reach, own)
        np.testing.assert_array_equal(answer[near], present[near])
        np.testing.assert_array_equal(answer[~near], own[~near])
        corrected += int(near.sum())
        kept += int((np.isfinite(own) & ~near).sum())
    assert corrected > 0 and kept > corrected  # both happen; mostly the strides' own


@pytest.mark.parametrize("variability", [0.0, VARIABILITY])
def test_a_trial_with_the_learned_predictor_ends_ok(config, tmp_path, variability):
    chosen = replace(_varied(config, variability, seed=11),
                     interference=replace(config.interference, ieta_method="stride"))
    outcome = simulate(chosen, tmp_path / "run", show_progress=False)
    assert outcome.exit_code == ExitCode.OK and outcome.summary["safety_state"] == "ok"


def _load_ends(gait: GaitTrajectory, duration_s: float, rate_hz: float = 1000.0) -> np.ndarray:
    """The times the simulator's walker takes its load off the platform (the end of each stance)."""
    from cdli_hil.harness.walker import Walker

    times = np.arange(0.0, duration_s, 1.0 / rate_hz)
    loaded = np.abs(Walker(gait).foot_load(times)[0][:, 2]) > 0.0
    return times[1:][loaded[:-1] & ~loaded[1:]]


def test_the_walkers_load_keeps_to_the_varied_strides(config):
    """The simulator's walker lifts its load off as the varied gait lifts the foot, stride
    by stride, as it does on the periodic gait (within 25 ms: the lift-off is seen where the
    foot rises through 1 cm, which a stride's own duration and height move). A load on the
    nominal phase leads or lags a varied stride by its timing offset: up to 75 ms at 6 %."""
    duration = 30.0

    def offsets(gait):
        lift, end = _lift_offs(gait, duration), _load_ends(gait, duration)
        return np.array([end[np.argmin(np.abs(end - t))] - t for t in lift[2:-2]])  # off the ramps

    periodic = offsets(GaitTrajectory.of_platform(config.with_duration(duration), 0))
    varied = offsets(GaitTrajectory.of_platform(_varied(config, variability=0.06, duration_s=duration), 0))
    assert np.ptp(periodic) <= 2e-3
    assert np.abs(varied - np.median(periodic)).max() < 0.025

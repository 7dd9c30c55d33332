"""The common-mode plausibility checks on the prototype's own physics: a
platform's DKP pose must move as the measured tensions and foot wrench make
the rigid body move, and a wrench sensor reading noise never repeats itself
exactly while the platform moves."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
from prototype_io import read_sensors, set_setpoints

from cdli_hil.cycle.data import CycleInputs
from cdli_hil.drivers.names import DbcNames
from cdli_hil.safety.plausibility import Plausibility
from firmware_sim.prototype import Prototype


def _inputs(k, sample, wrench=None, missing=()):
    return CycleInputs(cycle=k, lengths=sample.lengths, lengths_fresh=np.ones((2, 8), bool), tensions=sample.tensions,
                       brakes=sample.brakes, winch_faults=np.zeros((2, 8), bool),
                       foot_wrench=sample.foot_wrench if wrench is None else wrench,
                       wrench_saturated=sample.saturated, true_poses=sample.true_poses, missing=missing, rejected=0)


def _update(poses):
    return SimpleNamespace(platforms=[SimpleNamespace(dkp=SimpleNamespace(converged=True, skipped=False, pose=pose))
                                      for pose in poses])


def _moving_prototype(config):
    """Both platforms on 200 N a cable, not in equilibrium: they move, the
    tension loops and the walker's load acting. They tumble, and their cables
    would touch under 200 N and fold (firmware_sim.physics): cables that pass
    through each other (no radius) keep the rigid body of straight cables the
    check predicts."""
    proto = Prototype(dataclasses.replace(config, firmware=dataclasses.replace(config.firmware, cable_radius_m=0.0)))
    set_setpoints(proto, 200.0 + 15.0 * np.arange(8))
    return proto


def _run(config, cycles, pose_of=lambda k, sample: sample.true_poses, wrench_of=lambda k, sample: None, missing=(),
         braked=False):
    """Judge ``cycles`` cycles of the prototype with the DKP poses ``pose_of``
    gives (``braked``: hanging on its locked cables); returns the first finding
    and its cycle, and the largest error."""
    proto, check = _moving_prototype(config), Plausibility(config, DbcNames.load(config))
    if braked:
        proto.engage_brakes()
    largest = 0.0
    for k in range(cycles):
        if k:
            proto.advance(config.control.period_s)
        sample = read_sensors(proto)
        found = check.judge(_inputs(k, sample, wrench_of(k, sample), missing), _update(pose_of(k, sample)), None)
        largest = max(largest, check.last_errors.max())
        if found is not None:
            return k, found, largest
    return None, None, largest


def test_true_poses_agree_with_the_dynamics(config):
    _, found, largest = _run(config, 80)
    assert found is None and largest < config.safety.pose_prediction_limit_m / 4


def test_a_frozen_pose_disagrees_with_the_dynamics_within_3_cycles(config):
    """All eight encoders frozen: DKP converges on the pose of cycle 40 while
    the platform moves on."""
    frozen = {}

    def pose_of(k, sample):
        poses = sample.true_poses.copy()
        if k >= 40:
            poses[0] = frozen.setdefault(0, poses[0])
        return poses

    k, found, _ = _run(config, 80, pose_of)
    assert found is not None and found[0] == "pose_implausible" and "platform L" in found[1]
    assert 40 <= k <= 43


def test_a_bit_frozen_wrench_reading_is_caught_while_the_platform_moves(config):
    frozen = {}

    def wrench_of(k, sample):
        wrench = sample.foot_wrench.copy()
        if k >= 40:
            wrench[1] = frozen.setdefault(1, wrench[1])
        return wrench

    k, found, _ = _run(config, 80, wrench_of=wrench_of)
    assert found is not None and found[0] == "wrench_frozen" and "FTS_R" in found[1] and "platform R" in found[1]
    assert k == 40 + config.safety.wrench_frozen_cycles - 1


@pytest.mark.parametrize("case", ["at rest", "held, not received"])
def test_a_repeated_wrench_reading_is_no_fault_at_rest_or_when_held(config, case):
    """The same reading again is no frozen sensor when the platform stands
    still (the reading need not change), nor when its frame did not come (the
    rig holds the last one)."""
    frozen = {}

    def wrench_of(k, sample):
        wrench = sample.foot_wrench.copy()
        wrench[1] = frozen.setdefault(1, wrench[1])
        return wrench

    if case == "at rest":
        _, found, _ = _run(config, 30, wrench_of=wrench_of, braked=True)
    else:
        _, found, _ = _run(config, 30, wrench_of=wrench_of, missing=("FTS_R_FORCE", "FTS_R_TORQUE"))
    assert found is None


@pytest.mark.parametrize("key, value, words", [("pose_prediction_limit_m", "0.0", "must be > 0"),
                                               ("wrench_frozen_cycles", "1", "must be >= 2")])
def test_the_checks_limits_are_validated(config_file, key, value, words):
    from cdli_hil.config import ConfigError, load_config

    with pytest.raises(ConfigError, match=rf"\[safety.{key}\] {words}"):
        load_config(config_file(**{key: value}))

"""The watchdog's judgement of the controller's computation."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from cdli_hil.safety.watchdog import Reason, Watchdog


def _update(config, otd_solved=(True, True), fault_kind=None):
    platforms = [SimpleNamespace(dkp=SimpleNamespace(converged=True, skipped=False, iterations=2, residual_rms_m=0.0,
                                                     pose=pc.home),
                                 otd=SimpleNamespace(solved=s, status="OSQP_SOLVED" if s else "OSQP_MAX_ITER_REACHED"),
                                 setpoints=np.full(8, 100.0))
                 for s, pc in zip(otd_solved, config.platforms)]
    management = SimpleNamespace(fault_kind=fault_kind, fault=None if fault_kind is None else "L2-L6",
                                 folded=np.full((len(config.platforms), 8), np.nan))  # no cable released
    return SimpleNamespace(platforms=platforms, management=management)


def test_a_failed_tension_solve_is_bridged_and_a_run_of_them_trips(config):
    dog = Watchdog(config)
    limit = dog.config.safety.otd_failures_trip
    for k in range(limit - 1):
        assert dog.judge_update(k, _update(config, (True, False))) is None
    assert dog.judge_update(limit, _update(config, (True, True))) is None  # a success resets the count
    for k in range(limit - 1):
        assert dog.judge_update(10 + k, _update(config, (True, False))) is None
    trip = dog.judge_update(20, _update(config, (True, False)))
    assert trip is not None and trip.reason == Reason.OTD_INFEASIBLE and "platform R" in trip.detail
    assert dog.judge_update(21, _update(config)) is trip  # latched


def test_uid_and_a_posteriori_trip_at_once(config):
    for kind, reason in (("uid", Reason.UID), ("a_posteriori", Reason.A_POSTERIORI_INTERFERENCE)):
        dog = Watchdog(config)
        trip = dog.judge_update(5, _update(config, fault_kind=kind))
        assert trip.reason == reason and trip.cycle == 5


def _inputs(saturated=False):
    from cdli_hil.cycle.data import CycleInputs

    return CycleInputs(cycle=7, lengths=np.ones((2, 8)), lengths_fresh=np.ones((2, 8), bool),
                       tensions=np.full((2, 8), 100.0), brakes=np.zeros((2, 8), bool),
                       winch_faults=np.zeros((2, 8), bool), foot_wrench=np.zeros((2, 6)),
                       wrench_saturated=np.array([saturated, False]), true_poses=np.full((2, 6), np.nan),
                       missing=(), rejected=0)


def test_the_safe_state_is_latched_until_a_reset_that_is_refused_while_the_cause_persists(config):
    from cdli_hil.safety.watchdog import ResetRefused

    dog = Watchdog(config)
    trip = dog.judge_inputs(_inputs(saturated=True))
    assert trip.reason == Reason.WRENCH_SATURATED
    assert dog.judge_inputs(_inputs()) is trip  # latched: a good cycle does not clear it
    with pytest.raises(ResetRefused, match="wrench_saturated"):
        dog.reset(_inputs(saturated=True))
    assert dog.trip is trip
    dog.reset(_inputs())
    assert dog.trip is None and dog.state == "ok"


def test_a_held_tension_is_not_judged_against_a_moving_setpoint(config):
    """A winch frame lost or stale: its last tension, held, is the missing
    frames' to judge; fresh frames far from the setpoint trip after the
    configured cycles, and a held cycle in between neither counts nor clears."""
    dog = Watchdog(config)
    assert dog.judge_update(0, _update(config)) is None  # setpoints 100 N everywhere
    far = np.full((2, 8), 100.0)
    far[1, 0] = 300.0
    held = np.ones((2, 8), bool)
    held[1, 0] = False
    cycles = dog.config.safety.tension_deviation_cycles
    for _ in range(cycles + 1):
        assert dog.judge_inputs(replace(_inputs(), tensions=far, lengths_fresh=held)) is None
    for _ in range(cycles - 1):
        assert dog.judge_inputs(replace(_inputs(), tensions=far)) is None
    assert dog.judge_inputs(replace(_inputs(), tensions=far, lengths_fresh=held)) is None
    trip = dog.judge_inputs(replace(_inputs(), tensions=far))
    assert trip is not None and trip.reason == Reason.TENSION_DEVIATION and "R1" in trip.detail


def _moving(config, x, skipped=False):
    """Both platforms' update with the left one's DKP at ``x`` m along x from home
    (or skipped: too few lengths, its last pose held)."""
    update = _update(config)
    pose = config.platforms[0].home + np.array([x, 0, 0, 0, 0, 0])
    update.platforms[0].dkp = SimpleNamespace(converged=not skipped, skipped=skipped, iterations=0 if skipped else 2,
                                              residual_rms_m=float("nan") if skipped else 0.0, pose=pose)
    return update


def test_a_pose_after_a_skipped_dkp_is_judged_against_the_time_since_the_last_converged_one(config):
    """At 4 m/s (within the 6 m/s limit) a DKP skipped for a cycle (two winch frames
    lost) holds the pose of the cycle before: the next pose has moved two
    periods' worth, which is no jump; a real jump after the gap still trips."""
    dog = Watchdog(config)
    step = 4.0 * config.control.period_s
    assert dog.judge_update(0, _moving(config, 0.0)) is None
    assert dog.judge_update(1, _moving(config, 0.0, skipped=True)) is None  # the held pose of cycle 0
    assert dog.judge_update(2, _moving(config, 2 * step)) is None
    assert dog.judge_update(3, _moving(config, 3 * step)) is None
    trip = dog.judge_update(4, _moving(config, 3 * step + 0.07))
    assert trip is not None and trip.reason == Reason.DKP_JUMP and "in 1 cycle(s)" in trip.detail


def test_every_node_silent_trips_on_the_missing_frames_not_on_a_held_reading(config):
    """Every frame missing (every node silent, or SYNC lost): the readings are the
    last ones held, far from the setpoints now; the trip names the missing frames."""
    dog = Watchdog(config)
    assert dog.judge_update(0, _update(config)) is None  # setpoints 100 N
    everything = tuple(f"WINCH_{s}{i}_FB" for s in "LR" for i in range(1, 9)) + ("FTS_L_FORCE", "FTS_L_TORQUE")
    silent = replace(_inputs(), tensions=np.full((2, 8), 400.0), lengths_fresh=np.zeros((2, 8), bool),
                     missing=everything)
    for _ in range(config.safety.missing_frames_trip - 1):
        assert dog.judge_inputs(silent) is None
    trip = dog.judge_inputs(silent)
    assert trip is not None and trip.reason == Reason.MISSING_FRAMES


def test_lengths_never_received_are_the_missing_frames_to_judge(config):
    """The first answers a little late (lengths still NaN, not fresh): no trip
    until their run reaches the limit; a fresh NaN length, or a NaN wrench,
    trips at once."""
    names = tuple(f"WINCH_L{i}_FB" for i in range(1, 9))
    unheard = np.ones((2, 8))
    unheard[0] = np.nan
    fresh = np.ones((2, 8), bool)
    fresh[0] = False
    late = replace(_inputs(), lengths=unheard, lengths_fresh=fresh, missing=names)
    dog = Watchdog(config)
    for _ in range(config.safety.missing_frames_trip - 1):
        assert dog.judge_inputs(late) is None
    assert dog.judge_inputs(late).reason == Reason.MISSING_FRAMES
    fresh_nan = replace(_inputs(), lengths=unheard)
    assert Watchdog(config).judge_inputs(fresh_nan).reason == Reason.NON_FINITE_INPUT
    wrench = np.zeros((2, 6))
    wrench[1, 4] = np.nan
    assert Watchdog(config).judge_inputs(replace(_inputs(), foot_wrench=wrench)).reason == Reason.NON_FINITE_INPUT

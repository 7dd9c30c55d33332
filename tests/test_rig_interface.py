"""The rig interface: a second implementation, with no CAN at all, runs a trial.

``PrototypeRig`` is the minimal rig a lab would write for its own firmware: it
drives the simulated prototype's physics directly (no frames, no DBC), so the
controller, watchdog, scheduler and run log see the rig only through
:class:`cdli_hil.cycle.rig.Rig`.
"""

from __future__ import annotations

import numpy as np
import pytest
from prototype_io import read_sensors, set_setpoints

from cdli_hil.config import ConfigError, load_config
from cdli_hil.cycle.data import CycleInputs
from cdli_hil.cycle.rig import Rig, RigError, rig_factory
from cdli_hil.drivers.nodes import open_dbc_rig
from cdli_hil.runtime.trial import run_trial
from cdli_hil.safety.watchdog import Reason
from firmware_sim.prototype import Prototype


class PrototypeRig(Rig):
    """The prototype's physics behind the rig interface, powered up held by its
    brakes; ``fault_at`` raises winch L1's fault flag from that cycle on."""

    def __init__(self, config, fault_at: int | None = None):
        self.prototype = Prototype(config)
        self.prototype.hold_at_rest()
        self.release_calls: list[int] = []
        self.period = config.control.period_s
        self.fault_at = fault_at
        self.last_cycle: int | None = None
        self.brake_calls: list[tuple[int, int]] = []
        self.flushes = 0
        self.closed = False

    def read(self, k: int, deadline: float) -> CycleInputs:
        if self.last_cycle is not None:
            self.prototype.advance((k - self.last_cycle) * self.period)
        self.last_cycle = k
        s = read_sensors(self.prototype)
        faults = np.zeros((2, 8), bool)
        if self.fault_at is not None and k >= self.fault_at:
            faults[0, 0] = True
        return CycleInputs(cycle=k, lengths=s.lengths, lengths_fresh=np.ones((2, 8), bool), tensions=s.tensions,
                           brakes=s.brakes, winch_faults=faults, foot_wrench=s.foot_wrench,
                           wrench_saturated=s.saturated, true_poses=s.true_poses, missing=(), rejected=0)

    def write(self, k: int, setpoints: np.ndarray) -> None:
        set_setpoints(self.prototype, setpoints)

    def brake(self, k: int, reason: int) -> None:
        self.brake_calls.append((k, reason))
        self.prototype.engage_brakes()

    def release(self, k: int) -> None:
        self.release_calls.append(k)
        self.prototype.release_brakes()

    def flush(self) -> None:
        self.flushes += 1

    def close(self) -> None:
        self.closed = True


@pytest.fixture(scope="module")
def short(config):
    return config.with_duration(3.0)


def test_a_rig_without_can_runs_a_trial_that_tracks_the_gait(tmp_path, short):
    config = short
    rig = PrototypeRig(config)
    outcome = run_trial(config, tmp_path, rig, "lock-step", show_progress=False)
    summary = outcome.summary
    assert outcome.exit_code == 0 and summary["safety_state"] == "ok"
    assert summary["cycles"] == 300 and rig.flushes == 301 and rig.closed  # every cycle, and the final hold
    # The same controller on the same physics as simulate's, without CAN quantisation:
    # it tracks the gait to within millimetres, scored against the simulator's truth.
    for name, platform in summary["platforms"].items():
        assert platform["tracking_error_mm"]["rms"] < 5.0, name
    assert config.tension.min_n - 1e-9 <= summary["tension_n"]["min"]
    assert summary["tension_n"]["max"] <= config.tension.max_n + 1e-9
    assert rig.release_calls == [0]  # held at power-up, released with the first setpoints
    assert rig.brake_calls == [(299, 0)]  # and held again where the run ended
    assert rig.prototype.winches.brake.all()


def test_a_fault_the_rig_reports_trips_and_brakes_through_the_interface(tmp_path, short):
    rig = PrototypeRig(short, fault_at=100)
    outcome = run_trial(short, tmp_path, rig, "lock-step", show_progress=False)
    assert outcome.exit_code == 2 and outcome.summary["trip_cycle"] == 100
    assert rig.brake_calls[0] == (100, int(Reason.WINCH_FAULT))
    # Braked from the trip on, until the brakes were confirmed by the next read.
    assert [k for k, _ in rig.brake_calls] == list(range(100, 100 + len(rig.brake_calls)))
    assert outcome.summary["brakes_engaged_cycle"] is not None
    assert rig.prototype.winches.brake.all() and rig.closed


def test_the_rig_driver_is_found_by_its_entry_point(config_file):
    assert rig_factory("dbc") is open_dbc_rig
    with pytest.raises(RigError, match="no rig driver 'mylab'.*installed: .*dbc"):
        rig_factory("mylab")
    with pytest.raises(ConfigError, match="rig.driver.*mylab"):
        load_config(config_file(driver='"mylab"'))


def test_a_rig_that_cannot_listen_refuses_listen_only(config):
    with pytest.raises(RigError, match="PrototypeRig cannot follow another controller"):
        PrototypeRig(config).await_cycle(None, 0.0)


class StuckBrakeRig(PrototypeRig):
    """A rig whose brakes ignore the release: still held, it is never run."""

    def release(self, k: int) -> None:
        self.release_calls.append(k)


def test_a_rig_whose_brakes_do_not_release_trips_once_the_release_is_overdue(tmp_path, short):
    rig = StuckBrakeRig(short)
    outcome = run_trial(short, tmp_path, rig, "lock-step", show_progress=False)
    budget = short.safety.brake_confirm_cycles
    assert outcome.exit_code == 2 and outcome.summary["safety_state"] == "brake_uncommanded"
    assert outcome.summary["trip_cycle"] == budget + 1
    assert rig.release_calls == list(range(budget + 1))  # repeated until overdue, then braked
    assert rig.brake_calls[0] == (budget + 1, int(Reason.BRAKE_UNCOMMANDED))


def test_a_held_rig_out_of_its_safe_box_is_not_released(tmp_path, short):
    rig = PrototypeRig(short)
    rig.prototype.states.position[1, 2] -= 0.3  # the right platform sagged 30 cm, then held there
    rig.prototype.hold_at_rest()
    outcome = run_trial(short, tmp_path, rig, "lock-step", show_progress=False)
    assert outcome.exit_code == 2 and outcome.summary["safety_state"] == "pose_out_of_box"
    assert outcome.summary["trip_cycle"] == 0 and rig.release_calls == []

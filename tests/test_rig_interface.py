"""The rig interface: a second implementation, with no CAN at all, runs a trial.

``PrototypeRig`` is the minimal rig a lab would write for its own firmware: it
drives the simulated prototype's physics directly (no frames, no DBC), so the
controller, watchdog, scheduler and run log see the rig only through
:class:`cdli_hil.cycle.rig.Rig`. It writes only its protocol
(:meth:`~cdli_hil.cycle.rig.RigBase.collect`: which readings came, with their
values, and which heartbeats): what is missing, which lengths are fresh, which
nodes are silent and the heartbeats' gaps it gains from the base.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from cdli_hil.config import CABLES_PER_PLATFORM, SIDES, ConfigError, load_config
from cdli_hil.cycle.rig import RigBase, RigError, rig_factory
from cdli_hil.drivers.bus import BusOptions
from cdli_hil.drivers.nodes import open_dbc_rig
from cdli_hil.harness.simulate import start_firmware
from cdli_hil.plugins import PluginError
from cdli_hil.runtime.trial import run_trial
from cdli_hil.safety.watchdog import Reason
from firmware_sim.prototype import SAMPLE_AT, SAMPLE_SIZE, Prototype

WINCHES = tuple(f"WINCH_{side}{i + 1}" for side in SIDES for i in range(CABLES_PER_PLATFORM))  # cell p * 8 + i
SENSORS = tuple(f"FTS_{side}" for side in SIDES)
ALIVE_MODULO = 16  # the heartbeats' alive counter, 4 bits


class PrototypeRig(RigBase):
    """The prototype's physics behind the rig interface, powered up held by its
    brakes. Each winch reports its length, tension, brake and fault, each
    wrench sensor its wrench and saturation, and each of them is a node with a
    heartbeat every cycle; ``fault_at`` raises winch L1's fault flag from that
    cycle on. :meth:`arrives` and :meth:`alive` say what comes in a cycle."""

    def __init__(self, config, fault_at: int | None = None):
        super().__init__({**{name: [cell] for cell, name in enumerate(WINCHES)}, **dict.fromkeys(SENSORS, [])},
                         (*WINCHES, *SENSORS), config.control.period_s, config.safety.heartbeat_timeout_s,
                         ALIVE_MODULO)
        self.prototype = Prototype(config)
        self.prototype.hold_at_rest()
        self.release_calls: list[int] = []
        self.period = config.control.period_s
        self.fault_at = fault_at
        self.last_cycle: int | None = None
        self.brake_calls: list[tuple[int, int]] = []
        self.flushes = 0
        self.closed = False
        self._sampled = np.empty(SAMPLE_SIZE)
        self._at = np.array(SAMPLE_AT, np.int64)
        self._platforms, self._cables = (a.astype(np.int64) for a in np.divmod(np.arange(len(WINCHES)),
                                                                               CABLES_PER_PLATFORM))

    def arrives(self, report: str, k: int) -> bool:
        """Whether ``report`` (a winch's or a sensor's) comes in cycle ``k``: always."""
        return True

    def alive(self, node: str, k: int) -> int | None:
        """The alive counter of ``node``'s heartbeat in cycle ``k`` (None: none sent)."""
        return k % ALIVE_MODULO

    def collect(self, k: int, deadline: float, pending: set[str]) -> None:
        if self.last_cycle is not None:
            self.prototype.advance((k - self.last_cycle) * self.period)
        self.last_cycle = k
        self.prototype.sample_into(self._sampled, self._at)
        lengths, tensions, brakes, wrench, saturated, truth, contacts = np.split(self._sampled, SAMPLE_AT[1:])
        held, shape = self.held, self.held.lengths.shape
        faults = np.zeros(shape)
        if self.fault_at is not None and k >= self.fault_at:
            faults[0, 0] = 1.0
        came = [name for name in (*WINCHES, *SENSORS) if self.arrives(name, k)]
        winches = np.isin(WINCHES, came).reshape(shape)
        for into, value in ((held.lengths, lengths), (held.tensions, tensions), (held.brakes, brakes),
                            (held.winch_faults, faults)):
            into[winches] = value.reshape(shape)[winches]
        sensors = np.isin(SENSORS, came)
        held.foot_wrench[sensors] = wrench.reshape(held.foot_wrench.shape)[sensors]
        held.wrench_saturated[sensors] = saturated[sensors]
        held.true_poses[:] = truth.reshape(held.true_poses.shape)
        held.contacts[:] = contacts.reshape(held.contacts.shape)
        pending.difference_update(came)
        for node in self.nodes:
            alive = self.alive(node, k)
            if alive is not None:
                self.report_heartbeat(node, alive)

    def write(self, k: int, setpoints: np.ndarray) -> None:
        self.prototype.apply_setpoints(self._platforms, self._cables, np.ascontiguousarray(setpoints, float).ravel())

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


def test_the_rig_driver_and_the_firmware_are_found_by_their_entry_points_with_one_error(config, config_file):
    assert rig_factory("dbc") is open_dbc_rig
    refused = r"no rig driver 'mylab' installed \(entry-point group cdli_hil\.rig; installed: .*dbc.*\)"
    with pytest.raises(PluginError, match=refused):
        rig_factory("mylab")
    with pytest.raises(ConfigError, match=r"rig\.driver.*" + refused):
        load_config(config_file(driver='"mylab"'))
    with pytest.raises(PluginError, match=r"no firmware backend 'mylab' installed \(entry-point group cdli_hil\.firmware; "
                                          r"installed: .*sim.*\)"):
        start_firmware("mylab", config, BusOptions(interface="virtual", channel="no-firmware"), lockstep=True)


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


class WithholdingRig(PrototypeRig):
    """A rig whose winch L3 reports nothing from cycle ``lost`` on, and whose
    wrench sensor FTS_R heartbeats with counters skipped and repeated."""

    lost = 4

    def arrives(self, report: str, k: int) -> bool:
        return report != "WINCH_L3" or k < self.lost

    def alive(self, node: str, k: int) -> int | None:
        if node == "FTS_R":
            return {2: 3, 3: 3}.get(k, k % ALIVE_MODULO)  # 0 1 3 3 4 5...: cycle 2 skips one, cycle 3 repeats it
        return super().alive(node, k)


def _reads(rig, cycles):
    return [rig.read(k, time.perf_counter()) for k in range(cycles)]


def test_a_reading_the_rig_withholds_is_missing_held_and_not_fresh(config):
    """The rig only left the report out: the base names it, holds its values and marks its length stale."""
    rig = WithholdingRig(config)
    reads = _reads(rig, rig.lost + 2)
    before, *after = reads[rig.lost - 1:]
    assert all(r.missing == () for r in reads[:rig.lost]) and before.lengths_fresh.all()
    for inputs in after:
        assert inputs.missing == ("WINCH_L3",)
        stale = ~inputs.lengths_fresh
        assert stale[0, 2] and stale.sum() == 1  # L3's length only, platform L cable 3
        assert inputs.lengths[0, 2] == before.lengths[0, 2] and inputs.tensions[0, 2] == before.tensions[0, 2]
    assert np.isfinite(reads[0].lengths).all() and np.isnan(PrototypeRig(config).held.lengths).all()  # none before the first


def test_heartbeats_skipping_or_repeating_their_counter_are_gaps_and_a_repeat_is_rejected(config):
    gaps = [(r.heartbeat_gaps, r.rejected, r.rejections) for r in _reads(WithholdingRig(config), 5)]
    assert gaps == [(0, 0, ()), (0, 0, ()), (1, 0, ()), (1, 1, (("FTS_R", "counter"),)), (0, 0, ())]


class SilencedRig(PrototypeRig):
    """A rig whose winch R6 stops its heartbeat after cycle ``last_heard``; its readings still come."""

    last_heard = 50

    def alive(self, node: str, k: int) -> int | None:
        return None if node == "WINCH_R6" and k > self.last_heard else super().alive(node, k)


def test_a_node_that_stops_its_heartbeat_is_silent_once_overdue_and_trips(tmp_path, short):
    reads = _reads(SilencedRig(short), 100)
    silent = [r.cycle for r in reads if r.silent_nodes]
    assert all(reads[k].silent_nodes == ("WINCH_R6",) for k in silent) and silent == list(range(silent[0], 100))
    # Unheard longer than the timeout, by at most two periods (one rounding it up to whole cycles).
    period, timeout = short.control.period_s, short.safety.heartbeat_timeout_s
    assert timeout < (silent[0] - SilencedRig.last_heard) * period <= timeout + 2 * period + 1e-12
    rig = SilencedRig(short)
    outcome = run_trial(short, tmp_path, rig, "lock-step", show_progress=False)
    assert outcome.exit_code == 2 and outcome.summary["safety_state"] == "heartbeat_loss"
    assert outcome.summary["trip_cycle"] == silent[0] and rig.brake_calls[0] == (silent[0], int(Reason.HEARTBEAT_LOSS))
    assert "WINCH_R6" in outcome.summary["trip"]

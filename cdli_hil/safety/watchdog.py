"""The watchdog: judges each cycle's inputs and computation, owns the safe state.

The safe state is all reel brakes engaged (the paper's UID and watchdog case):
once tripped it is latched, the brake command is repeated every cycle until every
winch reports its brake engaged, and the setpoints stop.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import IntEnum

import numpy as np

from ..config import CABLES_PER_PLATFORM, Config, cable_label
from ..cycle.data import CycleInputs
from .plausibility import Plausibility


class Reason(IntEnum):
    """Reason codes, also sent in BRAKE_CMD_Reason."""

    MISSING_FRAMES = 1
    DKP_NOT_CONVERGED = 2
    OTD_INFEASIBLE = 3
    NON_FINITE_INPUT = 4
    WRENCH_SATURATED = 5
    WINCH_FAULT = 6
    UID = 7
    A_POSTERIORI_INTERFERENCE = 8
    INTERRUPTED = 9
    CONTROLLER_ERROR = 10
    TENSION_DEVIATION = 11
    HEARTBEAT_LOSS = 12
    DKP_JUMP = 13
    POSE_OUT_OF_BOX = 14
    BUS_OFF = 15
    CYCLE_OVERRUN = 16
    BRAKE_UNCOMMANDED = 17
    POSE_IMPLAUSIBLE = 18
    WRENCH_FROZEN = 19


class ResetRefused(RuntimeError):
    """A reset asked while the cause of the trip persists."""


@dataclass(frozen=True)
class Trip:
    """The cause of the safe state: its cycle, reason (sent in BRAKE_CMD_Reason)
    and what was seen."""

    cycle: int
    reason: Reason
    detail: str


@dataclass
class Watchdog:
    """Judges every cycle of Fig. 1's loop, and owns the safe state.

    :meth:`judge_inputs` judges what the rig reported (bus-off, missing or
    non-finite frames, saturated sensors, winch faults and brakes, heartbeats, measured
    tension against the setpoint), :meth:`judge_update` the controller's
    computation (the UID of Fig. 3's case 4 and a-posteriori crossings of
    eq. 3, pose box and jumps, DKP, OTD) and, with that cycle's inputs, the
    common-mode checks of :class:`~.plausibility.Plausibility` (the DKP pose
    against the dynamics, a frozen wrench sensor). The first trip is latched in
    ``trip`` until :meth:`reset` finds no cause left. Owns the counters of the
    faults that trip only after a run of cycles (``config.safety``) and the
    last poses and setpoints they are judged against.
    """

    config: Config
    trip: Trip | None = None
    _missing_runs: dict[str, int] = field(default_factory=dict)
    _otd_failures: dict[int, int] = field(default_factory=dict)
    _last_setpoints: np.ndarray | None = None
    _deviation_runs: np.ndarray = field(default_factory=lambda: np.zeros((2, 8), int))
    # Per platform, the last converged DKP pose and its cycle (a skipped or failed
    # DKP holds an older pose: the next one is judged against the time since).
    _last_poses: np.ndarray | None = None
    _last_pose_cycles: np.ndarray | None = None
    _inputs: CycleInputs | None = None  # the cycle's inputs, judged with its update
    _plausibility: Plausibility = field(init=False)

    def __post_init__(self):
        self._plausibility = Plausibility(self.config)

    @property
    def state(self) -> str:
        return "ok" if self.trip is None else self.trip.reason.name.lower()

    def reset(self, inputs: CycleInputs, update=None) -> None:
        """Leave the safe state on an operator's request: judged afresh on this
        cycle's inputs (and computation), refused while anything still trips."""
        probe = Watchdog(self.config)
        # The brakes are the safe state itself, not a cause.
        trip = probe.judge_inputs(replace(inputs, brakes=np.zeros_like(inputs.brakes)))
        if trip is None and update is not None:
            trip = probe.judge_update(inputs.cycle, update)
        if trip is not None:
            raise ResetRefused(f"reset refused, the cause persists: {trip.reason.name.lower()}: {trip.detail}")
        self.trip = None
        self._missing_runs.clear()
        self._otd_failures.clear()
        self._deviation_runs[:] = 0
        self._last_setpoints = None
        self._last_poses = self._last_pose_cycles = None
        self._inputs = None
        self._plausibility = Plausibility(self.config)

    def latch(self, k: int, reason: Reason, detail: str) -> Trip:
        """Trip for a cause found outside the judgements (a signal, an error);
        an earlier trip stands."""
        if self.trip is None:
            self.trip = Trip(k, reason, detail)
        return self.trip

    def judge_inputs(self, inputs: CycleInputs) -> Trip | None:
        """Judge what the rig reported for this cycle; latch and return a trip."""
        if self.trip is not None:
            return self.trip
        self._inputs = inputs
        k = inputs.cycle
        for name in list(self._missing_runs):
            if name not in inputs.missing:
                del self._missing_runs[name]
        for name in inputs.missing:
            self._missing_runs[name] = self._missing_runs.get(name, 0) + 1
        limit = self.config.safety.missing_frames_trip
        late = sorted(n for n, run in self._missing_runs.items() if run >= limit)
        if inputs.bus_off:
            self.trip = Trip(k, Reason.BUS_OFF, "the CAN controller reported bus-off")
        elif late:
            self.trip = Trip(k, Reason.MISSING_FRAMES,
                             f"{len(late)} message(s) missing {limit} cycles in a row: {', '.join(late[:4])}")
        elif not (np.all(np.isfinite(inputs.lengths)) and np.all(np.isfinite(inputs.foot_wrench))):
            self.trip = Trip(k, Reason.NON_FINITE_INPUT, "non-finite or never received cable length or wrench reading")
        elif inputs.wrench_saturated.any():
            self.trip = Trip(k, Reason.WRENCH_SATURATED,
                             f"wrench sensor saturated on platform(s) {np.flatnonzero(inputs.wrench_saturated).tolist()}")
        elif inputs.winch_faults.any():
            self.trip = Trip(k, Reason.WINCH_FAULT, f"winch fault flags {np.argwhere(inputs.winch_faults).tolist()}")
        elif (inputs.brakes & inputs.lengths_fresh).any():
            # Another node's brake command (an emergency stop) or the winch's own
            # protection: the cable no longer follows its setpoint.
            braked = [cable_label(c) for c in np.flatnonzero(inputs.brakes & inputs.lengths_fresh)]
            self.trip = Trip(k, Reason.BRAKE_UNCOMMANDED,
                             f"brake engaged without the controller's command: {', '.join(braked[:4])}")
        elif inputs.silent_nodes:
            self.trip = Trip(k, Reason.HEARTBEAT_LOSS, f"no heartbeat from {', '.join(inputs.silent_nodes[:4])}")
        elif self._last_setpoints is not None:
            # Measured tension against what was asked the cycle before. A tension
            # held from an earlier frame (lost or stale) is the missing frames'
            # to judge: against a setpoint that moved on by up to the step limit
            # (above the deviation limit) it would read as a cable fault.
            far = np.abs(inputs.tensions - self._last_setpoints) > self.config.safety.tension_deviation_n
            runs = np.where(far, self._deviation_runs + 1, 0)
            self._deviation_runs = np.where(inputs.lengths_fresh, runs, self._deviation_runs)
            bad = self._deviation_runs >= self.config.safety.tension_deviation_cycles
            if bad.any():
                p, i = np.argwhere(bad)[0]
                self.trip = Trip(k, Reason.TENSION_DEVIATION,
                                 f"cable {cable_label(p * CABLES_PER_PLATFORM + i)}: measured {inputs.tensions[p, i]:.0f} N, "
                                 f"setpoint {self._last_setpoints[p, i]:.0f} N")
        return self.trip

    def judge_update(self, k: int, update) -> Trip | None:
        """Judge the controller's computation for this cycle; latch and return a trip."""
        if self.trip is not None:
            return self.trip
        managed = update.management
        if managed.fault_kind is not None:
            reason = Reason.UID if managed.fault_kind == "uid" else Reason.A_POSTERIORI_INTERFERENCE
            self.trip = Trip(k, reason, managed.fault)
            return self.trip
        safety = self.config.safety
        period = self.config.control.period_s
        for p, rec in enumerate(update.platforms):
            if not rec.dkp.converged:
                continue  # judged below
            pose = rec.dkp.pose
            offset = pose - self.config.platforms[p].home
            if np.any(offset < safety.safe_box_low) or np.any(offset > safety.safe_box_high):
                self.trip = Trip(k, Reason.POSE_OUT_OF_BOX, f"platform {p}: pose offset {np.round(offset, 3).tolist()}")
                return self.trip
            if self._last_poses is not None:
                step = np.abs(pose - self._last_poses[p])
                cycles = k - self._last_pose_cycles[p]  # several after a skipped DKP or skipped cycles
                elapsed = cycles * period
                if (np.linalg.norm(step[:3]) > safety.max_speed_m_s * elapsed
                        or np.linalg.norm(step[3:]) > safety.max_angular_speed_rad_s * elapsed):
                    self.trip = Trip(k, Reason.DKP_JUMP, f"platform {p}: pose moved {np.round(step, 4).tolist()} "
                                                         f"in {cycles} cycle(s)")
                    return self.trip
        if self._last_poses is None:
            self._last_poses = np.array([r.dkp.pose for r in update.platforms])
            self._last_pose_cycles = np.full(len(update.platforms), k)
        for p, rec in enumerate(update.platforms):
            if rec.dkp.converged:
                self._last_poses[p], self._last_pose_cycles[p] = rec.dkp.pose, k
        for p, rec in enumerate(update.platforms):
            if rec.dkp.skipped:
                pass  # too few lengths this cycle: the missing frames are judged (and bridged) as such
            elif not rec.dkp.converged:
                self.trip = Trip(k, Reason.DKP_NOT_CONVERGED,
                                 f"platform {p}: {rec.dkp.iterations} iterations, residual {rec.dkp.residual_rms_m:.3g} m")
            elif rec.otd.solved:
                self._otd_failures[p] = 0
            else:
                # The controller holds the last setpoints: one failed solve is bridged.
                self._otd_failures[p] = self._otd_failures.get(p, 0) + 1
                if self._otd_failures[p] >= self.config.safety.otd_failures_trip:
                    self.trip = Trip(k, Reason.OTD_INFEASIBLE,
                                     f"platform {p}: OTD {rec.otd.status} {self._otd_failures[p]} cycles in a row")
            if self.trip is not None:
                break
        if self.trip is None and self._inputs is not None and self._inputs.cycle == k:
            found = self._plausibility.judge(self._inputs, update, self._last_setpoints)
            if found is not None:
                self.trip = Trip(k, Reason[found[0].upper()], found[1])
        self._last_setpoints = np.array([r.setpoints for r in update.platforms])
        return self.trip

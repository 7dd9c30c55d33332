"""The watchdog: judges each cycle's inputs and computation, owns the safe state.

The safe state is all reel brakes engaged (the paper's UID and watchdog case):
once tripped it is latched, the brake command is repeated every cycle until every
winch reports its brake engaged, and the setpoints stop.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import IntEnum

import numpy as np
from numba import njit

from ..config import CABLES_PER_PLATFORM, Config, cable_label
from ..cycle.data import CycleInputs
from ..drivers.binding import Quantity
from ..drivers.names import DbcNames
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
    LENGTH_IMPLAUSIBLE = 20


# What :func:`_input_verdict` found, in the order the checks are made.
_INPUTS_OK, _NON_FINITE, _SATURATED, _WINCH_FAULT, _BRAKE = range(5)


@njit(cache=True)
def _input_verdict(lengths, foot_wrench, saturated, faults, brakes, fresh):
    """The per-reading checks of one cycle's inputs in one pass: the first of
    a non-finite fresh length or wrench reading, a saturated sensor, a winch
    fault, a brake engaged on a fresh reading; _INPUTS_OK for none. A length
    not fresh is held from an earlier frame, or was never received (NaN):
    that is the missing frames' to judge, after their run (the rig stays held
    until a complete reading), not a trip on a first answer a little late."""
    if not np.isfinite(foot_wrench).all():
        return _NON_FINITE
    for p in range(lengths.shape[0]):
        for i in range(lengths.shape[1]):
            if fresh[p, i] and not np.isfinite(lengths[p, i]):
                return _NON_FINITE
    if saturated.any():
        return _SATURATED
    if faults.any():
        return _WINCH_FAULT
    if (brakes & fresh).any():
        return _BRAKE
    return _INPUTS_OK


@njit(cache=True)
def _deviation_step(tensions, setpoints, fresh, runs, limit_n, cycles):
    """Count in ``runs`` (in place) the cycles in a row each fresh tension lay
    more than ``limit_n`` from its setpoint (a held one keeps its count);
    the first cable (row-major) whose run reached ``cycles``, or -1."""
    first = -1
    for p in range(runs.shape[0]):
        for i in range(runs.shape[1]):
            if fresh[p, i]:
                runs[p, i] = runs[p, i] + 1 if abs(tensions[p, i] - setpoints[p, i]) > limit_n else 0
            if first < 0 and runs[p, i] >= cycles:
                first = p * runs.shape[1] + i
    return first


@njit(cache=True)
def _pose_verdict(poses, converged, homes, low, high, last_poses, last_cycles, k, period, max_speed, max_angular):
    """The converged DKP poses against the safe box, then against the last
    converged ones at the speed limits: (1 out of the box or 2 jumped, the
    platform), (0, -1) for neither. The norms are BLAS's, as numpy's."""
    for p in range(len(poses)):
        if not converged[p]:
            continue
        offset = poses[p] - homes[p]
        if (offset < low).any() or (offset > high).any():
            return 1, p
        if last_poses.shape[0]:
            step = np.abs(poses[p] - last_poses[p])
            elapsed = (k - last_cycles[p]) * period
            linear, angular = np.ascontiguousarray(step[:3]), np.ascontiguousarray(step[3:])
            if (np.sqrt(np.dot(linear, linear)) > max_speed * elapsed
                    or np.sqrt(np.dot(angular, angular)) > max_angular * elapsed):
                return 2, p
    return 0, -1


def _listed(items: list[str], shown: int = 4) -> str:
    """The first ``shown`` of ``items``, and how many more."""
    more = f"; and {len(items) - shown} more" if len(items) > shown else ""
    return "; ".join(items[:shown]) + more


class ResetRefused(RuntimeError):
    """A reset asked while the cause of the trip persists."""


@dataclass(frozen=True)
class Trip:
    """The cause of the safe state: its cycle, reason (sent in BRAKE_CMD_Reason)
    and what was seen, in the DBC's node, message and signal names."""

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
    eq. 3, pose box and jumps, DKP, OTD) and, with that cycle's inputs, each
    released cable's encoder against its fold at the DKP pose and the
    common-mode checks of :class:`~.plausibility.Plausibility` (the DKP pose
    against the dynamics, a frozen wrench sensor). The first trip is latched in
    ``trip`` until :meth:`reset` finds no cause left. Owns the counters of the
    faults that trip only after a run of cycles (``config.safety``) and the
    last poses and setpoints they are judged against. ``names``: the DBC's
    names a trip's detail gives (:class:`~cdli_hil.drivers.names.DbcNames`),
    by default those of the config's DBC.
    """

    config: Config
    trip: Trip | None = None
    names: DbcNames | None = None
    _missing_runs: dict[str, int] = field(default_factory=dict)
    _otd_failures: dict[int, int] = field(default_factory=dict)
    _last_setpoints: np.ndarray | None = None
    _deviation_runs: np.ndarray = field(default_factory=lambda: np.zeros((2, 8), dtype=np.int64))
    # Per platform, the last converged DKP pose and its cycle (a skipped or failed
    # DKP holds an older pose: the next one is judged against the time since).
    _last_poses: np.ndarray | None = None
    _last_pose_cycles: np.ndarray | None = None
    _inputs: CycleInputs | None = None  # the cycle's inputs, judged with its update
    _plausibility: Plausibility = field(init=False)
    _homes: np.ndarray = field(init=False)
    _no_poses: np.ndarray = field(init=False)  # the last poses and their cycles before the first judgement
    _no_cycles: np.ndarray = field(init=False)

    def __post_init__(self):
        if self.names is None:
            self.names = DbcNames.load(self.config)
        self._plausibility = Plausibility(self.config, self.names)
        self._homes = np.array([p.home for p in self.config.platforms], dtype=float)
        self._no_poses, self._no_cycles = np.zeros((0, 6)), np.zeros(0, dtype=np.int64)
        # Load the kernels now (a compile or a cache load takes longer than a period), on scratch arrays.
        shape, safety = self._deviation_runs.shape, self.config.safety
        none = np.zeros(shape, np.bool_)
        _input_verdict(np.zeros(shape), np.zeros((shape[0], 6)), none[:, 0].copy(), none, none, none)
        _deviation_step(np.zeros(shape), np.zeros(shape), none, np.zeros(shape, dtype=np.int64), 1.0, 1)
        _pose_verdict(self._homes, np.ones(len(self._homes), np.bool_), self._homes, safety.safe_box_low,
                      safety.safe_box_high, self._homes, np.zeros(len(self._homes), dtype=np.int64), 1, 1.0, 1.0, 1.0)

    @property
    def state(self) -> str:
        return "ok" if self.trip is None else self.trip.reason.name.lower()

    def reset(self, inputs: CycleInputs, update=None) -> None:
        """Leave the safe state on an operator's request: judged afresh on this
        cycle's inputs (and computation), refused while anything still trips."""
        probe = Watchdog(self.config, names=self.names)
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
        self._plausibility = Plausibility(self.config, self.names)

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
        late = ()
        if self._missing_runs or inputs.missing:
            for name in list(self._missing_runs):
                if name not in inputs.missing:
                    del self._missing_runs[name]
            for name in inputs.missing:
                self._missing_runs[name] = self._missing_runs.get(name, 0) + 1
            limit = self.config.safety.missing_frames_trip
            late = sorted(n for n, run in self._missing_runs.items() if run >= limit)
        # Contiguous and of one dtype each, whatever the rig made: the kernel is the one loaded when built.
        fresh = np.ascontiguousarray(inputs.lengths_fresh, dtype=np.bool_)
        verdict = _input_verdict(np.ascontiguousarray(inputs.lengths, dtype=float),
                                 np.ascontiguousarray(inputs.foot_wrench, dtype=float),
                                 np.ascontiguousarray(inputs.wrench_saturated, dtype=np.bool_),
                                 np.ascontiguousarray(inputs.winch_faults, dtype=np.bool_),
                                 np.ascontiguousarray(inputs.brakes, dtype=np.bool_), fresh)
        names = self.names
        if inputs.bus_off:
            self.trip = Trip(k, Reason.BUS_OFF, "the CAN controller reported bus-off")
        elif late:
            self.trip = Trip(k, Reason.MISSING_FRAMES, f"{len(late)} message(s) missing {limit} cycles in a row: "
                                                       f"{_listed([self._missing(n, inputs) for n in late])}")
        elif verdict == _NON_FINITE:
            self.trip = Trip(k, Reason.NON_FINITE_INPUT, f"non-finite reading: {self._non_finite(inputs, fresh)}")
        elif verdict == _SATURATED:
            self.trip = Trip(k, Reason.WRENCH_SATURATED, "wrench sensor saturated: " + _listed([
                names.reading(Quantity.FORCE_SATURATED, p, 0, 1, also=Quantity.TORQUE_SATURATED)
                for p in np.flatnonzero(inputs.wrench_saturated)]))
        elif verdict == _WINCH_FAULT:
            self.trip = Trip(k, Reason.WINCH_FAULT,
                             "winch fault: " + names.readings(Quantity.FAULT, np.argwhere(inputs.winch_faults), 1))
        elif verdict == _BRAKE:
            # Another node's brake command (an emergency stop) or the winch's own
            # protection: the cable no longer follows its setpoint.
            self.trip = Trip(k, Reason.BRAKE_UNCOMMANDED, "brake engaged without the controller's command: "
                             + names.readings(Quantity.BRAKE, np.argwhere(inputs.brakes & fresh), 1))
        elif inputs.silent_nodes:
            self.trip = Trip(k, Reason.HEARTBEAT_LOSS,
                             f"no heartbeat from {_listed([names.node(n) for n in inputs.silent_nodes])}")
        elif self._last_setpoints is not None:
            # Measured tension against what was asked the cycle before. A tension
            # held from an earlier frame (lost or stale) is the missing frames'
            # to judge: against a setpoint that moved on by up to the step limit
            # (above the deviation limit) it would read as a cable fault.
            bad = _deviation_step(np.ascontiguousarray(inputs.tensions, dtype=float), self._last_setpoints, fresh,
                                  self._deviation_runs,
                                  self.config.safety.tension_deviation_n, self.config.safety.tension_deviation_cycles)
            if bad >= 0:
                p, i = divmod(bad, CABLES_PER_PLATFORM)
                self.trip = Trip(k, Reason.TENSION_DEVIATION,
                                 f"{names.reading(Quantity.TENSION, p, i, inputs.tensions[p, i])}, setpoint "
                                 f"{names.signal(Quantity.SETPOINT, p, i)} = {self._last_setpoints[p, i]:.0f} N")
        return self.trip

    def _missing(self, name: str, inputs: CycleInputs) -> str:
        """A missing message, its sender, and the frames of it this cycle rejected, by kind."""
        kinds = [kind for message, kind in inputs.rejections if message == name]
        counted = ", ".join(f"{kinds.count(kind)} {kind}" for kind in dict.fromkeys(kinds))
        return self.names.message(name) + (f" (rejected this cycle: {counted})" if counted else "")

    def _non_finite(self, inputs: CycleInputs, fresh: np.ndarray) -> str:
        """The non-finite readings that tripped, by their signals: the wrench's, the fresh lengths'."""
        found = [self.names.reading(Quantity.WRENCH, p, a, inputs.foot_wrench[p, a])
                 for p, a in np.argwhere(~np.isfinite(inputs.foot_wrench))]
        found += [self.names.reading(Quantity.LENGTH, p, i, inputs.lengths[p, i])
                  for p, i in np.argwhere(fresh & ~np.isfinite(inputs.lengths))]
        return _listed(found)

    def _released_length(self, k: int, inputs: CycleInputs, update) -> Trip | None:
        """A released cable's fresh encoder reading against its length folded
        over its support at the DKP poses (the fold model of section III-A,
        ``update.management.folded``): DKP leaves a released cable out, so
        nothing else would see its encoder jump or freeze until it is free
        again. Judged only where every platform's DKP converged this cycle (the
        support may be the other platform's cable)."""
        folded = update.management.folded
        if not np.isfinite(folded).any() or not all(r.dkp.converged and not r.dkp.skipped for r in update.platforms):
            return None
        off = np.abs(inputs.lengths - folded)  # NaN where not released: never over the limit
        bad = np.argwhere(inputs.lengths_fresh & (off > self.config.safety.released_length_limit_m))
        if not len(bad):
            return None
        p, i = (int(v) for v in bad[0])
        reading = self.names.reading(Quantity.LENGTH, p, i, inputs.lengths[p, i])
        return Trip(k, Reason.LENGTH_IMPLAUSIBLE,
                    f"{reading}: {cable_label(p * CABLES_PER_PLATFORM + i)} released, its fold over its support at "
                    f"the DKP pose is {folded[p, i]:.4f} m ({off[p, i] * 1e3:.1f} mm off)")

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
        poses = np.array([r.dkp.pose for r in update.platforms])
        converged = np.array([r.dkp.converged for r in update.platforms])
        # The last converged poses and their cycles (several back after a skipped DKP or skipped cycles).
        verdict, p = _pose_verdict(poses, converged, self._homes, safety.safe_box_low, safety.safe_box_high,
                                   self._no_poses if self._last_poses is None else self._last_poses,
                                   self._no_cycles if self._last_pose_cycles is None else self._last_pose_cycles,
                                   k, self.config.control.period_s, safety.max_speed_m_s,
                                   safety.max_angular_speed_rad_s)
        if verdict == 1:
            offset = poses[p] - self._homes[p]
            self.trip = Trip(k, Reason.POSE_OUT_OF_BOX,
                             f"{self.names.platform(p)}: pose offset {np.round(offset, 3).tolist()}")
            return self.trip
        if verdict == 2:
            step, cycles = np.abs(poses[p] - self._last_poses[p]), k - self._last_pose_cycles[p]
            self.trip = Trip(k, Reason.DKP_JUMP, f"{self.names.platform(p)}: pose moved {np.round(step, 4).tolist()} "
                                                 f"in {cycles} cycle(s)")
            return self.trip
        if self._last_poses is None:
            self._last_poses = poses.copy()
            self._last_pose_cycles = np.full(len(update.platforms), k)
        for p, rec in enumerate(update.platforms):
            if rec.dkp.converged:
                self._last_poses[p], self._last_pose_cycles[p] = rec.dkp.pose, k
        for p, rec in enumerate(update.platforms):
            if rec.dkp.skipped:
                pass  # too few lengths this cycle: the missing frames are judged (and bridged) as such
            elif not rec.dkp.converged:
                self.trip = Trip(k, Reason.DKP_NOT_CONVERGED,
                                 f"{self.names.platform(p)}: {rec.dkp.iterations} iterations, "
                                 f"residual {rec.dkp.residual_rms_m:.3g} m")
            elif rec.otd.solved:
                self._otd_failures[p] = 0
            else:
                # The controller holds the last setpoints: one failed solve is bridged.
                self._otd_failures[p] = self._otd_failures.get(p, 0) + 1
                if self._otd_failures[p] >= self.config.safety.otd_failures_trip:
                    self.trip = Trip(k, Reason.OTD_INFEASIBLE,
                                     f"{self.names.platform(p)}: OTD {rec.otd.status} "
                                     f"{self._otd_failures[p]} cycles in a row")
            if self.trip is not None:
                break
        if self.trip is None and self._inputs is not None and self._inputs.cycle == k:
            self.trip = self._released_length(k, self._inputs, update)
        if self.trip is None and self._inputs is not None and self._inputs.cycle == k:
            found = self._plausibility.judge(self._inputs, update, self._last_setpoints)
            if found is not None:
                self.trip = Trip(k, Reason[found[0].upper()], found[1])
        self._last_setpoints = np.array([r.setpoints for r in update.platforms])
        return self.trip

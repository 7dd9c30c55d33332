"""The update step of one control cycle, in the order of the paper's Fig. 1.

For each platform: DKP (pose from cable lengths), estimation (pose and its
derivatives) and Cartesian impedance control (commanded wrench); then for both
platforms together interference management and IETA (the cycle's tension
bounds); then per platform OTD with the wrench matrix at the measured pose
(tension setpoints). Pure computation: no CAN, no clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import Config
from ..control.estimation import ORDER, PoseEstimator
from ..control.gait import GaitTrajectory
from ..control.impedance import impedance_wrench
from ..control.otd import TensionDistributor, slack_lower_bound
from ..interference.manager import InterferenceManager, PlatformView
from ..kinematics.dkp import DkpResult, solve_dkp
from ..kinematics.geometry import cable_lengths, wrench_matrix_at
from .data import CycleInputs, CycleUpdate, PlatformCycle

# DKP with one redundant length, so that a wrong one still shows in the residual.
MIN_LENGTHS_FOR_DKP = 7


@dataclass(frozen=True)
class _Sensed:
    dkp: DkpResult
    estimate: np.ndarray
    desired: np.ndarray
    wrench: np.ndarray


class PlatformController:
    """DKP, estimator, impedance law and OTD of one platform (state kept between cycles)."""

    def __init__(self, config: Config, index: int):
        platform = config.platforms[index]
        self.config = config
        self.anchors = platform.anchors
        self.attachments = platform.attachments
        self.estimator = self._estimator(platform.home)
        self.trajectory = GaitTrajectory.of_platform(config, index)
        # One OTD with the release ramps' bounds, one without them for when a
        # ramp yields: each warm-starts from its own last answer, whose active
        # set is the one it will most likely have again.
        self.distributor, self.distributor_without_ramps = (TensionDistributor(
            len(self.anchors), config.tension.min_n, config.tension.max_n,
            elastic_penalty=config.interference.elastic_penalty if config.interference.ieta_enabled else None,
            solver=config.otd.solver,
        ) for _ in range(2))
        self.reference = np.full(len(self.anchors), config.tension.reference_n)
        self._yield_direction: np.ndarray | None = None  # residual of the last solve whose ramp yielded
        self.last_pose = platform.home.copy()
        self.last_wrench_matrix = wrench_matrix_at(platform.home, self.anchors, self.attachments)
        self.last_setpoints = self.reference.copy()
        self.last_t: float | None = None
        self.started = False  # synchronised with the rig: its first converged DKP

    def _estimator(self, pose: np.ndarray) -> PoseEstimator:
        est = self.config.estimator
        return PoseEstimator(self.config.control.period_s, pose, est.jerk_noise_translation, est.jerk_noise_rotation,
                             est.measurement_std_m, est.measurement_std_rad)

    def _start(self, pose: np.ndarray, tensions: np.ndarray) -> None:
        """Take the rig as it is: a held platform is at rest where the last run
        (or the power-up) left it, not necessarily at home. The estimate starts
        there at rest, the gait from there, and the step limit from the
        tensions the winches hold."""
        self.estimator = self._estimator(pose)
        self.trajectory = self.trajectory.starting_at(pose)
        tension = self.config.tension
        self.last_setpoints = np.clip(tensions, tension.min_n, tension.max_n)
        self.started = True

    def sense(self, t: float, lengths: np.ndarray, fresh: np.ndarray, foot_wrench_sensor: np.ndarray,
              tensions: np.ndarray) -> _Sensed:
        """``fresh`` marks the lengths that came in this cycle: DKP uses only those
        (a lost frame is bridged by the other seven cables, not by a stale length).
        The first converged DKP starts the platform's control from the pose
        found and the measured ``tensions``."""
        dkp_cfg = self.config.dkp
        count = int(np.count_nonzero(fresh))
        every = count == len(fresh)
        if count < MIN_LENGTHS_FOR_DKP:
            dkp = DkpResult(self.last_pose, self.last_wrench_matrix, False, 0, float("nan"), skipped=True)
        else:
            used = ((lengths, self.anchors, self.attachments) if every
                    else (lengths[fresh], self.anchors[fresh], self.attachments[fresh]))
            dkp = solve_dkp(*used, self.last_pose, dkp_cfg.max_iterations, dkp_cfg.step_tolerance, dkp_cfg.residual_limit_m)
        if dkp.converged:
            if not self.started:
                self._start(dkp.pose, tensions)
            self.last_pose = dkp.pose
            self.last_wrench_matrix = (dkp.wrench_matrix if every else
                                       wrench_matrix_at(dkp.pose, self.anchors, self.attachments))
        periods = 1 if self.last_t is None else max(1, round((t - self.last_t) / self.config.control.period_s))
        self.last_t = t
        estimate = self.estimator.step(dkp.pose if dkp.converged else None, periods)
        desired = self.trajectory.derivatives(t, order=3)
        body = self.config.body
        wrench = impedance_wrench(estimate, desired, foot_wrench_sensor, body.mass_kg, body.inertia_kg_m2,
                                  self.config.impedance)
        return _Sensed(dkp, estimate, desired, wrench)

    def view(self, sensed: _Sensed) -> PlatformView:
        return PlatformView(self.last_pose, sensed.estimate, sensed.wrench, self.last_wrench_matrix, self.last_setpoints)

    def distribute(self, sensed: _Sensed, lower: np.ndarray, upper: np.ndarray, upper_without_ramps: np.ndarray) -> PlatformCycle:
        """OTD within the cycle's bounds, in section IV's order: the step limit
        is never broken; a release ramp yields first, when keeping it would
        cost more than the slack tolerance in equilibrium (or leave no
        certified answer): one more solve without its cap, which keeps the
        ramped cable as low as equilibrium allows (``pull``) rather than where
        t_ref would put it; equilibrium gives way last (the elastic slack).
        Only a certified answer becomes the setpoints, as it is; otherwise the
        last ones are held.

        While a ramp keeps yielding, the residual of its last solve gives a lower
        bound on this cycle's slack with the ramp (:func:`~cdli_hil.control.otd.slack_lower_bound`);
        above the tolerance the ramp yields without that solve."""
        tolerance = self.config.interference.slack_tolerance_n
        ramps = bool((upper != upper_without_ramps).any())
        w_mat, wrench = self.last_wrench_matrix, sensed.wrench
        ramp_yielded = ramps and self._yield_direction is not None and \
            slack_lower_bound(w_mat, wrench, lower, upper, self._yield_direction) > tolerance
        if not ramp_yielded:
            otd = self.distributor.solve(w_mat, wrench, self.reference, lower, upper)
            ramp_yielded = ramps and (not otd.solved or otd.slack > tolerance)
            self._yield_direction = wrench - w_mat @ otd.tensions if ramp_yielded and otd.solved else None
        if ramp_yielded:
            otd = self.distributor_without_ramps.solve(w_mat, wrench, self.reference, lower, upper_without_ramps,
                                                       pull=upper < upper_without_ramps)
        if otd.solved:
            self.last_setpoints = otd.tensions
        return PlatformCycle(sensed.dkp, sensed.estimate, sensed.desired, sensed.wrench, otd,
                             self.last_setpoints.copy(), ramp_yielded)


class Controller:
    """Both platforms' update step."""

    def __init__(self, config: Config, load_kernels: bool = True):
        self.config = config
        self.platforms = [PlatformController(config, i) for i in range(len(config.platforms))]
        self.management = InterferenceManager(config, ORDER)
        if load_kernels:
            self.warm_up()

    def update(self, t: float, inputs: CycleInputs) -> CycleUpdate:
        sensed = [pc.sense(t, inputs.lengths[p], inputs.lengths_fresh[p], inputs.foot_wrench[p], inputs.tensions[p])
                  for p, pc in enumerate(self.platforms)]
        managed = self.management.update(inputs.cycle, [pc.view(s) for pc, s in zip(self.platforms, sensed)])
        records = [pc.distribute(s, managed.lower[p], managed.upper[p], managed.upper_without_ramps[p])
                   for p, (pc, s) in enumerate(zip(self.platforms, sensed))]
        return CycleUpdate(records, managed)

    def warm_up(self) -> None:
        """Compile the cycle's numba kernels, or load them from numba's cache, now
        rather than in the first cycles: a load, let alone a compile, takes longer
        than a control period and would overrun a real-time cycle. One update of a
        throwaway controller at the home poses (this one's state stays as built),
        then the interference manager's kernels that only run near an interference."""
        scratch = Controller(self.config, load_kernels=False)
        lengths = np.array([cable_lengths(p.home, p.anchors, p.attachments) for p in self.config.platforms])
        fresh, none = np.ones(lengths.shape, bool), np.zeros(lengths.shape, bool)
        platforms = len(lengths)
        inputs = CycleInputs(0, lengths, fresh, np.zeros(lengths.shape), none, none, np.zeros((platforms, 6)),
                             np.zeros(platforms, bool), np.full((platforms, 6), np.nan), (), 0)
        scratch.update(0.0, inputs)
        scratch.management.warm_up()

"""The update step of one control cycle, in the order of the paper's Fig. 1.

For each platform: DKP (pose from cable lengths, the released cables left out:
they bend over their support, so their lengths are not the straight ones),
estimation (pose and its derivatives), the desired motion (the prescribed
gait; or, in haptic mode, the admittance under the measured action wrench and
the virtual environment's reaction, both platforms together:
:class:`HapticLoop`), Cartesian impedance control (commanded wrench) and the
poses the rigid-body model under it predicts over the IETA horizon; then for both
platforms together interference management and IETA, in one call (the cycle's
tension bounds, W at the measured pose with the released cables along their
real direction, and the released cables the next cycle's DKP leaves out); then
per platform OTD with that W (tension setpoints). Pure computation: no CAN, no clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..config import CABLES_PER_PLATFORM, Config
from ..control.admittance import Admittance, frame_wrench
from ..control.dynamics import ClosedLoopPredictor
from ..control.estimation import ORDER, PoseEstimator
from ..control.gait import GaitTrajectory
from ..control.impedance import holding_wrench
from ..control.otd import TensionDistributor, residual_weights
from ..control.recentring import SelfPacedBelt
from ..interference.manager import InterferenceManager, PlatformView
from ..kinematics.dkp import DkpResult, solve_dkp
from ..kinematics.geometry import cable_lengths, wrench_matrix_at
from ..tomlfile import ConfigError
from .data import POSE_AXES, CycleInputs, CycleUpdate, PlatformCycle

if TYPE_CHECKING:
    from ..environment import VirtualEnvironment

# DKP with one redundant length, so that a wrong one still shows in the residual.
MIN_LENGTHS_FOR_DKP = 7


@dataclass(frozen=True)
class _Sensed:
    dkp: DkpResult
    estimate: np.ndarray
    future: np.ndarray  # (S+1, 6) the poses the model under the impedance law predicts, Config.model_stride steps apart
    desired: np.ndarray
    wrench: np.ndarray
    # the wrench Fig. 3's step 1 judges a release at: the commanded one, which follows a prescribed
    # gait; in haptic mode the one that holds the platform (the virtual body's motion yields to a release)
    judged: np.ndarray


class PlatformController:
    """DKP, estimator, impedance law and OTD of one platform (state kept between cycles)."""

    def __init__(self, config: Config, index: int):
        platform = config.platforms[index]
        self.config = config
        self.anchors = platform.anchors
        self.attachments = platform.attachments
        est = config.estimator
        self.estimator = PoseEstimator(config.control.period_s, platform.home, est.jerk_noise_translation,
                                       est.jerk_noise_rotation, est.measurement_std_m, est.measurement_std_rad)
        self.trajectory = GaitTrajectory.of_platform(config, index)
        self.distributor = TensionDistributor(
            len(self.anchors), config.tension.min_n, config.tension.max_n,
            elastic_penalty=config.interference.elastic_penalty if config.interference.ieta_enabled else None,
            solver=config.otd.solver,
            residual_weights=residual_weights(config.otd.elastic_norm, config.body.mass_kg, config.body.inertia_kg_m2),
        )
        self.reference = np.full(len(self.anchors), config.tension.reference_n)
        self.predictor = ClosedLoopPredictor(config.control.period_s * config.model_stride, config.model_samples,
                                             config.impedance)
        self.inertia = np.ascontiguousarray(config.body.inertia_kg_m2, dtype=float)
        self.last_pose = platform.home.copy()
        self.last_wrench_matrix = wrench_matrix_at(platform.home, self.anchors, self.attachments)
        self.last_setpoints = self.reference.copy()
        self.last_slack = 0.0  # the last OTD's equilibrium slack
        self.last_t: float | None = None
        self.started = False  # synchronised with the rig: its first converged DKP

    def _start(self, pose: np.ndarray, tensions: np.ndarray) -> None:
        """Take the rig as it is: a held platform is at rest where the last run
        (or the power-up) left it, not necessarily at home. The estimate starts
        there at rest, the gait from there, and the step limit from the
        tensions the winches hold."""
        self.estimator.restart(pose)
        self.trajectory = self.trajectory.starting_at(pose)
        tension = self.config.tension
        self.last_setpoints = np.clip(tensions, tension.min_n, tension.max_n)
        self.started = True

    def sense(self, t: float, lengths: np.ndarray, fresh: np.ndarray, foot_wrench_sensor: np.ndarray,
              tensions: np.ndarray, released: np.ndarray) -> _Sensed:
        """The prescribed gait's cycle: :meth:`measure`, then the impedance law
        on the gait's desired motion and the model's poses over the horizon."""
        dkp, estimate = self.measure(t, lengths, fresh, tensions, released)
        desired, wrench, future = self.predictor.command(self.trajectory, t, estimate,
                                                         np.ascontiguousarray(foot_wrench_sensor, dtype=float),
                                                         self.config.body.mass_kg, self.inertia)
        return _Sensed(dkp, estimate, future, desired, wrench, wrench)

    def follow(self, dkp: DkpResult, estimate: np.ndarray, desired: np.ndarray,
               foot_wrench_sensor: np.ndarray) -> _Sensed:
        """The haptic loop's cycle after :meth:`measure`: the impedance law on the
        admittance's ``desired`` rows (4, 6). Fig. 3's step 1 judges a release at
        the wrench that holds the platform (:func:`holding_wrench`), not at the
        commanded one: that carries the virtual body's acceleration, the walker's
        pull times the platform's mass over the virtual one, which is the
        admittance's to give up (the OTD's elastic slack: the walker feels a
        heavier body over the release) where the rig's control is not: a swing's
        first cycles ask for hundreds of newtons that no cable released can spare,
        and with them judged a release is refused until its cables touch (UID)."""
        foot = np.ascontiguousarray(foot_wrench_sensor, dtype=float)
        wrench, future = self.predictor.track(desired, estimate, foot, self.config.body.mass_kg, self.inertia)
        judged = holding_wrench(foot, estimate[0, 3:], self.config.body.mass_kg)
        return _Sensed(dkp, estimate, future, desired, wrench, judged)

    def measure(self, t: float, lengths: np.ndarray, fresh: np.ndarray, tensions: np.ndarray,
                released: np.ndarray) -> tuple[DkpResult, np.ndarray]:
        """DKP and the estimator's step: the pose found and the estimate (4, 6).
        ``fresh`` marks the lengths that came in this cycle: DKP uses only those
        (a lost frame is bridged by the other seven cables, not by a stale length)
        that are not ``released`` (a released cable bends over its support: its
        drum pays out more than the straight length). The first converged DKP
        starts the platform's control from the pose found and the measured
        ``tensions``."""
        dkp_cfg = self.config.dkp
        fresh = fresh & ~released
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
        return dkp, self.estimator.step(dkp.pose if dkp.converged else None, periods)

    def view(self, sensed: _Sensed) -> PlatformView:
        return PlatformView(self.last_pose, sensed.estimate, sensed.future, sensed.judged,
                            self.last_wrench_matrix, self.last_setpoints, self.last_slack)

    def distribute(self, sensed: _Sensed, wrench_matrix: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                   ramped: bool) -> PlatformCycle:
        """OTD with ``wrench_matrix`` (W at the DKP pose, released cables in
        contact along their real direction) within the cycle's bounds, in
        section IV's order: neither the step limit nor a committed release's
        ramp gives way (a ramp only pauses, see the manager); equilibrium does
        (the elastic slack), and where that happens while a ramp runs
        (``ramped``) beyond the slack tolerance it is logged. Only a certified
        answer becomes the setpoints, as it is; otherwise the last ones are held."""
        otd = self.distributor.solve(wrench_matrix, sensed.wrench, self.reference, lower, upper)
        previous = self.last_setpoints
        if otd.solved:
            self.last_setpoints, self.last_slack = otd.tensions, otd.slack
        equilibrium_yielded = ramped and otd.solved and otd.slack > self.config.interference.slack_tolerance_n
        return PlatformCycle(sensed.dkp, sensed.estimate, sensed.desired, sensed.wrench, otd,
                             self.leading(self.last_setpoints, previous), equilibrium_yielded)

    def leading(self, tensions: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """The setpoints sent for the OTD's ``tensions`` (``previous`` the last
        cycle's): ahead of them by ``[tension] setpoint_lead_s`` times their rate,
        within the tension limits. A winch's tension loop follows its setpoint
        with a lag (2 zeta / omega_n, 5.6 ms at 40 Hz, zeta 0.7), which with the
        cycle's own closes the haptic loop a cable's force too late: the lead
        takes most of it back, as a first-order inverse of that lag. The step
        limit and the ramps bound the OTD's tensions, which the next cycle
        starts from; 0 sends them as they are."""
        tension = self.config.tension
        if tension.setpoint_lead_s == 0.0:
            return tensions.copy()
        rate = (tensions - previous) / self.config.control.period_s
        return np.clip(tensions + tension.setpoint_lead_s * rate, tension.min_n, tension.max_n)


class HapticLoop:
    """Fig. 1's loop of both platforms: the admittance's desired motion under the
    measured action wrench and the virtual environment's reaction, and the
    self-paced belt the environment's floor runs at."""

    def __init__(self, config: Config, environment: VirtualEnvironment):
        haptic = config.haptic
        homes = np.array([p.home for p in config.platforms])
        self.period_s = config.control.period_s
        self.environment = environment
        own = np.concatenate((np.full(3, config.body.mass_kg), np.diag(config.body.inertia_kg_m2)))
        self.admittance = Admittance(haptic.mass, haptic.damping, own, self.period_s, haptic.substep_s, homes,
                                     haptic.hold_load_n)
        self.belt = SelfPacedBelt(haptic, float(np.mean(homes[:, 0])))
        self.started = False

    def desired(self, t: float, platforms: list[PlatformController], estimates: np.ndarray,
                foot_wrench: np.ndarray) -> np.ndarray:
        """(2, 4, 6) the platforms' desired rows now; the admittance advanced to
        the next cycle. Until both platforms have started (their first converged
        DKP) the virtual bodies wait, at rest where the rig is, and the
        environment is reset there once they have."""
        adm = self.admittance
        if not self.started:
            if not all(pc.started for pc in platforms):
                for p, pc in enumerate(platforms):
                    adm.restart(p, pc.last_pose)
                return adm.desired(np.zeros_like(adm.poses), np.zeros(len(adm.poses)))
            for p, pc in enumerate(platforms):
                adm.restart(p, pc.last_pose)
            self.environment.reset(adm.poses.copy())
            self.started = True
        action = np.array([frame_wrench(w, e[0, 3:]) for w, e in zip(foot_wrench, estimates)])
        answer = self.environment.step(t, adm.poses.copy(), adm.velocities.copy(), self.belt.speed)
        desired = adm.desired(action + answer.wrench, adm.held(answer.wrench))
        speed = self.belt.update(self.period_s, estimates[:, 0, 0])
        adm.advance(t, action, lambda ts, poses, velocities: self._answer(ts, poses, velocities, speed), answer.wrench)
        return desired

    def _answer(self, t: float, poses: np.ndarray, velocities: np.ndarray, speed: float) -> np.ndarray:
        return self.environment.step(t, poses.copy(), velocities.copy(), speed).wrench


def check_gait_in_box(config: Config, trajectories: list[GaitTrajectory] | None = None) -> None:
    """Refuse a prescribed gait (``trajectories``, the config's unless given)
    that comes nearer ``[safety]``'s safe box than ``gait_box_margin``, before
    the rig moves: the platform follows the gait with a tracking error (it
    overshoots at the turnaround of a long stance), so the watchdog would stop
    it (``pose_out_of_box``) on the first stride that reaches out so far. A
    stance carries the foot back by speed x stance fraction x stride time,
    which a long step at a low cadence makes longer than the box."""
    safety = config.safety
    if trajectories is None:
        trajectories = [GaitTrajectory.of_platform(config, i) for i in range(len(config.platforms))]
    low, high = safety.safe_box_low + safety.gait_box_margin, safety.safe_box_high - safety.gait_box_margin
    for platform, trajectory in zip(config.platforms, trajectories):
        outside = trajectory.first_outside(low, high, config.control.period_s)
        if outside is not None:
            t, axis, offset = outside
            side, bound = (("high", safety.safe_box_high) if offset > 0 else ("low", safety.safe_box_low))
            raise ConfigError(config.path, "walker", f"the prescribed gait leaves the safe box: platform {platform.name} "
                              f"at t = {t:.3f} s, {POSE_AXES[axis]} offset {offset:.3f} within [safety] "
                              f"gait_box_margin {safety.gait_box_margin[axis]:g} of safe_box_{side} {bound[axis]:g} "
                              f"(the stance carries the foot {config.gait.stance_excursion_m:.3f} m: "
                              f"speed x stance_fraction x stride)")


class Controller:
    """Both platforms' update step: in ``[control] mode`` "prescribed" on the
    gait, in "haptic" on the admittance against ``environment`` (the one
    ``[haptic] environment`` names unless given)."""

    def __init__(self, config: Config, load_kernels: bool = True, environment: VirtualEnvironment | None = None):
        self.config = config
        self.platforms = [PlatformController(config, i) for i in range(len(config.platforms))]
        self.management = InterferenceManager(config, ORDER)
        self.released = np.zeros((len(self.platforms), CABLES_PER_PLATFORM), bool)  # the last cycle's released cables
        self.haptic: HapticLoop | None = None
        if config.control.mode == "prescribed":
            check_gait_in_box(config, [pc.trajectory for pc in self.platforms])
        if config.control.mode == "haptic":
            if environment is None:
                # imported here: the physics engine behind it costs the prescribed mode nothing
                from ..environment import make_environment
                environment = make_environment(config)
            self.haptic = HapticLoop(config, environment)
        if load_kernels:
            self.warm_up()

    def update(self, t: float, inputs: CycleInputs) -> CycleUpdate:
        if self.haptic is None:
            sensed = [pc.sense(t, inputs.lengths[p], inputs.lengths_fresh[p], inputs.foot_wrench[p],
                               inputs.tensions[p], self.released[p])
                      for p, pc in enumerate(self.platforms)]
        else:
            measured = [pc.measure(t, inputs.lengths[p], inputs.lengths_fresh[p], inputs.tensions[p], self.released[p])
                        for p, pc in enumerate(self.platforms)]
            desired = self.haptic.desired(t, self.platforms, np.array([e for _, e in measured]), inputs.foot_wrench)
            sensed = [pc.follow(dkp, estimate, desired[p], inputs.foot_wrench[p])
                      for p, (pc, (dkp, estimate)) in enumerate(zip(self.platforms, measured))]
        managed = self.management.update(inputs.cycle, [pc.view(s) for pc, s in zip(self.platforms, sensed)])
        records = [pc.distribute(s, managed.wrapped[p], managed.lower[p], managed.upper[p], bool(managed.ramped[p]))
                   for p, (pc, s) in enumerate(zip(self.platforms, sensed))]
        self.released = managed.released
        return CycleUpdate(records, managed)

    def warm_up(self) -> None:
        """Compile the cycle's numba kernels, or load them from numba's cache, now
        rather than in the first cycles: a load, let alone a compile, takes longer
        than a control period and would overrun a real-time cycle. One update of a
        throwaway controller at the home poses (this one's state stays as built),
        then the kernels that run only later: the estimator's settled step and
        the interference manager's, near an interference."""
        environment = None if self.haptic is None else self.haptic.environment
        scratch = Controller(self.config, load_kernels=False, environment=environment)
        lengths = np.array([cable_lengths(p.home, p.anchors, p.attachments) for p in self.config.platforms])
        fresh, none = np.ones(lengths.shape, bool), np.zeros(lengths.shape, bool)
        platforms = len(lengths)
        inputs = CycleInputs(0, lengths, fresh, np.zeros(lengths.shape), none, none, np.zeros((platforms, 6)),
                             np.zeros(platforms, bool), np.full((platforms, 6), np.nan), (), 0)
        scratch.update(0.0, inputs)
        scratch.platforms[0].estimator.warm_up()
        scratch.management.warm_up()

"""``cdli-hil bench``: per-stage timings of the controller cycle and the speed of
the lock-step simulation. A benchmark that prints figures, not a timed test.

Every stage runs on the same inputs: the poses of the default gait, their exact
cable lengths and foot wrenches, one cycle per control period.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from .config import Config
from .controller import Controller
from .dkp import solve_dkp
from .drivers.codec import FrameCodec
from .drivers.nodes import SIDES, CycleInputs
from .estimation import PoseEstimator
from .gait import GaitTrajectory
from .kinematics import cable_vectors, rotation_matrix, wrench_matrix
from .otd import TensionDistributor


def _percentiles(samples_s: list[float]) -> dict[str, float]:
    us = np.array(samples_s) * 1e6
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99))}


def _timed(fn, items) -> dict[str, float]:
    samples = []
    for item in items:
        t0 = time.perf_counter()
        fn(item)
        samples.append(time.perf_counter() - t0)
    return _percentiles(samples)


def run_bench(config: Config, cycles: int = 1000, sim_seconds: float = 2.0) -> dict:
    period = config.control.period_s
    times = (np.arange(cycles) * period) % config.trial.duration_s
    platform = config.platforms[0]
    trajectories = [GaitTrajectory(config.gait, p.home, 0.5 * i, 1.0 if p.name == "left" else -1.0)
                    for i, p in enumerate(config.platforms)]
    poses = np.array([[tr.derivatives(t, 0)[0] for tr in trajectories] for t in times])  # (cycles, 2, 6)
    lengths = np.array([[cable_vectors(poses[k, p], config.platforms[p].anchors, config.platforms[p].attachments)[1]
                         for p in range(2)] for k in range(cycles)])
    foot = np.array([[tr.foot_wrench(t, rotation_matrix(poses[k, p, 3:])) for p, tr in enumerate(trajectories)]
                     for k, t in enumerate(times)])
    stages: dict[str, dict[str, float]] = {}

    stages["ik_wrench_matrix"] = _timed(
        lambda k: wrench_matrix(*cable_vectors(poses[k, 0], platform.anchors, platform.attachments)[::2]), range(cycles))
    dkp_cfg = config.dkp
    starts = np.vstack((platform.home, poses[:-1, 0]))
    stages["dkp"] = _timed(lambda k: solve_dkp(lengths[k, 0], platform.anchors, platform.attachments, starts[k],
                                               dkp_cfg.max_iterations, dkp_cfg.step_tolerance, dkp_cfg.residual_limit_m),
                           range(cycles))
    est = config.estimator
    estimator = PoseEstimator(period, platform.home, est.jerk_noise_translation, est.jerk_noise_rotation,
                              est.measurement_std_m, est.measurement_std_rad)
    stages["estimation"] = _timed(lambda k: estimator.step(poses[k, 0]), range(cycles))
    distributor = TensionDistributor(8, config.tension.min_n, config.tension.max_n)
    wrenches = [np.array([0.0, 0.0, config.body.mass_kg * 9.81, 0, 0, 0]) - np.concatenate(
        (rotation_matrix(poses[k, 0, 3:]) @ foot[k, 0, :3], rotation_matrix(poses[k, 0, 3:]) @ foot[k, 0, 3:]))
        for k in range(cycles)]
    matrices = [wrench_matrix(*cable_vectors(poses[k, 0], platform.anchors, platform.attachments)[::2]) for k in range(cycles)]
    reference = np.full(8, config.tension.reference_n)
    stages["otd"] = _timed(lambda k: distributor.solve(matrices[k], wrenches[k], reference), range(cycles))

    codec = FrameCodec(config.dbc_path)
    feedback = [codec[f"WINCH_{s}{i}_FB"] for s in SIDES for i in range(1, 9)] + \
               [codec[f"FTS_{s}_{kind}"] for s in SIDES for kind in ("FORCE", "TORQUE")]
    setpoint = [codec[f"SETPOINT_{s}{i}"] for s in SIDES for i in range(1, 9)] + [codec["SYNC"]]

    def values_for(c):
        return {s.name: (s.minimum + s.maximum) / 2 if s.minimum is not None else 0
                for s in c.message.signals if not s.name.endswith(("_CRC", "_Alive"))}

    frames = [(c, c.encode(values_for(c), 3)) for c in feedback]
    sp_values = [(c, values_for(c)) for c in setpoint]
    stages["can_decode_cycle"] = _timed(lambda _: [c.decode(d) for c, d in frames], range(cycles))
    stages["can_encode_cycle"] = _timed(lambda k: [c.encode(v, k) for c, v in sp_values], range(cycles))

    controller = Controller(config)
    inputs = [CycleInputs(k, lengths[k], np.ones((2, 8), bool), np.zeros((2, 8)), np.zeros((2, 8), bool), np.zeros((2, 8), bool),
                          foot[k], np.zeros(2, bool), np.full((2, 6), np.nan), (), 0) for k in range(cycles)]

    def whole_cycle(k):
        [c.decode(d) for c, d in frames]
        controller.update(times[k], inputs[k])
        [c.encode(v, k) for c, v in sp_values]

    cycle = _timed(whole_cycle, range(cycles))
    stages["controller_update_both"] = _timed(lambda k: controller.update(times[k], inputs[k]), range(cycles))

    from .simulate import simulate

    with tempfile.TemporaryDirectory() as tmp:
        outcome = simulate(config.with_duration(sim_seconds), Path(tmp), show_progress=False)
    return {
        "config": str(config.path),
        "rate_hz": config.control.rate_hz,
        "cycles": cycles,
        "stages": stages,
        "cycle": cycle,
        "sim_speed_x_realtime": outcome.summary["sim_speed_x_realtime"],
    }


def format_bench(result: dict) -> str:
    lines = [f"{'stage':<26}{'p50 us':>10}{'p99 us':>10}"]
    for name, s in result["stages"].items():
        lines.append(f"{name:<26}{s['p50_us']:>10.1f}{s['p99_us']:>10.1f}")
    c = result["cycle"]
    lines.append(f"{'whole cycle, 2 platforms':<26}{c['p50_us']:>10.1f}{c['p99_us']:>10.1f}")
    lines.append(f"lock-step simulation: {result['sim_speed_x_realtime']:.2f} x real time at {result['rate_hz']:g} Hz")
    return "\n".join(lines)

"""The rigid-body model's prediction over the IETA horizon (cdli_hil.control.dynamics)
against the rigid body integrated under the impedance law, and the gait's poses."""

from __future__ import annotations

import numpy as np
import pytest

from cdli_hil.control.dynamics import ClosedLoopPredictor
from cdli_hil.control.gait import GRAVITY, GaitTrajectory
from cdli_hil.kinematics.geometry import rotation_matrix


def test_the_predicted_motion_is_the_rigid_body_under_the_impedance_law(config):
    """A 15 kg platform, translating only, integrated finely under the wrench
    the impedance law commands (the measured foot force compensated), from a
    deviation off the desired gait: its centre follows the prediction."""
    gait = GaitTrajectory.of_platform(config, 0)
    horizon, period, t0 = 20, config.control.period_s, 3.0
    predictor = ClosedLoopPredictor(period, horizon, config.impedance)
    desired = gait.derivatives(t0, order=3)
    state = desired[:2].copy()
    state[0, :3] += [0.004, -0.002, 0.003]  # 4 mm off and drifting
    state[1, :3] += [0.05, 0.02, -0.04]
    state[0, 3:], state[1, 3:] = desired[0, 3:], desired[1, 3:]  # the orientation on its gait
    deviation, rate = state[0] - desired[0], state[1] - desired[1]
    predicted = predictor.poses(gait.poses(t0 + predictor.times), deviation, rate)
    foot = np.array([30.0, -10.0, -600.0, 0.0, 0.0, 0.0])  # a foot load, compensated by the law
    mass, substeps = config.body.mass_kg, 500
    inertia = np.ascontiguousarray(config.body.inertia_kg_m2, dtype=float)
    dt = period / substeps
    position, velocity = state[0, :3].copy(), state[1, :3].copy()
    for step in range(horizon):
        for sub in range(substeps):
            t = t0 + step * period + sub * dt
            d = gait.derivatives(t, order=2)
            estimate = np.vstack((np.r_[position, d[0, 3:]], np.r_[velocity, d[1, 3:]], np.zeros((2, 6))))
            force = predictor.command(gait, t, estimate, foot, mass, inertia)[1][:3]  # the impedance law's
            # The platform turns with the gait: the sensor's force in frame axes.
            foot_world = rotation_matrix(d[0, 3:]) @ foot[:3]
            velocity += (force + foot_world - [0.0, 0.0, mass * GRAVITY]) / mass * dt
            position += velocity * dt
        np.testing.assert_allclose(position, predicted[step + 1, :3], atol=2e-5)
    assert np.abs(predicted[-1, :3] - gait.poses(t0 + predictor.times)[-1, :3]).max() < 1e-3  # decayed


@pytest.mark.parametrize("zeta", [0.5, 0.8, 1.0, 1.5])
def test_the_deviation_decays_as_the_damped_oscillator(config, zeta):
    """d'' + 2 z w d' + w^2 d = 0 through every damping regime, integrated finely."""
    from dataclasses import replace

    gains = replace(config.impedance, translation_damping_ratio=zeta, rotation_damping_ratio=zeta)
    predictor = ClosedLoopPredictor(0.01, 15, gains)
    d0, r0 = np.array([0.003, -0.001, 0.002, 0.01, -0.02, 0.005]), np.array([0.05, 0.0, -0.03, 0.2, 0.1, -0.1])
    got = predictor.poses(np.zeros((16, 6)), d0, r0)
    from scipy.integrate import solve_ivp

    w = 2 * np.pi * np.array([gains.translation_natural_hz] * 3 + [gains.rotation_natural_hz] * 3)
    solution = solve_ivp(lambda t, y: np.r_[y[6:], -2 * zeta * w * y[6:] - w * w * y[:6]], (0.0, 0.15),
                         np.r_[d0, r0], t_eval=predictor.times, rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(got, solution.y[:6].T, atol=1e-9)


def test_the_gaits_poses_are_its_derivatives_first_row(config):
    """Across the start ramp (from an offset start), the walk and the end ramp."""
    gait = GaitTrajectory.of_platform(config, 1).starting_at(config.platforms[1].home + [0.01, 0.0, -0.005, 0.0, 0.02, 0.0])
    times = np.linspace(-0.1, config.trial.duration_s + 0.2, 1237)
    expected = np.array([gait.derivatives(t, 0)[0] for t in times])
    for chunk in np.array_split(np.arange(len(times)), 60):
        np.testing.assert_allclose(gait.poses(times[chunk]), expected[chunk], atol=1e-12)

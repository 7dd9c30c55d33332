"""The virtual environment of Fig. 1 (cdli_hil/environment): what physics says
the floor, the belt, the ball and the step must answer a foot with."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cdli_hil.config import ConfigError, load_config
from cdli_hil.environment import EnvironmentAnswer, VirtualEnvironment, make_environment

CONFIG = load_config()
PERIOD = CONFIG.control.period_s
ENV = CONFIG.environment
FLOOR = ENV.floor.height_m
SOLE = ENV.foot.sole_m[2]
CORNERS = 4  # a flat box sole on the plane touches at its four corners, each one spring of the floor's law


def _environment(ball: bool = False, step: dict | None = None) -> VirtualEnvironment:
    env = dataclasses.replace(ENV, ball=dataclasses.replace(ENV.ball, enabled=ball),
                              step=dataclasses.replace(ENV.step, enabled=step is not None, **(step or {})))
    return make_environment(dataclasses.replace(CONFIG, environment=env))


def _standing(height_m: float) -> np.ndarray:
    """Both platforms at home, their soles ``height_m`` above the floor."""
    poses = np.array([p.home for p in CONFIG.platforms])
    poses[:, 2] = FLOOR - SOLE + height_m
    return poses


def _settle(env: VirtualEnvironment, poses: np.ndarray, load_n: float,
            seconds: float = 3.0) -> tuple[np.ndarray, EnvironmentAnswer]:
    """Each platform as a mass-damper (15 kg, 300 N s/m: an admittance) pushed
    down by ``load_n`` and up by the environment's answer, until it settles;
    stepped as the haptic loop steps it, ``[haptic] substep_s`` apart (the
    floor's damping at the control period would be beyond an explicit step)."""
    poses, velocities = poses.copy(), np.zeros((2, 6))
    env.reset(poses)
    mass, damping, h = 15.0, 300.0, CONFIG.haptic.substep_s
    for k in range(round(seconds / h)):
        answer = env.step(k * h, poses, velocities, 0.0)
        accel = (answer.wrench[:, 2] - load_n - damping * velocities[:, 2]) / mass
        velocities[:, 2] += accel * h
        poses[:, 2] += velocities[:, 2] * h
    return poses, answer


def test_a_loaded_foot_on_the_floor_is_answered_with_the_opposite_force_in_steady_state():
    load = 800.0
    poses, answer = _settle(_environment(), _standing(0.01), load)
    assert answer.in_contact.all()
    np.testing.assert_allclose(answer.wrench[:, 2], load, rtol=1e-3)
    np.testing.assert_allclose(answer.wrench[:, [0, 1, 3, 4, 5]], 0.0, atol=1e-6)  # a flat sole, centred: no shear, no moment
    # the floor's softness: the sole sinks by the load over its corners' springs (their coupling: under 1 %)
    sink = FLOOR - (poses[:, 2] + SOLE)
    np.testing.assert_allclose(sink, load / (CORNERS * ENV.floor.contact.stiffness_n_m), rtol=0.01)


def test_a_foot_above_the_floor_feels_nothing():
    env = _environment(ball=True)
    env.reset(_standing(0.05))
    for k in range(5):
        answer = env.step(k * PERIOD, _standing(0.05), np.zeros((2, 6)), 1.0)
        assert not answer.in_contact.any()
        assert np.array_equal(answer.wrench, np.zeros((2, 6)))


def test_a_pitched_sole_is_pushed_back_level():
    """Toe down (positive pitch about y): the floor pushes the toe up, a moment about -y."""
    poses = _standing(-0.001)
    poses[:, 4] = 0.02
    env = _environment()
    env.reset(poses)
    answer = env.step(0.0, poses, np.zeros((2, 6)), 0.0)
    assert answer.in_contact.all() and np.all(answer.wrench[:, 2] > 0)
    assert np.all(answer.wrench[:, 4] < 0)


@pytest.mark.parametrize("belt", [0.5, -0.5])
def test_the_belt_drags_a_pressed_foot_its_way_within_coulombs_bound(belt):
    """The floor moves at -belt along x under a foot held still in the frame: friction pulls the foot with the floor."""
    env = _environment()
    poses = _standing(-0.002)
    env.reset(poses)
    still = env.step(0.0, poses, np.zeros((2, 6)), 0.0)
    assert np.all(np.abs(still.wrench[:, 0]) < 1e-9)  # at rest on a still belt: no shear
    for k in range(1, 4):
        answer = env.step(k * PERIOD, poses, np.zeros((2, 6)), belt)
    assert np.all(np.sign(answer.wrench[:, 0]) == -np.sign(belt))
    assert np.all(np.abs(answer.wrench[:, 0]) <= ENV.floor.contact.friction * answer.wrench[:, 2] * (1 + 1e-6))
    assert answer.objects["belt_m"] == pytest.approx(3 * PERIOD * belt)


def test_a_foot_following_the_belt_slides_on_nothing():
    """A stance foot carried backward at the belt speed is still on the floor: no shear."""
    env = _environment()
    poses, belt = _standing(-0.002), 1.2
    velocities = np.zeros((2, 6))
    velocities[:, 0] = -belt
    env.reset(poses)
    for k in range(1, 6):
        poses[:, 0] -= belt * PERIOD
        answer = env.step(k * PERIOD, poses, velocities, belt)
    np.testing.assert_allclose(answer.wrench[:, 0], 0.0, atol=1e-6)
    np.testing.assert_allclose(answer.wrench[:, 2], CORNERS * ENV.floor.contact.stiffness_n_m * 0.002, rtol=0.01)


def _kick(env: VirtualEnvironment, belt: float = 0.0) -> list[EnvironmentAnswer]:
    """The left foot swings forward at 2 m/s, its sole 2 cm above the floor, through the ball; the right stands."""
    poses = _standing(0.02)
    poses[1, 2] = FLOOR - SOLE + 0.05
    velocities = np.zeros((2, 6))
    velocities[0, 0] = 2.0
    env.reset(poses)
    answers = []
    for k in range(40):
        poses[0, 0] = 2.0 * k * PERIOD
        answers.append(env.step(k * PERIOD, poses, velocities, belt))
    return answers


def test_the_kicked_ball_moves_off_in_the_kicks_direction_and_the_foot_feels_it():
    answers = _kick(_environment(ball=True))
    start, end = answers[0].objects, answers[-1].objects
    assert start["ball_x"] == pytest.approx(ENV.ball.position_m[0]) and start["ball_vx"] == 0.0
    assert end["ball_vx"] > 1.0 and end["ball_x"] > start["ball_x"] + 0.1  # forward, faster than it was kicked at half
    assert abs(end["ball_vy"]) < 0.1 * end["ball_vx"]
    touched = [a for a in answers if a.in_contact[0]]
    assert touched and min(a.wrench[0, 0] for a in touched) < -10.0  # the ball pushes the foot back
    assert not any(a.in_contact[1] for a in answers)  # the right foot, in the air, feels nothing


def test_the_step_holds_a_loaded_foot_at_its_height():
    height, load = 0.15, 600.0
    left = CONFIG.platforms[0].home
    env = _environment(step={"size_m": np.array([0.4, 0.2, height]), "position_m": left[:2].copy()})
    poses, answer = _settle(env, _standing(height + 0.02), load)
    np.testing.assert_allclose(answer.wrench[0, 2], load, rtol=1e-3)
    sole = poses[0, 2] + SOLE
    assert sole == pytest.approx(FLOOR + height - load / (CORNERS * ENV.step.contact.stiffness_n_m), abs=2e-4)
    assert answer.objects["step_x"] == pytest.approx(left[0])
    # the right foot, beside the step, comes down to the floor
    assert poses[1, 2] + SOLE == pytest.approx(FLOOR - load / (CORNERS * ENV.floor.contact.stiffness_n_m), abs=2e-4)


def test_the_same_inputs_give_bit_identical_answers():
    first, second = (_kick(_environment(ball=True, step={}), belt=0.7) for _ in range(2))
    for a, b in zip(first, second, strict=True):
        assert a.wrench.tobytes() == b.wrench.tobytes()
        assert np.array_equal(a.in_contact, b.in_contact) and a.objects == b.objects
    assert any(a.in_contact[0] for a in first)  # the sequence does touch the ball


def test_the_environment_does_not_run_backward():
    env = _environment()
    env.reset(_standing(0.0))
    env.step(0.02, _standing(0.0), np.zeros((2, 6)), 0.0)
    with pytest.raises(ValueError, match="cannot step back"):
        env.step(0.01, _standing(0.0), np.zeros((2, 6)), 0.0)


@pytest.mark.parametrize(("table", "line", "key", "reason"), [
    ("haptic.ball", "radius = 0.1", "haptic.ball.radius", "unknown key"),
    ("haptic.floor", "stiffness_n_m = -1.0", "haptic.floor.stiffness_n_m", "must be > 0 N/m"),
    ("haptic.step", "size_m = [0.4, 0.0, 0.1]", "haptic.step.size_m", "every size must be > 0 m"),
    ("haptic", 'environment = "bullet"', "haptic.environment", "must be one of mujoco"),
    ("haptic.wall", "height_m = 1.0", "haptic.wall", "unknown table"),
])
def test_a_bad_environment_key_is_one_line_naming_file_and_key(tmp_path, table, line, key, reason):
    path = tmp_path / "bad.toml"
    path.write_text(f'include = "{CONFIG.path}"\n\n[{table}]\n{line}\n')
    with pytest.raises(ConfigError) as err:
        load_config(path)
    message = str(err.value)
    assert message.startswith(f"{path}: [{key}] ") and reason in message and "\n" not in message

"""The haptic loop of Fig. 1 (``[control] mode = "haptic"``): the admittance,
the self-paced belt, and the real Controller closing the loop with a strapped
foot (test doubles of the walker and the environment: tests/haptic_doubles.py)."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
from haptic_doubles import FlatFloor, StrappedFeet

from cdli_hil.config import CONFIG_DIR, ConfigError, load_config
from cdli_hil.control.admittance import Admittance
from cdli_hil.control.gait import GRAVITY
from cdli_hil.control.recentring import SelfPacedBelt
from cdli_hil.cycle.controller import Controller
from cdli_hil.harness.simulate import simulate
from cdli_hil.runtime.runlog import load_log

HAPTIC = CONFIG_DIR / "cdli_haptic.toml"


@pytest.fixture(scope="module")
def haptic():
    return load_config(HAPTIC)


def test_a_constant_force_drives_the_virtual_mass_damper_to_f_over_d_and_no_force_holds_it(haptic):
    h = haptic.haptic
    poses = np.array([p.home for p in haptic.platforms])
    adm = Admittance(h.mass, h.damping, 15 * h.mass, 0.01, h.substep_s, poses, h.hold_load_n)
    still = Admittance(h.mass, h.damping, 15 * h.mass, 0.01, h.substep_s, poses, h.hold_load_n)
    wrench = np.zeros((2, 6))
    wrench[0] = [4.0, -2.0, 1.0, 0.02, -0.01, 0.03]
    none, free = np.zeros((2, 6)), np.zeros(2)
    tau = np.max(h.mass / h.damping)  # the slowest axis's time constant M/D
    for k in range(round(10 * tau / 0.01)):
        adm.advance(0.01 * k, wrench, lambda t, p, v: none, none)
        still.advance(0.01 * k, none, lambda t, p, v: none, none)
    # M x'' + D x' = F: the velocity tends to F / D (10 time constants: within e^-10)
    np.testing.assert_allclose(adm.velocities[0], wrench[0] / h.damping, rtol=1e-3)
    np.testing.assert_array_equal(adm.velocities[1], 0.0)
    np.testing.assert_array_equal(still.poses, poses)
    np.testing.assert_array_equal(still.velocities, 0.0)
    rows = adm.desired(wrench, free)
    # the rows the impedance law tracks: acceleration (F - D v) / M, about zero once steady
    np.testing.assert_allclose(rows[0, 2, :3], 0.0, atol=1e-3 * np.abs(wrench[0, :3] / h.mass[:3]).max())


def test_the_body_lightens_as_the_foot_unloads_the_floor_and_moves_light_at_no_load(haptic):
    """The floor carrying hold_load_n or more holds the body at the platform's own mass;
    carrying nothing (a foot at lift-off, still within the engine's contact margin) it
    is the swing's light one, so the foot's first cycle of pull moves it by F T^2 / 2M,
    not by a fifteenth of that; in between the inverse masses blend in proportion to
    the load, so the body's acceleration under a steady pull grows continuously as the
    foot unloads the floor, with no step at the contact's end."""
    h = haptic.haptic
    poses = np.array([p.home for p in haptic.platforms])
    own = 15 * h.mass
    adm = Admittance(h.mass, h.damping, own, 0.01, h.substep_s, poses, h.hold_load_n)
    reaction = np.zeros((2, 6))
    reaction[:, 2] = [2 * h.hold_load_n, 0.0]  # the left foot stands on its floor, the right one carries nothing
    np.testing.assert_array_equal(adm.held(reaction), [1.0, 0.0])
    np.testing.assert_allclose(adm.masses(adm.held(reaction)), [own, h.mass])
    half = np.zeros((2, 6))
    half[0, :2] = 0.3 * h.hold_load_n, 0.4 * h.hold_load_n  # friction and normal force count alike: |f| = hold / 2
    np.testing.assert_allclose(adm.masses(adm.held(half))[0], 2.0 / (1.0 / h.mass + 1.0 / own))
    loads = np.linspace(1.5 * h.hold_load_n, 0.0, 31)
    pull = 50.0
    accelerations = []
    for load in loads:
        floor = np.zeros((2, 6))
        floor[:, 2] = load
        accelerations.append(pull / adm.masses(adm.held(floor))[0, 0])
    steps = np.diff(accelerations)
    assert np.all(steps >= 0) and accelerations[0] == pytest.approx(pull / own[0])
    assert accelerations[-1] == pytest.approx(pull / h.mass[0])
    assert steps.max() <= 2.0 * (pull / h.mass[0] - pull / own[0]) / 20  # spread over the load's fall, no jump
    lift = np.zeros((2, 6))
    lift[:, 2] = 40.0
    none = np.zeros((2, 6))  # touching, pushing nothing (the sole at its undeflected height)
    adm.advance(0.0, lift, lambda t, p, v: none, none)
    rise = adm.poses[:, 2] - poses[:, 2]
    np.testing.assert_allclose(rise, 40.0 * 0.01**2 / (2 * h.virtual_mass_kg[2]), rtol=0.1)


def test_the_environment_is_stepped_at_every_substep_of_a_period(haptic):
    h = haptic.haptic
    poses = np.array([p.home for p in haptic.platforms])
    adm = Admittance(h.mass, h.damping, 15 * h.mass, 0.01, h.substep_s, poses, h.hold_load_n)
    floor = FlatFloor(poses[0, 2] + 0.01)  # the soles 1 cm into the floor

    def answer(t, p, v):
        return floor.step(t, p, v, 0.0).wrench

    adm.advance(0.0, np.zeros((2, 6)), answer, answer(0.0, adm.poses, adm.velocities))
    np.testing.assert_allclose(floor.calls, np.arange(10) * 0.001)
    assert np.all(adm.velocities[:, 2] > 0)  # pushed up, out of the floor


def _swing(homes: np.ndarray, start: float = 0.3, swing: float = 0.45, length: float = 0.6, lift: float = 0.08):
    """Both feet's intended path: at rest, then a swing, min-jerk forward ``length`` and up and down ``lift``."""
    def path(t: float) -> np.ndarray:
        out = homes[:, :3].copy()
        s = np.clip((t - start) / swing, 0.0, 1.0)
        out[:, 0] += length * (10 * s**3 - 15 * s**4 + 6 * s**5 - 0.5)
        out[:, 2] += lift * np.sin(np.pi * s) ** 2
        return out
    return path


def _closed_loop(config, path, floor, duration, start_offset=(0.0, 0.0, 0.0)):
    plant = StrappedFeet(config, path)
    plant.position += start_offset
    plant.foot = path(0.0).copy()
    controller = Controller(config, environment=floor)
    period = config.control.period_s
    forces = []
    for k in range(round(duration / period)):
        update = controller.update(k * period, plant.inputs(k))
        assert all(pc.otd.solved for pc in update.platforms), k
        forces.append(plant.run(np.array([pc.setpoints for pc in update.platforms]), period))
    return plant, controller, np.concatenate(forces)


@pytest.mark.parametrize("rate", [100.0, 1000.0])
def test_in_swing_the_platform_follows_the_foot_with_the_virtual_mass_felt(haptic, rate):
    """A point foot strapped to each platform's origin (20 kN/m, 150 N s/m),
    pulled by its leg through a swing of 0.6 m in 0.45 s (17 m/s^2 and 2.5 m/s at
    its peaks) 8 cm up: the platform follows it, the strap's force what the
    virtual mass and damper need along the path (M a + D v) and what the loop's
    lag adds, less than half as much again, at 1 kHz with the haptic set's 1 kg
    and setpoint lead, and at the paper's 100 Hz with 4 kg and none (a loop ten
    times slower holds no lighter mass); it ends where the foot's path ended, at
    rest. (A point foot at the origin turns nothing: the simulator's walker, whose
    foot and ankle turn the platform too, needs 1 kHz: config/cdli_haptic.toml.)"""
    config = haptic.with_rate(rate)
    if rate == 100.0:
        config = dataclasses.replace(
            config, haptic=dataclasses.replace(config.haptic, virtual_mass_kg=np.full(3, 4.0)),
            tension=dataclasses.replace(config.tension, setpoint_lead_s=0.0))
    homes = np.array([p.home for p in config.platforms])
    path = _swing(homes)
    plant, _, forces = _closed_loop(config, path, FlatFloor(homes[0, 2] - 0.3), 1.2, (-0.3, 0.0, 0.0))
    h = config.haptic
    dt = 1.2 / len(forces)  # the plant's physics steps
    foot = np.array([path(k * dt)[0] for k in range(len(forces))])
    velocity = np.gradient(foot, dt, axis=0)
    needed = np.linalg.norm(h.virtual_mass_kg * np.gradient(velocity, dt, axis=0)
                            + h.translation_damping_n_s_m * velocity, axis=1)
    felt = np.linalg.norm(forces, axis=2)
    swing = slice(round(0.3 / dt), round(0.75 / dt))
    for side in range(2):
        assert needed.max() < felt[:, side].max() < 1.5 * needed.max()
        rms = [np.sqrt(np.mean(f[swing] ** 2)) for f in (needed, felt[:, side])]
        assert rms[0] < rms[1] < 1.5 * rms[0]
    np.testing.assert_allclose(plant.position, path(1.2), atol=2e-3)
    assert np.abs(plant.velocity).max() < 0.02


def test_in_stance_the_floor_holds_the_platform_under_the_walkers_weight(haptic):
    """The leg pushes the foot 0.25 m below the floor (3 kN/m: 640 N, less the
    strap's stretch of 32 mm under it): the
    environment's floor holds the virtual platform, the impedance law (which
    compensates the measured foot wrench) the real one, within millimetres of the
    floor; the environment reports the contact; no step, so the belt stays still."""
    homes = np.array([p.home for p in haptic.platforms])
    floor = FlatFloor(homes[0, 2])

    def path(t):
        out = homes[:, :3].copy()
        out[:, 2] -= 0.25 * min(t / 0.5, 1.0)
        return out

    plant, controller, forces = _closed_loop(haptic, path, floor, 1.5)
    assert np.all(-forces[-1, :, 2] > 600.0)  # the foot's load on each platform
    assert np.all(plant.position[:, 2] > homes[:, 2] - 0.008)
    assert np.all(plant.position[:, 2] < homes[:, 2])
    np.testing.assert_allclose(plant.position[:, :2], homes[:, :2], atol=2e-3)
    answer = floor.step(1.5, controller.haptic.admittance.poses, controller.haptic.admittance.velocities, 0.0)
    assert answer.in_contact.all()
    assert controller.haptic.belt.speed < 1e-3 and max(floor.belt) < 1e-3  # standing: the belt (all but) still


def _walk_on_the_belt(belt: SelfPacedBelt, speed, duration_s: float, period_s: float = 0.01):
    """A kinematic walker on the belt, closed loop: its pelvis moves through the
    frame at its ``speed(t)`` less the belt's; steps of 0.55 s, each 0.55 s x its
    speed long, the swing foot carried from a step behind the pelvis to a step
    ahead of it in the step's last 0.4 of a stride (minimum jerk), the stance foot
    carried back by the belt. Returns the pelvis's and the belt's histories."""
    step_s, swing_s = 0.55, 0.44
    pelvis, feet = 0.0, np.zeros(2)
    lift = None  # the swinging foot, where it lifted off, relative to the pelvis
    history = []
    for k in range(round(duration_s / period_s)):
        t = k * period_s
        v = speed(t)
        step, within = divmod(t, step_s)
        swing = int(step) % 2
        length = v * step_s
        feet[1 - swing] -= belt.speed * period_s  # the stance foot stays on the floor
        if within >= step_s - swing_s:
            if lift is None:
                lift = feet[swing] - pelvis
            s = (within - (step_s - swing_s)) / swing_s
            feet[swing] = pelvis + lift + (length / 2 - lift) * (10 * s**3 - 15 * s**4 + 6 * s**5)
        else:
            lift = None
            feet[swing] -= belt.speed * period_s
        pelvis += (v - belt.speed) * period_s
        history.append((pelvis, belt.update(period_s, feet)))
    return np.array(history)


def test_the_belt_keeps_a_walker_who_starts_and_stops_in_the_frame(haptic):
    """A walker who speeds up from standing to 1.2 m/s in 1.5 s, walks, and slows
    to a stop in 1.5 s: from its feet alone the belt keeps it within 0.2 m of the
    frame's centre (its feet spend more of a stride behind it than ahead, so it
    walks a little ahead of where they are on average), runs at its speed while
    it walks and stops when it stops, never faster than its acceleration limit."""
    h = haptic.haptic
    def walking(t: float) -> float:
        return 1.2 * float(np.clip((t - 0.5) / 1.5, 0.0, 1.0) * np.clip((13.5 - t) / 1.5, 0.0, 1.0))

    history = _walk_on_the_belt(SelfPacedBelt(h, 0.0), walking, 18.0)
    pelvis, belt = history[:, 0], history[:, 1]
    assert np.abs(pelvis).max() < 0.2
    steady = slice(800, 1200)  # 8-12 s: walking at 1.2 m/s
    assert np.mean(belt[steady]) == pytest.approx(1.2, rel=0.03)
    assert np.abs(pelvis[steady]).max() < 0.12
    assert belt[-1] < 0.01 and abs(pelvis[-1]) < 0.1  # stopped, near the centre
    assert np.abs(np.diff(belt)).max() <= h.belt_max_accel_m_s2 * 0.01 + 1e-12


def test_the_belt_recentres_a_standing_walker_and_never_runs_backwards(haptic):
    """A walker standing 0.2 m ahead of the centre is carried back to it by the
    gain (past it by less than a third of the way: the filter lags), and the belt
    stops; one standing behind it is left there (a treadmill's belt does not run
    backwards)."""
    ahead = SelfPacedBelt(haptic.haptic, 0.0)
    x = np.full(2, 0.2)
    carried = []
    for _ in range(500):
        x -= ahead.update(0.01, x) * 0.01
        carried.append(x[0])
    assert -0.2 / 3 < min(carried) < 0.0 and ahead.speed == 0.0
    behind = SelfPacedBelt(haptic.haptic, 0.0)
    assert max(behind.update(0.01, np.full(2, -0.2)) for _ in range(300)) == 0.0


def test_haptic_mode_refuses_the_model_method_and_needs_its_table(tmp_path, config_file):
    path = config_file(**{"control.mode": '"haptic"'})  # the stock config's ieta_method is "model"
    with pytest.raises(ConfigError, match=re.escape(f"{path}: [interference.ieta_method]") + r'.*"model" predicts'
                                          r' from the known gait'):
        load_config(path)
    text = path.read_text().replace('ieta_method = "model"', 'ieta_method = "quartic"')
    bare = tmp_path / "bare.toml"
    bare.write_text(text[:text.index("\n[haptic]\n")] + text[text.index("[platform.left]"):])
    with pytest.raises(ConfigError, match=re.escape(f"{bare}: [haptic] missing table")):
        load_config(bare)
    (tmp_path / "ok.toml").write_text(text)
    assert load_config(tmp_path / "ok.toml").control.mode == "haptic"
    with pytest.raises(ConfigError, match=r"\[haptic\.virtual_mass_kg\] must be > 0"):
        load_config(config_file(virtual_mass_kg="[1.0, 0.0, 1.0]"))


def test_the_prescribed_mode_is_untouched_by_the_haptic_table(tmp_path, config_file):
    """The default trial's log, with the [haptic] table and without it: the
    same bits (prescribed mode reads nothing of it)."""
    with_table = config_file()
    text = with_table.read_text()
    without = tmp_path / "without.toml"
    without.write_text(text[:text.index("\n[haptic]\n")] + text[text.index("[platform.left]"):])
    runs = [simulate(load_config(p).with_duration(0.5), tmp_path / p.stem, show_progress=False).summary
            for p in (with_table, without)]
    assert load_config(without).haptic is None and load_config(with_table).control.mode == "prescribed"
    assert runs[0]["log_sha256"] == runs[1]["log_sha256"]


def test_the_simulators_walker_standing_is_held_by_the_floor(tmp_path):
    """The simulator's own walker (``mode = "free"``), standing 4 s on the haptic
    loop over the virtual bus: the run ends ok, the sensors carry its weight
    once it has stepped on, each platform sinks into the virtual floor by its
    foot's load over the floor's stiffness (four corners) and does not move
    along it, the belt still (the walker does not drift)."""
    path = tmp_path / "standing.toml"
    path.write_text(f'include = "{HAPTIC}"\n\n[simulator.walker]\nmode = "free"\nspeed_profile = [[0.0, 0.0]]\n')
    config = load_config(path)
    run = simulate(config.with_duration(4.0), tmp_path / "run", show_progress=False)
    assert run.summary["safety_state"] == "ok"
    log = load_log(tmp_path / "run" / "cycles.csv")
    stepped_on = log["t"] >= 2.5  # the weight ramps in over the second after the release
    load_n = {side: -log[f"fts_{side}_fz"][stepped_on] for side in "LR"}  # near-level platforms: the sensors' z is up
    assert np.mean(load_n["L"] + load_n["R"]) == pytest.approx(75.0 * GRAVITY, rel=0.02)  # mass_kg's default
    floor_n_m = 4 * config.environment.floor.contact.stiffness_n_m  # a flat sole stands on its corners
    for side, name in (("L", "left"), ("R", "right")):
        position = np.column_stack([log[f"true_{side}_{a}"] for a in "xyz"])
        moved = position - position[0]
        assert np.abs(moved[:, :2]).max() < 1e-3, side
        assert -np.mean(moved[stepped_on, 2]) == pytest.approx(np.mean(load_n[side]) / floor_n_m, rel=0.1), side
        assert run.summary["platforms"][name]["walker_drift_m"] < 0.01

"""Cable-cable contact in the simulated prototype (the paper's section III-A):
the interference point of a released cable folded over its straight support
(``cdli_hil.kinematics.wrap``) against a brute-force search on the support's
cylinder; the prototype's physics driven along the gait through the crossing
of cables 2 and 6; the ``SIM_CONTACT`` truth through both DBCs, in the run log
and its summary; a DBC without it."""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest
from prototype_io import read_sensors, set_setpoint
from scipy.optimize import brentq, minimize_scalar

from cdli_hil.config import DEFAULT_CONFIG, load_config
from cdli_hil.control.gait import GRAVITY, GaitTrajectory
from cdli_hil.cycle.data import CONTACT_FIELDS, CycleInputs
from cdli_hil.drivers.binding import CONTACT_AXES, DbcBinding, Quantity
from cdli_hil.drivers.codec import FrameCodec
from cdli_hil.harness.simulate import simulate
from cdli_hil.interference.distances import common_perpendicular  # eq. 2 as the controller solves it
from cdli_hil.kinematics.geometry import rotation_matrix
from cdli_hil.kinematics.wrap import interference_point
from cdli_hil.runtime.runfolder import platform_touches, touches
from cdli_hil.runtime.runlog import CycleLog, load_log, summarise
from firmware_sim.prototype import CABLE_STIFFNESS_N_M, Prototype

CONFIG_DIR = DEFAULT_CONFIG.parent
D = 0.004  # the touching distance of the default config: twice its 2 mm cable radius
L2, L6 = 1, 5  # the crossing pair's indices: cables 2 and 6


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


# -- the interference point ----------------------------------------------------------


def _crossing(h: float, angle: float, before: float, after: float, seed: int):
    """A support cable S -> T and a released cable A -> B crossing it at angle
    ``angle``, the released cable's axis at signed distance ``h`` from the
    support's along n (their common perpendicular, from the support towards
    the released cable), ``before``/``after`` metres of it either side of the
    crossing. Returns A, B, S, T, n."""
    rng = np.random.default_rng(seed)
    u = _unit(rng.normal(size=3))
    n = _unit(np.cross(u, rng.normal(size=3)))
    e = np.cross(u, n)
    foot = rng.normal(size=3)  # on the support's axis, nearest the released one
    v = np.cos(angle) * u + np.sin(angle) * e
    middle = foot + h * n
    return middle - before * v, middle + after * v, foot - 1.6 * u, foot + 0.25 * u, n


def _frame(S, T, n, point):
    """``point`` in the support's cross-section: angle from n towards e = u x n,
    distance from the axis, axial coordinate."""
    u = _unit(T - S)
    w = point - S
    return np.arctan2(w @ np.cross(u, n), w @ n), np.hypot(w @ np.cross(u, n), w @ n), w @ u


def _brute_force(A, B, S, T, d, n):
    """C by scipy over the points S + s u + d (cos phi n + sin phi e) of the
    cylinder: for each angle the least length along the support (the paper's
    length function), and of those the greatest, between the tangent points of
    A and B on the cross-section's circle (the crest the cable rests on: beside
    it the cable would cut through the support). Returns C, length, and the
    tangent points' angles."""
    u, e = _unit(T - S), np.cross(_unit(T - S), n)

    def on(s, phi):
        return S + s * u + d * (np.cos(phi) * n + np.sin(phi) * e)

    def least(phi):
        found = minimize_scalar(lambda s: np.linalg.norm(A - on(s, phi)) + np.linalg.norm(on(s, phi) - B),
                                bounds=(0.0, np.linalg.norm(T - S)), method="bounded", options={"xatol": 1e-12})
        return found.fun, found.x

    (ta, ra, _), (tb, rb, _) = _frame(S, T, n, A), _frame(S, T, n, B)
    if ta < tb:  # A at negative angles: over the n side from A's tangent point to B's
        low, high = ta + np.arccos(d / ra), tb - np.arccos(d / rb)
    else:
        low, high = tb + np.arccos(d / rb), ta - np.arccos(d / ra)
    crest = minimize_scalar(lambda phi: -least(phi)[0], bounds=(low, high), method="bounded", options={"xatol": 1e-13})
    length, s = least(crest.x)
    return on(s, crest.x), length, (low, high)


def _taut(A, B, S, T, d, n, arc):
    """The exact shortest path outside the cylinder (tangent, helix, tangent):
    its cross-section (tangent, arc, tangent) unrolled against the axial run."""
    (_, ra, za), (_, rb, zb) = _frame(S, T, n, A), _frame(S, T, n, B)
    across = np.sqrt(ra**2 - d**2) + np.sqrt(rb**2 - d**2) + d * (arc[1] - arc[0])
    return np.hypot(across, zb - za)


@pytest.mark.parametrize("h", [3.3e-3, 0.1e-3, -1.8e-3, -5.8e-3, -7.5e-3])
@pytest.mark.parametrize("angle, before, after, seed", [(1.0, 2.0, 0.22, 1), (0.4, 1.2, 0.6, 2), (2.2, 2.5, 0.08, 3)])
def test_the_interference_point_is_the_brute_force_one_on_the_cylinder(h, angle, before, after, seed):
    A, B, S, T, n = _crossing(h, angle, before, after, seed)
    C, length, depth = interference_point(A, B, S, T, D, side=n)
    found, brute_length, arc = _brute_force(A, B, S, T, D, n)
    assert np.linalg.norm(C - found) < 1e-7
    assert abs(length - brute_length) < 1e-9
    assert depth == pytest.approx(D - h, abs=1e-15)
    u = _unit(T - S)
    assert np.linalg.norm(np.cross(C - S, u)) == pytest.approx(D, abs=1e-12)  # on the cylinder
    assert np.linalg.norm(A - C) + np.linalg.norm(C - B) == pytest.approx(length, abs=1e-12)
    assert length > np.linalg.norm(B - A) + 1e-9  # folded
    # A point contact: shorter than the exact wrap of its fold angle by about d alpha^3 / 30 (the docstring).
    alpha = arc[1] - arc[0]
    assert 0.0 <= _taut(A, B, S, T, D, n, arc) - length < D * alpha**3 / 24


def test_the_folded_cable_presses_on_the_support_along_its_radius():
    """Frictionless: both sections' pulls sum to a force normal to the support's surface, inwards."""
    A, B, S, T, n = _crossing(-5.8e-3, 1.0, 2.0, 0.22, 1)
    C, _, _ = interference_point(A, B, S, T, D, side=n)
    u = _unit(T - S)
    radial = _unit((C - S) - ((C - S) @ u) * u)
    pull = _unit(A - C) + _unit(B - C)  # per newton of tension
    assert np.linalg.norm(np.cross(pull, radial)) < 1e-9 * np.linalg.norm(pull)
    assert pull @ radial < 0.0


@pytest.mark.parametrize("h", [D + 1e-4, 0.05])
def test_a_cable_that_does_not_reach_the_cylinder_is_straight(h):
    A, B, S, T, n = _crossing(h, 1.0, 2.0, 0.22, 1)
    C, length, depth = interference_point(A, B, S, T, D, side=n)
    assert length == np.linalg.norm(B - A) and depth == pytest.approx(D - h, abs=1e-15) and depth < 0.0
    assert np.linalg.norm(np.cross(C - A, _unit(B - A))) < 1e-12  # C on the straight cable


def test_the_side_the_cable_came_from_decides_where_it_folds():
    """Approached from -n, the same cable 1 mm past the axis is 5 mm deep on the other generatrix."""
    A, B, S, T, n = _crossing(1e-3, 1.0, 2.0, 0.22, 1)
    _, _, depth = interference_point(A, B, S, T, D, side=n)
    C, _, other = interference_point(A, B, S, T, D, side=-n)
    assert depth == pytest.approx(D - 1e-3, abs=1e-15) and other == pytest.approx(D + 1e-3, abs=1e-15)
    u = _unit(T - S)
    assert ((C - S) - ((C - S) @ u) * u) @ n == pytest.approx(-D, abs=1e-6)


def test_bad_geometry_is_one_line():
    A, B, S, T, n = _crossing(1e-3, 1.0, 2.0, 0.22, 1)
    with pytest.raises(ValueError, match=r"^interference_point: anchor must be 3 finite numbers"):
        interference_point(np.array([np.nan, 0.0, 0.0]), B, S, T, D, n)
    with pytest.raises(ValueError, match=r"^interference_point: touching must be a positive distance"):
        interference_point(A, B, S, T, 0.0, n)
    with pytest.raises(ValueError, match=r"^interference_point: a cable of zero length"):
        interference_point(A, A, S, T, D, n)


# -- the prototype through the crossing of cables 2 and 6 ---------------------------------


@dataclasses.dataclass
class Crossing:
    """The prototype driven along the gait, one record per physics step."""

    config: object
    times: np.ndarray  # (n,)
    poses: np.ndarray  # (n, 6) the left platform's
    contacts: np.ndarray  # (n, 5) its Sample.contacts
    lengths: np.ndarray  # (n, 8) true lengths (Prototype.cables)
    encoders: np.ndarray  # (n, 8) the quantised readings (Sample.lengths)
    wrench: np.ndarray  # (n, 6, 8) W as the step integrates it
    tensions: np.ndarray  # (n, 8)
    gaps: np.ndarray  # (n,) L_md of the pair (2, 6) by the controller's eq. 2, straight cables


def _put(proto: Prototype, p: int, pose: np.ndarray) -> None:
    proto.states.position[p] = pose[:3]
    proto.states.rotation[p] = rotation_matrix(pose[3:])


def _drive(config, tension_2: float, tension_6: float, until_s: float = 1.0) -> Crossing:
    """Both platforms along their desired gait, set at every physics step (the
    dynamics integrate in between, and are overwritten), cable 2 and 6 of the
    left one held at the given tensions; samples every step."""
    proto = Prototype(config)
    proto.hold_at_rest()
    proto.release_brakes()
    for cable, tension in ((L2, tension_2), (L6, tension_6)):
        proto.winches.tension[0, cable] = tension
        set_setpoint(proto, 0, cable, tension)
    gaits = [GaitTrajectory.of_platform(config, p) for p in range(2)]
    anchors, dt = config.platforms[0].anchors, proto.dt
    records = {k: [] for k in ("times", "poses", "contacts", "lengths", "encoders", "wrench", "tensions", "gaps")}
    for k in range(int(round(until_s / dt)) + 1):
        t = k * dt
        for p, gait in enumerate(gaits):
            _put(proto, p, gait.derivatives(t, 0)[0])
        sample = read_sensors(proto)
        lengths, wrench = proto.cables()
        pose = gaits[0].derivatives(t, 0)[0]
        ends = pose[:3] + config.platforms[0].attachments @ rotation_matrix(pose[3:]).T
        gap = common_perpendicular(anchors[L2], ends[L2], anchors[L6], ends[L6])[2]
        for key, value in (("times", t), ("poses", pose), ("contacts", sample.contacts[0]), ("lengths", lengths[0]),
                           ("encoders", sample.lengths[0]), ("wrench", wrench[0]), ("tensions", sample.tensions[0]),
                           ("gaps", gap)):
            records[key].append(value)
        proto.advance(dt)
    return Crossing(config, **{k: np.array(v) for k, v in records.items()})


@pytest.fixture(scope="module")
def crossing(config) -> Crossing:
    """Cable 2 at 20 N (released by a controller), cable 6 at 300 N."""
    return _drive(config, 20.0, 300.0)


def _ends(config, pose: np.ndarray) -> np.ndarray:
    return pose[:3] + config.platforms[0].attachments @ rotation_matrix(pose[3:]).T


def _in_contact(run: Crossing) -> np.ndarray:
    return np.flatnonzero(run.contacts[:, 0] > 0)


def test_the_lower_tension_cable_folds_over_the_other(config, crossing):
    steps = _in_contact(crossing)
    assert len(steps) > 300  # the gait's first crossing lasts about 0.38 s
    assert np.all(crossing.contacts[steps, :2] == (2, 6))
    assert np.all(crossing.contacts[steps, 3] == crossing.tensions[steps, L2])  # the released cable's true tension
    swapped = _drive(config, 300.0, 20.0, until_s=0.7)
    live = _in_contact(swapped)
    assert len(live) and np.all(swapped.contacts[live, :2] == (6, 2))


def test_contact_begins_and_ends_at_the_touching_distance(crossing):
    steps = _in_contact(crossing)
    first, last = steps[0], steps[-1]
    assert np.all(np.diff(steps) == 1)  # one contact, unbroken
    side = np.sign(crossing.gaps[first - 1])
    assert side * crossing.gaps[first - 1] >= D > side * crossing.gaps[first]
    assert side * crossing.gaps[last] < D <= side * crossing.gaps[last + 1]  # cleared on the side it came from
    assert side * crossing.gaps[steps].min() < -D  # meanwhile the straight cable was all the way past the support
    # The depth reported is the straight released cable's inside the touching distance.
    np.testing.assert_allclose(crossing.contacts[steps, 2], D - side * crossing.gaps[steps], atol=1e-12)


def test_the_encoder_reads_the_folded_length(config, crossing):
    anchors, res = config.platforms[0].anchors, config.firmware.encoder_resolution_m
    steps = _in_contact(crossing)
    side = np.sign(crossing.gaps[steps[0] - 1])
    excess, expected = [], []
    for k in steps:
        ends = _ends(config, crossing.poses[k])
        # From the support (6) to the released cable (2) before the touch: side times L_md's n_md.
        n_md = _unit(np.cross(_unit(ends[L6] - anchors[L6]), _unit(ends[L2] - anchors[L2])))
        C, length, depth = interference_point(anchors[L2], ends[L2], anchors[L6], ends[L6], D, -side * n_md)
        straight = np.linalg.norm(ends - anchors, axis=1)
        assert crossing.lengths[k, L2] == pytest.approx(length, abs=1e-12)
        assert crossing.encoders[k, L2] == pytest.approx(np.round(length / res) * res, abs=1e-12)
        others = np.arange(8) != L2
        np.testing.assert_allclose(crossing.lengths[k, others], straight[others], rtol=0, atol=1e-12)
        excess.append(length - straight[L2])
        # The fold's small-angle length: depth^2 / 2 over both sections.
        expected.append(depth**2 / 2 * (1 / np.linalg.norm(C - anchors[L2]) + 1 / np.linalg.norm(ends[L2] - C)))
    excess, expected = np.array(excess), np.array(expected)
    np.testing.assert_allclose(excess, expected, rtol=0.02, atol=1e-9)
    deepest = np.argmax(crossing.contacts[steps, 2])
    # The gait's deepest crossing, 12.6 mm: 0.42 mm longer (the closed loop's true path, 11.5 mm: 0.33 mm).
    assert crossing.contacts[steps[deepest], 2] > 0.012 and 0.38e-3 < excess[deepest] < 0.45e-3
    assert excess.max() > 3 * config.dkp.residual_limit_m  # what a straight-cable DKP must absorb


def test_the_released_cable_pulls_the_platform_towards_the_interference_point(config, crossing):
    anchors = config.platforms[0].anchors
    steps = _in_contact(crossing)
    side = np.sign(crossing.gaps[steps[0] - 1])
    folds = []
    for k in steps[::20]:
        pose = crossing.poses[k]
        ends = _ends(config, pose)
        n_md = _unit(np.cross(_unit(ends[L6] - anchors[L6]), _unit(ends[L2] - anchors[L2])))
        C, _, _ = interference_point(anchors[L2], ends[L2], anchors[L6], ends[L6], D, -side * n_md)
        pull = _unit(C - ends[L2])
        np.testing.assert_allclose(crossing.wrench[k, :3, L2], pull, atol=1e-12)
        np.testing.assert_allclose(crossing.wrench[k, 3:, L2], np.cross(ends[L2] - pose[:3], pull), atol=1e-12)
        folds.append(np.degrees(np.arccos(pull @ _unit(anchors[L2] - ends[L2]))))
    assert max(folds) > 3.0  # at the platform the pull turns by about depth / |CB|: 12.6 mm / 0.22 m


def _released_at(config, crossing, k: int) -> Prototype:
    """A prototype with cable 2 released to 20 N, walked along the gait to step
    ``k`` and put at the crossing's pose there, at rest."""
    proto = Prototype(config)
    proto.hold_at_rest()
    proto.release_brakes()
    proto.winches.tension[0, L2] = 20.0
    set_setpoint(proto, 0, L2, 20.0)
    gait, dt = GaitTrajectory.of_platform(config, 0), proto.dt
    for step in range(k):
        _put(proto, 0, gait.derivatives(step * dt, 0)[0])
        proto.advance(dt)
    _put(proto, 0, crossing.poses[k])
    proto.states.velocity[0], proto.states.omega[0] = 0.0, 0.0
    return proto


def test_one_step_accelerates_the_platform_by_the_folded_cables_wrench(config, crossing):
    """The kernel integrates W with the folded column: the momentum one step
    adds is that wrench's force, not the straight cables'."""
    k = _in_contact(crossing)[200]
    proto = _released_at(config, crossing, k)
    dt = proto.dt
    lengths, wrench = proto.cables()
    straight = wrench.copy()
    ends = _ends(config, crossing.poses[k])
    straight[0, :3, L2] = _unit(config.platforms[0].anchors[L2] - ends[L2])
    proto.advance(dt)
    force = proto.states.velocity[0] * config.body.mass_kg / dt
    tensions = proto.winches.tension[0]
    load = proto.walker[0].foot_load(np.array([(k - proto.walker_from) * dt]))[0][0]
    weight = np.array([0.0, 0.0, config.body.mass_kg * GRAVITY])
    np.testing.assert_allclose(force, wrench[0, :3] @ tensions + load - weight, atol=1e-9)
    assert np.linalg.norm(force - (straight[0, :3] @ tensions + load - weight)) > 0.1  # 20 N folded by ~3 deg


def test_a_braked_drum_locks_the_folded_length(config, crossing):
    """Braked deep in a contact, cable 2 keeps its 20 N: its spring stretches
    from the folded length (from the straight one, 0.4 mm shorter, it would go slack)."""
    steps = _in_contact(crossing)
    k = steps[np.argmax(crossing.contacts[steps, 2])]
    proto = _released_at(config, crossing, k)
    dt = proto.dt
    held = proto.winches.tension[0, L2]
    mask = np.zeros((2, 8), bool)
    mask[0, L2] = True
    proto.engage_brakes(mask)
    proto.advance(dt)
    assert proto.winches.brake[0, L2] and read_sensors(proto).contacts[0, 0] == 2
    assert proto.winches.tension[0, L2] == pytest.approx(held, abs=1e-6)
    excess = crossing.lengths[k, L2] - np.linalg.norm(_ends(config, crossing.poses[k])[L2] - config.platforms[0].anchors[L2])
    assert excess > 0.4e-3 and held < CABLE_STIFFNESS_N_M * excess  # straight, the spring would be slack


def test_the_reported_age_is_the_continuous_time_since_the_touch(config, crossing):
    anchors = config.platforms[0].anchors
    gait = GaitTrajectory.of_platform(config, 0)
    steps = _in_contact(crossing)
    side = np.sign(crossing.gaps[steps[0] - 1])

    def inside_by(t):
        ends = _ends(config, gait.derivatives(t, 0)[0])
        return side * common_perpendicular(anchors[L2], ends[L2], anchors[L6], ends[L6])[2] - D

    touched = brentq(inside_by, crossing.times[steps[0] - 1], crossing.times[steps[0]], xtol=1e-12)
    # Interpolated linearly within the 1 ms step: microseconds of the continuous crossing.
    np.testing.assert_allclose(crossing.contacts[steps, 4], crossing.times[steps] - touched, atol=2e-6)
    assert crossing.contacts[steps[0], 4] > 1e-5  # not the step's start


# -- the truth frames, the log, the summary -------------------------------------------------


@pytest.mark.parametrize("dbc", ["cdli.dbc", "cdli_fd.dbc"])
def test_contact_frames_round_trip_through_the_dbc(config, dbc):
    codec = FrameCodec(CONFIG_DIR / dbc)
    binding = DbcBinding.build(codec, load_config(CONFIG_DIR / "cdli_fd.toml") if dbc == "cdli_fd.dbc" else config)
    assert tuple(a.lower() for a in CONTACT_AXES) == tuple(f.split("_")[0] for f in CONTACT_FIELDS)
    assert binding.columns(Quantity.CONTACT) == len(CONTACT_FIELDS)
    sent = np.array([[2.0, 6.0, 0.0098764, 20.04, 0.3456789], [0.0, 0.0, 0.0, 0.0, 0.0]])
    received = np.full(sent.shape, np.nan)
    carried = [m for m in binding.truth if any(s.quantity is Quantity.CONTACT for s in m.slots)]
    assert [m.name for m in carried] == (["SIM_CONTACT_L", "SIM_CONTACT_R"] if dbc == "cdli.dbc" else ["SIM_TRUTH"])
    sources = {Quantity.CONTACT: sent.ravel().tolist(), Quantity.TRUTH: [0.0] * 12}
    for message in carried:
        values = message.codec.decode(message.codec.encode(message.fill(sources), None))
        for slot in message.slots:
            if slot.quantity is Quantity.CONTACT:
                received.flat[slot.cell] = values[slot.signal]
    # Cable numbers exact; depth to 1 um, tension to 0.1 N, age to 10 us (half a step each).
    assert np.all(np.abs(received - sent) <= [0.0, 0.0, 0.5e-6 + 1e-15, 0.05 + 1e-12, 5e-6 + 1e-15])
    low, high = binding.limits(Quantity.CONTACT)
    assert np.all(high[:, 2:] >= [0.0655, 3276.0, 167.0])  # 65 mm deep, the winch's pull, minutes of contact


@pytest.fixture(scope="module")
def trials(tmp_path_factory):
    """The default trial's first 1.6 s, on the default DBC and on one without SIM_CONTACT."""
    root = tmp_path_factory.mktemp("contact-trials")
    text = DEFAULT_CONFIG.read_text().replace('dbc = "cdli.dbc"', f'dbc = "{root / "no_contacts.dbc"}"')
    dbc = (CONFIG_DIR / "cdli.dbc").read_text()
    for name in ("SIM_CONTACT_L", "SIM_CONTACT_R"):
        block = re.search(rf"^BO_ (\d+) {name}:.*?\n\n", dbc, flags=re.M | re.S)
        dbc = "\n".join(line for line in dbc.replace(block.group(0), "").splitlines()
                        if not re.search(rf"\b(BO_|SG_) {block.group(1)} ", line)) + "\n"
    assert "SIM_CONTACT" not in dbc and "SIM_TRUTH" in dbc
    (root / "no_contacts.dbc").write_text(dbc)
    (root / "no_contacts.toml").write_text(text)
    runs = {}
    for name, config in (("with", load_config()), ("without", load_config(root / "no_contacts.toml"))):
        outcome = simulate(config.with_duration(1.6), root / name, show_progress=False)
        runs[name] = (outcome.summary, load_log(root / name / "cycles.csv"))
    return runs


def test_a_trial_logs_its_contacts_and_sums_them_up(config, trials):
    summary, log = trials["with"]
    assert summary["safety_state"] == "ok"
    released, support = log["contact_L_released"], log["contact_L_support"]
    live = released > 0
    assert np.all(released[live] == 2) and np.all(support[live] == 6) and np.all(support[~live] == 0)
    k = np.flatnonzero(live)
    assert len(k) > 20 and 0.5 < log["t"][k[0]] < 0.6  # the gait's first crossing
    # The age counts the period from the touch, within one period of the cycle before.
    assert np.allclose(np.diff(log["contact_L_age_s"][k[:20]]), 0.01, atol=1e-5)
    assert 0.0 < log["contact_L_age_s"][k[0]] <= 0.01
    assert np.all(log["contact_L_depth_mm"][live] > 0) and log["contact_L_depth_mm"].max() > 10.0
    loaded = log["contact_L_loaded"]
    assert np.array_equal(loaded == 1, live & (log["contact_L_tension_n"] > 2 * config.tension.min_n))
    assert np.all(np.diff(k) == 1)  # one contact, 0.38 s long, its cable held near 20 N (never loaded)
    left = summary["platforms"]["left"]
    assert left["contacts"] == 1 and left["max_depth_mm"] == pytest.approx(log["contact_L_depth_mm"].max())
    assert left["contact_s"] == pytest.approx(log["contact_L_age_s"][k[-1]]) and 0.35 < left["contact_s"] < 0.4
    assert left["loaded_contact_s"] == pytest.approx(0.01 * loaded.sum())


def test_a_rig_without_the_contact_frames_runs_the_same_trial(trials):
    """SIM_CONTACT is truth for scoring: the controller's every output is the
    same without it, the contact columns are NaN and the summary has none."""
    (with_, log), (without, bare) = trials["with"], trials["without"]
    assert without["safety_state"] == "ok" and without["frames_missing"] == 0
    for name in log:
        if name.startswith("contact_"):
            assert np.all(np.isnan(bare[name])), name
        elif not name.startswith("wall_"):
            np.testing.assert_array_equal(bare[name], log[name], err_msg=name)
    assert without["platforms"]["left"]["contacts"] is None and without["platforms"]["left"]["loaded_contact_s"] is None
    assert with_["platforms"]["left"]["contacts"] >= 1


def _inputs(k: int, contacts: np.ndarray) -> CycleInputs:
    shape = (2, 8)
    return CycleInputs(cycle=k, lengths=np.ones(shape), lengths_fresh=np.ones(shape, bool), tensions=np.zeros(shape),
                       brakes=np.zeros(shape, bool), winch_faults=np.zeros(shape, bool), foot_wrench=np.zeros((2, 6)),
                       wrench_saturated=np.zeros(2, bool), true_poses=np.zeros((2, 6)), missing=(), rejected=0,
                       contacts=contacts)


def test_the_summary_counts_contacts_and_their_loaded_time(tmp_path):
    """Left: a contact (2 on 6) loaded for two cycles, then free, then another
    that began between samples right after a first ended; right: none."""
    none = [0.0, 0.0, 0.0, 0.0, 0.0]
    left = [none, [2, 6, 1e-3, 20.0, 0.004], [2, 6, 2e-3, 45.0, 0.014], [2, 6, 3e-3, 60.0, 0.024],
            [2, 6, 1e-3, 20.0, 0.034], none, [2, 6, 1e-3, 20.0, 0.006], [2, 6, 1e-3, 20.0, 0.003], none]
    log = CycleLog(tmp_path / "cycles.csv", loaded_contact_n=40.0)
    for k, contact in enumerate(left):
        log.record(0.01 * k, _inputs(k, np.array([contact, none], float)), None, 0, 0.0, 0.0, 0.0)
    log.close()
    columns = load_log(tmp_path / "cycles.csv")
    assert columns["contact_L_loaded"].tolist() == [0, 0, 1, 1, 0, 0, 0, 0, 0]
    assert columns["contact_L_depth_mm"][3] == pytest.approx(3.0)
    platforms = summarise(tmp_path / "cycles.csv", 100.0, "ok")["platforms"]
    assert platforms["left"]["contacts"] == 3 and platforms["right"]["contacts"] == 0
    assert platforms["left"]["loaded_contact_s"] == pytest.approx(0.02)
    assert platforms["left"]["contact_s"] == pytest.approx(0.034 + 0.006 + 0.003)
    assert platforms["left"]["max_depth_mm"] == pytest.approx(3.0) and platforms["right"]["max_depth_mm"] is None


def test_a_touch_is_the_simulators_contact_with_one_age_rule(tmp_path):
    """The touches the summary counts, the campaign lists and the experiment
    scores (one reader, ``runtime/runfolder.py``): where a contact begins, a
    new one where its age fell though the pair stayed the same; each at its
    first sample less that sample's age, the released cable's tension there
    interpolated, its duration its last age."""
    none = [0.0, 0.0, 0.0, 0.0, 0.0]
    left = [none, [2, 6, 1e-3, 20.0, 0.004], [2, 6, 2e-3, 45.0, 0.014], [2, 6, 3e-3, 60.0, 0.024],
            [2, 6, 1e-3, 20.0, 0.034], none, [6, 2, 1e-3, 20.0, 0.006], [6, 2, 1e-3, 20.0, 0.003], none]
    log = CycleLog(tmp_path / "cycles.csv", loaded_contact_n=40.0)
    for k, contact in enumerate(left):
        measured = np.zeros((2, 8))
        measured[0, [1, 5]] = 10.0 * k, 5.0 * k  # cables L2 and L6 measured rising 10 N and 5 N a cycle
        inputs = dataclasses.replace(_inputs(k, np.array([contact, none], float)), tensions=measured)
        log.record(0.01 * k, inputs, None, 0, 0.0, 0.0, 0.0)
    log.close()
    columns = load_log(tmp_path / "cycles.csv")
    found = platform_touches(columns, "L", 0.01)
    assert [(t.pair, t.released, t.first, t.until, t.loaded_cycles) for t in found] == [
        ("L2-L6", "L2", 1, 5, 2), ("L2-L6", "L6", 6, 7, 0), ("L2-L6", "L6", 7, 8, 0)]
    assert [t.at for t in found] == pytest.approx([0.6, 5.4, 6.7])
    assert [t.tension_at_touch_n for t in found] == pytest.approx([6.0, 27.0, 33.5])
    assert [t.duration_s for t in found] == pytest.approx([0.034, 0.006, 0.003])
    assert [t.max_depth_mm for t in found] == pytest.approx([3.0, 1.0, 1.0])
    assert platform_touches(columns, "R", 0.01) == [] and touches(columns, 0.01) == found
    assert json.loads(json.dumps([dataclasses.asdict(t) for t in found]))[0]["until"] == 5  # plain data, for campaign.json
    left_summary = summarise(tmp_path / "cycles.csv", 100.0, "ok")["platforms"]["left"]
    assert left_summary["contacts"] == len(found)
    assert left_summary["contact_s"] == pytest.approx(sum(t.duration_s for t in found))


def test_a_rig_reporting_no_contacts_logs_nan_and_summarises_none(tmp_path):
    log = CycleLog(tmp_path / "cycles.csv", loaded_contact_n=40.0)
    for k in range(3):
        log.record(0.01 * k, _inputs(k, np.full((2, 5), np.nan)), None, 0, 0.0, 0.0, 0.0)
    log.close()
    assert np.all(np.isnan(load_log(tmp_path / "cycles.csv")["contact_R_loaded"]))
    summary = summarise(tmp_path / "cycles.csv", 100.0, "ok")
    assert summary["platforms"]["left"]["contacts"] is None and summary["platforms"]["right"]["contact_s"] is None
    assert touches(load_log(tmp_path / "cycles.csv"), 0.01) is None

"""Cable-cable contact between both platforms (the paper's section III-A and
Fig. 3's case "between both platforms"): the simulator watches the 64 pairs
across the platforms as it does each platform's 28, folds the lower-tension
cable over the other platform's straight support, and reports the contact under
the released cable's platform with its support numbered 9-16; the controller
releases a cable of such a pair by Fig. 3, and a run folder counts the touch.

The default geometry keeps the platforms' cables apart along the gait; they meet
in a turn: both feet yawed 0.2-0.3 rad, the left one 0.43 m ahead, its lower
backward cable L7 crossing the right one's lower forward cable R3, both
platforms within their wrench-closure workspace and their footprints apart.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from prototype_io import read_sensors, set_setpoint

from cdli_hil.config import CABLES_PER_PLATFORM, DEFAULT_CONFIG
from cdli_hil.cycle.data import CycleInputs
from cdli_hil.drivers.binding import DbcBinding, Quantity
from cdli_hil.drivers.codec import FrameCodec
from cdli_hil.interference.distances import common_perpendicular
from cdli_hil.interference.manager import InterferenceManager, PlatformView
from cdli_hil.interference.selection import Candidate, select_release
from cdli_hil.kinematics.geometry import rotation_matrix, wrench_matrix_at
from cdli_hil.kinematics.wrap import interference_point
from cdli_hil.runtime.runfolder import platform_touches, touches
from cdli_hil.runtime.runlog import CycleLog, load_log, summarise
from firmware_sim.prototype import Prototype

CONFIG_DIR = DEFAULT_CONFIG.parent
D = 0.004  # the default touching distance: twice the 2 mm cable radius
L7, R3 = 6, 2  # cable 7 of the left platform, cable 3 of the right (indices on their platforms)
# The turn: the right foot still, the left swept sideways across R3 and back over 1 s.
LEFT = np.array([0.277, 0.045, 0.505, 0.0, 0.0, 0.202])
RIGHT = np.array([-0.153, -0.062, 0.517, 0.0, 0.0, 0.282])


def _left(t: float) -> np.ndarray:
    """The left platform's pose: 15 mm to the left of LEFT, to 20 mm to its right at 0.5 s, and back."""
    return LEFT + [0.0, -0.0025 + 0.0175 * np.cos(2.0 * np.pi * t), 0.0, 0.0, 0.0, 0.0]


def _ends(config, p: int, pose: np.ndarray) -> np.ndarray:
    return pose[:3] + config.platforms[p].attachments @ rotation_matrix(pose[3:]).T


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


@dataclasses.dataclass
class Turn:
    """The prototype through the turn, one record per physics step."""

    poses: np.ndarray  # (n, 2, 6)
    contacts: np.ndarray  # (n, 2, 5) the SIM_CONTACT fields of both platforms
    lengths: np.ndarray  # (n, 2, 8) true lengths
    encoders: np.ndarray  # (n, 2, 8)
    wrench: np.ndarray  # (n, 2, 6, 8) W as the step integrates it
    gaps: np.ndarray  # (n,) L_md of (L7, R3), straight cables, by the controller's eq. 2


def _drive(config, tension_l7: float, tension_r3: float) -> Turn:
    """Both platforms set at every physics step (the dynamics integrate in
    between and are overwritten), L7 and R3 held at the given tensions."""
    proto = Prototype(config)
    proto.hold_at_rest()
    proto.release_brakes()
    for p, cable, tension in ((0, L7, tension_l7), (1, R3, tension_r3)):
        proto.winches.tension[p, cable] = tension
        set_setpoint(proto, p, cable, tension)
    anchors = [config.platforms[p].anchors for p in range(2)]
    records = {k: [] for k in ("poses", "contacts", "lengths", "encoders", "wrench", "gaps")}
    for k in range(1001):
        poses = np.array([_left(k * proto.dt), RIGHT])
        for p, pose in enumerate(poses):
            proto.states.position[p] = pose[:3]
            proto.states.rotation[p] = rotation_matrix(pose[3:])
        sample = read_sensors(proto)
        lengths, wrench = proto.cables()
        left, right = _ends(config, 0, poses[0]), _ends(config, 1, poses[1])
        gap = common_perpendicular(anchors[0][L7], left[L7], anchors[1][R3], right[R3])[2]
        for key, value in (("poses", poses), ("contacts", sample.contacts), ("lengths", lengths),
                           ("encoders", sample.lengths), ("wrench", wrench), ("gaps", gap)):
            records[key].append(value)
        proto.advance(proto.dt)
    return Turn(**{k: np.array(v) for k, v in records.items()})


@pytest.fixture(scope="module")
def turn(config) -> Turn:
    """L7 at 20 N (released by a controller), R3 at 300 N."""
    return _drive(config, 20.0, 300.0)


def test_the_turn_is_a_pose_pair_the_rig_can_hold():
    """Within both platforms' wrench-closure workspace, footprints apart: not a pose out of reach."""
    from cdli_hil.config import load_config
    from cdli_hil.kinematics.workspace import closure_margin
    config = load_config()
    for p, pose in enumerate((_left(0.5), RIGHT)):
        assert closure_margin(wrench_matrix_at(pose, config.platforms[p].anchors, config.platforms[p].attachments)).closed
    left, right = _ends(config, 0, _left(0.5)), _ends(config, 1, RIGHT)
    assert left[:, 0].min() > right[:, 0].max() - 0.05  # the left foot ahead: the soles do not overlap


def test_a_cable_of_one_platform_folds_over_the_other_platforms(config, turn):
    live = np.flatnonzero(turn.contacts[:, 0, 0] > 0)
    assert len(live) > 200 and np.all(np.diff(live) == 1)  # one contact, unbroken
    # Reported under the released cable's platform, its support cable 3 of the other: 8 + 3.
    assert np.all(turn.contacts[live, 0, :2] == (7, 11))
    assert np.all(turn.contacts[:, 1] == 0.0)  # the right platform has no contact of its own
    assert np.all(turn.contacts[live, 0, 3] == 20.0)
    first, last = live[0], live[-1]
    side = np.sign(turn.gaps[first - 1])
    assert side * turn.gaps[first - 1] >= D > side * turn.gaps[first]
    assert side * turn.gaps[last] < D <= side * turn.gaps[last + 1]  # cleared on the side it came from
    np.testing.assert_allclose(turn.contacts[live, 0, 2], D - side * turn.gaps[live], atol=1e-12)
    assert turn.contacts[live, 0, 2].max() > 0.008  # the straight L7 went 4 mm and more past R3's axis


def test_the_folded_cable_reads_and_pulls_along_its_folded_path(config, turn):
    """L7's drum pays out anchor -> C -> attachment and its tension pulls the left
    platform towards C; the support R3 and the right platform's cables stay straight."""
    res = config.firmware.encoder_resolution_m
    anchors = [config.platforms[p].anchors for p in range(2)]
    live = np.flatnonzero(turn.contacts[:, 0, 0] > 0)
    side = np.sign(turn.gaps[live[0] - 1])
    excess = []
    for k in live[::10]:
        left_pose, right_pose = turn.poses[k]
        left, right = _ends(config, 0, left_pose), _ends(config, 1, right_pose)
        # From the support R3 to L7 before the touch: side times L_md's n_md = n_R3 x n_L7.
        n_md = _unit(np.cross(_unit(right[R3] - anchors[1][R3]), _unit(left[L7] - anchors[0][L7])))
        C, length, _ = interference_point(anchors[0][L7], left[L7], anchors[1][R3], right[R3], D, -side * n_md)
        assert turn.lengths[k, 0, L7] == pytest.approx(length, abs=1e-12)
        assert turn.encoders[k, 0, L7] == pytest.approx(np.round(length / res) * res, abs=1e-12)
        pull = _unit(C - left[L7])
        np.testing.assert_allclose(turn.wrench[k, 0, :3, L7], pull, atol=1e-12)
        np.testing.assert_allclose(turn.wrench[k, 0, 3:, L7], np.cross(left[L7] - left_pose[:3], pull), atol=1e-12)
        others = np.arange(CABLES_PER_PLATFORM) != L7
        np.testing.assert_allclose(turn.lengths[k, 0, others], np.linalg.norm(left - anchors[0], axis=1)[others],
                                   rtol=0, atol=1e-12)
        # The support's platform: every cable straight, W the straight cables' (the contact force on R3 neglected).
        np.testing.assert_allclose(turn.lengths[k, 1], np.linalg.norm(right - anchors[1], axis=1), rtol=0, atol=1e-12)
        np.testing.assert_allclose(turn.wrench[k, 1], wrench_matrix_at(right_pose, anchors[1],
                                                                       config.platforms[1].attachments), atol=1e-12)
        excess.append(length - np.linalg.norm(left[L7] - anchors[0][L7]))
    assert min(excess) >= 0.0 and max(excess) > 1e-5  # folded: longer than straight, by more than the encoder's step


def test_the_lower_tension_cable_is_the_one_released_whichever_platform_it_is_on(config):
    swapped = _drive(config, 300.0, 20.0)
    live = np.flatnonzero(swapped.contacts[:, 1, 0] > 0)
    assert len(live) > 200
    assert np.all(swapped.contacts[live, 1, :2] == (3, 15))  # R3 folded over L7: 8 + 7
    assert np.all(swapped.contacts[:, 0] == 0.0)
    anchors = config.platforms[1].anchors
    k = live[len(live) // 2]
    straight = np.linalg.norm(_ends(config, 1, swapped.poses[k, 1])[R3] - anchors[R3])
    assert swapped.lengths[k, 1, R3] > straight + 1e-5


@pytest.mark.parametrize("dbc, toml", [("cdli.dbc", "cdli.toml"), ("cdli_fd.dbc", "cdli_fd.toml")])
def test_the_contact_frames_name_the_other_platforms_support(dbc, toml):
    from cdli_hil.config import load_config
    codec = FrameCodec(CONFIG_DIR / dbc)
    binding = DbcBinding.build(codec, load_config(CONFIG_DIR / toml))
    sent = np.array([[7.0, 11.0, 0.0081, 20.0, 0.25], [3.0, 16.0, 0.002, 21.5, 0.1]])
    received = np.full(sent.shape, np.nan)
    for message in (m for m in binding.truth if any(s.quantity is Quantity.CONTACT for s in m.slots)):
        sources = {Quantity.CONTACT: sent.ravel().tolist(), Quantity.TRUTH: [0.0] * 12}
        values = message.codec.decode(message.codec.encode(message.fill(sources), None))
        for slot in message.slots:
            if slot.quantity is Quantity.CONTACT:
                received.flat[slot.cell] = values[slot.signal]
    np.testing.assert_array_equal(received[:, :2], sent[:, :2])
    low, high = binding.limits(Quantity.CONTACT)
    assert np.all(high[:, 1] >= 2 * CABLES_PER_PLATFORM)  # the other platform's eight cables too


def _inputs(k: int, contacts: np.ndarray, tensions: np.ndarray) -> CycleInputs:
    shape = (2, 8)
    return CycleInputs(cycle=k, lengths=np.ones(shape), lengths_fresh=np.ones(shape, bool), tensions=tensions,
                       brakes=np.zeros(shape, bool), winch_faults=np.zeros(shape, bool), foot_wrench=np.zeros((2, 6)),
                       wrench_saturated=np.zeros(2, bool), true_poses=np.zeros((2, 6)), missing=(), rejected=0,
                       contacts=contacts)


def test_a_touch_across_the_platforms_is_named_as_the_events_name_its_pair(tmp_path):
    """L7 on R3 (support 11, under L), then R3 on L7 (support 15, under R): one
    pair, "L7-R3", as the controller's events name it; each counted for the
    platform of its released cable."""
    none = [0.0] * 5
    rows = [(none, none), ([7, 11, 1e-3, 20.0, 0.004], none), ([7, 11, 2e-3, 20.0, 0.014], none), (none, none),
            (none, [3, 15, 1e-3, 30.0, 0.005]), (none, [3, 15, 1e-3, 30.0, 0.015]), (none, none)]
    log = CycleLog(tmp_path / "cycles.csv", loaded_contact_n=40.0)
    for k, (left, right) in enumerate(rows):
        log.record(0.01 * k, _inputs(k, np.array([left, right], float), np.full((2, 8), 20.0)), None, 0, 0.0, 0.0, 0.0)
    log.close()
    columns = load_log(tmp_path / "cycles.csv")
    assert [(t.side, t.pair, t.released) for t in touches(columns, 0.01)] == [("L", "L7-R3", "L7"), ("R", "L7-R3", "R3")]
    assert [t.pair for t in platform_touches(columns, "R", 0.01)] == ["L7-R3"]
    platforms = summarise(tmp_path / "cycles.csv", 100.0, "ok")["platforms"]
    assert platforms["left"]["contacts"] == 1 and platforms["right"]["contacts"] == 1


def test_the_controller_releases_a_cable_of_a_pair_across_the_platforms_by_fig_3(config):
    """The interference management, fed the turn's poses cycle by cycle: the
    pair L7-R3 touches, and the cable released is Fig. 3's choice between
    the two platforms' candidates at that pose (the event names the pair as the
    touches do); the a-posteriori check does not fire."""
    manager = InterferenceManager(config, estimate_order=3)
    previous = np.array([np.full(8, 150.0), np.full(8, 150.0)])
    previous[0, L7], previous[1, R3] = 60.0, 300.0
    weight = np.array([0.0, 0.0, config.body.mass_kg * 9.81, 0.0, 0.0, 0.0])
    pair = next(q for q in range(len(manager.pairs)) if manager.pair_name(q) == "L7-R3")
    begun = None
    for k in range(60):
        poses = np.array([_left(0.5 * k / 60), RIGHT])
        views = []
        for p, pose in enumerate(poses):
            platform = config.platforms[p]
            estimate = np.zeros((4, 6))
            estimate[0] = pose
            future = np.repeat(pose[None], config.model_samples + 1, axis=0)
            views.append(PlatformView(pose, estimate, future, weight, wrench_matrix_at(pose, platform.anchors,
                                                                                       platform.attachments),
                                      previous[p], 0.0))
        result = manager.update(k, views)
        assert result.fault_kind is None, result.fault
        begins = [e for e in result.events if e.kind == "begin"]
        if begins:
            begun = (k, begins, views)
            break
    assert begun is not None, "the pair L7-R3 never touched"
    k, begins, views = begun
    assert [e.pair for e in begins] == ["L7-R3"]
    contact = manager.monitor.contacts[pair]
    first, second = int(manager.pairs.first[pair]), int(manager.pairs.second[pair])
    candidates = [Candidate(c, manager.selection.keeps_workspace(c, views[c // 8].wrench_matrix, views[c // 8].wrench,
                                                                 np.zeros(16, int)), 0, float(previous.flat[c]))
                  for c in (first, second)]
    assert contact.released == select_release(*candidates).released
    assert begins[0].cable == ("L7" if contact.released == first else "R3")

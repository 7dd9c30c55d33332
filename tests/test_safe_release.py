"""Releases committed on a wrong prediction (issue 27's "safe when wrong",
section IV): the commitment lapses and its cable ramps back; and a released
cable's encoder, which DKP leaves out, is still judged against the fold model
of section III-A (:func:`~cdli_hil.interference.manager.folded_lengths`)."""

from __future__ import annotations

import numpy as np
import pytest

from cdli_hil.config import DEFAULT_CONFIG, cable_label, load_config
from cdli_hil.control.estimation import ORDER, PoseEstimator
from cdli_hil.control.gait import GRAVITY
from cdli_hil.control.otd import TensionDistributor
from cdli_hil.interference.distances import pair_check
from cdli_hil.interference.manager import METHODS, Commitment, InterferenceManager, PlatformView, folded_lengths
from cdli_hil.interference.selection import ReleaseSelection
from cdli_hil.kinematics.geometry import wrench_matrix_at
from cdli_hil.kinematics.wrap import interference_point

L2, L6 = 1, 5  # cables 2 and 6 of the left platform, stacked indices


def cable_index(label: str) -> int:
    """The stacked index of a cable by its label ("L2": 1)."""
    return next(c for c in range(16) if cable_label(c) == label)


class StandingRig:
    """Both platforms held at their home poses by the OTD within the
    management's bounds, under their weight and half a standing walker's; their
    DKP poses carry the estimator's configured measurement noise, so the
    estimates (the Kalman filter's pose and derivatives) are as noisy as the
    filter expects, while the cables stand still."""

    def __init__(self, config, seed: int):
        self.config, self.rng = config, np.random.default_rng(seed)
        self.manager = InterferenceManager(config, ORDER)
        est, t = config.estimator, config.tension
        self.homes = np.array([p.home for p in config.platforms])
        self.estimators = [PoseEstimator(config.control.period_s, h, est.jerk_noise_translation,
                                         est.jerk_noise_rotation, est.measurement_std_m, est.measurement_std_rad)
                           for h in self.homes]
        self.noise = np.r_[[est.measurement_std_m] * 3, [est.measurement_std_rad] * 3]
        self.otd = [TensionDistributor(8, t.min_n, t.max_n, config.interference.elastic_penalty)
                    for _ in config.platforms]
        self.reference = np.full(8, t.reference_n)
        self.setpoints = np.tile(self.reference, (len(self.homes), 1))
        self.slack = np.zeros(len(self.homes))
        load = (config.body.mass_kg + config.gait.walker_mass_kg / 2) * GRAVITY
        self.wrench = np.tile(np.r_[0.0, 0.0, load, 0.0, 0.0, 0.0], (len(self.homes), 1))

    def views(self) -> list[PlatformView]:
        views = []
        for p, platform in enumerate(self.config.platforms):
            pose = self.homes[p] + self.rng.normal(0.0, self.noise)
            estimate = self.estimators[p].step(pose)
            future = np.repeat(estimate[:1], self.config.model_samples + 1, axis=0)
            views.append(PlatformView(pose, estimate, future, self.wrench[p].copy(),
                                      wrench_matrix_at(pose, platform.anchors, platform.attachments),
                                      self.setpoints[p].copy(), float(self.slack[p])))
        return views

    def cycle(self, k: int):
        """One cycle: the management on this cycle's views (kept in ``seen``), then each OTD within its bounds."""
        self.seen = self.views()
        result = self.manager.update(k, self.seen)
        for p in range(len(self.homes)):
            otd = self.otd[p].solve(result.wrapped[p], self.wrench[p], self.reference, result.lower[p],
                                    result.upper[p])
            assert otd.solved
            self.setpoints[p], self.slack[p] = otd.tensions, otd.slack
        return result


def _with(tmp_path, **interference) -> object:
    """The default config with ``[interference]`` keys set."""
    path = tmp_path / "config.toml"
    keys = "".join(f"{key} = {value!r}\n".replace("'", '"') for key, value in interference.items())
    path.write_text(f'include = "{DEFAULT_CONFIG}"\n\n[interference]\n{keys}')
    return load_config(path)


@pytest.mark.parametrize("horizon_s", [0.07, 0.2])
def test_a_pair_standing_just_outside_eps_e_never_keeps_a_commitment_past_the_bound(tmp_path, horizon_s):
    """L2-L6 stand 5.8 mm apart at the home pose, less than a millimetre
    outside eps_e, and stay there: still platforms whose estimates carry the
    filter's noise give the paper's quartic contacts that never come. No
    commitment outlives the horizon plus the commit margin, or its ramp's need
    (the time the cable's ramp to the minimum took at the commit, plus the
    margin) if longer: each lapses untouched, and no contact begins."""
    config = _with(tmp_path, ieta_method="quartic", horizon_s=horizon_s)
    rig = StandingRig(config, seed=3)
    l_md, _ = pair_check(rig.homes, rig.manager.attachments, rig.manager.anchors, rig.manager.pairs.first,
                         rig.manager.pairs.second)
    pair = next(p for p in range(len(l_md)) if rig.manager.pair_name(p) == "L2-L6")
    assert 0.0 < abs(l_md[pair]) - config.interference.eps_e_m < 1e-3  # just outside, as the stock geometry has it
    t_min, margin = config.tension.min_n, config.interference.commit_margin_s * config.control.rate_hz
    ramp_step = config.interference.release_ramp_rate_n_s * config.control.period_s
    quartic = METHODS.index("quartic")
    taken, lives, predicted = {}, [], 0
    for k in range(1500):
        before = rig.setpoints.copy()
        result = rig.cycle(k)
        predicted += int(np.sum(result.ieta[:, quartic] < config.horizon_steps))
        for event in result.events:
            assert event.kind in ("commit", "recommit", "lapse"), event  # never a contact
            if event.kind == "commit":
                p, c = divmod(cable_index(event.cable), 8)
                need = (before[p, c] - t_min) / ramp_step + margin
                taken[event.pair] = (k, max(config.horizon_steps + margin, need))
            elif event.kind == "lapse":
                since, bound = taken.pop(event.pair)
                lives.append(k - since)
                assert k - since <= bound + 1, (event, since, bound)  # lapsed the cycle after its bound at the latest
        assert all(k - since <= bound for since, bound in taken.values()), (taken, k)
    assert predicted > 100  # the quartic predicted contacts within the horizon in many cycles: noise
    assert lives  # and commitments were taken on them, each lapsing


def _edge(selection, matrix, base, cable) -> float:
    """How much of ``cable``'s own column (N) added to the wrench ``base`` the
    platform (W ``matrix``) can balance with ``cable`` released, by
    ``selection``'s step 1: bisection between a verdict kept and one lost."""
    states = np.zeros(16, dtype=np.int64)
    low, high = 0.0, 4000.0
    assert selection.keeps_workspace(cable, matrix, base, states)
    assert not selection.keeps_workspace(cable, matrix, base + high * matrix[:, cable], states)
    for _ in range(40):
        mid = 0.5 * (low + high)
        if selection.keeps_workspace(cable, matrix, base + mid * matrix[:, cable], states):
            low = mid
        else:
            high = mid
    return low


def test_a_release_whose_step_1_fails_at_the_measured_pose_lapses_and_ramps_back(config):
    """A release of L2 committed while the platform stands (its ramp takes
    L2 to the minimum); then the walker's load changes so that releasing L2
    would leave the workspace: with L2 at the minimum the other cables still
    balance the wrench, not the control margins around it. The commitment
    lapses in that very cycle, and L2's upper bound rises at the release ramp
    rate, a third of the step limit: its setpoint climbs one ramp step per
    cycle while the OTD wants more of it, equilibrium holding throughout."""
    rig = StandingRig(config, seed=5)
    manager = rig.manager
    pair = next(p for p in range(len(manager.pairs)) if manager.pair_name(p) == "L2-L6")
    for k in range(40):  # the filter settles
        rig.cycle(k)
    far = 10.0 ** 6  # the contact's deadline: never due while the test runs
    start = float(rig.setpoints[0, L2])  # L2's setpoint at the commit: where its ramp back ends
    for k in range(40, 60):  # committed, and renewed each cycle as a steady prediction would: down to the minimum
        manager.committed[pair] = Commitment(L2, 3.0, k, 0.0058, far, far, start)
        rig.cycle(k)
        assert manager.committed  # step 1 holds for the standing platform
    assert rig.setpoints[0, L2] == pytest.approx(config.tension.min_n)
    left = config.platforms[0]
    selection = ReleaseSelection.of(config)
    free = ReleaseSelection(selection.platform_of, np.zeros((1, 6)), selection.t_min, selection.t_max)
    matrix = wrench_matrix_at(left.home, left.anchors, left.attachments)
    margin_edge, free_edge = _edge(selection, matrix, rig.wrench[0], L2), _edge(free, matrix, rig.wrench[0], L2)
    assert free_edge > margin_edge + 50.0
    base, column = rig.wrench[0].copy(), matrix[:, L2]
    step = manager.ramps.ramp_step
    assert 3 * step == pytest.approx(config.interference.max_tension_rate_n_s * config.control.period_s)
    states = np.zeros(16, dtype=np.int64)
    lapsed, climbed = None, 0
    for k in range(60, 160):  # the load grows over 60 cycles to midway between the two edges, then stays
        rig.wrench[0] = base + min((k - 59) / 60.0, 1.0) * 0.5 * (margin_edge + free_edge) * column
        if lapsed is None:
            manager.committed[pair] = Commitment(L2, 3.0, k, 0.0058, far, far, start)
        before = rig.setpoints[0, L2]
        result = rig.cycle(k)
        view = rig.seen[0]
        keeps = selection.keeps_workspace(L2, view.wrench_matrix, view.wrench, states)
        if lapsed is None:
            assert [(e.kind, e.cable) for e in result.events] == ([] if keeps else [("lapse", "L2")])
            if keeps:
                continue
            lapsed = k  # in the very cycle step 1 failed at the measured pose
            assert not manager.committed
        assert rig.slack[0] <= config.interference.slack_tolerance_n  # equilibrium holds: the ramp governs
        if L2 not in manager.returning:
            break
        assert result.upper[0, L2] == pytest.approx(before + step)  # a ramp step above its last setpoint
        assert rig.setpoints[0, L2] <= result.upper[0, L2] + 1e-6
        climbed += rig.setpoints[0, L2] == pytest.approx(before + step)  # held back by the ramp: climbing at its rate
    assert lapsed is not None and climbed >= 3 and L2 not in manager.returning  # ramped back, then free again
    assert rig.setpoints[0, L2] > start  # what the load asks of it now: above where it was at the commit


@pytest.mark.parametrize("released, support", [(L2, L6), (L6, L2)])
def test_the_folded_length_is_the_fold_model_on_the_side_the_cable_came_from(config, released, support):
    """The released cable's length folded over its support
    (:func:`folded_lengths`, stacked cables, the side as the sign of L_md
    before the contact) is the fold model's, :func:`interference_point`,
    given the side as the vector from the support's axis to the released
    cable along their common perpendicular; longer than the straight cable,
    whichever of the pair is released."""
    manager = InterferenceManager(config, ORDER)
    left = config.platforms[0]
    homes = np.array([p.home for p in config.platforms])
    pair = next(p for p in range(len(manager.pairs)) if manager.pair_name(p) == "L2-L6")
    l_md, _ = pair_check(homes, manager.attachments, manager.anchors, manager.pairs.first, manager.pairs.second)
    touching = 0.008  # wider than the 5.8 mm between their axes at home: they fold
    assert not left.home[3:].any()  # home is not rotated: the attachment points are offsets from its centre
    points = left.attachments + left.home[:3]
    ends = [(left.anchors[c], points[c]) for c in (released, support)]
    # The common perpendicular of the two lines, signed from the support's axis to the released cable.
    (a1, b1), (a2, b2) = ends
    n = np.cross(b1 - a1, b2 - a2)
    n /= np.linalg.norm(n)
    side_vector = n * np.sign(np.dot(a1 - a2, n))
    expected = interference_point(*ends[0], *ends[1], touching, side_vector)[1]
    got = folded_lengths(homes, manager.attachments, manager.anchors, np.array([released]), np.array([support]),
                         np.array([np.sign(l_md[pair])]), touching)[0]
    assert got == pytest.approx(expected, abs=1e-12)
    assert got > np.linalg.norm(ends[0][1] - ends[0][0]) + 1e-7

"""Cable states, contacts, a-posteriori crossings, UID (section III) and the
cable selection of Fig. 3."""

from __future__ import annotations

import numpy as np
import pytest

from cdli_hil.interference.distances import FREE, RELEASED, SUPPORT, CablePairs, InterferenceMonitor
from cdli_hil.interference.selection import Candidate, Case, select_release

EPS = 0.005


def _monitor():
    # Four cables of one platform with distinct anchors: 6 pairs.
    anchors = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]])
    pairs = CablePairs.build(anchors, np.zeros(4, int))
    return pairs, InterferenceMonitor(pairs, 4, EPS, 10 * EPS)


def _pair(pairs, a, b):
    return next(p for p in range(len(pairs)) if {pairs.first[p], pairs.second[p]} == {a, b})


def _distances(pairs, values):
    l_md = np.full(len(pairs), 0.1)
    for (a, b), v in values.items():
        l_md[_pair(pairs, a, b)] = v
    return l_md


def test_states_follow_a_contact_from_beginning_to_end():
    pairs, mon = _monitor()
    inside = np.ones(len(pairs), bool)
    p01 = _pair(pairs, 0, 1)
    obs = mon.observe(_distances(pairs, {(0, 1): 0.02}), inside)
    assert obs.touching == () and (mon.states == FREE).all()
    obs = mon.observe(_distances(pairs, {(0, 1): 0.004}), inside)
    assert obs.touching == (p01,)
    mon.begin(10, p01, released=1)
    assert list(mon.states) == [SUPPORT, RELEASED, FREE, FREE]
    # Crossing through zero while released is the released cable bending: no fault.
    obs = mon.observe(_distances(pairs, {(0, 1): -0.003}), inside)
    assert obs.a_posteriori == () and obs.ended == ()
    obs = mon.observe(_distances(pairs, {(0, 1): 0.003}), inside)
    assert obs.ended == ()
    # Clear of each other again on the side they came from: the interference ends.
    obs = mon.observe(_distances(pairs, {(0, 1): 0.006}), inside)
    assert [c.pair for c in obs.ended] == [p01] and obs.ended[0].begin_cycle == 10
    assert (mon.states == FREE).all()


def test_contact_ends_when_the_meeting_point_leaves_a_segment():
    pairs, mon = _monitor()
    inside = np.ones(len(pairs), bool)
    p23 = _pair(pairs, 2, 3)
    mon.observe(_distances(pairs, {(2, 3): 0.004}), inside)
    mon.begin(0, p23, released=3)
    inside[p23] = False
    obs = mon.observe(_distances(pairs, {(2, 3): -0.02}), inside)
    assert [c.pair for c in obs.ended] == [p23]


def test_sign_change_without_release_is_a_posteriori():
    pairs, mon = _monitor()
    inside = np.ones(len(pairs), bool)
    mon.observe(_distances(pairs, {(0, 2): 0.008}), inside)
    obs = mon.observe(_distances(pairs, {(0, 2): -0.008}), inside)
    assert obs.a_posteriori == (_pair(pairs, 0, 2),)
    assert obs.touching == ()  # a crossing is a fault, not a new contact


def test_sign_change_outside_the_segments_is_not_an_interference():
    pairs, mon = _monitor()
    inside = np.zeros(len(pairs), bool)
    mon.observe(_distances(pairs, {(0, 2): 0.008}), inside)
    obs = mon.observe(_distances(pairs, {(0, 2): -0.008}), inside)
    assert obs.a_posteriori == () and obs.touching == ()


@pytest.mark.parametrize("kind", ["released-released", "support-support"])
def test_contact_between_two_released_or_two_support_cables_is_uid(kind):
    pairs, mon = _monitor()
    inside = np.ones(len(pairs), bool)
    mon.observe(_distances(pairs, {(0, 1): 0.004, (2, 3): 0.004}), inside)
    if kind == "released-released":
        mon.begin(0, _pair(pairs, 0, 1), released=1)
        mon.begin(0, _pair(pairs, 2, 3), released=2)
        newly = (1, 2)
    else:
        mon.begin(0, _pair(pairs, 0, 1), released=1)
        mon.begin(0, _pair(pairs, 2, 3), released=3)
        newly = (0, 2)
    obs = mon.observe(_distances(pairs, {(0, 1): 0.004, (2, 3): 0.004, newly: 0.004}), inside)
    assert obs.uid == (_pair(pairs, *newly),)
    assert _pair(pairs, *newly) not in obs.touching


def test_begin_refuses_a_cable_outside_the_pair():
    pairs, mon = _monitor()
    mon.observe(_distances(pairs, {(0, 1): 0.004}), np.ones(len(pairs), bool))
    with pytest.raises(ValueError):
        mon.begin(0, _pair(pairs, 0, 1), released=3)


# ---- Fig. 3 ---------------------------------------------------------------------

def test_case_1_prefers_the_platform_with_fewer_released_cables():
    a = Candidate(cable=1, keeps_workspace=True, released_on_platform=1, tension_n=50.0)
    b = Candidate(cable=13, keeps_workspace=True, released_on_platform=0, tension_n=900.0)
    assert select_release(a, b) == select_release(b, a)
    assert select_release(a, b).case == Case.BOTH_FEASIBLE and select_release(a, b).released == 13


def test_case_1_then_picks_the_lower_tension():
    a = Candidate(cable=1, keeps_workspace=True, released_on_platform=0, tension_n=400.0)
    b = Candidate(cable=5, keeps_workspace=True, released_on_platform=0, tension_n=120.0)
    assert select_release(a, b).released == 5
    assert select_release(b, a).released == 5


def test_cases_2_and_3_release_the_cable_that_keeps_the_workspace():
    a = Candidate(cable=1, keeps_workspace=True, released_on_platform=0, tension_n=900.0)
    b = Candidate(cable=5, keeps_workspace=False, released_on_platform=0, tension_n=20.0)
    assert select_release(a, b).case == Case.FIRST_ONLY and select_release(a, b).released == 1
    assert select_release(b, a).case == Case.SECOND_ONLY and select_release(b, a).released == 1


def test_case_4_is_the_uid():
    a = Candidate(cable=1, keeps_workspace=False, released_on_platform=0, tension_n=100.0)
    b = Candidate(cable=5, keeps_workspace=False, released_on_platform=0, tension_n=100.0)
    assert select_release(a, b).case == Case.UID and select_release(a, b).released is None


@pytest.mark.parametrize("l6_keeps_workspace, released", [(True, "L6"), (False, "L2")])
def test_a_renewed_prediction_keeps_its_cable_only_while_its_release_keeps_the_workspace(
        tmp_path, monkeypatch, l6_keeps_workspace, released, config):
    """A release chosen on an early prediction is judged again at each renewed
    one (the gait moves on, the tensions change): held while Fig. 3's step 1
    still holds at the newly predicted pose, chosen anew otherwise."""
    import csv

    from cdli_hil.harness.simulate import simulate
    from cdli_hil.interference.manager import Commitment, InterferenceManager
    from cdli_hil.interference.selection import ReleaseSelection

    original_update, original_keeps = InterferenceManager.update, ReleaseSelection.keeps_workspace
    l6 = 5  # cable 6 of the left platform

    def update(self, cycle, views):
        if cycle == 44:  # the first L2-L6 contact begins at 51: hold L6 as if chosen earlier
            pair = next(p for p in range(len(self.pairs.first)) if self.pair_name(p) == "L2-L6")
            self.committed[pair] = Commitment(l6, 7.0, cycle, 0.007, cycle + 9.0, cycle + 22.0, views[0].previous[l6])
        return original_update(self, cycle, views)

    def keeps(self, cable, *args):
        return l6_keeps_workspace if cable == l6 else original_keeps(self, cable, *args)

    monkeypatch.setattr(InterferenceManager, "update", update)
    monkeypatch.setattr(ReleaseSelection, "keeps_workspace", keeps)
    # 1.6 s: the gait's end ramp begins at 0.6 s, after the contact and its outcome.
    outcome = simulate(config.with_duration(1.6), tmp_path, show_progress=False)
    # Releasing L6 here really does lose the platform: why step 1 must be judged again.
    assert outcome.summary["safety_state"] == ("dkp_jump" if released == "L6" else "ok")
    with open(tmp_path / "events.csv", newline="") as f:
        events = [e for e in csv.DictReader(f) if e["pair"] == "L2-L6" and 44 <= int(e["cycle"]) <= 51]
    if released == "L6":  # held to the trip, before the contact
        assert [e["kind"] for e in events] == []
    else:  # chosen anew at the renewed prediction, and released at the contact
        assert [(e["kind"], e["cable"]) for e in events] == [("recommit", "L2"), ("begin", "L2")]


def test_heavy_walker_release_is_chosen_where_the_present_wrench_is_balanced():
    """A 97 kg walker's R2-R6 contact, 15 steps ahead (the 100-walker campaign's
    draw 9 with the oracle, cycle 93): at the pose predicted for the contact,
    step 1 fails for both cables with the present wrench (870 N up), though
    the contact comes at a pose where R2's release keeps the workspace under
    the wrench of that instant (1247 N up). Fig. 3 at the predicted geometry
    alone refused the release until 12 steps remained, and R2's 700 N ramped
    down faster than the other cables' step limit could take it over:
    equilibrium gave way, step 1 failed at the measured pose, the release
    lapsed, and R2 touched at 200 N. Where neither cable keeps the workspace
    at the predicted pose, the one that keeps it at the measured pose, with
    the wrench that is balanced there, is released."""
    from pathlib import Path

    from cdli_hil.config import load_config
    from cdli_hil.interference.selection import ReleaseSelection
    from cdli_hil.kinematics.geometry import wrench_matrix_at

    config = load_config(Path(__file__).resolve().parents[1] / "config" / "cdli.toml")
    right = config.platforms[1]
    selection = ReleaseSelection.of(config)
    states = np.full(16, FREE)
    r2, r6 = 9, 13
    at = lambda pose: wrench_matrix_at(np.array(pose), right.anchors, right.attachments)  # noqa: E731
    predicted = at([-0.2171, -0.1532, 0.4841, 0.0, 0.0093, 0.0])  # the oracle's pose at the contact
    measured = at([-0.0185, -0.1593, 0.4860, 0.0062, -0.0224, -0.0008])
    contact = at([-0.2236, -0.1529, 0.4817, -0.0248, 0.0328, -0.0057])  # where the contact came
    present = np.array([14.0, 51.4, 870.3, -3.0, -13.4, 1.2])
    at_contact = np.array([189.7, 34.0, 1247.4, -0.1, -74.9, 2.9])
    tensions = np.zeros(16)
    tensions[8:] = [245.4, 705.5, 20.0, 333.3, 458.6, 379.4, 41.5, 424.3]
    assert not selection.keeps_workspace(r2, predicted, present, states)
    assert not selection.keeps_workspace(r6, predicted, present, states)
    assert selection.keeps_workspace(r2, contact, at_contact, states)  # the physics at the contact allows R2
    assert selection.keeps_workspace(r2, measured, present, states)
    assert not selection.keeps_workspace(r6, measured, present, states)
    assert selection.select(r2, r6, [None, predicted], [None, present], states, tensions, [None, measured]) == r2
    # Where the predicted pose keeps it too, Fig. 3 there decides, as before.
    assert selection.select(r2, r6, [None, contact], [None, at_contact], states, tensions, [None, measured]) == r2

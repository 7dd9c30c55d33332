"""The paper's section V result on the default trial, scored against the
simulator's contacts: without IETA a release jumps and the touch comes loaded;
with IETA every released cable is at its minimum when the cables touch."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cdli_hil.config import load_config
from cdli_hil.harness.experiment import run_ieta_experiment
from cdli_hil.harness.simulate import simulate
from cdli_hil.interference.manager import METHODS
from cdli_hil.runtime.runfolder import RunFolder


@pytest.fixture(scope="module")
def report(tmp_path_factory, config):
    out = tmp_path_factory.mktemp("experiment")
    result = run_ieta_experiment(config, out)
    assert json.loads((out / "ieta_report.json").read_text()) == result
    for name in ("fig5_ieta.png", "fig6_tensions_without_ieta.png", "fig7_states.png", "fig8_tensions_with_ieta.png",
                 "fig9_release_tension.png"):
        assert (out / name).stat().st_size > 0
    return result


def test_both_runs_complete_and_cables_2_6_touch(report):
    for run in report["runs"].values():
        assert run["safety_state"] == "ok"
        assert run["touches"] >= 14  # two a stride on each platform
    assert all(e["pair"] in ("L2-L6", "R2-R6") for e in report["touches"])


def test_without_ieta_the_release_jumps_and_with_ieta_it_does_not(report):
    allowed = report["max_tension_step_allowed_n"]
    jumps = [e["max_step_without_ieta_n"] for e in report["touches"] if e["max_step_without_ieta_n"] is not None]
    assert max(jumps) > 3 * allowed  # the paper's discontinuity (over 700 N there)
    assert report["runs"]["ieta_on"]["max_tension_step_n"] <= allowed + 1e-6
    assert all(e["max_step_with_ieta_n"] <= allowed + 1e-6 for e in report["touches"])


def test_with_ieta_every_touch_finds_its_released_cable_at_the_minimum(report, config):
    """The purpose: released before the touch, ramped down monotonically from its
    commit; without IETA the touches come loaded. A commitment that lapsed
    untouched (a graze: the gait's end brings L2-L6 within a few hundredths of a
    millimetre of eps_e, the predicted contact does not come) is not followed by
    a touch of its pair within the horizon: no real touch was ramped back."""
    limit = report["loaded_above_n"]
    assert report["runs"]["ieta_on"]["loaded_touches"] == 0
    assert all(e["tension_at_touch_n"] <= limit and e["commit"] is not None and not e["setpoint_rose"]
               for e in report["touches"])
    assert report["runs"]["ieta_off"]["loaded_touches"] >= report["runs"]["ieta_off"]["touches"] // 2
    for graze in report["grazes"]:
        assert not any(t["pair"] == graze["pair"] and 0 <= t["at"] - graze["cycle"] <= config.horizon_steps
                       for t in report["touches"]), graze


def test_every_method_is_scored_at_every_touch(report):
    """Each method's error against the simulator's touch, at the commit and over
    the lead; the chosen one predicted every touch, and its margin covers it."""
    for e in report["touches"]:
        assert set(e["prediction"]) == set(METHODS)
        chosen = e["prediction"][report["chosen_method"]]
        assert chosen["error_at_commit_steps"] is not None and chosen["missed_cycles"] == 0
    assert report["chosen_largest_error_at_commit_steps"] <= report["commit_margin_steps"]


def test_a_late_commitment_shows_as_a_loaded_touch(tmp_path, config_file):
    """The scoring can fail: releases committed at most 3 steps ahead, when the
    ramp at the step limit just fits, with no margin, meet the touch with the
    released cable still loaded (the winch lags its setpoint)."""
    late = load_config(config_file(horizon_s="0.03", release_ramp_rate_n_s="15000.0", commit_margin_s="0.0"))
    simulate(late.with_duration(2.5), tmp_path, show_progress=False)
    found = RunFolder(tmp_path).touches
    assert found
    assert max(t.tension_at_touch_n for t in found) > 2 * late.tension.min_n
    assert np.isfinite([t.at for t in found]).all()

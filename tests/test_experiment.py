"""The paper's section V result on the default trial: the tension jump of a
release without IETA and its removal with IETA."""

from __future__ import annotations

import json

import pytest

from cdli_hil.harness.experiment import run_ieta_experiment


@pytest.fixture(scope="module")
def report(tmp_path_factory, config):
    out = tmp_path_factory.mktemp("experiment")
    result = run_ieta_experiment(config, out)
    assert json.loads((out / "ieta_report.json").read_text()) == result
    for name in ("fig5_ieta.png", "fig6_tensions_without_ieta.png", "fig7_states.png", "fig8_tensions_with_ieta.png"):
        assert (out / name).stat().st_size > 0
    return result


def test_both_runs_complete_and_cables_2_6_interfere(report):
    for run in report["runs"].values():
        assert run["safety_state"] == "ok"
        assert run["events"] >= 2
    assert all(e["pair"] in ("L2-L6", "R2-R6") for e in report["events"])


def test_without_ieta_the_release_jumps_and_with_ieta_it_does_not(report):
    allowed = report["max_tension_step_allowed_n"]
    jumps = [e["max_step_without_ieta_n"] for e in report["events"] if e["max_step_without_ieta_n"] is not None]
    assert max(jumps) > 3 * allowed  # the paper's discontinuity (over 700 N there)
    assert report["runs"]["ieta_on"]["max_tension_step_n"] <= allowed + 1e-6
    assert all(e["max_step_with_ieta_n"] <= allowed + 1e-6 for e in report["events"])


def test_quadratic_and_quartic_predictions_agree(report):
    """The paper: the quadratic (6) and quartic (11) forms give similar results;
    both predict the contact to within a few steps over the horizon."""
    pairs = [(e["prediction_error_steps"]["distance"], e["prediction_error_steps"]["quartic"]) for e in report["events"]]
    pairs = [(d, q) for d, q in pairs if d is not None and q is not None]
    assert len(pairs) >= 10
    close = [abs(d - q) < 0.1 for d, q in pairs]
    assert sum(close) >= 0.8 * len(pairs)
    assert max(q for _, q in pairs) < 4.0


def test_the_end_of_each_interference_is_predicted(report):
    ended = [e for e in report["events"] if e["end"] is not None]
    assert ended and all(e["end_prediction_error_steps"] is not None for e in ended)
    assert max(e["end_prediction_error_steps"] for e in ended) < 3.0

"""``[interference] log_predictors``: "chosen" computes IETA with the configured
predictor alone. The releases are that predictor's either way, so a lock-step
trial must be the same, bit for bit, with "all" (every predictor on the
closest pairs, for the log's comparison) and with "chosen", but for the log's
columns of the other predictors, NaN; and those are never run, nor fed the
cycle's estimates."""

from __future__ import annotations

from collections import Counter
from dataclasses import replace

import numpy as np
import pytest

from cdli_hil.harness.simulate import simulate
from cdli_hil.interference.predictors import METHODS, stage
from cdli_hil.runtime.runfolder import RunFolder

DURATION_S = 3.0  # the gait's ramp and more than a stride: cables approach, releases are committed


def _run(config, log_predictors: str, out, monkeypatch) -> tuple[RunFolder, Counter]:
    """A lock-step trial, and the calls of each predictor's ``steps`` and
    ``observe`` by its method's name (in every IetaStage the run builds)."""
    calls: Counter = Counter()
    built = stage.IetaStage.__init__

    def counter(bound, key):
        def counted(*args, **kwargs):
            calls[key] += 1
            return bound(*args, **kwargs)
        return counted

    def counting(self, cfg, cables, estimate_order):
        built(self, cfg, cables, estimate_order)
        for method, predictor in zip(METHODS, self.predictors):
            for name in ("steps", "observe"):
                setattr(predictor, name, counter(getattr(predictor, name), (method, name)))

    with monkeypatch.context() as patch:
        patch.setattr(stage.IetaStage, "__init__", counting)
        cfg = replace(config, interference=replace(config.interference, log_predictors=log_predictors))
        outcome = simulate(cfg.with_duration(DURATION_S), out, show_progress=False)
    assert outcome.summary["safety_state"] == "ok"
    return RunFolder(out), calls


@pytest.mark.parametrize("method", ["model", "stride"])  # the default's, and the one that learns from every cycle
def test_chosen_runs_the_configured_predictor_alone_and_releases_as_all(config, tmp_path, monkeypatch, method):
    config = replace(config, interference=replace(config.interference, ieta_method=method))
    every, every_calls = _run(config, "all", tmp_path / "all", monkeypatch)
    alone, alone_calls = _run(config, "chosen", tmp_path / "chosen", monkeypatch)

    assert all(every_calls[m, "steps"] for m in METHODS)  # "all" runs each (the counting sees them)
    assert every_calls["stride", "observe"] and alone_calls[method, "steps"]
    others = [m for m in METHODS if m != method]
    assert not any(alone_calls[m, name] for m in others for name in ("steps", "observe")), alone_calls

    # The releases and everything the rig saw: the same events and log, bit for bit.
    assert alone.events == every.events
    assert any(e["kind"] == "commit" for e in every.events)
    other_columns = {f"ieta_{m}_{s}" for m in others for s in ("L", "R")}
    assert set(alone.log) == set(every.log)  # the same columns: tools reading the CSV keep working
    for name, values in every.log.items():
        if name.startswith("wall_"):
            continue
        if name in other_columns:
            assert np.isnan(alone.log[name]).all(), name
            continue
        np.testing.assert_array_equal(alone.log[name], values, err_msg=name)
    assert any(np.isfinite(every.log[c]).any() for c in other_columns)  # the columns "chosen" leaves out were not empty
    assert np.isfinite(alone.log[f"ieta_{method}_L"]).any() or np.isfinite(alone.log[f"ieta_{method}_R"]).any()

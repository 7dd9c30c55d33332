"""A simulator that fails fails the run: its error is reported in one line with
the error exit code, instead of a trip on the silent nodes it leaves behind."""

from __future__ import annotations

import json

from cdli_hil.cli import main
from cdli_hil.runtime.exitcode import ExitCode
from firmware_sim.prototype import Prototype

FAILS_AT = 30  # the simulator's sampling in this SYNC raises


def _failing_sample(monkeypatch):
    """The nodes' sampling (one call per SYNC) raises after FAILS_AT calls."""
    original = Prototype.sample_into
    calls = {"n": 0}

    def failing(self, readings, at):
        calls["n"] += 1
        if calls["n"] > FAILS_AT:
            raise FloatingPointError("the physics diverged\nat step 3001")
        return original(self, readings, at)

    monkeypatch.setattr(Prototype, "sample_into", failing)


def test_an_error_in_the_simulator_ends_the_run_in_one_line(tmp_path, monkeypatch, capsys):
    _failing_sample(monkeypatch)
    out = tmp_path / "run"
    code = main(["simulate", "--out", str(out), "--quiet", "--duration", "2.0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == ExitCode.ERROR
    assert len(err) == 1 and "simulator" in err[0] and "FloatingPointError: the physics diverged at step 3001" in err[0]
    # The run ended within the missing-frame and brake-confirmation limits after the
    # failure, not at the end of the trial; its folder is complete.
    summary = json.loads((out / "summary.json").read_text())
    assert summary["cycles"] < 60 and summary["safety_state"] == "missing_frames"


def test_a_scenario_whose_simulator_fails_fails_in_the_matrix(tmp_path, monkeypatch, config):
    """Not a pass for a scenario expecting missing frames: the frames went
    missing because the simulator broke, not because of the fault."""
    from cdli_hil.harness.faultmatrix import format_matrix, run_scenario
    from cdli_hil.harness.scenarios import load_scenario

    _failing_sample(monkeypatch)
    row = run_scenario(config, load_scenario("node_dead_L7"), tmp_path)
    assert not row["passed"] and row["state"] == "simulator_error" and "FloatingPointError" in row["trip"]
    assert "FAIL: simulator_error" in format_matrix([row])

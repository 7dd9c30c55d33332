"""A simulator that fails fails the run: its error is reported in one line with
the error exit code, instead of a trip on the silent nodes it leaves behind."""

from __future__ import annotations

import json

from cdli_hil.cli import main
from cdli_hil.runtime.exitcode import ExitCode
from firmware_sim.prototype import Prototype

FAILS_AT = 30  # the simulator's sample of this cycle raises


def test_an_error_in_the_simulator_ends_the_run_in_one_line(tmp_path, monkeypatch, capsys):
    original = Prototype.sample
    calls = {"n": 0}

    def failing(self):
        calls["n"] += 1
        if calls["n"] > FAILS_AT:
            raise FloatingPointError("the physics diverged\nat step 3001")
        return original(self)

    monkeypatch.setattr(Prototype, "sample", failing)
    out = tmp_path / "run"
    code = main(["simulate", "--out", str(out), "--quiet", "--duration", "2.0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == ExitCode.ERROR
    assert len(err) == 1 and "simulator" in err[0] and "FloatingPointError: the physics diverged at step 3001" in err[0]
    # The run ended within the missing-frame and brake-confirmation limits after the
    # failure, not at the end of the trial; its folder is complete.
    summary = json.loads((out / "summary.json").read_text())
    assert summary["cycles"] < 60 and summary["safety_state"] == "missing_frames"

"""The command line's own options: ``--version``; ``-v`` for the stack's
progress messages on stderr (before or after the command), none without it;
``--scheduler`` without the ``dask`` extra, one line naming it."""

from __future__ import annotations

import sys
from importlib import metadata

import pytest

from cdli_hil.cli import main
from cdli_hil.config import DEFAULT_CONFIG
from cdli_hil.runtime.exitcode import ExitCode


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"cdli-hil {metadata.version('cdli-hil')}"


@pytest.mark.parametrize("argv", [["-v", "simulate"], ["simulate", "--verbose"]], ids=["before", "after"])
def test_verbose_logs_the_bus_the_trial_and_its_end(tmp_path, capsys, argv):
    assert main([*argv, "--duration", "0.05", "--quiet", "--out", str(tmp_path / "run")]) == ExitCode.OK
    err = capsys.readouterr().err.splitlines()
    assert any(line.startswith("cdli-hil: cdli_hil.drivers.bus: bus opened: interface virtual") for line in err), err
    assert any("cdli_hil.runtime.trial: trial: 5 cycles at 100 Hz, lock-step" in line for line in err), err
    assert any("trial ended after 5 cycles: ok" in line for line in err), err


def test_without_verbose_no_progress_lines(tmp_path, capsys):
    assert main(["simulate", "--duration", "0.05", "--quiet", "--out", str(tmp_path / "run")]) == ExitCode.OK
    assert capsys.readouterr().err == ""


def test_scheduler_without_dask_is_one_line_naming_the_extra(tmp_path, capsys, monkeypatch):
    spec = tmp_path / "one.toml"
    spec.write_text(f'config = "{DEFAULT_CONFIG}"\nduration_s = 0.1\n[axes]\nscenarios = ["none"]\nseeds = [1]\n')
    monkeypatch.setitem(sys.modules, "distributed", None)  # as where it is not installed: its import fails
    code = main(["campaign", str(spec), "--out", str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:1", "--quiet"])
    err = capsys.readouterr().err.splitlines()
    assert code == ExitCode.ERROR and len(err) == 1, err
    assert "pip install 'cdli-hil[dask]'" in err[0] and "--scheduler tcp://127.0.0.1:1" in err[0]

"""A run folder holds one run and explains itself (issue 24, items 7 and 8).

A folder that holds a run already is refused in one line (exit 1) unless
``--overwrite``, which removes that run's files (and nothing else) before the new
run writes; ``simulate``'s own folder, ``runs/simulate``, is replaced by each run.
``summary.json`` names the software's version, the start (UTC), the host, the
DBC's hash and the copy of the configuration as run, which loads alone to the
same Config.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import socket
from datetime import UTC, datetime
from importlib.metadata import version

import numpy as np

from cdli_hil.cli import main
from cdli_hil.config import FD_CONFIG, load_config, resolved_config
from cdli_hil.runtime.exitcode import ExitCode


def _simulate(capsys, *argv: str) -> tuple[int, str]:
    code = main(["simulate", "--quiet", "--duration", "0.1", *argv])
    return code, capsys.readouterr().err


def _trip_scenario(tmp_path):
    """winch_fault_flag_R8's fault from the first cycle: a trip at once."""
    path = tmp_path / "trip-now.toml"
    path.write_text('description = "R8 faulty from the start"\nexpected = "winch_fault"\ndetect_within_cycles = 1\n'
                    'brake_within_cycles = 2\nduration_s = 0.1\n\n'
                    '[[faults]]\nkind = "winch_fault_flag"\ntarget = "WINCH_R8"\nstart_s = 0.0\n')
    return path


def test_a_folder_holding_a_run_is_refused_in_one_line_and_left_as_it_was(tmp_path, capsys):
    out = tmp_path / "s1"
    assert _simulate(capsys, "--out", str(out))[0] == ExitCode.OK
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    code, err = _simulate(capsys, "--out", str(out))
    assert code == ExitCode.ERROR and len(err.splitlines()) == 1, err
    assert str(out) in err and "holds a run already (summary.json)" in err and "--overwrite" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_run_refuses_a_folder_holding_a_crashed_run_before_the_bus(tmp_path, capsys):
    """A run killed mid-way leaves its cycles.csv and no summary: a run all the same."""
    out = tmp_path / "session"
    out.mkdir()
    (out / "cycles.csv").write_text("cycle\n0\n")
    code = main(["run", "--quiet", "--duration", "0.05", "--out", str(out),
                 "-i", "virtual", "-c", f"nobody-{tmp_path.name}", "--ignore-config"])
    err = capsys.readouterr().err
    assert code == ExitCode.ERROR and len(err.splitlines()) == 1 and "holds a run already (cycles.csv)" in err, err
    assert sorted(p.name for p in out.iterdir()) == ["cycles.csv"]


def test_overwrite_removes_the_previous_run_and_nothing_else(tmp_path, state_dir, capsys):
    """The first run trips (trip.json; the simulated rig is not latched) and logs
    to BLF; the second, with --overwrite, ends ok: no stale trip.json nor the
    other log beside its "ok"."""
    out = tmp_path / "s1"
    code, _ = _simulate(capsys, "--out", str(out), "--scenario", str(_trip_scenario(tmp_path)), "--can-log", "first.blf")
    assert code == ExitCode.SAFE_STATE and (out / "trip.json").exists() and (out / "first.blf").exists()
    assert not list(state_dir.rglob("*"))
    (out / "notes.txt").write_text("R8 replaced\n")
    code, err = _simulate(capsys, "--out", str(out), "--overwrite")
    assert code == ExitCode.OK, err
    assert json.loads((out / "summary.json").read_text())["safety_state"] == "ok"
    assert not (out / "trip.json").exists() and not (out / "first.blf").exists()
    assert (out / "notes.txt").read_text() == "R8 replaced\n" and (out / "can.log").exists()


def test_simulate_replaces_its_own_default_folder(tmp_path, monkeypatch, capsys):
    """The README's first command, run again (the second time with the rig fixed):
    runs/simulate holds the last run alone."""
    monkeypatch.chdir(tmp_path)
    assert _simulate(capsys, "--scenario", str(_trip_scenario(tmp_path)))[0] == ExitCode.SAFE_STATE
    code, err = _simulate(capsys)
    assert code == ExitCode.OK, err
    out = tmp_path / "runs" / "simulate"
    assert json.loads((out / "summary.json").read_text())["safety_state"] == "ok" and not (out / "trip.json").exists()


def _assert_same_config(a, b, where="config"):
    if dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            if f.name != "path":  # where each was read from
                _assert_same_config(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, tuple):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same_config(x, y, f"{where}[{i}]")
    else:
        np.testing.assert_array_equal(a, b, err_msg=where)


def test_the_summary_names_version_start_host_dbc_and_a_config_copy_that_runs_alone(tmp_path, capsys):
    """On the FD configuration (an include chain, the DBC relative to the
    included file) with --rate and --duration: the copy, moved elsewhere,
    loads to the Config that ran and gives the same log."""
    out = tmp_path / "fd"
    before = datetime.now(UTC).replace(microsecond=0)
    code, err = _simulate(capsys, "--config", str(FD_CONFIG), "--rate", "200", "--out", str(out))
    assert code == ExitCode.OK, err
    summary = json.loads((out / "summary.json").read_text())
    started = datetime.fromisoformat(summary["started_utc"].replace("Z", "+00:00"))
    assert summary["started_utc"].endswith("Z") and before <= started <= datetime.now(UTC)
    assert summary["version"] == version("cdli-hil") and summary["host"] == socket.gethostname()
    ran = load_config(FD_CONFIG).with_rate(200.0).with_duration(0.1)
    assert summary["dbc_sha256"] == hashlib.sha256(ran.dbc_path.read_bytes()).hexdigest()
    assert summary["config_source"] == str(FD_CONFIG)
    moved = tmp_path / "elsewhere" / "copy.toml"
    moved.parent.mkdir()
    (out / summary["config"]).rename(moved)
    _assert_same_config(load_config(moved), ran)
    code, err = main(["simulate", "--quiet", "--config", str(moved), "--out", str(tmp_path / "again")]), capsys.readouterr().err
    assert code == ExitCode.OK, err
    assert json.loads((tmp_path / "again" / "summary.json").read_text())["log_sha256"] == summary["log_sha256"]


def test_the_config_copy_is_the_config_that_ran_not_its_file(tmp_path, config):
    """A caller's change (the IETA experiment's IETA off) is in the copy too."""
    import tomli_w

    off = dataclasses.replace(config, interference=dataclasses.replace(config.interference, ieta_enabled=False))
    path = tmp_path / "off.toml"
    path.write_text(tomli_w.dumps(resolved_config(off)))
    _assert_same_config(load_config(path), off)


def test_the_config_copy_keeps_the_bus_timing(tmp_path):
    """``[bus.timing]`` (a table of python-can's keys beside ``[bus]``) is in the copy, and reloads."""
    import tomli_w

    with_timing = tmp_path / "timing.toml"
    with_timing.write_text(f'include = "{FD_CONFIG}"\n\n[bus.timing]\nf_clock = 80000000\nnom_brp = 1\n'
                           "nom_tseg1 = 63\nnom_tseg2 = 16\nnom_sjw = 16\ndata_brp = 1\ndata_tseg1 = 11\n"
                           "data_tseg2 = 4\ndata_sjw = 4\n")
    ran = load_config(with_timing)
    assert ran.bus.timing is not None
    copy = tmp_path / "copy.toml"
    copy.write_text(tomli_w.dumps(resolved_config(ran)))
    _assert_same_config(load_config(copy), ran)


def test_replay_writes_only_into_a_folder_of_its_own(tmp_path, capsys):
    """The replay's folder follows the same rule, and is never the recorded run's,
    whose log it reads: that is refused in one line, the recording left as it was."""
    recorded = tmp_path / "rec"
    assert _simulate(capsys, "--out", str(recorded))[0] == ExitCode.OK
    before = {p.name: p.read_bytes() for p in recorded.iterdir()}
    log = str(recorded / "can.log")
    assert main(["replay", log, "--quiet", "--out", str(recorded)]) == ExitCode.ERROR
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "the recorded run's" in err
    assert {p.name: p.read_bytes() for p in recorded.iterdir()} == before
    out = tmp_path / "replay"
    assert main(["replay", log, "--quiet", "--out", str(out)]) == ExitCode.OK
    assert main(["replay", log, "--quiet", "--out", str(out)]) == ExitCode.ERROR
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "--overwrite" in err
    assert main(["replay", log, "--quiet", "--out", str(out), "--overwrite"]) == ExitCode.OK
    alone = tmp_path / "alone"  # the log and its summary copied without the configuration they name
    alone.mkdir()
    for name in ("can.log", "summary.json"):
        (alone / name).write_bytes((recorded / name).read_bytes())
    capsys.readouterr()
    assert main(["replay", str(alone / "can.log"), "--quiet", "--out", str(tmp_path / "r2")]) == ExitCode.ERROR
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "resolved_config.toml is not beside it" in err and "--config" in err

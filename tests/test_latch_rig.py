"""The latch belongs to the rig, not to a folder of runs (issue 24, item 1).

A run that ends in the safe state latches the rig it ran on, named by its bus
(interface and channel), in the state folder (``CDLI_HIL_STATE_DIR``: each test
has its own, tests/conftest.py). No ``--out``, no deleted run folder starts a
latched rig; a latch on one rig neither refuses nor is cleared by another. The
rigs are firmware_sim nodes on python-can's in-process virtual bus, one channel
each, as tests/test_two_runs.py keeps them.
"""

from __future__ import annotations

import shutil

import pytest

from cdli_hil.cli import main
from cdli_hil.drivers.bus import BusOptions
from cdli_hil.runtime.exitcode import ExitCode
from cdli_hil.safety.latch import LATCH_FOLDER, Latch
from firmware_sim.node import start_in_process

WINCH_FAULT = {"kind": "winch_fault_flag", "target": "WINCH_R8", "start_s": 0.0}  # trips the first cycle
DURATION_S = 0.2


def _nodes(config, channel: str, faults=()):
    return start_in_process(str(config.path), "virtual", channel, True, config.control.rate_hz, list(faults), DURATION_S)


def _run(channel: str, out, capsys) -> tuple[int, str]:
    code = main(["run", "--lockstep", "--quiet", "--duration", str(DURATION_S), "--out", str(out),
                 "-i", "virtual", "-c", channel, "--ignore-config"])
    return code, capsys.readouterr().err


def _run_on_rig(config, channel: str, out, capsys, faults=()) -> tuple[int, str]:
    nodes = _nodes(config, channel, faults)
    try:
        return _run(channel, out, capsys)
    finally:
        nodes.stop()


def _reset(channel: str, capsys) -> tuple[int, str]:
    code = main(["reset", "-i", "virtual", "-c", channel, "--ignore-config", "--seconds", "0.2"])
    captured = capsys.readouterr()
    return code, captured.out + captured.err


def _trip(config, channel: str, out, capsys) -> None:
    code, err = _run_on_rig(config, channel, out, capsys, [WINCH_FAULT])
    assert code == ExitCode.SAFE_STATE, err
    assert (out / "trip.json").exists()


def _assert_refused_latched(code: int, err: str, out) -> None:
    assert code == ExitCode.SAFE_STATE and len(err.splitlines()) == 1, err
    assert "latched in its safe state" in err and "winch_fault" in err and "cdli-hil reset" in err
    assert not out.exists()  # refused before a folder, a bus or a cycle


def test_a_latched_rig_refuses_a_run_into_any_other_folder(tmp_path, config, state_dir, capsys):
    _trip(config, "latch-elsewhere", tmp_path / "runs" / "first", capsys)
    assert [p.name for p in (state_dir / LATCH_FOLDER).iterdir()] == ["virtual+latch-elsewhere.json"]
    for out in (tmp_path / "other" / "s1", tmp_path / "s2", tmp_path / "runs" / "first" / "nested"):
        code, err = _run("latch-elsewhere", out, capsys)  # no simulator: a run that started would say so
        _assert_refused_latched(code, err, out)


def test_deleting_the_tripped_run_and_its_folder_does_not_unlatch_the_rig(tmp_path, config, capsys):
    session = tmp_path / "session"
    _trip(config, "latch-deleted", session / "s1", capsys)
    shutil.rmtree(session)
    code, err = _run("latch-deleted", session / "s1", capsys)
    _assert_refused_latched(code, err, session / "s1")


def test_a_latch_on_one_rig_neither_refuses_another_nor_is_cleared_by_its_reset(tmp_path, config, capsys):
    """Two rigs on two channels, their run folders side by side: the first's
    trip leaves the second free to run; once both have tripped, the first's
    reset (a healthy rig) clears the first's latch alone."""
    runs = tmp_path / "runs"
    _trip(config, "rig-a", runs / "a1", capsys)
    code, err = _run_on_rig(config, "rig-b", runs / "b1", capsys)
    assert code == ExitCode.OK, err
    _trip(config, "rig-b", runs / "b2", capsys)

    nodes = _nodes(config, "rig-a")  # the faulty winch replaced
    try:
        code, said = _reset("rig-a", capsys)
    finally:
        nodes.stop()
    assert code == ExitCode.OK and f"winch_fault of {(runs / 'a1').resolve()} cleared" in said, said
    assert (runs / "a1" / "reset.json").exists()
    code, err = _run_on_rig(config, "rig-a", runs / "a2", capsys)
    assert code == ExitCode.OK, err
    code, err = _run("rig-b", runs / "b3", capsys)
    _assert_refused_latched(code, err, runs / "b3")


def test_reset_of_a_rig_that_is_not_latched_says_so_without_reading_it(capsys):
    code, said = _reset("never-tripped", capsys)  # no simulator on the channel: nothing is read
    assert code == ExitCode.OK and "nothing to reset" in said and "virtual channel 'never-tripped'" in said


def test_reset_refuses_the_old_runs_option_in_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        main(["reset", "--runs", str(tmp_path), "-i", "virtual", "-c", "x"])
    err = capsys.readouterr().err
    assert stop.value.code == ExitCode.ERROR and len(err.splitlines()) == 1
    assert "--runs is gone" in err and "-i, -c" in err


def test_the_latch_is_named_by_interface_and_channel_however_they_are_given(monkeypatch, config):
    """Distinct channels give distinct files, whatever characters they hold, and
    python-can's environment names the same rig as the command line does."""
    channels = ["ff11::1", "ff11__1", "ff11%3A%3A1", "a+b", "a", "+b", "vcan0", "0"]
    paths = {Latch.of_rig(BusOptions("udp_multicast", c)).path for c in channels}
    assert len(paths) == len(channels) and all(p.parent.name == LATCH_FOLDER for p in paths)
    assert Latch.of_rig(BusOptions("socketcan", "vcan0")).path.name == "socketcan+vcan0.json"
    assert Latch.of_rig(BusOptions("virtual", "vcan0")).path != Latch.of_rig(BusOptions("socketcan", "vcan0")).path
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "vcan0")
    from_config = Latch.of_rig(BusOptions(interface=None, channel=None, ignore_config=False).on(config.bus))
    assert from_config.path == Latch.of_rig(BusOptions("socketcan", "vcan0")).path


def test_a_state_folder_that_cannot_hold_a_latch_refuses_the_run_before_it_starts(tmp_path, monkeypatch, capsys):
    """A trip must never go unlatched: where the latch could not be written the
    run does not start (one line naming the folder, exit 1)."""
    (tmp_path / "a-file").write_text("")
    monkeypatch.setenv("CDLI_HIL_STATE_DIR", str(tmp_path / "a-file" / "state"))
    out = tmp_path / "run"
    code, err = _run("unwritable-state", out, capsys)
    assert code == ExitCode.ERROR and len(err.splitlines()) == 1, err
    assert str(tmp_path / "a-file") in err and not out.exists()

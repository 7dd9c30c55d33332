"""``cdli-hil replay``: a recorded run replays with every setpoint matching; a
log edited in one frame diverges first in that frame's cycle."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from cdli_hil.cli import main
from cdli_hil.config import DEFAULT_CONFIG
from cdli_hil.drivers.codec import FrameCodec
from cdli_hil.harness.replay import replay, replay_config
from cdli_hil.harness.simulate import simulate
from cdli_hil.runtime.exitcode import ExitCode

CYCLES = 100  # one second at the default 100 Hz


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, config) -> Path:
    """A short lock-step run's folder (can.log, summary.json)."""
    out = tmp_path_factory.mktemp("recorded")
    outcome = simulate(config.with_duration(CYCLES / 100.0), out, show_progress=False)
    assert outcome.summary["safety_state"] == "ok" and outcome.summary["cycles"] == CYCLES
    return out


def edited(src: Path, dst: Path, codec: FrameCodec, cycle: int, name: str, change: Callable[[dict], None]) -> Path:
    """Copy the log ``src`` to ``dst`` with the frame ``name`` of ``cycle`` changed
    by ``change`` and re-encoded (E2E CRC recomputed, alive counter kept)."""
    frames = list(can.LogReader(str(src)))
    c = codec[name]
    k = -1
    for msg in frames:
        if msg.arbitration_id == codec["SYNC"].frame_id:
            k += 1
        elif k == cycle and msg.arbitration_id == c.frame_id:
            values = c.decode(bytes(msg.data))
            change(values)
            data = c.encode(values, c.alive(values))
            assert data != bytes(msg.data)
            msg.data = bytearray(data)
            break
    else:
        raise AssertionError(f"no {name} in cycle {cycle}")
    dst.parent.mkdir(parents=True, exist_ok=True)
    with can.Logger(str(dst)) as logger:
        for msg in frames:
            logger(msg)
    return dst


def test_a_recorded_run_replays_with_every_setpoint_matching(recorded, tmp_path, capsys):
    code = main(["replay", str(recorded / "can.log"), "--out", str(tmp_path / "replay"), "--quiet"])
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert f"all {CYCLES} cycles match: {16 * CYCLES} setpoint frames" in printed
    summary = json.loads((tmp_path / "replay" / "summary.json").read_text())
    assert summary["replay"]["matched"] and summary["replay"]["frames"]["SETPOINT"] == 16 * CYCLES
    # The replayed controller read what the recorded one read, cycle by cycle:
    # its per-cycle log (true poses, estimates, setpoints, counts) is the same.
    recorded_summary = json.loads((recorded / "summary.json").read_text())
    assert summary["cycles"] == CYCLES
    assert summary["log_sha256"] == recorded_summary["log_sha256"]


def test_a_blf_copy_of_the_log_replays_too(recorded, tmp_path):
    blf = tmp_path / "copy" / "can.blf"
    blf.parent.mkdir()
    with can.Logger(str(blf)) as logger:
        for msg in can.LogReader(str(recorded / "can.log")):
            logger(msg)
    result = replay(blf, replay_config(blf), tmp_path / "replay", show_progress=False)
    assert result.matched and result.cycles == CYCLES and result.frames["SETPOINT"] == 16 * CYCLES


def test_an_edited_cable_length_diverges_in_its_cycle(recorded, codec, tmp_path, capsys):
    """20 um more on one encoder in cycle 50: accepted (CRC recomputed), and the
    setpoints of that very cycle differ; every cycle before matches."""
    name = "WINCH_L3_FB"
    log = edited(recorded / "can.log", tmp_path / "edited" / "can.log", codec, 50, name,
                 lambda v: v.__setitem__(f"{name}_CableLength", v[f"{name}_CableLength"] + 20e-6))
    out = tmp_path / "replay"
    code = main(["replay", str(log), "--out", str(out), "--quiet"])
    printed = capsys.readouterr().out
    assert code == ExitCode.DIVERGED, printed
    assert "first divergence: cycle 50 (t = 0.500 s), SETPOINT_" in printed
    summary = json.loads((out / "summary.json").read_text())
    first = summary["replay"]["first_divergence"]
    assert first["cycle"] == 50 and first["message"].startswith("SETPOINT_")
    assert first["recorded"]["Tension"] != first["replayed"]["Tension"]
    assert first["recorded"]["Alive"] == first["replayed"]["Alive"] == 50 % 15
    assert summary["frames_rejected"] == 0  # the edited frame passed its E2E check
    assert summary["safety_state"] == "ok"


def test_an_edited_recorded_setpoint_is_named(recorded, codec, tmp_path):
    name = "SETPOINT_R3"
    log = edited(recorded / "can.log", tmp_path / "edited" / "can.log", codec, 20, name,
                 lambda v: v.__setitem__(f"{name}_Tension", v[f"{name}_Tension"] + 0.05))
    result = replay(log, replay_config(log), tmp_path / "replay", show_progress=False)
    d = result.divergence
    assert not result.matched and result.exit_code == ExitCode.DIVERGED
    assert (d.cycle, d.message, d.replayed.name) == (20, name, name)
    assert d.recorded_values["Tension"] == pytest.approx(d.replayed_values["Tension"] + 0.05)
    assert d.note == "" and result.diverging_cycles == 1  # the controller itself did the same


def test_a_replayed_trip_the_recording_lacks_is_a_divergence(recorded, codec, tmp_path):
    name = "WINCH_R2_FB"
    log = edited(recorded / "can.log", tmp_path / "edited" / "can.log", codec, 30, name,
                 lambda v: v.__setitem__(f"{name}_Fault", 1))
    result = replay(log, replay_config(log), tmp_path / "replay", show_progress=False)
    d = result.divergence
    assert d.cycle == 30 and d.recorded.name == "SETPOINT_L1" and d.replayed.name == "BRAKE_CMD"
    assert d.replayed_values["Engage"] == 1
    assert result.safety_state == "winch_fault" and "tripped" in d.note and "winch fault" in d.note
    # The replayed run ended once braking was confirmed or given up: the cycles after are unanswered.
    assert result.replayed_cycles < CYCLES and result.diverging_cycles == CYCLES - 30


def _without_first_sync(src: Path, dst: Path) -> None:
    lines = src.read_text().splitlines(keepends=True)
    dst.write_text("".join(lines[1:]))  # the log opens with SYNC(0)


@pytest.mark.parametrize("make, reason", [
    (lambda src, dst: dst.write_text(""), "empty CAN log"),
    (lambda src, dst: dst.write_text("not a candump line\n"), "cannot read as a CAN log"),
    (lambda src, dst: dst.write_text("".join(line for line in src.read_text().splitlines(keepends=True)
                                             if " 090#" not in line)), "no SYNC frames"),
    (_without_first_sync, "SYNC of cycle 1 where cycle 0 was due"),
    (lambda src, dst: None, "no such file"),
])
def test_a_log_that_cannot_be_replayed_is_named(recorded, tmp_path, capsys, make, reason):
    log = tmp_path / "bad" / "can.log"
    log.parent.mkdir()
    make(recorded / "can.log", log)
    code = main(["replay", str(log), "--out", str(tmp_path / "replay"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1
    assert str(log) in err and reason in err
    assert not (tmp_path / "replay").exists()  # refused before anything ran


def test_the_config_and_rate_come_from_the_summary_beside_the_log(tmp_path, config):
    (tmp_path / "summary.json").write_text(json.dumps({"config": str(DEFAULT_CONFIG), "rate_hz": 50.0}))
    log = tmp_path / "can.log"
    assert replay_config(log).control.rate_hz == 50.0
    assert replay_config(log, rate_hz=200.0).control.rate_hz == 200.0
    assert replay_config(tmp_path / "elsewhere" / "can.log").control.rate_hz == config.control.rate_hz


def test_a_run_logged_as_blf_by_its_suffix_replays(tmp_path, config):
    """The CAN log's format follows its name (--can-log): BLF keeps what the
    candump format cannot (the error-frame classes)."""
    config = config.with_duration(0.2)
    simulate(config, tmp_path / "rec", show_progress=False, can_log="can.blf")
    assert not (tmp_path / "rec" / "can.log").exists()
    result = replay(tmp_path / "rec" / "can.blf", config, tmp_path / "replay", show_progress=False)
    assert result.matched and result.cycles == 20


def test_a_run_that_tripped_replays_with_the_gait_of_its_whole_trial(tmp_path, config):
    """A 1 s trial that tripped at 0.5 s leaves a log half as long as the
    trial: the replayed controller's gait still ends with the recorded trial
    (``duration_s`` of the summary beside the log), not with the log."""
    fault = {"kind": "winch_fault_flag", "target": "WINCH_R8", "start_s": 0.5}
    recorded = simulate(config.with_duration(1.0), tmp_path / "rec", show_progress=False, faults=(fault,)).summary
    assert recorded["safety_state"] == "winch_fault" and recorded["cycles"] < 60 and recorded["duration_s"] == 1.0
    log = tmp_path / "rec" / "can.log"
    result = replay(log, replay_config(log), tmp_path / "replay", show_progress=False)
    assert result.matched, result.divergence
    assert result.safety_state == "winch_fault" and result.summary["log_sha256"] == recorded["log_sha256"]


def test_an_echo_in_a_log_that_records_no_direction_is_named(recorded, codec, tmp_path, capsys):
    """python-can's CSV format keeps no direction: a SYNC echoed by the bus
    (udp_multicast) reads as a second one sent, and is refused as such."""
    log = tmp_path / "bad" / "can.csv"
    log.parent.mkdir()
    with can.Logger(str(log)) as logger:
        for msg in can.LogReader(str(recorded / "can.log")):
            logger(msg)
            if msg.arbitration_id == codec["SYNC"].frame_id:
                logger(msg)  # its echo
    code = main(["replay", str(log), "--out", str(tmp_path / "replay"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and str(log) in err and "a second SYNC of cycle 0" in err
    assert len(err.splitlines()) == 1

"""Every way a run ends leaves a complete run folder, the reason and the rig braked."""

from __future__ import annotations

import csv
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_brakes_the_rig_and_closes_the_logs(tmp_path, sig, codec):
    out = tmp_path / "run"
    # A minute of trial (6000 cycles): the lock-step run is several times faster than real
    # time, and the signal must land in the middle of it even on a loaded machine.
    proc = subprocess.Popen([sys.executable, "-m", "cdli_hil.cli", "simulate", "--out", str(out), "--quiet",
                             "--duration", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = out / "cycles.csv"
    deadline = time.monotonic() + 300  # a cold start compiles the kernels first: slow on a loaded machine
    while time.monotonic() < deadline and (not log.exists() or len(log.read_text().splitlines()) < 50):
        time.sleep(0.05)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["safety_state"] == "interrupted" and sig.name in summary["trip"]
    assert 50 <= summary["cycles"] < 6000
    with open(log, newline="") as f:
        rows = list(csv.reader(f))
    assert all(len(r) == len(rows[0]) for r in rows)  # no torn row
    frames = list(can.LogReader(str(out / "can.log")))
    brake_id = codec["BRAKE_CMD"].frame_id
    assert any(f.arbitration_id == brake_id for f in frames)
    # The run ended on every winch reporting its brake engaged.
    last_feedback = {}
    for f in frames:
        c = codec.by_id(f.arbitration_id)
        if c is not None and c.name.endswith("_FB"):
            last_feedback[c.name] = c.decode(bytes(f.data))[f"{c.name}_BrakeEngaged"]
    assert len(last_feedback) == 16 and all(v == 1 for v in last_feedback.values())
    assert "interrupted" in stdout
    trip = json.loads((out / "trip.json").read_text())
    assert trip["reason"] == "interrupted" and trip["cycle"] == summary["trip_cycle"]
    assert len(trip["inputs"]["lengths_m"]) == 2


def test_an_exception_in_the_controller_brakes_the_rig(tmp_path, monkeypatch, config):
    import cdli_hil.cycle.controller as controller
    from cdli_hil.harness.simulate import simulate

    calls = {"n": 0}
    original = controller.Controller.update

    def failing(self, t, inputs):
        calls["n"] += 1
        if calls["n"] > 20:
            raise FloatingPointError("injected")
        return original(self, t, inputs)

    monkeypatch.setattr(controller.Controller, "update", failing)
    outcome = simulate(config.with_duration(1.0), tmp_path, show_progress=False)
    assert outcome.exit_code == 2
    assert outcome.summary["safety_state"] == "controller_error"
    assert "FloatingPointError: injected" in outcome.summary["trip"]


def test_a_killed_run_loses_at_most_the_cycle_in_progress(tmp_path, codec):
    """SIGKILL leaves no chance to clean up: the per-cycle log and the CAN log
    must already hold every completed cycle."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "cdli_hil.cli", "simulate", "--out", str(out), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = out / "cycles.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not log.exists() or len(log.read_text().splitlines()) < 100):
        time.sleep(0.05)
    proc.kill()
    proc.wait(timeout=30)
    lines = log.read_text().splitlines()
    complete = [line for line in lines[1:] if line.count(",") == lines[0].count(",")]
    assert len(complete) >= len(lines) - 2  # at most a torn last row
    last_cycle = int(complete[-1].split(",")[0])
    sync_id = codec["SYNC"].frame_id
    syncs = [f for f in can.LogReader(str(out / "can.log")) if f.arbitration_id == sync_id]
    assert len(syncs) >= last_cycle + 1  # every logged cycle's SYNC is in the CAN log


def test_a_cycle_overrunning_several_periods_trips_in_real_time(tmp_path, monkeypatch, config):
    import cdli_hil.cycle.controller as controller
    from cdli_hil.harness.simulate import simulate

    original = controller.Controller.update

    def slow(self, t, inputs):
        if inputs.cycle == 10:
            time.sleep(0.12)  # six periods at 50 Hz
        return original(self, t, inputs)

    monkeypatch.setattr(controller.Controller, "update", slow)
    # 50 Hz: twice the 100 Hz margin against a loaded machine's own stalls.
    outcome = simulate(config.with_rate(50.0).with_duration(1.0), tmp_path, lockstep=False, show_progress=False)
    assert outcome.summary["safety_state"] == "cycle_overrun", outcome.summary["trip"]
    assert "cycle 10 took" in outcome.summary["trip"]


# -- every path has its summary and exit code (issue 15) --------------------------------------

def _main(argv: list[str], capsys) -> tuple[int, str, str]:
    from cdli_hil.cli import main

    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def _frames_named(codec, log, prefix: str) -> list:
    ids = {m.frame_id for m in codec.db.messages if m.name.startswith(prefix)}
    return [f for f in can.LogReader(str(log)) if f.arbitration_id in ids]


def test_a_dbc_without_the_simulators_truth_frames_runs_and_exits_0(tmp_path, config_file, capsys):
    """Real firmware sends no SIM_TRUTH: the summary has no tracking error to give."""
    text = (config_file().parent / "cdli.toml").read_text()
    dbc = Path(re.search(r'^dbc = "(.*)"$', text, flags=re.M).group(1)).read_text()
    for name in ("SIM_TRUTH_L_POS", "SIM_TRUTH_L_ROT", "SIM_TRUTH_R_POS", "SIM_TRUTH_R_ROT"):
        block = re.search(rf"^BO_ (\d+) {name}:.*?\n\n", dbc, flags=re.M | re.S)
        dbc = "\n".join(line for line in dbc.replace(block.group(0), "").splitlines()
                        if not re.search(rf"\b(BO_|SG_) {block.group(1)} ", line)) + "\n"
    assert "SIM_TRUTH" not in dbc
    (tmp_path / "no_truth.dbc").write_text(dbc)
    path = config_file(dbc=f'"{tmp_path / "no_truth.dbc"}"')
    code, out, err = _main(["simulate", "--config", str(path), "--out", str(tmp_path / "run"), "--quiet",
                            "--duration", "0.2"], capsys)
    assert code == 0 and not err, err
    assert "tracking error" in out and "n/a (no true pose" in out and "safety state                ok" in out
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["platforms"]["left"]["tracking_error_mm"]["rms"] is None


def test_a_trip_before_the_first_setpoint_exits_2_with_its_summary(tmp_path, codec, capsys):
    """A winch reporting a fault from cycle 0: no setpoint is ever computed or sent."""
    scenario = tmp_path / "fault_at_0.toml"
    scenario.write_text('description = "a winch fault from the start"\nexpected = "winch_fault"\n'
                        "detect_within_cycles = 1\nbrake_within_cycles = 2\nduration_s = 0.2\n\n"
                        '[[faults]]\nkind = "winch_fault_flag"\ntarget = "WINCH_L1"\nstart_s = 0.0\n')
    out = tmp_path / "run"
    code, stdout, err = _main(["simulate", "--scenario", str(scenario), "--out", str(out), "--quiet"], capsys)
    assert code == 2 and not err, err
    assert "tension setpoints           none sent" in stdout and "winch_fault (cycle 0:" in stdout
    assert json.loads((out / "summary.json").read_text())["tension_n"] == {"min": None, "max": None}
    assert not _frames_named(codec, out / "can.log", "SETPOINT") and _frames_named(codec, out / "can.log", "BRAKE_CMD")


def test_a_run_hearing_nothing_says_so_and_exits_1_unlatched(tmp_path, config_file, codec, state_dir, capsys):
    """No simulator on the channel: one line naming it, no latch (nothing is known
    of the rig), no setpoint sent."""
    path = config_file(lockstep_timeout_s="0.02")
    out = tmp_path / "runs" / "run"
    channel = f"nobody-{tmp_path.name}"
    code, stdout, err = _main(["run", "--lockstep", "--config", str(path), "--out", str(out), "--quiet",
                               "--duration", "0.05", "-i", "virtual", "-c", channel], capsys)
    assert code == 1, err
    assert len(err.splitlines()) == 1 and f"nothing heard on virtual channel '{channel}'" in err and "check-bus" in err
    assert "none sent" in stdout and not list(state_dir.rglob("*.json"))  # no latch
    assert not _frames_named(codec, out / "can.log", "SETPOINT")
    assert json.loads((out / "summary.json").read_text())["cycles_heard"] == 0

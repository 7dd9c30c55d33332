"""Every way a run ends leaves a complete run folder, the reason and the rig braked."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time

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

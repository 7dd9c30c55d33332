"""The whole loop over python-can's virtual bus: controller and simulated
prototype meet only through DBC frames, in lock-step."""

from __future__ import annotations

import ast
import json
from dataclasses import replace
from pathlib import Path

import can
import numpy as np
import pytest

from cdli_hil.config import load_config
from cdli_hil.runlog import load_log, log_sha256
from cdli_hil.simulate import simulate

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    return simulate(load_config(), out, show_progress=False)


def test_default_trial_tracks_the_gait_within_5_mm(default_run):
    s = default_run.summary
    assert s["cycles"] == 1000 and s["rate_hz"] == 100
    assert s["safety_state"] == "ok" and default_run.exit_code == 0
    for name in ("left", "right"):
        te = s["platforms"][name]["tracking_error_mm"]
        assert te["rms"] < 5.0, te
        assert s["platforms"][name]["wrench_residual_n"]["max"] < 1e-3


def test_every_setpoint_inside_the_tension_limits(default_run):
    config = load_config()
    log = load_log(default_run.out / "cycles.csv")
    sp = np.column_stack([log[f"sp_{s}{i}"] for s in "LR" for i in range(1, 9)])
    assert np.all(sp >= config.tension.min_n - 1e-6) and np.all(sp <= config.tension.max_n + 1e-6)
    # The commanded wrench is met: OTD equilibrium every cycle, not only on average.
    assert np.all(log["wres_L"] < 1e-6) and np.all(log["wres_R"] < 1e-6)


def test_run_folder_is_complete_and_readable(default_run):
    out = default_run.out
    summary = json.loads((out / "summary.json").read_text())
    for key in ("cycles", "rate_hz", "platforms", "tension_n", "max_tension_step_n", "safety_state",
                "cycle_time_us", "log_sha256"):
        assert key in summary
    assert summary["log_sha256"] == log_sha256(out / "cycles.csv")
    for png in ("tensions.png", "tracking.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The CAN log is candump format, readable by python-can, and holds every cycle's SYNC.
    frames = list(can.LogReader(str(out / "can.log")))
    syncs = [f for f in frames if f.arbitration_id == 0x090]
    assert len(syncs) == summary["cycles"]
    setpoints = [f for f in frames if 0x100 <= f.arbitration_id < 0x110]
    assert len(setpoints) == 16 * summary["cycles"]


def test_lockstep_runs_are_bit_identical(tmp_path, default_run):
    again = simulate(load_config(), tmp_path, show_progress=False)
    assert again.summary["log_sha256"] == default_run.summary["log_sha256"]


def test_another_seed_changes_the_log(tmp_path, default_run):
    """The hash covers the noisy sensor data, so it is not trivially constant."""
    text = (ROOT / "config" / "cdli.toml").read_text().replace("seed = 20260101", "seed = 7")
    cfg = tmp_path / "cdli.toml"
    cfg.write_text(text)
    (tmp_path / "cdli.dbc").write_text((ROOT / "config" / "cdli.dbc").read_text())
    other = simulate(load_config(cfg).with_duration(0.5), tmp_path / "run", show_progress=False)
    base = simulate(load_config().with_duration(0.5), tmp_path / "base", show_progress=False)
    assert other.summary["log_sha256"] != base.summary["log_sha256"]


def test_silent_firmware_trips_the_watchdog(tmp_path):
    """With no firmware answering, the frames go missing and the rig goes to its
    safe state within the configured number of cycles (exit code 2)."""
    config = load_config().with_duration(0.5)
    import cdli_hil.simulate as sim

    class Dead:
        def stop(self):
            pass

    original = sim.start_firmware
    sim.start_firmware = lambda *a, **k: Dead()
    try:
        fast = replace(config, control=replace(config.control, lockstep_timeout_s=0.05))
        outcome = simulate(fast, tmp_path, show_progress=False)
    finally:
        sim.start_firmware = original
    assert outcome.exit_code == 2
    assert outcome.summary["safety_state"] in ("non_finite_input", "missing_frames")
    log = load_log(tmp_path / "cycles.csv")
    assert log["safety"][0] != 0  # no setpoint is ever computed from frames that never came
    frames = list(can.LogReader(str(tmp_path / "can.log")))
    assert not any(0x100 <= f.arbitration_id < 0x110 for f in frames)
    assert any(f.arbitration_id == 0x010 for f in frames)


def _imports(package: Path) -> set[str]:
    names = set()
    for path in package.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module)
    return names


def test_controller_imports_nothing_from_the_simulator():
    assert not any(n == "firmware_sim" or n.startswith("firmware_sim.") for n in _imports(ROOT / "cdli_hil"))


def test_faster_rate_reaches_the_simulator_and_tracks(tmp_path):
    """At 500 Hz the prototype must advance 2 ms per SYNC, not the file's 10 ms:
    with the periods mismatched the loop diverges within tens of cycles."""
    outcome = simulate(load_config().with_rate(500.0).with_duration(1.0), tmp_path, show_progress=False)
    s = outcome.summary
    assert s["safety_state"] == "ok" and s["cycles"] == 500
    for name in ("left", "right"):
        assert s["platforms"][name]["tracking_error_mm"]["rms"] < 5.0

"""The whole loop over python-can's virtual bus: controller and simulated
prototype meet only through DBC frames, in lock-step."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import can
import numpy as np
import pytest

from cdli_hil.config import FD_CONFIG, load_config
from cdli_hil.harness.simulate import simulate
from cdli_hil.runtime.runlog import load_log, log_sha256

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def default_run(tmp_path_factory, config):
    out = tmp_path_factory.mktemp("run")
    return simulate(config, out, show_progress=False)


def test_default_trial_tracks_the_gait_within_5_mm(default_run):
    s = default_run.summary
    assert s["cycles"] == 1000 and s["rate_hz"] == 100
    assert s["safety_state"] == "ok" and default_run.exit_code == 0
    for name in ("left", "right"):
        te = s["platforms"][name]["tracking_error_mm"]
        assert te["rms"] < 5.0, te


def test_every_setpoint_inside_the_tension_limits_and_the_step_limit(default_run, config):
    log = load_log(default_run.out / "cycles.csv")
    sp = np.column_stack([log[f"sp_{s}{i}"] for s in "LR" for i in range(1, 9)])
    assert np.all(sp >= config.tension.min_n - 1e-6) and np.all(sp <= config.tension.max_n + 1e-6)
    step = config.interference.max_tension_rate_n_s * config.control.period_s
    assert np.abs(np.diff(sp, axis=0)).max() <= step + 1e-6  # releases and re-engagements included


def test_equilibrium_gives_way_only_where_the_step_limit_binds(default_run, config):
    """OTD meets W t = w to 1e-3 |w| in every cycle where no cable is at its
    step limit; where one is, the residual stays below the stated 25 N."""
    step = config.interference.max_tension_rate_n_s * config.control.period_s
    log = load_log(default_run.out / "cycles.csv")
    for s in "LR":
        sp = np.column_stack([log[f"sp_{s}{i}"] for i in range(1, 9)])
        w = np.linalg.norm(np.column_stack([log[f"wrench_{s}_{a}"] for a in ("fx", "fy", "fz", "mx", "my", "mz")]), axis=1)
        at_limit = np.r_[False, np.abs(np.diff(sp, axis=0)).max(axis=1) >= step - 1e-6]
        residual = log[f"wres_{s}"]
        assert np.all(residual[~at_limit] <= 1e-3 * w[~at_limit])
        assert residual.max() < 25.0


def test_cables_2_and_6_interfere_and_are_managed(default_run):
    """The paper's case: cables 2 and 6 of a platform interfere at least twice;
    every contact is predicted, none is found a posteriori."""
    import csv

    with open(default_run.out / "events.csv", newline="") as f:
        events = list(csv.DictReader(f))
    begins = [e for e in events if e["kind"] == "begin"]
    assert sum(e["pair"] in ("L2-L6", "R2-R6") for e in begins) >= 2
    assert all(e["steps"] != "nan" for e in begins[1:])  # predicted by IETA (the first may fall in the ramp)
    assert default_run.summary["safety_state"] == "ok"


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


def test_lockstep_runs_are_bit_identical(tmp_path, default_run, config):
    again = simulate(config, tmp_path, show_progress=False)
    assert again.summary["log_sha256"] == default_run.summary["log_sha256"]


def test_another_seed_changes_the_log(tmp_path, config, config_file):
    """The hash covers the noisy sensor data, so it is not trivially constant."""
    assert config.firmware.seed != 7
    other = simulate(load_config(config_file(seed="7")).with_duration(0.5), tmp_path / "run", show_progress=False)
    base = simulate(config.with_duration(0.5), tmp_path / "base", show_progress=False)
    assert other.summary["log_sha256"] != base.summary["log_sha256"]


def test_silent_firmware_trips_the_watchdog(tmp_path, config):
    """With no firmware answering, the frames go missing and the rig goes to its
    safe state within the configured number of cycles (exit code 2)."""
    config = config.with_duration(0.5)
    import cdli_hil.harness.simulate as sim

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
    assert outcome.summary["safety_state"] == "missing_frames"
    log = load_log(tmp_path / "cycles.csv")
    first_trip = int(np.flatnonzero(log["safety"])[0])
    assert first_trip == config.safety.missing_frames_trip - 1  # the run of missing frames, from cycle 0
    frames = list(can.LogReader(str(tmp_path / "can.log")))
    assert not any(0x100 <= f.arbitration_id < 0x110 for f in frames)
    assert any(f.arbitration_id == 0x010 for f in frames)


def test_a_crossing_without_release_is_a_safety_fault(tmp_path, config_file):
    """With a zero effective radius no contact is ever seen in time, so the first
    crossing of cables 2 and 6 is found a posteriori (eq. 3) and brakes the rig
    (within the first second, before the gait's end ramp of a 2 s trial)."""
    outcome = simulate(load_config(config_file(eps_e_m="0.0")).with_duration(2.0), tmp_path / "run", show_progress=False)
    assert outcome.exit_code == 2
    assert outcome.summary["safety_state"] == "a_posteriori_interference"
    assert "2-" in outcome.summary["trip"] and "6" in outcome.summary["trip"]


def test_uid_requests_the_safe_state(tmp_path, config_file):
    """When no release can keep the platform in its workspace (Fig. 3 case 4),
    the UID brakes the rig."""
    outcome = simulate(load_config(config_file(release_margin_force_n="[1.0e5, 1.0e5, 1.0e5]")).with_duration(1.0),
                       tmp_path / "run", show_progress=False)
    assert outcome.exit_code == 2
    assert outcome.summary["safety_state"] == "uid"


def test_faster_rate_reaches_the_simulator_and_tracks(tmp_path):
    """At 500 Hz (on CAN FD: the classic bus carries 151 Hz) the prototype must
    advance 2 ms per SYNC, not the file's 10 ms: with the periods mismatched the
    loop diverges within tens of cycles."""
    config = load_config(FD_CONFIG)
    outcome = simulate(config.with_rate(500.0).with_duration(1.0), tmp_path, show_progress=False)
    s = outcome.summary
    assert s["safety_state"] == "ok" and s["cycles"] == 500
    for name in ("left", "right"):
        assert s["platforms"][name]["tracking_error_mm"]["rms"] < 5.0


def test_every_touch_finds_the_released_cable_at_its_minimum(default_run, config):
    """IETA's purpose (section IV): when two cables physically touch (the
    simulator's contact truth), the one released is already at minimum
    tension, its measured tension at most twice [tension] min_n; from the
    commit to the contact its setpoint only fell; a commitment that lapsed (a
    graze: the gait's end brings L2-L6 within a few hundredths of a millimetre
    of eps_e, and the contact never comes) was followed by no touch of its pair
    within the horizon."""
    from cdli_hil.harness.experiment import scored_touches

    found = scored_touches(default_run.out)
    assert len(found) >= 14  # two a stride on each platform
    assert all(t["tension_at_touch_n"] <= 2 * config.tension.min_n for t in found), found
    assert all(t["commit"] is not None and not t["setpoint_rose"] for t in found), found
    assert all(t["loaded_contact_s"] == 0.0 for t in found)
    with open(default_run.out / "events.csv") as f:
        lapses = [row.split(",") for row in f.read().splitlines() if ",lapse," in row]
    for cycle, _, pair, *_ in lapses:
        assert not any(t["pair"] == pair and 0 <= t["at"] - int(cycle) <= config.horizon_steps for t in found), pair


def test_dkp_stays_converged_with_a_cable_folded_over_its_support(default_run, config):
    """In contact the released cable's drum pays out the folded path, not the
    straight length: DKP, which leaves released cables out, stays converged and
    on the true pose throughout every contact."""
    log = load_log(default_run.out / "cycles.csv")
    for side in "LR":
        folded = np.nan_to_num(log[f"contact_{side}_released"]) > 0
        assert folded.sum() > 100
        assert np.nanmax(log[f"contact_{side}_depth_mm"][folded]) > 8.0  # deep: the fold lengthens the cable
        assert np.all(log[f"dkp_res_{side}"][folded] < config.dkp.residual_limit_m / 10)
        error = np.column_stack([log[f"est_{side}_{a}"] - log[f"true_{side}_{a}"] for a in ("x", "y", "z")])
        assert np.abs(error[folded]).max() < 5e-5

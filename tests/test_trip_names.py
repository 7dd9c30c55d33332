"""A trip's detail names what the DBC names: the node that reported, the
message and signal it reported in, and what the value means there; on the
console, in summary.json and in trip.json alike, on the classic and the CAN FD
message set (where one node and one frame carry a whole platform's winches)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from cdli_hil.cli import main
from cdli_hil.config import DEFAULT_CONFIG, FD_CONFIG, load_config
from cdli_hil.cycle.data import CycleInputs
from cdli_hil.safety.watchdog import Reason, Watchdog

# What the scenario's fault must be named by, per message set: node, message, signal.
WINCH_R8 = {DEFAULT_CONFIG: ("WINCH_R8 reported", "in WINCH_R8_FB", "WINCH_R8_FB_Fault = 1"),
            FD_CONFIG: ("WINCH_R reported", "in WINCH_R_FB", "WINCH_R8_FB_Fault = 1")}


@pytest.mark.parametrize("config_path", [DEFAULT_CONFIG, FD_CONFIG], ids=["classic", "fd"])
def test_a_winch_fault_names_the_dbc_node_message_and_signal_everywhere(tmp_path, capsys, config_path):
    out = tmp_path / "run"
    code = main(["simulate", "--config", str(config_path), "--scenario", "winch_fault_flag_R8",
                 "--out", str(out), "--quiet"])
    console = capsys.readouterr().out
    assert code == 2
    summary = json.loads((out / "summary.json").read_text())
    trip = json.loads((out / "trip.json").read_text())
    assert trip["reason"] == summary["safety_state"] == "winch_fault"
    for text in (console, summary["trip"], trip["detail"]):
        for name in WINCH_R8[config_path]:
            assert name in text
        assert "[[" not in text  # no array indices
    if config_path == DEFAULT_CONFIG:
        assert "(Winch fault latched)" in trip["detail"]  # the DBC's comment on the signal: what the flag means


def _inputs(**changes) -> CycleInputs:
    shape = (2, 8)
    fine = CycleInputs(cycle=7, lengths=np.ones(shape), lengths_fresh=np.ones(shape, bool),
                       tensions=np.full(shape, 100.0), brakes=np.zeros(shape, bool),
                       winch_faults=np.zeros(shape, bool), foot_wrench=np.zeros((2, 6)),
                       wrench_saturated=np.zeros(2, bool), true_poses=np.full((2, 6), np.nan),
                       missing=(), rejected=0)
    return replace(fine, **changes)


def _cells(*cells) -> np.ndarray:
    flags = np.zeros((2, 8), bool)
    for p, i in cells:
        flags[p, i] = True
    return flags


def _nan_length() -> np.ndarray:
    lengths = np.ones((2, 8))
    lengths[0, 2] = np.nan
    return lengths


def _nan_wrench() -> np.ndarray:
    wrench = np.zeros((2, 6))
    wrench[1, 4] = np.nan
    return wrench


# Each input judgement's trip and the names its detail must give, per message set.
INPUT_TRIPS = [
    (dict(winch_faults=_cells((1, 7))), Reason.WINCH_FAULT,
     {"classic": ["WINCH_R8 reported WINCH_R8_FB_Fault = 1", "WINCH_R8_FB"],
      "fd": ["WINCH_R reported WINCH_R8_FB_Fault = 1", "WINCH_R_FB"]}),
    (dict(brakes=_cells((0, 0), (0, 1))), Reason.BRAKE_UNCOMMANDED,
     {"classic": ["WINCH_L1 reported WINCH_L1_FB_BrakeEngaged = 1", "in WINCH_L1_FB", "WINCH_L2_FB_BrakeEngaged"],
      "fd": ["WINCH_L reported WINCH_L1_FB_BrakeEngaged = 1", "in WINCH_L_FB", "WINCH_L2_FB_BrakeEngaged"]}),
    (dict(wrench_saturated=np.array([False, True])), Reason.WRENCH_SATURATED,
     {"classic": ["FTS_R reported", "FTS_R_FORCE_Saturated", "FTS_R_TORQUE_Saturated", "FTS_R_FORCE"],
      "fd": ["FTS_R reported", "FTS_R_FORCE_Saturated", "in FTS_R"]}),
    (dict(lengths=_nan_length()), Reason.NON_FINITE_INPUT,
     {"classic": ["WINCH_L3 reported WINCH_L3_FB_CableLength = nan", "in WINCH_L3_FB"],
      "fd": ["WINCH_L reported WINCH_L3_FB_CableLength = nan", "in WINCH_L_FB"]}),
    (dict(foot_wrench=_nan_wrench()), Reason.NON_FINITE_INPUT,
     {"classic": ["FTS_R reported FTS_R_TORQUE_My = nan", "in FTS_R_TORQUE"],
      "fd": ["FTS_R reported FTS_R_TORQUE_My = nan", "in FTS_R"]}),
]


@pytest.mark.parametrize("dbc", ["classic", "fd"])
@pytest.mark.parametrize("changes, reason, names", INPUT_TRIPS, ids=[t[1].name.lower() for t in INPUT_TRIPS])
def test_every_input_trip_names_the_dbc_signals_it_judged(dbc, changes, reason, names):
    dog = Watchdog(load_config(DEFAULT_CONFIG if dbc == "classic" else FD_CONFIG))
    trip = dog.judge_inputs(_inputs(**changes))
    assert trip is not None and trip.reason == reason
    for name in names[dbc]:
        assert name in trip.detail
    assert "[" not in trip.detail  # no array indices


@pytest.mark.parametrize("dbc, node", [("classic", "WINCH_L4 (HB_WINCH_L4)"), ("fd", "WINCH_L (HB_WINCH_L)")])
def test_a_heartbeat_loss_names_the_node_and_its_heartbeat_message(dbc, node):
    dog = Watchdog(load_config(DEFAULT_CONFIG if dbc == "classic" else FD_CONFIG))
    trip = dog.judge_inputs(_inputs(silent_nodes=(node.split()[0],)))
    assert trip is not None and trip.reason == Reason.HEARTBEAT_LOSS and f"no heartbeat from {node}" in trip.detail


@pytest.mark.parametrize("dbc, sender", [("classic", "WINCH_L6_FB from WINCH_L6"), ("fd", "WINCH_L_FB from WINCH_L")])
def test_missing_frames_name_the_message_its_sender_and_why_its_frames_were_rejected(dbc, sender):
    config = load_config(DEFAULT_CONFIG if dbc == "classic" else FD_CONFIG)
    message = sender.split()[0]
    dog = Watchdog(config)
    for k in range(config.safety.missing_frames_trip):
        trip = dog.judge_inputs(_inputs(cycle=k, missing=(message,), rejected=1, rejections=((message, "late"),)))
    assert trip is not None and trip.reason == Reason.MISSING_FRAMES
    assert f"{sender} (rejected this cycle: 1 late)" in trip.detail


def test_a_tension_deviation_names_the_reading_and_the_setpoint_signal(config):
    dog = Watchdog(config)
    setpoints = np.full((2, 8), 100.0)
    update = _update_with(config, setpoints)
    tensions = np.full((2, 8), 100.0)
    tensions[0, 1] = 400.0
    trip = None
    for k in range(1, 2 + config.safety.tension_deviation_cycles):
        trip = dog.judge_inputs(_inputs(cycle=k, tensions=tensions)) or dog.judge_update(k, update)
        if trip is not None:
            break
    assert trip is not None and trip.reason == Reason.TENSION_DEVIATION
    assert "WINCH_L2 reported WINCH_L2_FB_Tension = 400 N" in trip.detail and "SETPOINT_L2_Tension = 100 N" in trip.detail


def _update_with(config, setpoints):
    from types import SimpleNamespace

    platforms = [SimpleNamespace(dkp=SimpleNamespace(converged=True, skipped=False, iterations=2, residual_rms_m=0.0,
                                                     pose=np.asarray(pc.home, float)),
                                 otd=SimpleNamespace(solved=True, status="solved"), setpoints=setpoints[p])
                 for p, pc in enumerate(config.platforms)]
    return SimpleNamespace(platforms=platforms, management=SimpleNamespace(fault_kind=None, fault=None,
                                                                           folded=np.full(setpoints.shape, np.nan)))

"""Frames missing and rejected, by message and by why: the rig tells a late
frame (an earlier cycle's, after its deadline) from one failing its CRC, its
length or its alive counter; summary.json counts them per message, and the
printed table names the worst messages, and overruns, or says none."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import can
import pytest
from twoprocess import LocalBus, spawn_firmware, stop_process

from cdli_hil.cli import main
from cdli_hil.drivers.bus import BusOptions, CanPort, open_bus
from cdli_hil.drivers.nodes import RigIO
from cdli_hil.runtime.runlog import format_summary


def test_the_rig_tells_late_frames_from_crc_length_and_counter_errors(config, codec):
    options = BusOptions(interface="virtual", channel="frame-report-test")
    io = RigIO(codec, CanPort(open_bus(options)), config.control.period_s, lockstep=False)
    node = open_bus(options)
    fb = codec["WINCH_L1_FB"]
    values = {"WINCH_L1_FB_BrakeEngaged": 0, "WINCH_L1_FB_Fault": 0, "WINCH_L1_FB_CableLength": 1.0,
              "WINCH_L1_FB_Tension": 100.0}
    k = 20
    good = fb.encode(values, k % 15)
    corrupted = bytearray(good)
    corrupted[3] ^= 0x10
    frames = [fb.encode(values, (k - 1) % 15),  # the cycle before's, come late
              fb.encode(values, (k - 2) % 15),  # two cycles late
              bytes(corrupted), good[:-1],  # a flipped bit, a short frame
              fb.encode(values, (k + 3) % 15),  # a counter of no earlier cycle
              good]
    try:
        for data in frames:
            node.send(can.Message(arbitration_id=fb.frame_id, data=data, is_extended_id=False))
        inputs = io.read(k, time.perf_counter() + 0.05)
    finally:
        node.shutdown()
        io.port.close()
    assert inputs.rejected == 5
    assert sorted(inputs.rejections) == sorted([("WINCH_L1_FB", "late"), ("WINCH_L1_FB", "late"),
                                                ("WINCH_L1_FB", "crc"), ("WINCH_L1_FB", "length"),
                                                ("WINCH_L1_FB", "counter")])
    assert "WINCH_L1_FB" not in inputs.missing  # the good frame came


def _simulate(tmp_path, capsys, scenario: str) -> tuple[dict, str]:
    main(["simulate", "--scenario", scenario, "--out", str(tmp_path / scenario), "--quiet"])
    return json.loads((tmp_path / scenario / "summary.json").read_text()), capsys.readouterr().out


def _line(table: str, label: str) -> str:
    return next(line for line in table.splitlines() if line.startswith(label + " "))[28:]


NONE = {"late": 0, "crc": 0, "length": 0, "counter": 0}


@pytest.mark.parametrize("scenario, message, kind", [("bus_delay_burst_L6", "WINCH_L6_FB", "late"),
                                                     ("bus_corrupt_burst_R3", "WINCH_R3_FB", "crc")])
def test_a_bus_fault_is_counted_per_message_and_kind_and_printed(tmp_path, capsys, scenario, message, kind):
    summary, table = _simulate(tmp_path, capsys, scenario)
    rejected = summary["frames_rejected"]
    assert rejected > 0 and summary["frames_rejected_by_kind"] == {**NONE, kind: rejected}
    assert summary["frames_rejected_by_message"] == {message: {kind: rejected}}
    assert summary["frames_missing_by_message"] == {message: summary["frames_missing"]}
    assert _line(table, "frames missing") == f"{summary['frames_missing']}: {message} {summary['frames_missing']}"
    late, other = _line(table, "frames late"), _line(table, "frames rejected (not late)")
    if kind == "late":
        assert (late, other) == (f"{rejected}: {message} {rejected}", "none")
    else:
        assert (late, other) == ("none", f"{rejected}: {message} {kind} {rejected}")
    assert _line(table, "overruns") == "none"
    trip = json.loads((tmp_path / scenario / "trip.json").read_text())  # the trip's cycle: one frame, and why
    assert trip["inputs"]["rejections"] == [[message, kind]]


def test_a_clean_run_says_none_and_a_real_time_one_prints_its_overruns(tmp_path, capsys):
    summary, table = _simulate(tmp_path, capsys, "bus_duplicate_R2")
    assert summary["frames_rejected_by_kind"] == NONE and summary["frames_missing_by_message"] == {}
    for label in ("overruns", "frames missing", "frames late", "frames rejected (not late)"):
        assert _line(table, label) == "none"
    # The table of a real-time run that overran and lost frames (as a run over udp_multicast did).
    late = {f"WINCH_L{i}_FB": {"late": 5} for i in range(1, 5)}
    real_time = {**summary, "mode": "real-time", "overruns": 20, "frames_missing": 24, "frames_rejected": 21,
                 "frames_missing_by_message": {"WINCH_L1_FB": 12, "FTS_L_FORCE": 8, "WINCH_R2_FB": 3, "SIM_X": 1},
                 "frames_rejected_by_kind": {**NONE, "late": 20, "counter": 1},
                 "frames_rejected_by_message": {**late, "WINCH_R2_FB": {"counter": 1}}}
    table = format_summary(real_time)
    assert _line(table, "overruns") == "20 cycle(s) skipped"
    assert _line(table, "frames missing") == "24: WINCH_L1_FB 12, FTS_L_FORCE 8, WINCH_R2_FB 3, and 1 more"
    assert _line(table, "frames late") == "20: WINCH_L1_FB 5, WINCH_L2_FB 5, WINCH_L3_FB 5, and 1 more"
    assert _line(table, "frames rejected (not late)") == "1: WINCH_R2_FB counter 1"


def test_a_real_time_run_over_udp_multicast_prints_what_its_summary_counts(tmp_path):
    """Two programs on the wall clock: however many cycles overran and frames came late on
    this machine (typically some), the table gives each count, and the rig named every rejection."""
    bus = LocalBus.new()
    firmware = spawn_firmware(bus, "--ignore-config", "--duration", "3")
    try:
        run = subprocess.run([sys.executable, "-m", "cdli_hil.cli", "run", *bus.args, "--ignore-config", "--quiet",
                              "--duration", "3", "--out", str(tmp_path / "rt")], capture_output=True, text=True,
                             timeout=600)
    finally:
        stop_process(firmware)
    summary = json.loads((tmp_path / "rt" / "summary.json").read_text())
    table, kinds = run.stdout, summary["frames_rejected_by_kind"]
    assert sum(kinds.values()) == summary["frames_rejected"]
    overruns = summary["overruns"]
    assert _line(table, "overruns") == (f"{overruns} cycle(s) skipped" if overruns else "none")
    for label, count in (("frames missing", summary["frames_missing"]), ("frames late", kinds["late"]),
                         ("frames rejected (not late)", summary["frames_rejected"] - kinds["late"])):
        shown = _line(table, label)
        assert (shown == "none") if count == 0 else shown.startswith(f"{count}: ")

"""``cdli-hil replay`` of real-time runs: the controller and the simulator as
two programs over ``udp_multicast`` (tests/test_two_process.py), whose log
holds the bus's echo of every frame the controller sent, the periods it
skipped after an overrun, a trip, a signal. Each log replays with every
setpoint matching, and a log with one setpoint changed diverges in its cycle.

What the runs do depends on the machine's load (more overruns, frames late, a
trip of their own): each test states what holds whatever they did, checked
from the run's own summary.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
from twoprocess import LocalBus, spawn_controller, spawn_firmware, stop_process

from cdli_hil.config import DEFAULT_CONFIG
from cdli_hil.drivers.codec import FrameCodec
from cdli_hil.runtime.exitcode import ExitCode

STARTED_CYCLES = 5  # the run's loop is under way: act on the controller after this many cycles logged
PAUSE_S = 0.15  # the controller stopped (SIGSTOP) this long: 15 periods at 100 Hz
BUILD_LIMIT_S = 300.0  # the controller's kernels load before its first cycle


def _forgiving(config_file) -> Path:
    """A configuration that rides out a paused controller: the winches wait
    for setpoints, the watchdog for frames and periods, longer than the pause."""
    return config_file(setpoint_timeout_s="1.0", overrun_cycles_trip="1000", missing_frames_trip="50")


def _sent_cycles(log: Path, codec: FrameCodec) -> list[tuple[int, list[can.Message]]]:
    """The cycles of the SYNC frames the controller sent, each with the frames it sent after it."""
    sync = codec["SYNC"]
    cycles: list[tuple[int, list[can.Message]]] = []
    for msg in can.LogReader(str(log)):
        if msg.is_rx:
            continue
        if msg.arbitration_id == sync.frame_id:
            cycles.append((int(sync.decode(bytes(msg.data))["SYNC_Cycle"]), []))
        elif cycles:
            cycles[-1][1].append(msg)
    return cycles


def _logged_cycles(log: Path, codec: FrameCodec) -> int:
    """Cycles in a candump log being written (the port flushes it every cycle)."""
    sent_sync = f" {codec['SYNC'].frame_id:03X}#"
    if not log.exists():
        return 0
    return sum(sent_sync in line and line.endswith(" T") for line in log.read_text().splitlines())


def _record(tmp_path: Path, codec: FrameCodec, config: Path, duration: str, can_log: str = "can.log",
            scenario: Path | None = None, act=None) -> tuple[Path, dict]:
    """A real-time run of ``run`` against ``python -m firmware_sim``; ``act(controller)``
    once the run has logged STARTED_CYCLES cycles. Returns its CAN log and summary."""
    bus = LocalBus.new()
    out = tmp_path / "run"
    common = ("--config", str(config), "--duration", duration)
    firmware = spawn_firmware(bus, *common, *(() if scenario is None else ("--scenario", str(scenario))))
    try:
        controller = spawn_controller(bus, out, *common, "--can-log", can_log)
        if act is not None:
            limit = time.monotonic() + BUILD_LIMIT_S
            while (controller.poll() is None and time.monotonic() < limit
                   and _logged_cycles(out / can_log, codec) < STARTED_CYCLES):
                time.sleep(0.01)
            act(controller)
        output, _ = controller.communicate(timeout=BUILD_LIMIT_S)
    finally:
        stop_process(firmware)
    assert (out / "summary.json").exists(), output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "real-time", output
    return out / can_log, summary


def _replay(log: Path, out: Path) -> tuple[subprocess.CompletedProcess, dict]:
    done = subprocess.run([sys.executable, "-m", "cdli_hil", "replay", str(log), "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=BUILD_LIMIT_S)
    assert "Traceback" not in done.stderr, done.stderr
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    return done, summary


def _assert_replayed_as_run(log: Path, recorded: dict, out: Path) -> tuple[str, dict]:
    """``replay`` of ``log``: exit 0, every recorded cycle matching, and the
    replayed controller ending as the run did (cycles, skipped periods, trip)."""
    done, summary = _replay(log, out)
    assert done.returncode == ExitCode.OK, done.stdout + done.stderr
    assert f"all {recorded['cycles']} cycles match" in done.stdout
    assert summary["replay"]["matched"] and summary["replay"]["cycles"] == recorded["cycles"]
    for key in ("cycles", "overruns", "safety_state", "trip", "trip_cycle"):
        assert summary[key] == recorded[key], key
    return done.stdout, summary


def _tampered(log: Path, dst_dir: Path, codec: FrameCodec, cycle: int) -> tuple[Path, str]:
    """A copy of the run folder's ``log`` (same format) with the first setpoint
    the controller sent in ``cycle`` raised by 1 N (CRC recomputed, alive
    counter kept), beside copies of its summary.json and configuration; and that setpoint's message."""
    sync = codec["SYNC"]
    frames = list(can.LogReader(str(log)))
    k = None
    for msg in frames:
        if msg.is_rx:
            continue
        if msg.arbitration_id == sync.frame_id:
            k = int(sync.decode(bytes(msg.data))["SYNC_Cycle"])
        elif k == cycle and codec.by_id(msg.arbitration_id).name.startswith("SETPOINT_"):
            c = codec.by_id(msg.arbitration_id)
            values = c.decode(bytes(msg.data))
            values[f"{c.name}_Tension"] += 1.0
            msg.data = bytearray(c.encode(values, c.alive(values)))
            break
    else:
        raise AssertionError(f"no setpoint sent in cycle {cycle}")
    dst_dir.mkdir(parents=True)
    for name in ("summary.json", "resolved_config.toml"):
        shutil.copy(log.parent / name, dst_dir / name)
    dst = dst_dir / log.name
    with can.Logger(str(dst)) as logger:
        for msg in frames:
            logger(msg)
    return dst, c.name


def _assert_diverges_in(log: Path, cycle: int, name: str, out: Path) -> None:
    done, summary = _replay(log, out)
    assert done.returncode == ExitCode.DIVERGED, done.stdout + done.stderr
    assert f"first divergence: cycle {cycle} (t = {cycle / 100:.3f} s), {name}" in done.stdout, done.stdout
    first = summary["replay"]["first_divergence"]
    assert (first["cycle"], first["message"]) == (cycle, name)
    assert first["recorded"]["Tension"] == first["replayed"]["Tension"] + 1.0


def _assert_a_changed_setpoint_diverges_in_its_cycle(log: Path, codec: FrameCodec, tmp_path: Path) -> None:
    """The last cycle in which the controller sent setpoints (before a trip,
    after skipped periods or not), one of them changed: exit 3, there."""
    last = [k for k, sent in _sent_cycles(log, codec)
            if any(codec.by_id(m.arbitration_id).name.startswith("SETPOINT_") for m in sent)][-1]
    tampered, name = _tampered(log, tmp_path / "tampered", codec, last)
    _assert_diverges_in(tampered, last, name, tmp_path / "replay-tampered")


def _pause(controller: subprocess.Popen) -> None:
    """A real overrun: the controller process stopped for PAUSE_S, as a loaded machine stops it."""
    controller.send_signal(signal.SIGSTOP)
    time.sleep(PAUSE_S)
    controller.send_signal(signal.SIGCONT)


def test_a_run_with_skipped_periods_replays_on_its_cycles(tmp_path, codec, config_file):
    """The controller paused mid-run skips the periods it missed (and a loaded
    machine more); its log, echoes of its own frames included, replays with
    the same cycles, the same overruns and every setpoint matching."""
    log, recorded = _record(tmp_path, codec, _forgiving(config_file), "2", act=_pause)
    cycles = _sent_cycles(log, codec)
    ks = [k for k, _ in cycles]
    gap = next(i for i in range(1, len(ks)) if ks[i] > ks[i - 1] + 1)  # the run skipped periods
    assert recorded["overruns"] >= ks[gap] - ks[gap - 1] - 1 >= 1
    _, summary = _assert_replayed_as_run(log, recorded, tmp_path / "replay")
    assert summary["replay"]["skipped_periods"] == ks[-1] + 1 - len(ks) >= 1
    _assert_a_changed_setpoint_diverges_in_its_cycle(log, codec, tmp_path)


def test_a_tripped_run_logged_as_blf_replays_its_trip(tmp_path, codec):
    """A winch fault trips the run (a loaded machine may trip it earlier, on
    frames late): the BLF log (``--can-log can.blf``) replays the trip in its
    cycle, for its reason, and the brake commands after it."""
    scenario = tmp_path / "fault.toml"
    text = (DEFAULT_CONFIG.parent / "scenarios" / "winch_fault_flag_R8.toml").read_text()
    scenario.write_text(text.replace("start_s = 2.0", "start_s = 0.5"))
    log, recorded = _record(tmp_path, codec, DEFAULT_CONFIG, "1", can_log="can.blf", scenario=scenario)
    assert log.suffix == ".blf" and recorded["trip_cycle"] is not None
    assert recorded["safety_state"] not in ("ok", "interrupted")
    _assert_replayed_as_run(log, recorded, tmp_path / "replay")
    _assert_a_changed_setpoint_diverges_in_its_cycle(log, codec, tmp_path)


def test_a_run_stopped_by_sigint_replays_to_its_last_cycle(tmp_path, codec, config_file):
    """SIGINT mid-run: the run brakes in the next cycle and its log ends
    before the trial's; the replay takes the signal in the same cycle, stops
    with the log's last cycle and says so."""
    log, recorded = _record(tmp_path, codec, _forgiving(config_file), "2",
                            act=lambda controller: controller.send_signal(signal.SIGINT))
    assert recorded["safety_state"] == "interrupted" and recorded["stop_signal"] == "SIGINT"
    last = _sent_cycles(log, codec)[-1][0]
    assert last + 1 < 200  # the log ends before the trial's 2 s
    printed, summary = _assert_replayed_as_run(log, recorded, tmp_path / "replay")
    assert (f"stopped by a signal in cycle {recorded['trip_cycle']}: its log ends with cycle {last}, "
            "before its trial's end (cycle 200)") in printed, printed
    assert summary["replay"]["interrupted_cycle"] == recorded["trip_cycle"]

"""CAN FD for real: config/cdli_fd.toml on a CAN FD bus. Every program opens
its bus for FD where the config says so, sends the DBC's FD frames with the
bit-rate switch, and refuses a bus that carries classic frames only; run and
simulate judge the schedule against the bus-load limit.

The SocketCAN side (a vcan0 with MTU 16 or 72) is in tests/test_vcan.py.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import threading
from pathlib import Path

import can
import numpy as np
import pytest

from cdli_hil.cli import main
from cdli_hil.config import DEFAULT_CONFIG, FD_CONFIG, BusConfig, ConfigError, load_config
from cdli_hil.drivers.bus import BusError, BusOptions, open_bus
from cdli_hil.harness.replay import replay
from cdli_hil.harness.simulate import simulate
from cdli_hil.runtime.exitcode import ExitCode
from cdli_hil.safety.latch import Latch
from firmware_sim.node import start_in_process

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def fd_config():
    return load_config(FD_CONFIG)


def _frames(path: Path) -> list[can.Message]:
    with can.LogReader(str(path)) as log:
        return list(log)


# ------------------------------------------------------------ the configuration


def test_the_fd_config_is_the_default_rig_on_a_can_fd_bus(config, fd_config):
    assert fd_config.bus == BusConfig(bitrate=1_000_000, fd=True, data_bitrate=5_000_000, load_limit=0.70)
    assert fd_config.dbc_path == DEFAULT_CONFIG.parent / "cdli_fd.dbc"
    # The real-time set runs ieta_method's predictor alone, the others off the cycle's path.
    assert fd_config.interference.log_predictors == "chosen"
    # Every other key is cdli.toml's, read through its include.
    interference = dataclasses.replace(fd_config.interference, log_predictors=config.interference.log_predictors)
    same = dataclasses.replace(fd_config, path=config.path, dbc_path=config.dbc_path, bus=config.bus,
                               interference=interference)
    np.testing.assert_equal(dataclasses.astuple(same), dataclasses.astuple(config))


def _base(tmp_path: Path) -> Path:
    """A copy of cdli.toml and cdli.dbc in a folder of their own."""
    base = tmp_path / "base"
    base.mkdir()
    (base / "cdli.dbc").write_text((DEFAULT_CONFIG.parent / "cdli.dbc").read_text())
    (base / "cdli.toml").write_text(DEFAULT_CONFIG.read_text())
    return base / "cdli.toml"


def test_an_included_config_is_read_key_by_key_beneath_the_including_one(tmp_path):
    base = _base(tmp_path)
    (tmp_path / "over").mkdir()
    over = tmp_path / "over" / "fast.toml"
    over.write_text(f'include = "../base/{base.name}"\n[control]\nrate_hz = 250.0\n[platform.left]\n'
                    'home = [0.0, 0.15, 0.45, 0.0, 0.0, 0.0]\n')
    config = load_config(over)
    assert config.path == over and config.control.rate_hz == 250.0
    assert config.control.deadline_fraction == load_config(base).control.deadline_fraction  # the rest of [control]
    assert config.platforms[0].home[2] == 0.45 and config.platforms[0].anchors.shape == (8, 3)
    assert config.dbc_path == base.parent / "cdli.dbc"  # relative to the file that names it
    # A bad value is named by the file that set it.
    base.write_text(base.read_text().replace("deadline_fraction = 0.8", "deadline_fraction = 2.0"))
    with pytest.raises(ConfigError) as err:
        load_config(over)
    assert err.value.path == str(base) and err.value.key == "control.deadline_fraction"
    assert f"(included by {over})" in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("include, word", [
    ('"loop.toml"', "is this file itself"), ("5", "config file name in quotes"), ('"absent.toml"', "file not found"),
])
def test_a_bad_include_is_refused_naming_the_file(tmp_path, include, word):
    path = tmp_path / "loop.toml"
    path.write_text(f"include = {include}\n")
    with pytest.raises(ConfigError, match=word):
        load_config(path)
    # Two files that include each other.
    (tmp_path / "a.toml").write_text('include = "b.toml"\n')
    (tmp_path / "b.toml").write_text('include = "a.toml"\n')
    with pytest.raises(ConfigError, match=r"include cycle: .*a\.toml -> .*b\.toml -> .*a\.toml") as err:
        load_config(tmp_path / "a.toml")
    assert err.value.key == "include"


# ------------------------------------------------------------ the bus


def test_bus_options_for_a_configured_bus(config, fd_config):
    plain = BusOptions(interface="virtual", channel="x")
    classic = plain.on(config.bus)
    assert (classic.fd, classic.bitrate, classic.data_bitrate, classic.bitrate_switch) == (False, 1_000_000, None, False)
    fd = plain.on(fd_config.bus)
    assert (fd.fd, fd.bitrate, fd.data_bitrate, fd.bitrate_switch) == (True, 1_000_000, 5_000_000, True)
    given = BusOptions(interface="virtual", channel="x", data_bitrate=2_000_000).on(fd_config.bus)
    assert given.data_bitrate == 2_000_000  # the command line's
    assert not BusOptions(fd=True, bitrate=1_000_000, data_bitrate=1_000_000).bitrate_switch
    assert BusOptions(fd=True).on(config.bus).fd  # --fd on a classic config: an FD bus, classic frames


def test_an_fd_bus_is_opened_for_fd_and_a_classic_one_refused_naming_it():
    bus = open_bus(BusOptions(interface="virtual", channel="fd-open", fd=True))
    try:
        assert bus.protocol == can.CanProtocol.CAN_FD
    finally:
        bus.shutdown()
    classic = BusOptions(interface="virtual", channel="fd-classic", fd=True, kwargs={"protocol": can.CanProtocol.CAN_20})
    with pytest.raises(BusError) as err:
        open_bus(classic)
    message = str(err.value)
    assert "'virtual' channel 'fd-classic'" in message and "classic CAN frames only" in message
    assert "protocol CAN_20" in message and "\n" not in message


def _udp(tmp_path) -> list[str]:
    """A udp_multicast bus of this test alone on an interface-local ff11:: group
    (tests/twoprocess.py), opened classic only: python-can's fd=False."""
    pytest.importorskip("msgpack", reason="python-can's udp_multicast interface needs msgpack")
    from twoprocess import LocalBus

    return [*LocalBus.new().args, "fd=False"]


def test_every_program_refuses_a_classic_bus_for_the_fd_config(tmp_path, capsys):
    bus = _udp(tmp_path)
    channel = bus[bus.index("-c") + 1]
    for argv in (["run", "--out", str(tmp_path / "run"), "--quiet"], ["check-bus", "--seconds", "0.1"], ["reset"]):
        if argv[0] == "reset":  # a reset reads the rig only while latched
            latch = Latch.of_rig(BusOptions(interface="udp_multicast", channel=channel))
            latch.path.parent.mkdir(parents=True, exist_ok=True)
            latch.path.write_text("{}")
        code = main([*argv, "--config", str(FD_CONFIG), *bus, "--ignore-config"])
        err = capsys.readouterr().err
        assert code == ExitCode.ERROR, (argv, err)
        assert len(err.splitlines()) == 1 and f"'udp_multicast' channel '{channel}'" in err, err
        assert "classic CAN frames only" in err and "Traceback" not in err
    assert not (tmp_path / "run" / "can.log").exists()  # nothing sent
    proc = subprocess.run([sys.executable, "-m", "firmware_sim", "--config", str(FD_CONFIG), *bus, "--ignore-config"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and len(proc.stderr.splitlines()) == 1
    assert f"'udp_multicast' channel '{channel}'" in proc.stderr and "classic CAN frames only" in proc.stderr


def test_fd_frames_go_without_the_bit_rate_switch_when_the_data_phase_is_not_faster(tmp_path):
    same = tmp_path / "same-rate.toml"
    same.write_text(f'include = "{FD_CONFIG}"\n[bus]\ndata_bitrate = 1000000\n')
    outcome = simulate(load_config(same).with_duration(0.05), tmp_path / "run", show_progress=False)
    assert outcome.summary["safety_state"] == "ok"
    frames = _frames(tmp_path / "run" / "can.log")
    assert frames and all(m.is_fd and not m.bitrate_switch for m in frames)
    classic = simulate(load_config(DEFAULT_CONFIG).with_duration(0.05), tmp_path / "classic", show_progress=False)
    assert classic.summary["safety_state"] == "ok"
    assert not any(m.is_fd or m.bitrate_switch for m in _frames(tmp_path / "classic" / "can.log"))


# ------------------------------------------------------------ the programs on the FD set


def test_two_processes_at_1_khz_on_can_fd_reproduce_the_in_process_run(tmp_path, fd_config):
    """run and python -m firmware_sim over a bus between processes, lock-step at
    1 kHz: accepted by the bus-load check, FD frames with the bit-rate switch,
    and the in-process simulate's very log."""
    pytest.importorskip("msgpack", reason="python-can's udp_multicast interface needs msgpack")
    from twoprocess import run_both

    code, output = run_both(tmp_path / "two", "--config", str(FD_CONFIG), "--lockstep", "--rate", "1000", "--duration", "0.3")
    assert code == 0, output
    two = json.loads((tmp_path / "two" / "summary.json").read_text())
    assert two["safety_state"] == "ok" and two["cycles"] == 300
    assert two["bus_load"]["accepted"] and not two["bus_load"]["ignored"]
    assert two["bus_load"]["rig_load"] == pytest.approx(0.6293, abs=1e-4)
    one = simulate(fd_config.with_rate(1000).with_duration(0.3), tmp_path / "one", show_progress=False).summary
    assert two["log_sha256"] == one["log_sha256"]
    frames = _frames(tmp_path / "two" / "can.log")
    assert len(frames) > 300 * 9 and all(m.is_fd and m.bitrate_switch for m in frames)


def test_check_bus_hears_the_fd_rig(tmp_path, capsys):
    channel = f"fd-check-{tmp_path.name}"
    nodes = start_in_process(str(FD_CONFIG), "virtual", channel, False, 100.0)
    try:
        code = main(["check-bus", "--config", str(FD_CONFIG), "-i", "virtual", "-c", channel, "--seconds", "1"])
    finally:
        nodes.stop()
    out = capsys.readouterr().out
    assert code == ExitCode.OK, out
    assert "nodes heard 4 of 4" in out and "HB_WINCH_L" in out


def test_a_recorded_fd_run_replays_with_every_setpoint_matching(tmp_path, fd_config):
    recorded = simulate(fd_config.with_duration(0.5), tmp_path / "rec", show_progress=False)
    assert recorded.summary["safety_state"] == "ok"
    result = replay(tmp_path / "rec" / "can.log", fd_config.with_duration(0.5), tmp_path / "replay", show_progress=False)
    assert result.matched and result.cycles == 50 and result.frames["SETPOINT"] == 100  # one frame per platform


def test_a_schedule_over_the_limit_runs_with_ignore_bus_load_and_says_so(tmp_path, capsys):
    code = main(["simulate", "--rate", "1000", "--duration", "0.02", "--out", str(tmp_path / "run"), "--quiet",
                 "--ignore-bus-load"])
    err = capsys.readouterr().err
    assert code == ExitCode.OK
    assert len(err.splitlines()) == 1 and err.startswith("cdli-hil: warning: bus-load limit ignored")
    assert "452.1% at 1000 Hz" in err
    record = json.loads((tmp_path / "run" / "summary.json").read_text())["bus_load"]
    assert record["ignored"] and not record["accepted"] and record["rig_load"] == pytest.approx(4.5211, abs=1e-4)


def test_the_wall_clock_simulator_serves_the_fd_rig(tmp_path, fd_config):
    """The simulator on its own clock (as python -m firmware_sim without
    --lockstep) on an FD bus: heartbeats and answers are FD frames."""
    channel = f"fd-wall-{tmp_path.name}"
    nodes = start_in_process(str(FD_CONFIG), "virtual", channel, False, 100.0)
    listener = open_bus(BusOptions(interface="virtual", channel=channel).on(fd_config.bus))
    heard = []
    done = threading.Event()

    def listen():
        while not done.is_set():
            msg = listener.recv(timeout=0.05)
            if msg is not None:
                heard.append(msg)

    thread = threading.Thread(target=listen)
    thread.start()
    try:
        done.wait(0.5)
    finally:
        done.set()
        thread.join()
        listener.shutdown()
        nodes.stop()
    assert heard and all(m.is_fd and m.bitrate_switch for m in heard)
    assert {m.arbitration_id for m in heard} >= {0x6B1, 0x6C1, 0x6D1, 0x6D2}  # the four nodes' heartbeats


def test_frames_queued_before_the_first_cycle_are_taken_in_off_the_clock(fd_config, tmp_path):
    """The nodes' heartbeats queue up while the controller is being built; read
    in the first cycle they held its answers past the deadline from 500 Hz up
    (tools/realtime-run). The rig takes them in before the clock starts, and
    keeps a bus-off among them for the first cycle to judge."""
    from cdli_hil.drivers.nodes import open_dbc_rig

    channel = f"fd-prepare-{tmp_path.name}"
    options = BusOptions(interface="virtual", channel=channel)
    rig = open_dbc_rig(fd_config, options, "real-time", None)
    listener = open_dbc_rig(fd_config, options, "listen-only", None)
    node = open_bus(options.on(fd_config.bus))
    try:
        heartbeats = rig.binding.heartbeats
        for n in range(5):  # half a second of the four nodes' heartbeats
            for m in heartbeats:
                data = m.codec.encode(m.fill({q: [1] * 16 for q in (m.slots[0].quantity,)}), n)
                node.send(can.Message(arbitration_id=m.frame_id, data=data, is_fd=True, is_extended_id=False))
        node.send(can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8), is_extended_id=False))
        rig.prepare()
        assert rig.port.recv(timeout=0) is None  # all taken in
        inputs = rig.read(0, 0.0)  # no time at all for the answers: none came
        assert inputs.bus_off and set(inputs.missing) == {"WINCH_L_FB", "WINCH_R_FB", "FTS_L", "FTS_R"}
        listener.prepare()  # listen-only: the SYNC it is to follow may be among them
        assert listener.port.recv(timeout=0) is not None
    finally:
        node.shutdown()
        listener.close()
        rig.close()

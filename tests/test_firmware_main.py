"""``python -m firmware_sim`` as a program: it names the bus it serves on, it
stops on SIGINT and SIGTERM as the rig's firmware shuts down (every brake
engaged and reported, its CAN log closed, exit 130 or 143), and with
``--duration`` it ends by itself with the controller's trial (exit 0).

Over python-can's udp_multicast bus, on an interface-local group of the test's
own (tests/twoprocess.py's LocalBus): a test's frames never leave this machine.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import can
import pytest

from cdli_hil.runtime.exitcode import ExitCode

pytest.importorskip("msgpack", reason="python-can's udp_multicast interface needs msgpack")

from twoprocess import LocalBus, spawn_controller  # noqa: E402 - after the skip, as they need msgpack

WAIT_S = 120.0  # for the program to come up or end on a loaded machine; never a measured time
STATE_OPERATIONAL, STATE_BRAKED = 1, 2  # HB_WINCH_*_State (firmware_sim.node)


def _start(bus: LocalBus, *extra: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "firmware_sim", *bus.args, "--ignore-config", *extra],
                            stderr=subprocess.PIPE, text=True)
    return proc, proc.stderr.readline()


def _listen(peer: can.BusABC, window_s: float) -> list[can.Message]:
    """The frames ``peer`` receives within ``window_s`` (the heartbeats leave no gap to wait for)."""
    end, frames = time.monotonic() + window_s, []
    while (msg := peer.recv(timeout=max(0.0, end - time.monotonic()))) is not None:
        frames.append(msg)
    return frames


def _winch_states(codec, frames) -> dict[str, list[int]]:
    """Each winch's heartbeat states, in the order of ``frames``."""
    states: dict[str, list[int]] = {}
    for msg in frames:
        message = codec.by_id(msg.arbitration_id)
        if message is not None and message.name.startswith("HB_WINCH_"):
            states.setdefault(message.name, []).append(message.decode(bytes(msg.data))[f"{message.name}_State"])
    return states


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, ExitCode.TERMINATED), (signal.SIGINT, ExitCode.INTERRUPTED)],
                         ids=["SIGTERM", "SIGINT"])
def test_a_signal_brakes_every_winch_closes_the_log_and_exits_128_plus_it(tmp_path, codec, sig, code):
    """Released by a BRAKE_CMD, the winches report operational; the signal then
    leaves every winch's last heartbeat, on the bus and in the closed log, braked."""
    bus, log = LocalBus.new(), tmp_path / "firmware.log"
    peer = bus.open()
    proc, line = _start(bus, "--log", str(log))
    try:
        assert f"serving on interface udp_multicast, channel {bus.group}" in line, line
        release = codec["BRAKE_CMD"].encode({"BRAKE_CMD_Engage": 0, "BRAKE_CMD_Reason": 0}, 0)
        seen: list[can.Message] = []
        deadline = time.monotonic() + WAIT_S
        while not any(STATE_OPERATIONAL in s for s in _winch_states(codec, seen).values()):
            assert time.monotonic() < deadline and proc.poll() is None, "the winches never reported their release"
            peer.send(can.Message(arbitration_id=codec["BRAKE_CMD"].frame_id, data=release, is_extended_id=False))
            seen += _listen(peer, 0.3)
        proc.send_signal(sig)
        assert proc.wait(timeout=WAIT_S) == code, proc.stderr.read()
        seen += iter(lambda: peer.recv(timeout=0.5), None)
    finally:
        if proc.poll() is None:
            proc.kill()
        peer.shutdown()
    winches = [f"HB_WINCH_{side}{i}" for side in "LR" for i in range(1, 9)]
    on_bus = _winch_states(codec, seen)
    assert {name: on_bus[name][-1] for name in winches} == dict.fromkeys(winches, STATE_BRAKED)
    with can.LogReader(log) as reader:  # every line of it reads back: closed, not cut off
        logged = list(reader)
    in_log = _winch_states(codec, logged)
    assert {name: in_log[name][-1] for name in winches} == dict.fromkeys(winches, STATE_BRAKED)
    assert any(STATE_OPERATIONAL in states for states in in_log.values())
    assert any(m.arbitration_id == codec["BRAKE_CMD"].frame_id for m in logged)  # what it received, logged too


def test_with_duration_it_ends_by_itself_with_the_controllers_trial(tmp_path, codec):
    """Both programs in lock-step for a 0.2 s trial: the simulator exits 0 once
    the controller's closing brake command came, every winch reported braked."""
    bus, log = LocalBus.new(), tmp_path / "firmware.log"
    options = ["--lockstep", "--duration", "0.2"]
    proc, line = _start(bus, "--log", str(log), *options)
    controller = None
    try:
        assert "serving on interface udp_multicast" in line, line
        controller = spawn_controller(bus, tmp_path / "run", *options)
        output, _ = controller.communicate(timeout=WAIT_S * 2)
        assert controller.returncode == 0, output
        assert proc.wait(timeout=WAIT_S) == ExitCode.OK, proc.stderr.read()
    finally:
        for p in (proc, controller):
            if p is not None and p.poll() is None:
                p.kill()
    with can.LogReader(log) as reader:
        logged = list(reader)
    states = _winch_states(codec, logged)
    assert len(states) == 16 and all(s[-1] == STATE_BRAKED for s in states.values())
    syncs = sum(m.arbitration_id == codec["SYNC"].frame_id for m in logged)
    assert syncs == 20  # the trial's every cycle, at 100 Hz

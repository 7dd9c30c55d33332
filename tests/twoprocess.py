"""The controller and the simulator as two programs on one python-can bus of a
test alone: the bus and the two processes, for the tests that run them apart
(tests/test_two_process.py, test_fd.py, test_firmware_main.py, test_frame_report.py,
test_replay_realtime.py).

python-can's ``udp_multicast`` interface joins processes of this machine without
kernel CAN support; the traffic stays on this machine: see :class:`LocalBus`.
Importing this module skips the importing test module where msgpack, which that
interface needs, is missing.
"""

from __future__ import annotations

import itertools
import os
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import can
import pytest

pytest.importorskip("msgpack", reason="python-can's udp_multicast interface needs msgpack")

_BUSES = itertools.count()  # this process's buses so far: each its own group


@dataclass(frozen=True)
class LocalBus:
    """A ``udp_multicast`` bus of one test alone, whose frames never leave this
    machine. The group is IPv6 interface-local (scope 1, ff11::/16): Linux loops
    its datagrams back to the members on this machine and drops them before
    they reach a network device, where an IPv4 group (239.x) goes out on the
    network with TTL 1. The UDP port is the test's own too: Linux hands a
    multicast datagram to every socket bound to its port, whichever group that
    socket joined (IPV6_MULTICAST_ALL is on by default and python-can leaves it
    on), so a group alone does not keep two runs at once apart."""

    group: str
    port: int

    @classmethod
    def new(cls) -> LocalBus:
        with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as probe:
            probe.bind(("::", 0))  # a UDP port no socket of this machine uses now
            port = probe.getsockname()[1]
        pid = os.getpid()
        return cls(f"ff11::cd11:{pid >> 16:x}:{pid & 0xFFFF:x}:{next(_BUSES):x}", port)

    @property
    def args(self) -> list[str]:
        """The bus options of firmware_sim and cdli_hil.cli."""
        return ["-i", "udp_multicast", "-c", self.group, "--bus-kwargs", f"port={self.port}"]

    def open(self) -> can.BusABC:
        return can.Bus(interface="udp_multicast", channel=self.group, port=self.port, ignore_config=True)


def spawn_firmware(bus: LocalBus, *extra: str) -> subprocess.Popen:
    """``python -m firmware_sim`` on ``bus``, returned once it listens (before the controller's first SYNC)."""
    proc = subprocess.Popen([sys.executable, "-m", "firmware_sim", *bus.args, *extra],
                            stderr=subprocess.PIPE, text=True)
    assert "serving" in proc.stderr.readline()
    return proc


def spawn_controller(bus: LocalBus, out: Path, *extra: str) -> subprocess.Popen:
    """``python -m cdli_hil.cli run`` on ``bus`` into ``out``, quiet and without the user's
    configuration; its stdout and stderr in one pipe."""
    return subprocess.Popen([sys.executable, "-m", "cdli_hil.cli", "run", *bus.args, "--ignore-config", "--quiet",
                             "--out", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def stop_process(proc: subprocess.Popen) -> None:
    """SIGINT, as Ctrl-C would; killed if it has not ended 10 s later."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def run_both(out: Path, *options: str, timeout_s: float = 300.0) -> tuple[int, str]:
    """``python -m firmware_sim`` and ``run`` with the same ``options`` on a bus of
    their own, the controller writing into ``out``: its exit code and output."""
    bus = LocalBus.new()
    firmware = spawn_firmware(bus, *options)
    try:
        controller = spawn_controller(bus, out, *options)
        output, _ = controller.communicate(timeout=timeout_s)
    finally:
        stop_process(firmware)
    return controller.returncode, output

"""What the adapter is opened with: the config's bit rates and timing without -b,
the command line over them, summary.json recording what was used; a channel
python-can would guess, a multicast group that leaves the machine and a SocketCAN
link at other bit rates refused in one line before anything opens; a backend whose
library is missing named with what to install.

PCAN and Kvaser adapters are not here: the keywords their python-can bus gets are
caught by standing in for ``can.Bus``, and their missing libraries are this machine's
own. No SocketCAN here either: a stand-in ``ip`` on PATH reports the link.
"""

from __future__ import annotations

import ctypes.util
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import can
import pytest

from cdli_hil.cli import main
from cdli_hil.config import FD_CONFIG, ConfigError, load_config
from cdli_hil.drivers.bus import BusError, BusOptions, LocalVirtualBus, link_bitrates, open_bus
from cdli_hil.runtime.run import run

FD_TIMING = {"f_clock": 80_000_000, "nom_brp": 1, "nom_tseg1": 63, "nom_tseg2": 16, "nom_sjw": 16,
             "data_brp": 1, "data_tseg1": 11, "data_tseg2": 4, "data_sjw": 4}  # 1 Mbit/s, 5 Mbit/s


@pytest.fixture
def opened(monkeypatch) -> list[dict]:
    """Every ``can.Bus`` call's keywords; each gets a virtual bus of its own (CAN FD where asked)."""
    calls: list[dict] = []

    def bus(**kwargs):
        calls.append(kwargs)
        fd = kwargs.get("fd") or isinstance(kwargs.get("timing"), can.BitTimingFd)
        return LocalVirtualBus(channel=f"stand-in-{len(calls)}",
                               protocol=can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20)

    monkeypatch.setattr(can, "Bus", bus)
    return calls


def _fd_config_with_timing(tmp_path: Path, timing: dict = FD_TIMING) -> Path:
    path = tmp_path / "fd_timing.toml"
    keys = "\n".join(f"{key} = {value}" for key, value in timing.items())
    path.write_text(f'include = "{FD_CONFIG}"\n\n[bus.timing]\n{keys}\n')
    return path


def _check_bus(*args: str) -> int:
    return main(["check-bus", "--seconds", "0.01", "--ignore-config", *args])


def _cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cdli_hil", *args], capture_output=True, text=True, timeout=600,
                          env={**os.environ, **(env or {})})


def _one_line(proc: subprocess.CompletedProcess) -> str:
    """The failure's one line on stderr: exit 1, no traceback."""
    assert proc.returncode == 1, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr and len(proc.stderr.splitlines()) == 1, proc.stderr
    return proc.stderr


# ------------------------------------------------------------ bit rates and timing


@pytest.mark.parametrize("interface, channel", [("pcan", "PCAN_USBBUS1"), ("kvaser", "0")])
def test_the_config_bitrate_reaches_the_adapter_without_b_and_b_overrides_it(opened, interface, channel):
    _check_bus("-i", interface, "-c", channel)
    _check_bus("-i", interface, "-c", channel, "-b", "500000")
    assert [(call["interface"], call["channel"], call.get("bitrate")) for call in opened] == [
        (interface, channel, 1_000_000), (interface, channel, 500_000)]
    assert not any("timing" in call or "data_bitrate" in call for call in opened)


def test_the_fd_config_gives_kvaser_its_data_bitrate_and_timing(opened, tmp_path):
    _check_bus("--config", str(_fd_config_with_timing(tmp_path)), "-i", "kvaser", "-c", "0")
    (call,) = opened
    assert (call["fd"], call["bitrate"], call["data_bitrate"]) == (True, 1_000_000, 5_000_000)
    assert call["timing"] == can.BitTimingFd(**FD_TIMING)


def test_pcan_in_fd_mode_gets_the_config_timing_and_without_one_is_refused(opened, tmp_path, capsys):
    _check_bus("--config", str(_fd_config_with_timing(tmp_path)), "-i", "pcan", "-c", "PCAN_USBBUS1")
    assert opened[0]["timing"] == can.BitTimingFd(**FD_TIMING)
    capsys.readouterr()
    # python-can's pcan takes CAN FD bit rates from a timing only: without one it cannot open as asked
    assert _check_bus("--config", str(FD_CONFIG), "-i", "pcan", "-c", "PCAN_USBBUS1") == 1
    err = capsys.readouterr().err
    assert len(opened) == 1 and "'pcan'" in err and "[bus.timing]" in err and "--timing" in err


def test_pcan_at_a_bitrate_outside_its_table_is_refused_not_opened_at_500k(opened, capsys):
    assert _check_bus("-i", "pcan", "-c", "PCAN_USBBUS1", "-b", "666666") == 1
    err = capsys.readouterr().err
    assert not opened and "666666 at 500000" in err and "[bus.timing]" in err


def test_a_command_line_timing_wins_and_one_at_another_bitrate_than_b_is_refused(opened, tmp_path, capsys):
    other = {**FD_TIMING, "data_tseg1": 7, "data_tseg2": 2, "data_sjw": 2}  # 8 Mbit/s data
    timing = [f"{key}={value}" for key, value in other.items()]
    _check_bus("--config", str(_fd_config_with_timing(tmp_path)), "-i", "kvaser", "-c", "0", "--timing", *timing)
    assert opened[0]["timing"] == can.BitTimingFd(**other) and opened[0]["data_bitrate"] == 8_000_000
    capsys.readouterr()
    assert _check_bus("--config", str(FD_CONFIG), "-i", "kvaser", "-c", "0", "-b", "500000", "--timing", *timing) == 1
    err = capsys.readouterr().err
    assert len(opened) == 1 and "1000000" in err and "500000" in err


def test_the_config_timing_is_checked_against_the_bus(tmp_path):
    load_config(_fd_config_with_timing(tmp_path))
    with pytest.raises(ConfigError, match=r"\[bus.timing\] gives 4000000 bit/s.*data_bitrate is 5000000"):
        load_config(_fd_config_with_timing(tmp_path, {**FD_TIMING, "data_tseg1": 15}))
    with pytest.raises(ConfigError, match=r"\[bus.timing.brp\] not a CAN FD timing key"):
        load_config(_fd_config_with_timing(tmp_path, {**FD_TIMING, "brp": 1}))
    with pytest.raises(ConfigError, match=r"\[bus.timing\] missing data_sjw"):
        load_config(_fd_config_with_timing(tmp_path, {k: v for k, v in FD_TIMING.items() if k != "data_sjw"}))


def test_no_bitrate_reaches_a_bus_that_takes_none(config):
    for interface in ("virtual", "udp_multicast", "socketcan"):
        options = BusOptions(interface=interface, channel="ff11::1" if interface == "udp_multicast" else "x")
        kwargs = options.on(config.bus).adapter_kwargs()
        assert not {"bitrate", "data_bitrate", "timing"} & set(kwargs), interface


def test_summary_records_what_the_adapter_was_opened_with(opened, tmp_path):
    """No rig answers on the stand-in bus: the run ends in error, its summary written all the same."""
    config = load_config(_fd_config_with_timing(tmp_path)).with_duration(0.05)
    options = BusOptions(interface="kvaser", channel=0).on(config.bus)
    outcome = run(config, tmp_path / "run", options, show_progress=False)
    summary = json.loads((outcome.out / "summary.json").read_text())
    assert summary["bus"] == {"interface": "kvaser", "channel": 0, "fd": True, "bitrate": 1_000_000,
                              "data_bitrate": 5_000_000, "timing": FD_TIMING}
    assert (opened[0]["bitrate"], opened[0]["data_bitrate"], dict(opened[0]["timing"])) == (1_000_000, 5_000_000,
                                                                                             FD_TIMING)


# ------------------------------------------------------------ a SocketCAN link's bit rates


def _link(bitrate: int, data_bitrate: int | None = None, fixed: bool = False) -> dict:
    """``ip -details -json link show``'s record of a CAN link, as iproute2 prints it."""
    info: dict = {"ctrlmode": ["FD"] if data_bitrate else [], "state": "ERROR-ACTIVE", "restart_ms": 100}
    timing = {"sample_point": "0.875", "tq": 125, "prop_seg": 6, "phase_seg1": 7, "phase_seg2": 2, "sjw": 1, "brp": 1}
    if fixed:  # a controller of fixed bit rates
        info.update(bittiming_bitrate=bitrate, bitrate_const=[125000, 250000, 500000, 1000000])
    else:
        info["bittiming"] = {"bitrate": bitrate, **timing}
    if data_bitrate:
        info["data_bittiming"] = {"bitrate": data_bitrate, **timing}
    return {"ifindex": 5, "ifname": "can0", "mtu": 72 if data_bitrate else 16, "link_type": "can",
            "linkinfo": {"info_kind": "can", "info_data": info}}


@pytest.fixture
def ip_shows(tmp_path, monkeypatch):
    """``ip_shows(record)``: an ``ip`` first on PATH that prints ``record`` as ``ip -json`` would."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()

    def show(record: dict) -> dict:
        (bin_dir / "ip").write_text(f"#!/bin/sh\necho '{json.dumps([record])}'\n")
        (bin_dir / "ip").chmod(0o755)
        return {"PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}"}

    monkeypatch.setenv("PATH", show({})["PATH"])
    return show


def test_the_link_bitrates_are_read_as_iproute2_reports_them(ip_shows):
    ip_shows(_link(500_000))
    assert link_bitrates("can0") == (500_000, None)
    ip_shows(_link(1_000_000, 5_000_000))
    assert link_bitrates("can0") == (1_000_000, 5_000_000)
    ip_shows(_link(250_000, fixed=True))
    assert link_bitrates("can0") == (250_000, None)
    ip_shows({"ifname": "vcan0", "mtu": 16, "linkinfo": {"info_kind": "vcan"}})
    assert link_bitrates("vcan0") is None  # no bit rate to compare


def test_a_socketcan_link_at_another_bitrate_is_refused_in_one_line(ip_shows):
    err = _one_line(_cli("check-bus", "-i", "socketcan", "-c", "can0", "--ignore-config", env=ip_shows(_link(500_000))))
    assert "'socketcan' channel 'can0'" in err and "500000" in err and "1000000" in err
    assert "sudo ip link set can0 up type can bitrate 1000000" in err
    fd = ip_shows(_link(1_000_000, 2_000_000))
    err = _one_line(_cli("check-bus", "--config", str(FD_CONFIG), "-i", "socketcan", "-c", "can0", "--ignore-config",
                         env=fd))
    assert "data bit rate of 2000000" in err and "5000000" in err and "dbitrate 5000000 fd on" in err


def test_b_names_the_bitrate_the_link_must_have(ip_shows, config):
    ip_shows(_link(500_000))
    with pytest.raises(BusError) as refused:
        open_bus(BusOptions(interface="socketcan", channel="can0").on(config.bus))
    assert "500000" in str(refused.value)
    with pytest.raises(BusError) as failed:  # at the link's bit rate: opened (here, no SocketCAN in the kernel)
        open_bus(BusOptions(interface="socketcan", channel="can0", bitrate=500_000).on(config.bus))
    assert "the link runs at" not in str(failed.value)


# ------------------------------------------------------------ channels that would be a guess


def test_udp_multicast_without_a_channel_is_refused_before_anything_is_sent(tmp_path):
    out = tmp_path / "run"
    err = _one_line(_cli("run", "-i", "udp_multicast", "--ignore-config", "--duration", "0.1", "--out", str(out)))
    assert "'udp_multicast'" in err and "-c" in err
    assert not out.exists()  # no run folder, no can.log: refused before the bus, the controller and the latch
    err = _one_line(subprocess.run([sys.executable, "-m", "firmware_sim", "-i", "udp_multicast"],
                                   capture_output=True, text=True, timeout=600))
    assert "'udp_multicast'" in err and "-c" in err


@pytest.mark.parametrize("interface", ["socketcan", "pcan", "kvaser", "vector"])
def test_every_interface_but_virtual_needs_its_channel(config, interface):
    with pytest.raises(BusError, match=f"'{interface}' needs its channel named with -c"):
        BusOptions(interface=interface, channel=None).on(config.bus)
    assert BusOptions(interface="virtual", channel=None).on(config.bus).channel is None  # in-process: no guess


def test_a_multicast_group_that_leaves_the_machine_is_refused(config):
    # Groups written in pieces: no file of the repository names one (tests/test_local_traffic.py).
    for group in ("239" + ".74.163.2", "ff" + "15::1", "ff" + "12::1"):
        with pytest.raises(BusError, match="would leave this machine.*ff11::"):
            BusOptions(interface="udp_multicast", channel=group).on(config.bus)


def test_python_can_config_names_the_channel(config, monkeypatch, tmp_path):
    """Where python-can's configuration is read, the channel it names is not missing,
    and a udp_multicast bus on an interface-local group opens."""
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/can.conf of this machine's
    monkeypatch.setenv("CAN_INTERFACE", "udp_multicast")
    monkeypatch.delenv("CAN_CHANNEL", raising=False)
    with pytest.raises(BusError, match="'udp_multicast' needs its channel"):
        BusOptions(interface=None, channel=None, ignore_config=False).on(config.bus)
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as probe:
        probe.bind(("::", 0))
        port = probe.getsockname()[1]
    group = f"ff11::cd11:b05:{os.getpid() & 0xFFFF:x}"
    monkeypatch.setenv("CAN_CHANNEL", group)
    monkeypatch.setenv("CAN_CONFIG", json.dumps({"port": port}))
    options = BusOptions(interface=None, channel=None, ignore_config=False).on(config.bus)
    assert (options.interface, options.channel, options.kwargs) == ("udp_multicast", group, {"port": port})
    bus = open_bus(options)
    try:
        assert isinstance(bus, can.interfaces.udp_multicast.UdpMulticastBus)
    finally:
        bus.shutdown()
    assert options.record()["bitrate"] is None  # none passed: an IP bus has no bit rate


# ------------------------------------------------------------ a backend's missing library


@pytest.mark.skipif(ctypes.util.find_library("canlib") is not None, reason="Kvaser CANlib is installed here")
def test_kvaser_without_canlib_says_what_to_install(tmp_path):
    err = _one_line(_cli("run", "-i", "kvaser", "-c", "0", "--ignore-config", "--duration", "0.1",
                         "--out", str(tmp_path / "run")))
    assert "CAN interface 'kvaser' channel '0'" in err and "install Kvaser CANlib" in err and "NameError" in err


@pytest.mark.skipif(ctypes.util.find_library("pcanbasic") is not None, reason="PCAN-Basic is installed here")
def test_pcan_without_pcan_basic_says_what_to_install():
    err = _one_line(_cli("check-bus", "-i", "pcan", "-c", "PCAN_USBBUS1", "--ignore-config"))
    assert "CAN interface 'pcan' channel 'PCAN_USBBUS1'" in err and "install PEAK's PCAN-Basic" in err

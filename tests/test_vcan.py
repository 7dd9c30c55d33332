"""The two programs on a real kernel vcan0, watched by independent peers.

``candump`` captures the traffic, ``cantools decode`` decodes it with
config/cdli.dbc, ``cansend`` injects frames. This machine's kernel has no CAN:
``tools/vcan-vm test`` runs these inside a small VM (and .ci/run does so after
the main suite). The runs are lock-step so that an emulated CPU changes their
wall time, not their outcome.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from cdli_hil.config import DEFAULT_CONFIG, Config, load_config
from cdli_hil.drivers.codec import FrameCodec
from cdli_hil.harness.simulate import simulate

CHANNEL = os.environ.get("CDLI_VCAN", "vcan0")


def _vcan_missing() -> str | None:
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no AF_CAN"
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        return f"the kernel has no CAN ({exc.strerror}); run tools/vcan-vm test"
    if not Path(f"/sys/class/net/{CHANNEL}").exists():
        return f"no {CHANNEL} (sudo ip link add dev {CHANNEL} type vcan && sudo ip link set up {CHANNEL})"
    missing = [tool for tool in ("candump", "cansend", "cantools") if shutil.which(tool) is None]
    if missing:
        return f"not on PATH: {', '.join(missing)} (can-utils, cantools)"
    return None


pytestmark = [pytest.mark.vcan, pytest.mark.skipif(_vcan_missing() is not None, reason=str(_vcan_missing()))]

CANDUMP_LINE = re.compile(r"^\((?P<t>[\d.]+)\) \S+ (?P<id>[0-9A-F]{3})#(?P<data>[0-9A-F]*)")


def _outdir(tmp_path: Path) -> Path:
    """Results the harness copies out of the VM land in CDLI_VCAN_OUTDIR."""
    return Path(os.environ.get("CDLI_VCAN_OUTDIR", tmp_path))


def _config_file(out: Path, config: Config) -> Path:
    """The default config, but with a lock-step exchange allowed the seconds an
    emulated CPU takes (the default 0.5 s is for real hardware)."""
    text = DEFAULT_CONFIG.read_text()
    text = re.sub(r"^lockstep_timeout_s = [\d.]+", "lockstep_timeout_s = 10.0", text, flags=re.M)
    text = text.replace('dbc = "cdli.dbc"', f'dbc = "{config.dbc_path}"')
    path = out / "cdli-vm.toml"
    path.write_text(text)
    assert load_config(path).control.lockstep_timeout_s == 10.0
    return path


class Rig:
    """firmware_sim, the controller and candump as three processes on vcan0."""

    def __init__(self, out: Path, duration_s: float, config: Config, codec: FrameCodec):
        self.out, self.codec = out, codec
        out.mkdir(parents=True, exist_ok=True)
        config_path = str(_config_file(out, config))
        self.dump_path = out / "candump.log"
        self.dump = subprocess.Popen(["candump", "-L", CHANNEL], stdout=open(self.dump_path, "w"))
        self.firmware = subprocess.Popen([sys.executable, "-m", "firmware_sim", "-i", "socketcan", "-c", CHANNEL, "--lockstep",
                                          "--config", config_path, "--duration", str(duration_s)],
                                         stderr=subprocess.PIPE, text=True)
        assert "serving" in self.firmware.stderr.readline()
        self.controller = subprocess.Popen(
            [sys.executable, "-m", "cdli_hil.cli", "run", "-i", "socketcan", "-c", CHANNEL, "--ignore-config", "--lockstep",
             "--config", config_path, "--quiet", "--duration", str(duration_s), "--out", str(out / "run")],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def frames(self) -> list[tuple[float, int, bytes]]:
        rows = []
        for line in self.dump_path.read_text().splitlines():
            m = CANDUMP_LINE.match(line)
            if m:
                rows.append((float(m["t"]), int(m["id"], 16), bytes.fromhex(m["data"])))
        return rows

    def wait_for_cycles(self, n: int, timeout_s: float = 600) -> None:
        sync = self.codec["SYNC"].frame_id
        deadline = time.monotonic() + timeout_s
        while sum(f[1] == sync for f in self.frames()) < n:
            assert time.monotonic() < deadline and self.controller.poll() is None, "the controller did not get going"
            time.sleep(0.5)

    def finish(self, timeout_s: float = 900) -> tuple[int, str, dict]:
        output, _ = self.controller.communicate(timeout=timeout_s)
        time.sleep(0.5)  # the last frames reach candump
        for proc in (self.firmware, self.dump):
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=30)
        return self.controller.returncode, output, json.loads((self.out / "run" / "summary.json").read_text())


def _cansend(codec: FrameCodec, name: str, values: dict, alive: int | None = None, corrupt: bool = False) -> str:
    message = codec[name]
    data = bytearray(message.encode(values, alive))
    if corrupt:
        data[-1] ^= 0x01  # a payload bit flipped on the wire: the CRC no longer matches
    frame = f"{message.frame_id:03X}#{data.hex().upper()}"
    subprocess.run(["cansend", CHANNEL, frame], check=True)
    return frame


def test_closed_loop_on_vcan0_decodes_with_cantools_at_the_dbc_cycle_times(tmp_path, config, codec):
    rig = Rig(_outdir(tmp_path) / "closed_loop", 1.0, config, codec)
    code, output, summary = rig.finish()
    assert code == 0, output
    assert summary["safety_state"] == "ok" and summary["cycles"] == 100
    assert summary["platforms"]["left"]["tracking_error_mm"]["max"] < 10.0

    decoded = subprocess.run(["cantools", "decode", "--single-line", str(config.dbc_path)],
                             stdin=open(rig.dump_path), capture_output=True, text=True, check=True).stdout.splitlines()
    frames = rig.frames()
    assert len(decoded) == len(frames) > 100 * 40
    undecoded = [line for line in decoded if "Unknown frame id" in line or " :: " not in line]
    assert undecoded == []
    # Rates against GenMsgCycleTime, counted per SYNC (lock-step: simulated time).
    names = Counter(line.split(" :: ")[1].split("(")[0] for line in decoded)
    cycles = names["SYNC"]
    period_ms = config.control.period_s * 1000.0
    for message in codec.db.messages:
        cycle_ms = message.cycle_time or 0
        if cycle_ms == 0 or message.name.startswith("BRAKE_CMD"):
            continue  # event messages; the brake frames replace setpoints only in the safe state
        expected = cycles * period_ms / cycle_ms
        assert abs(names[message.name] - expected) <= 1, (message.name, names[message.name], expected)
    (rig.out / "cantools-decode.txt").write_text("\n".join(decoded[:60]) + "\n")
    # Nothing but frames crossed, and none was lost: the in-process run, bit for bit.
    alone = simulate(load_config(rig.out / "cdli-vm.toml").with_duration(1.0), rig.out / "in-process", show_progress=False)
    assert alone.summary["log_sha256"] == summary["log_sha256"]


def test_cansend_brake_and_corrupted_frame_on_vcan0(tmp_path, config, codec):
    """A corrupted frame is rejected and bridged; a brake command from another
    node (an emergency stop) brakes every winch and the controller reaches its
    safe state."""
    rig = Rig(_outdir(tmp_path) / "injection", 3.0, config, codec)
    rig.wait_for_cycles(30)
    corrupted = _cansend(codec, "WINCH_L3_FB", {"WINCH_L3_FB_BrakeEngaged": 0, "WINCH_L3_FB_Fault": 0,
                                         "WINCH_L3_FB_CableLength": 2.0, "WINCH_L3_FB_Tension": 100.0}, 0, corrupt=True)
    rig.wait_for_cycles(60)
    brake = _cansend(codec, "BRAKE_CMD", {"BRAKE_CMD_Engage": 1, "BRAKE_CMD_Reason": 0}, 0)
    code, output, summary = rig.finish()
    assert code == 2, output
    assert summary["frames_rejected"] >= 1
    trip = json.loads((rig.out / "run" / "trip.json").read_text())
    assert all(trip["inputs"]["brakes"][p][i] for p in range(2) for i in range(8)) or summary["brakes_engaged_cycle"] is not None
    (rig.out / "injected.txt").write_text(f"corrupted {corrupted}\nbrake {brake}\ntrip {summary['trip']}\n")

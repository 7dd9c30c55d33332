"""The two programs on a real kernel vcan0, watched by independent peers.

``candump`` captures the traffic, ``cantools decode`` decodes it with the
config's DBC, ``cansend`` injects frames. This machine's kernel has no CAN:
``tools/vcan-vm test`` runs these inside a small VM (and .ci/run does so after
the main suite), first on a classic vcan0 (MTU 16), then the CAN FD variants
(config/cdli_fd.toml) on an FD one (MTU 72). The CiA 402 rig (config/cdli_cia402.toml)
runs on the classic link. The runs are lock-step so that an
emulated CPU changes their wall time, not their outcome.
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

from cdli_hil.config import CONFIG_DIR, DEFAULT_CONFIG, FD_CONFIG, load_config
from cdli_hil.drivers.codec import FrameCodec
from cdli_hil.harness.simulate import simulate

CHANNEL = os.environ.get("CDLI_VCAN", "vcan0")
CANFD_MTU = 72  # a SocketCAN link that carries CAN FD frames; a classic one has 16


def _mtu() -> int | None:
    try:
        return int(Path(f"/sys/class/net/{CHANNEL}/mtu").read_text())
    except (OSError, ValueError):
        return None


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

# classic ID#DATA, CAN FD ID##<flags>DATA (flags: 1 the bit-rate switch, 2 ESI)
CANDUMP_LINE = re.compile(r"^\((?P<t>[\d.]+)\) \S+ (?P<id>[0-9A-F]{3})#(?:#(?P<flags>[0-9A-F]))?(?P<data>[0-9A-F]*)")
CANFD_BRS = 0x1
# (Without a vcan0 at all the module is skipped for that.)
FD_LINK = pytest.mark.skipif((_mtu() or CANFD_MTU) < CANFD_MTU, reason=f"{CHANNEL} carries classic frames only "
                                                                       f"(MTU {_mtu()}): tools/vcan-vm test's FD pass")
CLASSIC_LINK = pytest.mark.skipif(_mtu() not in (None, 16), reason=f"{CHANNEL} carries CAN FD (MTU {_mtu()}): "
                                                                   "the refusal needs a classic link (MTU 16)")
# The message sets, each with its configuration; the FD one needs an FD link.
MESSAGE_SETS = [pytest.param(DEFAULT_CONFIG, id="classic"), pytest.param(FD_CONFIG, id="fd", marks=FD_LINK)]


def _outdir(tmp_path: Path) -> Path:
    """Results the harness copies out of the VM land in CDLI_VCAN_OUTDIR."""
    return Path(os.environ.get("CDLI_VCAN_OUTDIR", tmp_path))


def _config_file(out: Path, base: Path) -> Path:
    """The config ``base``, with a lock-step exchange allowed the seconds an
    emulated CPU takes (the default 0.5 s is for real hardware)."""
    path = out / "cdli-vm.toml"
    path.write_text(f'include = "{base}"\n[control]\nlockstep_timeout_s = 10.0\n')
    assert load_config(path).control.lockstep_timeout_s == 10.0
    return path


class Rig:
    """firmware_sim, the controller and candump as three processes on vcan0."""

    def __init__(self, out: Path, duration_s: float, base: Path):
        out.mkdir(parents=True, exist_ok=True)
        config_path = str(_config_file(out, base))
        self.config = load_config(config_path)
        self.out, self.codec = out, FrameCodec(self.config.dbc_path)
        self.dump_path = out / "candump.log"
        # An 8 MiB receive buffer (-r): on a busy host candump, starved of CPU, dropped 50 of 5094
        # frames from the socket's default buffer, while both programs' own logs had every one.
        self.dump = subprocess.Popen(["candump", "-L", "-r", str(8 << 20), CHANNEL], stdout=open(self.dump_path, "w"))
        self.firmware = subprocess.Popen([sys.executable, "-m", "firmware_sim", "-i", "socketcan", "-c", CHANNEL, "--lockstep",
                                          "--config", config_path, "--duration", str(duration_s)],
                                         stderr=subprocess.PIPE, text=True)
        assert "serving" in self.firmware.stderr.readline()
        self.controller = subprocess.Popen(
            [sys.executable, "-m", "cdli_hil.cli", "run", "-i", "socketcan", "-c", CHANNEL, "--ignore-config", "--lockstep",
             "--config", config_path, "--quiet", "--duration", str(duration_s), "--out", str(out / "run")],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def frames(self) -> list[tuple[float, int, bytes, int | None]]:
        """(time, ID, data, CAN FD flags; None for a classic frame) of every frame candump saw."""
        rows = []
        for line in self.dump_path.read_text().splitlines():
            m = CANDUMP_LINE.match(line)
            if m:
                flags = None if m["flags"] is None else int(m["flags"], 16)
                rows.append((float(m["t"]), int(m["id"], 16), bytes.fromhex(m["data"]), flags))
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
    # A CAN FD frame as the DBC says, with the bit-rate switch as the programs send it.
    frame = f"{message.frame_id:03X}{'##1' if message.fd else '#'}{data.hex().upper()}"
    subprocess.run(["cansend", CHANNEL, frame], check=True)
    return frame


def _feedback(codec: FrameCodec, name: str) -> dict:
    """Plausible values of every signal of the winch feedback message ``name``
    (one winch's on cdli.dbc, a platform's on cdli_fd.dbc)."""
    values = {}
    for s in codec[name].message.signals:
        if not s.name.endswith(("_CRC", "_Alive")):
            values[s.name] = 2.0 if s.name.endswith("CableLength") else 100.0 if s.name.endswith("Tension") else 0
    return values


@pytest.mark.parametrize("base", MESSAGE_SETS)
def test_closed_loop_on_vcan0_decodes_with_cantools_at_the_dbc_cycle_times(tmp_path, base):
    rig = Rig(_outdir(tmp_path) / f"closed_loop-{base.stem}", 1.0, base)
    config, codec = rig.config, rig.codec
    code, output, summary = rig.finish()
    assert code == 0, output
    assert summary["safety_state"] == "ok" and summary["cycles"] == 100
    assert summary["platforms"]["left"]["tracking_error_mm"]["max"] < 10.0

    decoded = subprocess.run(["cantools", "decode", "--single-line", str(config.dbc_path)],
                             stdin=open(rig.dump_path), capture_output=True, text=True, check=True).stdout.splitlines()
    frames = rig.frames()
    per_cycle = [m for m in codec.db.messages if m.cycle_time == 10 and not m.name.startswith("BRAKE_CMD")]
    assert len(decoded) == len(frames) > 100 * len(per_cycle)  # 40 a cycle on cdli.dbc, 8 on cdli_fd.dbc
    undecoded = [line for line in decoded if "Unknown frame id" in line or " :: " not in line]
    assert undecoded == []
    # Each frame in the format its DBC message says, FD ones with the bit-rate switch.
    fd = {m.frame_id for m in codec.db.messages if m.is_fd}
    assert all((flags is not None) == (frame_id in fd) for _, frame_id, _, flags in frames)
    assert all(flags & CANFD_BRS for _, _, _, flags in frames if flags is not None)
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
    alone = simulate(config.with_duration(1.0), rig.out / "in-process", show_progress=False)
    assert alone.summary["log_sha256"] == summary["log_sha256"]


@pytest.mark.parametrize("base", MESSAGE_SETS)
def test_cansend_brake_and_corrupted_frame_on_vcan0(tmp_path, base):
    """A corrupted frame is rejected and bridged; a brake command from another
    node (an emergency stop) brakes every winch and the controller reaches its
    safe state."""
    rig = Rig(_outdir(tmp_path) / f"injection-{base.stem}", 3.0, base)
    codec = rig.codec
    feedback = next(m.name for m in codec.db.messages if "WINCH_L3_FB_Tension" in {s.name for s in m.signals})
    rig.wait_for_cycles(30)
    corrupted = _cansend(codec, feedback, _feedback(codec, feedback), 0, corrupt=True)
    rig.wait_for_cycles(60)
    brake = _cansend(codec, "BRAKE_CMD", {"BRAKE_CMD_Engage": 1, "BRAKE_CMD_Reason": 0}, 0)
    code, output, summary = rig.finish()
    assert code == 2, output
    assert summary["frames_rejected"] >= 1
    trip = json.loads((rig.out / "run" / "trip.json").read_text())
    assert all(trip["inputs"]["brakes"][p][i] for p in range(2) for i in range(8)) or summary["brakes_engaged_cycle"] is not None
    (rig.out / "injected.txt").write_text(f"corrupted {corrupted}\nbrake {brake}\ntrip {summary['trip']}\n")


@CLASSIC_LINK
def test_the_fd_config_is_refused_on_a_classic_vcan0(tmp_path):
    """python-can reports CAN FD on any SocketCAN link it was asked FD of; the
    link's MTU (16) tells it carries classic frames only: one line naming it."""
    out = _outdir(tmp_path) / "fd-on-classic"
    for program in (["cdli_hil", "run", "--out", str(out / "run"), "--quiet", "--ignore-config"], ["firmware_sim"]):
        proc = subprocess.run([sys.executable, "-m", *program, "--config", str(FD_CONFIG), "-i", "socketcan",
                               "-c", CHANNEL], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 1, proc.stderr
        assert len(proc.stderr.splitlines()) == 1 and "Traceback" not in proc.stderr, proc.stderr
        assert f"'socketcan' channel '{CHANNEL}'" in proc.stderr and "link MTU 16, CAN FD needs 72" in proc.stderr
    assert not (out / "run" / "can.log").exists()


CIA402_CONFIG = CONFIG_DIR / "cdli_cia402.toml"
NMT, SYNC_COB, TPDO1, RPDO1, HEARTBEAT = 0x000, 0x080, 0x180, 0x200, 0x700  # CiA 301's predefined connection set


@CLASSIC_LINK
def test_the_cia402_rig_on_vcan0_is_canopen_as_candump_sees_it(tmp_path):
    """The CiA 402 drives and the controller as two programs on vcan0, watched
    by candump: NMT commands of two bytes to every drive, each drive's boot-up
    (one byte, 0) before the SYNCs, a one-byte SYNC at 0x080 with its counter
    each cycle, each drive's TPDO1 once per SYNC and its RPDO1 every cycle,
    heartbeats of one byte, the NMT state (Operational, 5) once started;
    and the same log as the in-process run, bit for bit."""
    rig = Rig(_outdir(tmp_path) / "cia402", 1.0, CIA402_CONFIG)
    code, output, summary = rig.finish()
    assert code == 0, output
    assert summary["safety_state"] == "ok" and summary["cycles"] == 100
    frames = rig.frames()
    syncs = [i for i, (_, cob, _, _) in enumerate(frames) if cob == SYNC_COB]
    assert len(syncs) >= 100 and all(len(frames[i][2]) == 1 for i in syncs)
    nodes = range(1, 17)
    # reset communication, then start, each to all nodes (0), before the first SYNC
    nmt = [(i, data) for i, (_, cob, data, _) in enumerate(frames) if cob == NMT]
    assert [data for _, data in nmt] == [bytes([0x82, 0]), bytes([0x01, 0])] and nmt[1][0] < syncs[0]
    counts = Counter(cob for _, cob, _, _ in frames)
    for node in nodes:
        beats = [(i, data) for i, (_, cob, data, _) in enumerate(frames) if cob == HEARTBEAT + node]
        assert beats and all(len(data) == 1 for _, data in beats), node
        assert beats[0][1] == b"\x00" and beats[0][0] < syncs[0], node  # its boot-up, before the first SYNC
        assert any(data == b"\x05" for _, data in beats), node  # operational once started
        assert counts[TPDO1 + node] == len(syncs), node
        assert counts[RPDO1 + node] >= summary["cycles"], node
    alone = simulate(rig.config.with_duration(1.0), rig.out / "in-process", show_progress=False)
    assert alone.summary["log_sha256"] == summary["log_sha256"]

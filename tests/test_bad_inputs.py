"""Bad configuration and inputs stop the stack before anything moves, with a
message naming the file, the key or message, and the reason."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from cdli_hil.drivers.bus import BusError, BusOptions, open_bus

ROOT = Path(__file__).resolve().parent.parent
TOML = (ROOT / "config" / "cdli.toml").read_text()
DBC = (ROOT / "config" / "cdli.dbc").read_text()


def _simulate(tmp_path, toml=TOML, dbc=DBC):
    (tmp_path / "cdli.toml").write_text(toml)
    (tmp_path / "cdli.dbc").write_text(dbc)
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "cdli_hil.cli", "simulate", "--config", str(tmp_path / "cdli.toml"),
                           "--out", str(out), "--quiet", "--duration", "0.2"], capture_output=True, text=True, timeout=120)
    return proc, out


def _assert_refused(proc, out, *words):
    assert proc.returncode == 1, proc.stderr
    for word in words:
        assert word in proc.stderr, (word, proc.stderr)
    # Nothing moved: no frame was sent, so there is no CAN log at all.
    assert not (out / "can.log").exists()


def _left_anchors_block():
    start = TOML.index("[platform.left]")
    block_start = TOML.index("anchors = [", start)
    return block_start, TOML.index("]\n", TOML.index("# cable 8", block_start)) + 2


def test_malformed_toml(tmp_path):
    proc, out = _simulate(tmp_path, TOML.replace("[control]", "[control", 1))
    _assert_refused(proc, out, "cdli.toml", "malformed TOML")


def test_tension_limits_out_of_order(tmp_path):
    proc, out = _simulate(tmp_path, re.sub(r"^min_n = .*$", "min_n = 3000.0", TOML, flags=re.M))
    _assert_refused(proc, out, "cdli.toml", "tension.max_n", "out of order")


def test_geometry_without_wrench_closure_at_home(tmp_path):
    """All eight left cables going up: nothing pulls the platform down."""
    a, b = _left_anchors_block()
    rows = "".join(f"    [{x:.3f}, {y:.3f}, 2.3],  # cable {i}\n"
                   for i, (x, y) in enumerate([(1.5, 0.8), (1.5, 0.1), (1.4, 0.7), (1.4, 0.2),
                                               (-1.5, 0.8), (-1.5, 0.1), (-1.4, 0.7), (-1.4, 0.2)], start=1))
    proc, out = _simulate(tmp_path, TOML[:a] + "anchors = [\n" + rows + "]\n" + TOML[b:])
    _assert_refused(proc, out, "cdli.toml", "platform.left.anchors", "no wrench closure at the home pose")


def test_dbc_without_a_needed_message(tmp_path):
    block = re.search(r"BO_ \d+ SETPOINT_R8:.*?\n\n", DBC, flags=re.S).group(0)
    frame_id = block.split()[1]
    dbc = "\n".join(line for line in DBC.replace(block, "").splitlines()
                    if not re.search(rf"\b(BO_|SG_) {frame_id} ", line)) + "\n"
    proc, out = _simulate(tmp_path, dbc=dbc)
    _assert_refused(proc, out, "cdli.dbc", "SETPOINT_R8", "missing")


def test_absent_can_interface_names_it_with_a_hint():
    with pytest.raises(BusError) as info:
        open_bus(BusOptions(interface="socketcan", channel="vcan7"))
    message = str(info.value)
    assert "socketcan" in message and "vcan7" in message and "ip link add dev vcan7 type vcan" in message

"""Bad configuration and inputs stop the stack before anything moves, with a
message naming the file, the key or message, and the reason."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cdli_hil.drivers.bus import BusError, BusOptions, open_bus
from cdli_hil.tomlfile import ConfigError

ROOT = Path(__file__).resolve().parent.parent
TOML = (ROOT / "config" / "cdli.toml").read_text()
DBC = (ROOT / "config" / "cdli.dbc").read_text()


def _simulate(tmp_path, toml=TOML, dbc=DBC, duration="0.2"):
    (tmp_path / "cdli.toml").write_text(toml)
    (tmp_path / "cdli.dbc").write_text(dbc)
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "cdli_hil.cli", "simulate", "--config", str(tmp_path / "cdli.toml"),
                           "--out", str(out), "--quiet", "--duration", duration], capture_output=True, text=True, timeout=120)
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


def test_a_prescribed_gait_beyond_the_safe_box(tmp_path):
    """A long step at a low cadence: the stance carries the foot back by speed x
    stance fraction x stride, 1.34 m/s x 0.6 x 1.257 s = 1.01 m, half of it beyond the
    box's 0.5 m. Unrefused, the watchdog stopped this walker at cycle 121 (t = 1.21 s,
    `pose_out_of_box`, x offset 0.503 m); refused, nothing moves, and the line says where."""
    toml = re.sub(r"^cadence_steps_per_min = .*$", "cadence_steps_per_min = 95.4545", TOML, count=1, flags=re.M)
    toml = re.sub(r"^speed_m_s = .*$", "speed_m_s = 1.3371", toml, count=1, flags=re.M)
    proc, out = _simulate(tmp_path, toml, duration="3.0")
    _assert_refused(proc, out, "cdli.toml", "[walker]", "leaves the safe box", "platform left", "x offset 0.49",
                    "gait_box_margin 0.01 of safe_box_high 0.5")
    assert len(proc.stderr.strip().splitlines()) == 1 and not out.exists()


def test_a_prescribed_gait_within_the_tracking_error_of_the_box(tmp_path):
    """The 100-walker campaign's draw 23 (67 kg, 100.7 steps/min, 1.319 m/s): its
    gait reaches 0.496 m back, inside the box's 0.5 m, but the platform
    overshoots the stance's turnaround by its tracking error (4 mm here, up to
    6.5 mm over 88 walkers near the box's x edges), and the watchdog stopped it
    at cycle 849 (`pose_out_of_box`, x offset -0.500) under every predictor.
    Refused now by [safety] gait_box_margin, before anything moves."""
    toml = re.sub(r"^cadence_steps_per_min = .*$", "cadence_steps_per_min = 100.6902", TOML, count=1, flags=re.M)
    toml = re.sub(r"^speed_m_s = .*$", "speed_m_s = 1.319", toml, count=1, flags=re.M)
    toml = re.sub(r"^walker_mass_kg = .*$", "walker_mass_kg = 67.2457", toml, count=1, flags=re.M)
    toml = re.sub(r"^(\[walker\]\n)", "\\1seed = 954277\nvariability = 0.03\n", toml, count=1, flags=re.M)
    proc, out = _simulate(tmp_path, toml, duration="10.0")
    _assert_refused(proc, out, "[walker]", "leaves the safe box", "x offset", "gait_box_margin 0.01 of safe_box_")


def test_a_prescribed_gait_within_the_safe_box_is_not_refused():
    """The refusal is exactly the box: a walker that reaches 1 cm short of it passes."""
    import dataclasses

    from cdli_hil.config import load_config
    from cdli_hil.control.gait import GaitTrajectory
    from cdli_hil.cycle.controller import check_gait_in_box

    config = load_config(ROOT / "config" / "cdli.toml")
    low, high = config.safety.safe_box_low, config.safety.safe_box_high
    reach = max(np.abs(GaitTrajectory.of_platform(config, i).poses(np.arange(0.0, config.trial.duration_s, 0.001))
                       - p.home).max(axis=0)[0] for i, p in enumerate(config.platforms))
    edge = reach + config.safety.gait_box_margin[0]  # the platform's tracking error beyond the gait's reach
    check_gait_in_box(dataclasses.replace(config, safety=dataclasses.replace(
        config.safety, safe_box_low=np.r_[-edge - 0.001, low[1:]], safe_box_high=np.r_[edge + 0.001, high[1:]])))
    with pytest.raises(ConfigError, match="x offset .* within \\[safety\\] gait_box_margin"):
        check_gait_in_box(dataclasses.replace(config, safety=dataclasses.replace(
            config.safety, safe_box_low=np.r_[-edge + 0.001, low[1:]], safe_box_high=np.r_[edge - 0.001, high[1:]])))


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

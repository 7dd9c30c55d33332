"""One simulated rig, used twice: held at power-up and between runs, released
by each run once judged fit, and a second run that starts where the first left
the platform. The simulator is one firmware_sim node on python-can's
in-process virtual bus, kept between the runs as a lab's rig is.
"""

from __future__ import annotations

import numpy as np
import pytest

from cdli_hil.cli import main
from cdli_hil.config import load_config
from cdli_hil.drivers.bus import BusOptions
from cdli_hil.drivers.nodes import open_dbc_rig
from cdli_hil.runtime.runlog import load_log
from cdli_hil.runtime.trial import run_trial
from cdli_hil.safety.latch import LATCH_NAME, Latch
from firmware_sim.node import start_in_process


def _nodes(config, channel: str):
    return start_in_process(str(config.path), "virtual", channel, True, config.control.rate_hz)


def _brake_commands(codec, run) -> list[tuple[float, int, int]]:
    """(time, engage, reason) of every BRAKE_CMD the run's controller sent."""
    message = codec["BRAKE_CMD"]
    found = []
    for line in (run / "can.log").read_text().splitlines():
        stamp, _, frame, direction = line.split()
        frame_id, data = frame.split("#")
        if int(frame_id, 16) == message.frame_id and direction == "T":
            values = message.decode(bytes.fromhex(data))
            found.append((float(stamp.strip("()")), values["BRAKE_CMD_Engage"], values["BRAKE_CMD_Reason"]))
    return found


def test_two_runs_in_a_row_on_one_simulator_both_end_ok_the_second_from_where_the_first_stopped(tmp_path, config_file,
                                                                                                codec):
    """A slow gait (a 60 s stride) leaves the platforms a few centimetres from home,
    nearly at rest, when the first run's hold catches them: the second run must
    find them there, start its estimate and gait from there, and release the
    brakes the hold engaged."""
    config = load_config(config_file(cadence_steps_per_min="2.0", speed_m_s="0.004")).with_duration(1.0)
    options = BusOptions(interface="virtual", channel="two-runs")
    nodes = _nodes(config, options.channel)
    runs = []
    try:
        for name in ("first", "second"):
            out = tmp_path / name
            out.mkdir()
            runs.append(run_trial(config, out, open_dbc_rig(config, options, "lock-step", out / "can.log"),
                                  "lock-step", show_progress=False))
    finally:
        nodes.stop()
    assert [r.exit_code for r in runs] == [0, 0], [r.summary["trip"] for r in runs]
    first, second = (load_log(r.out / "cycles.csv") for r in runs)
    for side in "LR":
        left_at = np.array([first[f"true_{side}_{a}"][-1] for a in "xyz"])
        found = np.array([second[f"true_{side}_{a}"][0] for a in "xyz"])
        started = np.array([second[f"est_{side}_{a}"][0] for a in "xyz"])
        wanted = np.array([second[f"des_{side}_{a}"][0] for a in "xyz"])
        home = config.platforms["LR".index(side)].home[:3]
        assert np.linalg.norm(left_at - home) > 0.05  # away from home ...
        np.testing.assert_allclose(found, left_at, atol=2e-4)  # ... held there between the runs
        np.testing.assert_allclose(started, found, atol=2e-5)  # the estimate starts from the first DKP
        np.testing.assert_allclose(wanted, started, atol=1e-9)  # and so does the gait
    for run in runs:
        # Released with the first setpoints, held again after the last ones.
        assert _brake_commands(codec, run.out) == [(0.0, 0, 0), (0.99, 1, 0)]
        assert run.summary["platforms"]["left"]["tracking_error_mm"]["max"] < 5.0


@pytest.fixture
def latched(tmp_path):
    runs = tmp_path / "runs"
    (runs / "tripped").mkdir(parents=True)
    latch = Latch(runs / LATCH_NAME)
    latch.engage(runs / "tripped", "uid", "cycle 0: L2-L6")
    return latch


def _reset(runs, channel: str) -> int:
    return main(["reset", "--runs", str(runs), "-i", "virtual", "-c", channel, "--ignore-config", "--seconds", "0.2"])


def test_reset_refuses_a_held_rig_outside_its_safe_box(latched, config, capsys):
    """Every input is fine and the brakes hold; the pose is not: 30 cm below home."""
    nodes = _nodes(config, "reset-out-of-box")
    nodes.prototype.states.position[0, 2] -= 0.3
    nodes.prototype.hold_at_rest()
    try:
        code = _reset(latched.path.parent, "reset-out-of-box")
    finally:
        nodes.stop()
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1
    assert "reset refused" in err and "pose_out_of_box: platform 0" in err
    assert latched.read() is not None


def test_reset_accepts_the_held_rig_at_power_up(latched, config, capsys):
    nodes = _nodes(config, "reset-fit")
    try:
        code = _reset(latched.path.parent, "reset-fit")
    finally:
        nodes.stop()
    assert code == 0, capsys.readouterr().err
    assert latched.read() is None

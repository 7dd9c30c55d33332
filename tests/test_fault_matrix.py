"""The fault matrix: every scenario of config/scenarios meets its reaction and
its budgets (detection within the budget after onset, every reporting winch
braked within two further cycles; bridged faults leave the run ok)."""

from __future__ import annotations

import can
import pytest

from cdli_hil.config import FD_CONFIG, load_config
from cdli_hil.harness.faultmatrix import run_scenario
from cdli_hil.harness.scenarios import all_scenarios

SCENARIOS = all_scenarios()


def test_the_matrix_covers_at_least_20_distinct_faults():
    assert len(SCENARIOS) >= 20
    assert len({(f["kind"], f.get("target"), f.get("end_s")) for s in SCENARIOS for f in s.faults}) >= 20


@pytest.mark.parametrize("scenario", SCENARIOS, ids=[s.name for s in SCENARIOS])
def test_scenario(tmp_path, scenario, config):
    row = run_scenario(config, scenario, tmp_path)
    assert row["passed"], row
    if scenario.expected == "ok" and scenario.faults[0]["kind"] in ("drop", "corrupt", "inject", "delay"):
        assert row["frames_missing"] + row["frames_rejected"] > 0  # the fault did happen, and was bridged


FD_SCENARIOS = {s.name: s for s in all_scenarios(load_config(FD_CONFIG))}
MAPPED = ("node_dead_L7", "heartbeat_stop_L4", "bus_drop_once_L1_L2", "bus_corrupt_burst_FTS_R")


@pytest.mark.parametrize("name", MAPPED)
def test_a_scenario_mapped_onto_the_can_fd_set_meets_its_reaction(tmp_path, name):
    """The per-winch targets act on the FD set's per-platform node or frame
    (the whole matrix: python -m cdli_hil faults --config config/cdli_fd.toml)."""
    scenario = FD_SCENARIOS[name]
    row = run_scenario(load_config(FD_CONFIG), scenario, tmp_path)
    assert row["passed"], row
    assert row["mapped"] == list(scenario.mapped) and row["mapped"]
    with can.LogReader(str(tmp_path / name / "can.log")) as log:
        frames = [m for m in log if not m.is_error_frame]
    assert frames and all(m.is_fd and m.bitrate_switch for m in frames)  # the corrupted ones too

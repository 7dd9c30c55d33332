"""The fault matrix: every scenario of config/scenarios meets its reaction and
its budgets (detection within the budget after onset, every reporting winch
braked within two further cycles; bridged faults leave the run ok)."""

from __future__ import annotations

import pytest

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

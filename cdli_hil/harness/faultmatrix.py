"""``cdli-hil faults``: run every fault scenario and judge the reaction.

For each scenario: the fault's onset cycle, the cycle the watchdog tripped
(detected at, in cycles after onset), the cycle every winch reported its brake
(in cycles after the trip), against the scenario's budgets. A scenario whose
expected reaction is ``ok`` passes when the fault was bridged without a trip.
On a DBC that names a scenario's targets otherwise (cdli_fd.dbc) the matrix
lists what each acted on.
"""

from __future__ import annotations

from pathlib import Path

from ..config import Config
from .scenarios import Scenario, all_scenarios
from .simulate import SimulatorError, simulate


def run_scenario(config: Config, scenario: Scenario, out: Path) -> dict:
    """One scenario's row; a simulator that stopped on an error fails it, with the
    error; one whose fault the config's rig cannot show is not run (passed None, its reason the trip)."""
    if scenario.unseen is not None:
        return {"scenario": scenario.name, "fault": scenario.description, "expected": scenario.expected,
                "state": "not_applicable", "detected_after_cycles": None, "brakes_after_cycles": None,
                "detect_budget": scenario.detect_within_cycles, "brake_budget": scenario.brake_within_cycles,
                "frames_missing": None, "frames_rejected": None, "passed": None, "trip": scenario.unseen,
                "mapped": list(scenario.mapped)}
    cfg = config.with_duration(scenario.duration_s)
    try:
        outcome = simulate(cfg, out / scenario.name, show_progress=False, faults=scenario.faults, overwrite=True)
    except SimulatorError as exc:
        return {"scenario": scenario.name, "fault": scenario.description, "expected": scenario.expected,
                "state": "simulator_error", "detected_after_cycles": None, "brakes_after_cycles": None,
                "detect_budget": scenario.detect_within_cycles, "brake_budget": scenario.brake_within_cycles,
                "frames_missing": None, "frames_rejected": None, "passed": False, "trip": str(exc),
                "mapped": list(scenario.mapped)}
    s = outcome.summary
    verdict = scenario.judge(s)
    return {
        "scenario": scenario.name, "fault": scenario.description, "expected": scenario.expected,
        "state": s["safety_state"], "detected_after_cycles": verdict.detected_after_cycles,
        "brakes_after_cycles": verdict.brakes_after_cycles,
        "detect_budget": scenario.detect_within_cycles, "brake_budget": scenario.brake_within_cycles,
        "frames_missing": s["frames_missing"], "frames_rejected": s["frames_rejected"], "passed": verdict.passed,
        "trip": s["trip"], "mapped": list(scenario.mapped),
    }


def run_fault_matrix(config: Config, out: Path) -> list[dict]:
    return [run_scenario(config, scenario, out) for scenario in all_scenarios(config)]


def format_matrix(rows: list[dict]) -> str:
    lines = [f"{'fault':<48}{'expected':<20}{'detected at':>12}{'braked at':>10}{'':>3}result"]
    for r in rows:
        det = "-" if r["detected_after_cycles"] is None else f"+{r['detected_after_cycles']} (<={r['detect_budget']})"
        brk = "-" if r["brakes_after_cycles"] is None else f"+{r['brakes_after_cycles']} (<={r['brake_budget']})"
        note = "" if r["expected"] != "ok" else f"  bridged: {r['frames_missing']} missing, {r['frames_rejected']} rejected"
        if r["state"] in ("simulator_error", "not_applicable"):
            note = f"  {r['trip']}"
        verdict = "N/A" if r["passed"] is None else "PASS" if r["passed"] else "FAIL: " + r["state"]
        lines.append(f"{r['fault'][:47]:<48}{r['expected']:<20}{det:>12}{brk:>10}   {verdict}{note}")
    passed = sum(r["passed"] is True for r in rows)
    unseen = sum(r["passed"] is None for r in rows)
    lines.append(f"{passed} passed, {len(rows) - passed - unseen} failed"
                 + (f", {unseen} not applicable on this rig (not run)" if unseen else ""))
    mapped = [(r["scenario"], m) for r in rows for m in r["mapped"]]
    if mapped:
        lines.append("targets this DBC names otherwise:")
        lines += [f"  {name}: {m}" for name, m in mapped]
    return "\n".join(lines)

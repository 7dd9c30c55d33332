"""Fault scenarios (``config/scenarios/*.toml``): the faults to inject, as plain
data for the firmware backend, and the reaction the safety layer owes them.

    description = "..."
    expected = "dkp_not_converged"   # the safety state owed ("ok": bridged, no trip)
    detect_within_cycles = 3         # budget from onset to the trip
    brake_within_cycles = 2          # budget from the trip to every brake engaged
    duration_s = 3.0                 # how long to run
    [[faults]]
    kind = "encoder_freeze"          # see firmware_sim.faults for the kinds
    target = "WINCH_L3"
    start_s = 2.0
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from ..config import CONFIG_DIR, ConfigError

SCENARIO_DIR = CONFIG_DIR / "scenarios"


@dataclass(frozen=True)
class Scenario:
    """One fault scenario (``config/scenarios/NAME.toml``): its faults, the
    safety state expected, and the budgets in cycles after the onset for
    detecting it and for every reporting winch to brake."""

    name: str
    path: Path
    description: str
    expected: str
    detect_within_cycles: int
    brake_within_cycles: int
    duration_s: float
    faults: tuple[dict, ...]

    @property
    def onset_s(self) -> float:
        return min(float(f.get("start_s", 0.0)) for f in self.faults)


def load_scenario(name_or_path: str | Path) -> Scenario:
    path = Path(name_or_path)
    if not path.suffix:
        path = SCENARIO_DIR / f"{name_or_path}.toml"
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        known = ", ".join(p.stem for p in sorted(SCENARIO_DIR.glob("*.toml")))
        raise ConfigError(path, "-", f"no such scenario (known: {known})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "-", f"malformed TOML: {exc}") from None
    faults = raw.get("faults")
    if not isinstance(faults, list) or not faults or not all(isinstance(f, dict) and "kind" in f for f in faults):
        raise ConfigError(path, "faults", "must be a non-empty array of tables, each with a kind")
    try:
        return Scenario(
            name=path.stem, path=path, description=str(raw["description"]), expected=str(raw["expected"]),
            detect_within_cycles=int(raw.get("detect_within_cycles", 3)),
            brake_within_cycles=int(raw.get("brake_within_cycles", 2)),
            duration_s=float(raw.get("duration_s", 3.0)), faults=tuple(faults),
        )
    except KeyError as exc:
        raise ConfigError(path, exc.args[0], "missing") from None


def all_scenarios() -> list[Scenario]:
    return [load_scenario(p) for p in sorted(SCENARIO_DIR.glob("*.toml"))]

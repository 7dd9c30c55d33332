"""Fault scenarios (``config/scenarios/*.toml``): the faults to inject, as plain
data for the firmware backend, and the reaction the safety layer owes them.

    description = "..."
    expected = "dkp_not_converged"   # the safety state owed ("ok": bridged, no trip)
    detect_within_cycles = 3         # budget from onset to the trip
    brake_within_cycles = 2          # budget from the trip to every brake engaged
    duration_s = 3.0                 # how long to run
    [[faults]]
    kind = "encoder_freeze"          # one of FAULT_KINDS
    target = "WINCH_L3"
    start_s = 2.0                    # simulated time; optional end_s (active until before it)

A scenario is checked whole when it is loaded, against the config's DBC: an
unknown key, kind or target, a value of the wrong type, a parameter the kind
does not take or one that makes the fault do nothing is a :class:`ConfigError`
naming the file and the key.

The scenarios name the classic DBC's per-winch nodes and messages
(``WINCH_L7``, ``WINCH_L1_FB``). On a DBC that packs them otherwise
(``cdli_fd.dbc``: one node and one frame per platform) a node target is the
node whose frames carry that winch or sensor (``WINCH_L``), a message target
the message(s) carrying the signals it names (``WINCH_L1_FB_*``: ``WINCH_L_FB``),
each mapping recorded in :attr:`Scenario.mapped`; a target this DBC carries
nothing of is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from ..config import CONFIG_DIR, Config, load_config
from ..drivers.binding import WINCH, DbcBinding, Quantity
from ..drivers.cia402 import DRIVER as CIA402_DRIVER
from ..drivers.cia402 import UNSEEN_ON_DRIVES, drive_frames, load_cia402
from ..drivers.codec import FrameCodec
from ..safety.watchdog import Reason
from ..tomlfile import ConfigError, Key, check, check_keys, read_toml

SCENARIO_DIR = CONFIG_DIR / "scenarios"

# What a fault's target names: a winch (or, ``WINCH_<side>``, every winch of a
# platform), a platform's wrench sensor, a rig node (by its heartbeat), the whole
# rig, a message the rig's nodes send, or nothing.
WINCH_TARGET, SENSOR_TARGET, NODE_TARGET, RIG_TARGET, MESSAGE_TARGET, NO_TARGET = (
    "winch", "wrench sensor", "node", "rig", "message", "none")
RIG = "RIG"

# kind -> (what it targets, what its value is; None: it takes none). The
# simulator's meaning of each is in firmware_sim.faults.
FAULT_KINDS: dict[str, tuple[str, str | None]] = {
    "encoder_freeze": (WINCH_TARGET, None),
    "encoder_jump": (WINCH_TARGET, "jump, m"),
    "cable_break": (WINCH_TARGET, None),
    "winch_stuck": (WINCH_TARGET, None),
    "winch_fault_flag": (WINCH_TARGET, None),
    "tension_drift": (WINCH_TARGET, "drift of the reading, N/s"),
    "wrench_saturation": (SENSOR_TARGET, None),
    "wrench_nan": (SENSOR_TARGET, None),
    "wrench_freeze": (SENSOR_TARGET, None),
    "node_dead": (NODE_TARGET, None),
    "node_stale": (NODE_TARGET, None),
    "heartbeat_stop": (NODE_TARGET, None),
    "estop": (RIG_TARGET, None),
    "sync_loss": (RIG_TARGET, None),
    "drop": (MESSAGE_TARGET, None),
    "duplicate": (MESSAGE_TARGET, None),
    "corrupt": (MESSAGE_TARGET, None),
    "delay": (MESSAGE_TARGET, None),
    "inject": (MESSAGE_TARGET, None),
    "babble": (NO_TARGET, "frames per cycle"),
    "bus_off": (NO_TARGET, None),
}
# What a scenario's keys but its [[faults]] may hold, and those of a fault (its end_s, after its start_s: in _fault).
SCENARIO = {"description": Key("text"), "expected": Key("choice", choices=("ok", *(r.name.lower() for r in Reason))),
            "detect_within_cycles": Key("integer", low=0, default=3, optional=True),
            "brake_within_cycles": Key("integer", low=0, default=2, optional=True),
            "duration_s": Key("number", low=0.0, above=True, default=3.0, optional=True, unit="s")}
FAULT_KEYS = ("kind", "target", "start_s", "end_s", "value")
_KIND, _TARGET = Key("choice", choices=tuple(FAULT_KINDS)), Key("text", default="", optional=True)
_START = Key("number", low=0.0, default=0.0, optional=True, unit="s")
_VALUE, _BABBLE = Key("number"), Key("integer", low=1)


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
    faults: tuple[dict, ...]  # targets in the config's DBC's names
    mapped: tuple[str, ...] = ()  # the targets named otherwise in this DBC (or rig), in words
    unseen: str | None = None  # why the config's rig cannot show the fault (None: it can); not run then

    @property
    def onset_s(self) -> float:
        return min(f["start_s"] for f in self.faults)

    def judge(self, summary: dict) -> Verdict:
        """The reaction of a trial of this scenario (its ``summary.json``)
        against what the scenario owes: a bridged fault (``ok``) passes without
        a trip; any other, in the expected safety state, detected within its
        budget after the onset and every brake within its budget after the trip."""
        onset = round(self.onset_s * summary["rate_hz"])
        trip, braked_at = summary["trip_cycle"], summary["brakes_engaged_cycle"]
        detected = None if trip is None else trip - onset
        braked = None if braked_at is None or trip is None else braked_at - trip
        if self.expected == "ok":
            passed = summary["safety_state"] == "ok"
        else:
            passed = (summary["safety_state"] == self.expected and detected is not None
                      and 0 <= detected <= self.detect_within_cycles
                      and braked is not None and braked <= self.brake_within_cycles)
        return Verdict(onset, detected, braked, passed)


@dataclass(frozen=True)
class Verdict:
    """A scenario's trial judged (:meth:`Scenario.judge`): the fault's onset
    cycle, the trip in cycles after it, every brake in cycles after the trip
    (None: no trip, no brakes), and whether the reaction is the one owed."""

    onset_cycle: int
    detected_after_cycles: int | None
    brakes_after_cycles: int | None
    passed: bool


_WINCH_PARTS = frozenset({Quantity.LENGTH, Quantity.TENSION, Quantity.BRAKE, Quantity.FAULT, Quantity.WINCH_STATE})
_SENSOR_PARTS = frozenset({Quantity.WRENCH, Quantity.FORCE_SATURATED, Quantity.TORQUE_SATURATED, Quantity.SENSOR_STATE})


class _Targets:
    """What the faults of a scenario may name, from the config's DBC, and the
    DBC's own names for the nodes and messages it packs otherwise."""

    def __init__(self, config: Config):
        binding = DbcBinding.build(FrameCodec(config.dbc_path), config)
        self.dbc = config.dbc_path.name
        self.platforms = {WINCH.format(side=side, cable=""): row for side, row in zip(binding.sides, binding.winches)}
        self.messages = (*binding.answers, *binding.truth, *binding.heartbeats)
        # On the CiA 402 rig a winch's DBC messages stand for its drive's CANopen frames.
        self.drive_frames = drive_frames(load_cia402(config), binding) if config.rig_driver == CIA402_DRIVER else {}
        self.drive_nodes = {m.node for m in (*binding.feedback, *binding.heartbeats)
                            if m.name in self.drive_frames}
        self.known = {
            WINCH_TARGET: [w for row in binding.winches for w in row] + list(self.platforms),
            SENSOR_TARGET: list(binding.sensors),
            NODE_TARGET: list(binding.nodes),
            RIG_TARGET: [RIG],
            MESSAGE_TARGET: [m.name for m in self.messages],
            NO_TARGET: [""],
        }
        # The node whose frames carry each winch and sensor (the winch's own on
        # cdli.dbc, its platform's on cdli_fd.dbc).
        self.carrier: dict[str, str] = {}
        for m in (*binding.answers, *binding.heartbeats):
            for slot in m.slots:
                if slot.quantity in _WINCH_PARTS:
                    self.carrier.setdefault(binding.winches[slot.platform][slot.index], m.node)
                elif slot.quantity in _SENSOR_PARTS:
                    self.carrier.setdefault(binding.sensors[slot.platform], m.node)

    def resolve(self, takes: str, target: str) -> tuple[str, ...]:
        """The DBC's names for ``target`` (itself where the DBC has it; () where
        it carries nothing of it)."""
        if target in self.known[takes]:
            return (target,)
        if takes == NODE_TARGET:
            parts = self.platforms.get(target, (target,))
            return tuple(dict.fromkeys(self.carrier[p] for p in parts if p in self.carrier))
        if takes == MESSAGE_TARGET:
            prefix = f"{target}_"
            return tuple(m.name for m in self.messages if any(s.signal.startswith(prefix) for s in m.slots))
        return ()


def _fault(path: Path, n: int, raw, targets: _Targets, duration_s: float) -> tuple[list[dict], str | None]:
    """One ``[[faults]]`` table checked and made plain: kind, target, start_s,
    end_s, value (floats; end_s inf and value 0 where not given); one such
    fault per name the DBC has for the target, and the mapping in words (None
    when the DBC names the target itself)."""
    where = f"faults[{n}]."
    if not isinstance(raw, dict):
        raise ConfigError(path, f"faults[{n}]", "must be a table")
    check_keys(path, raw, FAULT_KEYS, where)
    kind = check(path, f"{where}kind", _KIND, raw.get("kind"))
    takes, value_is = FAULT_KINDS[kind]
    target = check(path, f"{where}target", _TARGET, raw.get("target"))
    known = targets.known[takes]
    names = targets.resolve(takes, target)
    if not names:
        if takes == NO_TARGET:
            raise ConfigError(path, f"{where}target", f"{kind} takes no target, got {target!r}")
        shown = known if len(known) <= 8 else [*known[:3], "...", *known[-3:]]
        carried = {NODE_TARGET: f"; no node of {targets.dbc} sends {target}'s frames",
                   MESSAGE_TARGET: f"; no message of {targets.dbc} carries signals {target}_*"}.get(takes, "")
        raise ConfigError(path, f"{where}target", f"unknown {takes} {target!r} for {kind}{carried} "
                                                  f"(known: {', '.join(shown)})")
    mapped = None if names == (target,) else \
        f"faults[{n}] {kind} {target} acts on {takes} {', '.join(names)}, which carries it in {targets.dbc}"
    on_drives = [name for name in names if name in targets.drive_frames]
    if on_drives:
        mapped = f"faults[{n}] {kind} {target} acts on the {targets.drive_frames[on_drives[0]][1]}"
    start = check(path, f"{where}start_s", _START, raw.get("start_s"))
    if start >= duration_s:
        raise ConfigError(path, f"{where}start_s", f"{start:g} s is not before the scenario ends (duration_s {duration_s:g}): "
                                                   "the fault never happens")
    end = raw.get("end_s", math.inf)  # infinite: active to the end
    if end != math.inf:
        end = check(path, f"{where}end_s", Key("number", low=start, above=True), end)
    if value_is is None:
        if "value" in raw:
            raise ConfigError(path, f"{where}value", f"{kind} takes no value")
        value = 0.0
    elif "value" not in raw:
        raise ConfigError(path, f"{where}value", f"missing: {kind} needs its {value_is}")
    else:
        value = float(check(path, f"{where}value", _BABBLE if kind == "babble" else _VALUE, raw["value"]))
        if value == 0.0:
            raise ConfigError(path, f"{where}value", f"a {value_is} of 0 does nothing")
    unseen = None
    if kind in UNSEEN_ON_DRIVES and (on_drives or set(names) & targets.drive_nodes):
        unseen = f"faults[{n}] {kind} on {target}: {UNSEEN_ON_DRIVES[kind]}"
    return [{"kind": kind, "target": name, "start_s": start, "end_s": end, "value": value} for name in names], \
        mapped, unseen


def _path(name_or_path: str | Path) -> Path:
    path = Path(name_or_path)
    return SCENARIO_DIR / f"{name_or_path}.toml" if not path.suffix else path


def _load(path: Path, targets: _Targets) -> Scenario:
    known = ", ".join(p.stem for p in sorted(SCENARIO_DIR.glob("*.toml")))
    raw = read_toml(path, "scenario", missing=f"no such scenario (known: {known})")
    check_keys(path, raw, (*SCENARIO, "faults"))
    values = {key: check(path, key, spec, raw.get(key)) for key, spec in SCENARIO.items()}
    faults = raw.get("faults")
    if not isinstance(faults, list) or not faults:
        raise ConfigError(path, "faults", "must be a non-empty array of tables, each with a kind")
    checked = [_fault(path, n, f, targets, values["duration_s"]) for n, f in enumerate(faults)]
    unseen = [u for _, _, u in checked if u is not None]
    return Scenario(name=path.stem, path=path, **values, faults=tuple(f for made, _, _ in checked for f in made),
                    mapped=tuple(m for _, m, _ in checked if m is not None), unseen=unseen[0] if unseen else None)


def load_scenario(name_or_path: str | Path, config: Config | None = None) -> Scenario:
    """The scenario ``config/scenarios/NAME.toml`` (or a path), checked against
    ``config``'s DBC (the default config's when None); raises :class:`ConfigError`."""
    return _load(_path(name_or_path), _Targets(load_config() if config is None else config))


def all_scenarios(config: Config | None = None) -> list[Scenario]:
    targets = _Targets(load_config() if config is None else config)
    return [_load(p, targets) for p in sorted(SCENARIO_DIR.glob("*.toml"))]

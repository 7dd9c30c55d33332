"""CANopen CiA 402 winch drives: the device profile's state machine, and the
rig's ``[cia402]`` table (each drive's node ID, object dictionary and
mechanics).

The profile (CiA 402, "drive state machine"): a drive's state is read from
its statusword (0x6041), and the controller moves it with controlword
(0x6040) commands; :func:`next_state` is the state machine's transitions, as
a drive runs them at each command. The controller
(:mod:`cdli_hil.drivers.cia402_rig`) reads states and chooses commands,
the simulated drives (``firmware_sim/cia402.py``) run the transitions, both
from this one table, as both sides of the DBC rig share its codec.

A winch drive's mechanics map its counts and torque to the cable: the drum of
radius r turns once per ``gear_ratio`` motor revolutions, the encoder counts
``counts_per_rev`` per motor revolution, so a count pays out
2 pi r / (counts_per_rev gear_ratio) of cable (``sign`` -1 where the drum
winds the other way), and the motor torque, in thousandths of its rated
torque (0x6076), pulls the cable with torque x gear_ratio / r.
:func:`length_m` and friends take and return numpy arrays of every winch.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import numpy as np

from ..config import Config, ConfigError, read_source
from ..tomlfile import Key, check, check_keys
from .binding import DbcBinding, Quantity
from .codec import FrameCodec

TABLE = "cia402"  # the config's table of this rig driver (the controller's schema leaves it to the driver)
DRIVER = "cia402"  # its name in the cdli_hil.rig entry points

# Objects of the profile and of CiA 301 the rig and the drives use.
CONTROLWORD, STATUSWORD, ERROR_CODE = 0x6040, 0x6041, 0x603F
MODES_OF_OPERATION, MODES_DISPLAY = 0x6060, 0x6061
POSITION_ACTUAL, TARGET_TORQUE, TORQUE_ACTUAL = 0x6064, 0x6071, 0x6077
RATED_TORQUE, ENCODER_RESOLUTION, GEAR_RATIO = 0x6076, 0x608F, 0x6091
QUICK_STOP_OPTION = 0x605A
HEARTBEAT_TIME, SYNC_OVERFLOW, SYNC_COB_ID = 0x1017, 0x1019, 0x1005
CYCLIC_SYNCHRONOUS_TORQUE = 10  # 0x6060 mode "cst"
SYNC_ID = 0x080  # CiA 301's predefined SYNC
SYNC_COUNTER_OVERFLOW = 240  # SYNC carries a counter 1..240 (0x1019), a multiple of the DBC sensors' alive range 15
SYNCHRONOUS = 1  # a PDO's transmission type: every SYNC
# The process data each cycle, in the order mapped: RPDO1 (controller to drive), TPDO1 (drive to controller).
RPDO_OBJECTS = (CONTROLWORD, TARGET_TORQUE)
TPDO_OBJECTS = (STATUSWORD, POSITION_ACTUAL, TORQUE_ACTUAL)

# EMCY error codes (CiA 301 and 402) the drives send.
EMCY_GENERIC = 0x1000
EMCY_RPDO_TIMEOUT = 0x8250
EMCY_EXCESS_TORQUE = 0x8311


class State(Enum):
    """The drive states of CiA 402, each with its statusword pattern (mask, value)."""

    NOT_READY = (0x4F, 0x00)
    SWITCH_ON_DISABLED = (0x4F, 0x40)
    READY_TO_SWITCH_ON = (0x6F, 0x21)
    SWITCHED_ON = (0x6F, 0x23)
    OPERATION_ENABLED = (0x6F, 0x27)
    QUICK_STOP_ACTIVE = (0x6F, 0x07)
    FAULT_REACTION_ACTIVE = (0x4F, 0x0F)
    FAULT = (0x4F, 0x08)

    @property
    def statusword(self) -> int:
        """The state's bits of the statusword, with voltage enabled (bit 4: the drive is powered
        but in Not ready to switch on) and remote (bit 9: the controlword is obeyed)."""
        return self.value[1] | (0x10 if self is not State.NOT_READY else 0) | 0x200

    @property
    def label(self) -> str:
        return self.name.replace("_", " ").lower()


def state_of(statusword: int) -> State | None:
    """The state a statusword reports (None for a pattern of none)."""
    return next((s for s in State if statusword & s.value[0] == s.value[1]), None)


class Command(Enum):
    """Controlword commands (bits 0-3 and 7), each its (mask, value) and the value sent."""

    SHUTDOWN = (0x87, 0x06)
    SWITCH_ON = (0x8F, 0x07)  # also "disable operation" from Operation enabled
    ENABLE_OPERATION = (0x8F, 0x0F)  # from Ready to switch on too: switch on and enable at once
    DISABLE_VOLTAGE = (0x82, 0x00)
    QUICK_STOP = (0x86, 0x02)
    FAULT_RESET = (0x80, 0x80)  # on the rising edge of bit 7

    @property
    def word(self) -> int:
        return self.value[1]


def command_of(controlword: int) -> Command | None:
    """The command a controlword gives (fault reset judged on its own: it needs the edge)."""
    return next((c for c in Command if c is not Command.FAULT_RESET and controlword & c.value[0] == c.value[1]), None)


# The state machine's transitions (CiA 402's numbers in the comments): (state, command) -> state.
_S, _C = State, Command
TRANSITIONS = {
    (_S.SWITCH_ON_DISABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 2
    (_S.READY_TO_SWITCH_ON, _C.SWITCH_ON): _S.SWITCHED_ON,  # 3
    (_S.READY_TO_SWITCH_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 3 and 4
    (_S.SWITCHED_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 4
    (_S.OPERATION_ENABLED, _C.SWITCH_ON): _S.SWITCHED_ON,  # 5
    (_S.SWITCHED_ON, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 6
    (_S.READY_TO_SWITCH_ON, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 7
    (_S.READY_TO_SWITCH_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 7
    (_S.OPERATION_ENABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 8
    (_S.OPERATION_ENABLED, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 9
    (_S.SWITCHED_ON, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 10
    (_S.SWITCHED_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 10
    (_S.OPERATION_ENABLED, _C.QUICK_STOP): _S.QUICK_STOP_ACTIVE,  # 11
    (_S.QUICK_STOP_ACTIVE, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 12
    (_S.QUICK_STOP_ACTIVE, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 16
}


def next_state(state: State, controlword: int, previous: int) -> State:
    """The state after the drive receives ``controlword`` in ``state`` (the
    controlword before it ``previous``: a fault reset acts on bit 7's rising
    edge, transition 15). A command with no transition from ``state`` leaves it."""
    if state is State.FAULT:
        return State.SWITCH_ON_DISABLED if controlword & 0x80 and not previous & 0x80 else state
    command = command_of(controlword)
    return TRANSITIONS.get((state, command), state) if command is not None else state


def brake_engaged(state: State) -> bool:
    """The drive's brake output: released only while the operation is enabled
    (CiA 402's brake control: the drive engages it on leaving Operation enabled)."""
    return state is not State.OPERATION_ENABLED


def command_toward_enabled(state: State, previous: int) -> int:
    """The controlword that moves a drive from ``state`` toward Operation
    enabled, one transition per cycle (Fault: a fault reset's rising edge,
    after a word without bit 7)."""
    if state is State.FAULT:
        return 0 if previous & 0x80 else Command.FAULT_RESET.word
    if state in (State.SWITCH_ON_DISABLED, State.NOT_READY):
        return Command.SHUTDOWN.word
    if state is State.QUICK_STOP_ACTIVE:
        return Command.DISABLE_VOLTAGE.word
    return Command.ENABLE_OPERATION.word


_STRUCTS = {1: "u1", 2: "i1", 3: "<i2", 4: "<i4", 5: "u1", 6: "<u2", 7: "<u4"}  # CANopen data types, little-endian


def pdo_dtype(variables) -> np.dtype:
    """A PDO's layout (canopen's map variables, byte-aligned integers) as a numpy
    record, its fields ``x<index>``: the cycle's PDOs of every drive coded in one call."""
    names, formats, offsets = [], [], []
    for var in variables:
        if var.offset % 8 or var.length % 8 or var.od.data_type not in _STRUCTS:
            raise ValueError(f"PDO entry {var.name} is not a byte-aligned integer")
        names.append(field_of(var.index))
        formats.append(_STRUCTS[var.od.data_type])
        offsets.append(var.offset // 8)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets,
                     "itemsize": sum(v.length for v in variables) // 8})


def field_of(index: int) -> str:
    """An object's field in a :func:`pdo_dtype` record."""
    return f"x{index:04X}"


def record_bytes(records: np.ndarray):
    """Each record's bytes, in order: one PDO's data each."""
    raw, size = records.tobytes(), records.dtype.itemsize
    return [raw[i:i + size] for i in range(0, len(raw), size)]


# -- the [cia402] table --------------------------------------------------------

MECHANICS = {
    "drum_radius_m": Key("number", 0.0, above=True),
    "gear_ratio": Key("number", 0.0, above=True),  # motor revolutions per drum revolution
    "counts_per_rev": Key("integer", 1),  # encoder increments per motor revolution
    "rated_torque_nm": Key("number", 0.0, above=True),  # 0x6076, the unit (per mille) of target and actual torque
    "sign": Key("integer", -1, 1),  # +1: counts rise as the cable pays out; -1 the other way; 0 refused below
    "length_at_zero_m": Key("number", default=0.0, optional=True),  # the cable's length at position 0 (homing)
}
TOP = {
    "eds": Key("name"),  # every drive's object dictionary (one drive type), relative to the config file
    "boot_timeout_s": Key("number", 0.0, above=True, default=2.0, optional=True),
    "sdo_timeout_s": Key("number", 0.0, above=True, default=0.5, optional=True),
}
SUBTABLES = ("drive", "drives", "nodes")


@dataclass(frozen=True)
class Drive:
    """One winch's drive: its winch (platform p, cable i), node ID and mechanics."""

    winch: str  # WINCH_L1 ...
    platform: int
    cable: int
    node_id: int
    drum_radius_m: float
    gear_ratio: float
    counts_per_rev: int
    rated_torque_nm: float
    sign: int
    length_at_zero_m: float

    @property
    def metres_per_count(self) -> float:
        return 2.0 * np.pi * self.drum_radius_m / (self.counts_per_rev * self.gear_ratio)

    @property
    def newtons_per_mille(self) -> float:
        """Cable tension per thousandth of the rated motor torque."""
        return self.rated_torque_nm / 1000.0 * self.gear_ratio / self.drum_radius_m


@dataclass(frozen=True)
class Cia402Config:
    """The ``[cia402]`` table: the drives in the winches' order (platform by platform)."""

    path: Path  # the config file
    eds: Path
    boot_timeout_s: float
    sdo_timeout_s: float
    drives: tuple[Drive, ...]

    def arrays(self) -> DriveArrays:
        return DriveArrays.of(self.drives)

    def table(self) -> dict:
        """This ``[cia402]`` as a table that loads to it again: the EDS by its absolute
        path, every drive's node ID and mechanics written out."""
        sides: dict[str, list[int]] = {}
        for d in self.drives:
            sides.setdefault(d.winch.removeprefix("WINCH_")[:-len(str(d.cable + 1))], []).append(d.node_id)
        return {"eds": str(self.eds), "boot_timeout_s": self.boot_timeout_s, "sdo_timeout_s": self.sdo_timeout_s,
                "nodes": sides,
                "drives": {d.winch.removeprefix("WINCH_"): {name: getattr(d, name) for name in MECHANICS}
                           for d in self.drives}}


@dataclass(frozen=True)
class DriveArrays:
    """Every drive's mechanics, one array each in the drives' order, for the conversions."""

    metres_per_count: np.ndarray
    newtons_per_mille: np.ndarray
    sign: np.ndarray
    length_at_zero_m: np.ndarray

    @classmethod
    def of(cls, drives: tuple[Drive, ...]) -> DriveArrays:
        return cls(*(np.array([getattr(d, name) for d in drives], float)
                     for name in ("metres_per_count", "newtons_per_mille", "sign", "length_at_zero_m")))

    def take(self, rows: np.ndarray) -> DriveArrays:
        """The mechanics of the drives ``rows``."""
        return DriveArrays(self.metres_per_count[rows], self.newtons_per_mille[rows], self.sign[rows],
                           self.length_at_zero_m[rows])


def length_m(counts: np.ndarray, drives: DriveArrays) -> np.ndarray:
    """Cable lengths from position actual values (0x6064, counts)."""
    return drives.length_at_zero_m + drives.sign * counts * drives.metres_per_count


def counts_of(length: np.ndarray, drives: DriveArrays) -> np.ndarray:
    """Position actual values (counts, rounded) of cable lengths."""
    return np.rint(drives.sign * (length - drives.length_at_zero_m) / drives.metres_per_count)


def tension_n(per_mille: np.ndarray, drives: DriveArrays) -> np.ndarray:
    """Cable tensions from torques in thousandths of the rated torque (0x6071, 0x6077):
    the sign is the drum's, so a pulling torque is a positive tension."""
    return drives.sign * per_mille * drives.newtons_per_mille


def per_mille_of(tension: np.ndarray, drives: DriveArrays) -> np.ndarray:
    """Torques in thousandths of the rated torque (rounded) that pull the cables with ``tension``."""
    return np.rint(drives.sign * tension / drives.newtons_per_mille)


# The faults a drive's frames cannot show on this rig, by kind: what a scenario of
# one on a drive's frame or node would owe the watchdog that the protocol gives it
# no means to see (the DBC's frames, the sensors', still carry their CRC and counter).
UNSEEN_ON_DRIVES = {
    "corrupt": "a PDO carries no end-to-end check: a bit flipped on the wire is CAN's CRC's to refuse "
               "(the frame is then not delivered: the drop scenarios), one flipped in the drive is delivered",
    "delay": "a synchronous TPDO carries no counter: held back a cycle, it is read as the next cycle's",
    "node_stale": "a synchronous TPDO carries no counter: a drive answering with the previous cycle's values "
                  "is one whose values did not change",
}


def drive_frames(cia: Cia402Config, binding: DbcBinding) -> dict[str, tuple[int, str]]:
    """The DBC's messages of each winch's node, by name, and the CANopen frame its
    drive sends in their place: (COB-ID, the frame in words). Its feedback is its
    TPDO1, its heartbeat its CANopen heartbeat; a bus fault a scenario puts on the
    one acts on the other."""
    by_winch = {d.winch: d for d in cia.drives}
    frames = {}
    for role, base, messages in (("TPDO1", 0x180, binding.feedback), ("heartbeat", 0x700, binding.heartbeats)):
        for m in messages:
            drive = by_winch.get(m.node)
            if drive is not None:
                frames[m.name] = (base + drive.node_id, f"{role} (COB-ID 0x{base + drive.node_id:03X}) of "
                                                        f"{drive.winch}'s drive, CANopen node {drive.node_id}")
    return frames


# CiA 301's predefined connection set: the COB-IDs of node n, base + n (NMT 0x000 and SYNC
# 0x080 are the network's, the controller's).
PREDEFINED = (("EMCY", 0x080), ("TPDO1", 0x180), ("RPDO1", 0x200), ("TPDO2", 0x280), ("RPDO2", 0x300),
              ("TPDO3", 0x380), ("RPDO3", 0x400), ("TPDO4", 0x480), ("RPDO4", 0x500),
              ("SDO response", 0x580), ("SDO request", 0x600), ("heartbeat", 0x700))


def predefined_cob_ids(node_id: int) -> dict[int, str]:
    """Node ``node_id``'s COB-IDs of the predefined connection set, each with its role."""
    return {base + node_id: role for role, base in PREDEFINED}


def bus_frames(binding: DbcBinding):
    """The DBC's messages a CiA 402 bus still carries: the sensors' frames and
    heartbeats, the simulator's truth (the drives stand for the winches' and
    the controller's frames)."""
    return (*binding.wrench, *binding.truth, *sensor_heartbeats(binding))


def sensor_heartbeats(binding: DbcBinding):
    """The DBC's heartbeats a CiA 402 bus carries: the sensors' (a drive's is its CANopen one)."""
    return tuple(m for m in binding.heartbeats if m.slots[0].quantity is Quantity.SENSOR_STATE)


def load_cia402(config: Config) -> Cia402Config:
    """``[cia402]`` of ``config``'s file (its include chain merged), checked:
    a node ID for every winch, each once, 1..127; raises :class:`ConfigError`
    naming the file that set the key."""
    source = read_source(config.path)

    def origin(key: str) -> Path:
        return source.origins.get(key, config.path)

    table = source.raw.get(TABLE)
    if not isinstance(table, dict):
        raise ConfigError(config.path, TABLE, f"missing table: the {DRIVER} rig driver needs it (config/cdli_cia402.toml)")
    for key, value in table.items():
        check_keys(origin(f"{TABLE}.{key}"), {key: value}, [*TOP, *SUBTABLES], f"{TABLE}.")
    top = {key: check(origin(f"{TABLE}.{key}"), f"{TABLE}.{key}", spec, table.get(key)) for key, spec in TOP.items()}
    eds = (origin(f"{TABLE}.eds").parent / top["eds"]).resolve()
    if not eds.is_file():
        raise ConfigError(origin(f"{TABLE}.eds"), f"{TABLE}.eds", f"no EDS file {eds}")
    defaults = _table(table, "drive", origin)
    overrides = _table(table, "drives", origin)
    nodes = _table(table, "nodes", origin)
    sides = [p.side for p in config.platforms]
    cables = len(config.platforms[0].anchors)
    drives, seen = [], {}
    on_bus = {m.frame_id: m.name for m in bus_frames(DbcBinding.build(FrameCodec(config.dbc_path), config))}
    for p, side in enumerate(sides):
        key = f"{TABLE}.nodes.{side}"
        ids = check(origin(key), key, Key("array", shape=(cables,)), nodes.get(side))
        for i, node_id in enumerate(ids):
            winch = f"WINCH_{side}{i + 1}"
            if node_id != int(node_id) or not 1 <= node_id <= 127:
                raise ConfigError(origin(key), key, f"{winch}'s node ID {node_id} is not one of 1..127")
            if int(node_id) in seen:
                raise ConfigError(origin(key), key, f"node ID {int(node_id)} of {winch} is {seen[int(node_id)]}'s too")
            seen[int(node_id)] = winch
            for cob_id, role in predefined_cob_ids(int(node_id)).items():
                if cob_id in on_bus:
                    raise ConfigError(origin(key), key, f"{winch}'s node ID {int(node_id)}: its {role} COB-ID "
                                                        f"0x{cob_id:03X} is {on_bus[cob_id]} of {config.dbc_path.name} "
                                                        "on the same bus (docs/firmware-contract.md, the ID plan)")
            own = overrides.get(f"{side}{i + 1}", {})
            prefix = f"{TABLE}.drives.{side}{i + 1}"
            if not isinstance(own, dict):
                raise ConfigError(origin(prefix), prefix, f"must be a table, got {own!r}")
            for name, value in own.items():
                check_keys(origin(f"{prefix}.{name}"), {name: value}, MECHANICS, f"{prefix}.")
            mechanics = {}
            for name, spec in MECHANICS.items():
                where = f"{prefix}.{name}" if name in own else f"{TABLE}.drive.{name}"
                mechanics[name] = check(origin(where), where, spec, own.get(name, defaults.get(name)))
            if mechanics["sign"] == 0:
                where = f"{prefix}.sign" if "sign" in own else f"{TABLE}.drive.sign"
                raise ConfigError(origin(where), where, "must be +1 or -1, got 0")
            drives.append(Drive(winch, p, i, int(node_id), **mechanics))
    for name, value in defaults.items():
        check_keys(origin(f"{TABLE}.drive.{name}"), {name: value}, MECHANICS, f"{TABLE}.drive.")
    winches = {f"{side}{i + 1}" for side in sides for i in range(cables)}
    for name in overrides:
        if name not in winches:
            raise ConfigError(origin(f"{TABLE}.drives.{name}"), f"{TABLE}.drives.{name}",
                              f"no winch {name} (the winches are {', '.join(sorted(winches))})")
    return Cia402Config(config.path, eds, top["boot_timeout_s"], top["sdo_timeout_s"], tuple(drives))


def _table(table: dict, name: str, origin) -> dict:
    value = table.get(name, {})
    if not isinstance(value, dict):
        raise ConfigError(origin(f"{TABLE}.{name}"), f"{TABLE}.{name}", f"must be a table, got {value!r}")
    return value

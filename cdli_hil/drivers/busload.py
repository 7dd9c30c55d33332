"""The bus-load budget: the worst-case share of bus time a control schedule takes.

From the DBC (each frame's length, its format and ``GenMsgCycleTime``), the control
rate and the bit rates, every frame's worst-case length with bit stuffing, and from
it each message's share of the bus and the total. ``cdli-hil bus-load`` prints it;
``check_bus_load`` refuses a schedule over ``[bus] load_limit``.

Frame lengths, worst-case bit stuffing, 3 intermission bits included (a frame's
share of the bus until the next frame may start):

* Classical CAN (ISO 11898-1:2015; Davis, Burns, Bril and Lukkien, "Controller Area
  Network (CAN) schedulability analysis: Refuted, revisited and revised", Real-Time
  Systems 35, 2007, section 3): ``g + 8n + 13 + floor((g + 8n - 1) / 4)`` bits for n
  data bytes, where ``g + 8n`` bits are exposed to stuffing (SOF to the end of the CRC
  sequence: g = 34 for an 11-bit identifier, 54 for a 29-bit one) and 13 are not
  (CRC delimiter, ACK slot and delimiter, 7 EOF, 3 intermission). The worst case
  stuffs after the first 5 bits and then after every 4th. 8 bytes, 11-bit ID: 135 bits.

* CAN FD (ISO 11898-1:2015, 10.4.2.6 "CRC field" and 10.5 "Frame coding"; the same
  count as Linux's ``can_frame_bits()`` in include/linux/can/length.h): dynamic
  stuffing covers SOF to the end of the data field, ``h + 8n`` bits with h = 22
  (SOF, 11-bit ID, RRS, IDE, FDF, res, BRS, ESI, 4 DLC) or 41 (29-bit ID), and adds
  at most ``floor((h + 8n - 1) / 4)`` bits. The CRC field (4-bit stuff count, then
  CRC-17 for up to 16 data bytes, CRC-21 above) is stuffed at fixed positions: one
  bit before the stuff count and one after every 4th bit, 6 (CRC-17) or 7 (CRC-21)
  bits. Then the same 13 bits as classical CAN. 64 bytes, 11-bit ID: 712 bits.
  With the bit-rate switch, SOF to BRS and CRC delimiter to intermission run at the
  nominal bit rate and ESI to the end of the CRC at the data bit rate. BRS and the
  CRC delimiter (where the rate switches, at their sample points) count wholly at
  the nominal rate: an upper bound by less than two nominal bits.

Which frames a cycle sends, from the DBC alone (no message names):

* The shortest ``GenMsgCycleTime`` in the DBC is the control period it was written
  for (10 ms = 100 Hz): messages with that cycle time go once per control cycle and
  scale with the rate. Event messages (cycle time 0) count once per cycle too: the
  stack sends nothing more often than its cycle.
* Longer cycle times are wall-clock periods (heartbeats, 100 ms) and keep them;
  below their rate a message goes once per cycle.
* The message attribute ``CdliSendState`` says when a message goes: ``Always``
  (the default), ``Operational`` (the setpoints: they stop once the rig is tripped)
  or ``SafeState`` (the brake command and its inverted copy, sent instead). The
  worst cycle counts the ``Always`` frames and the heavier of the other two sets.
  A DBC without the attribute (``cdli.dbc``) counts every message every cycle: an
  upper bound by the two brake frames.
* Frames of excluded senders (``SIM``: the simulator's ground truth, which real
  firmware never sends) can be left out.

What ``run`` and ``simulate`` accept (:class:`Verdict`, docs/bus-load.md): the
rig's frames, every sender's but the simulator's (``SIM``), within the limit, the
margin a real bus needs; the simulator's frames, which only a bench with the
simulator carries, in the bus time the rig's leave (all frames within 100 %).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path

import canopen

from ..config import FD_CONFIG, MAX_DATA_BITRATE, NOMINAL_BITRATE_RANGE, BusConfig, Config, ConfigError
from .binding import DbcBinding, check_fd_bus
from .cia402 import DRIVER as CIA402_DRIVER
from .cia402 import (
    RPDO_OBJECTS,
    SYNC_ID,
    TPDO_OBJECTS,
    bus_frames,
    load_cia402,
)
from .codec import DbcError, FrameCodec

CLASSIC_MAX_BYTES = 8
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)  # the 16 DLC codes
_UNSTUFFED_TAIL = 13  # CRC delimiter, ACK slot, ACK delimiter, 7 EOF, 3 intermission

SEND_STATE_ATTRIBUTE = "CdliSendState"
ALWAYS, OPERATIONAL, SAFE_STATE = "Always", "Operational", "SafeState"
SIMULATOR_NODE = "SIM"  # the sender of the simulator-only frames (ground truth): never on a real rig's bus
BUS_CAPACITY = 1.0  # all frames, the simulator's too, must fit the bus


@dataclass(frozen=True)
class FrameBits:
    """Worst-case bits of one frame at the nominal and at the data bit rate."""

    nominal: int
    data: int = 0  # CAN FD data phase (ESI to the end of the CRC)

    @property
    def total(self) -> int:
        return self.nominal + self.data

    def seconds(self, bitrate: float, data_bitrate: float) -> float:
        return self.nominal / bitrate + self.data / data_bitrate


def classic_frame_bits(n_bytes: int, extended: bool = False) -> int:
    """Worst-case bits of a classical CAN data frame (Davis et al. 2007, see the module)."""
    if not 0 <= n_bytes <= CLASSIC_MAX_BYTES:
        raise ValueError(f"a classical CAN frame carries 0..8 bytes, not {n_bytes}")
    exposed = (54 if extended else 34) + 8 * n_bytes
    return exposed + _UNSTUFFED_TAIL + (exposed - 1) // 4


def fd_data_length(n_bytes: int) -> int:
    """Bytes a CAN FD frame carries for an n-byte payload (padded to the next DLC)."""
    for length in FD_LENGTHS:
        if length >= n_bytes:
            return length
    raise ValueError(f"a CAN FD frame carries at most 64 bytes, not {n_bytes}")


def fd_frame_bits(n_bytes: int, extended: bool = False) -> FrameBits:
    """Worst-case bits of a CAN FD data frame, split at the bit-rate switch
    (ISO 11898-1:2015, see the module)."""
    n = fd_data_length(n_bytes)
    arbitration = 36 if extended else 17  # SOF .. BRS
    dynamic = arbitration + 5 + 8 * n  # + ESI, DLC, data: the dynamically stuffed bits
    stuff = (dynamic - 1) // 4
    # The worst case stuffs after bits 5, 9, 13, ...: those before the end of BRS
    # go at the nominal rate, the one right after BRS already at the data rate.
    stuff_arbitration = (arbitration - 2) // 4
    crc = 17 if n <= 16 else 21
    crc_field = 4 + crc + 1 + (4 + crc) // 4  # stuff count, CRC, fixed stuff bits
    return FrameBits(
        nominal=arbitration + stuff_arbitration + _UNSTUFFED_TAIL,
        data=dynamic - arbitration + stuff - stuff_arbitration + crc_field,
    )


@dataclass(frozen=True)
class ScheduledMessage:
    """One DBC message: its frame on this bus and how often the schedule sends it."""

    name: str
    frame_id: int
    senders: tuple[str, ...]  # the DBC's sending nodes
    length: int  # data bytes on the wire
    fd: bool
    sent: str  # "cycle", "event" (counted once per cycle) or the period, e.g. "100 ms"
    period_s: float | None  # wall-clock period; None: once per control cycle
    state: str  # ALWAYS, OPERATIONAL or SAFE_STATE
    bits: FrameBits
    frame_s: float  # worst-case bus time of one frame

    def frames_per_s(self, rate_hz: float) -> float:
        return rate_hz if self.period_s is None else min(rate_hz, 1.0 / self.period_s)


def _max_rate_hz(messages: list[ScheduledMessage], limit: float) -> float:
    """The control rate at which these messages load the bus to ``limit`` (inf if never).

    The load is piecewise linear in the rate: every message goes once per cycle
    until a periodic one reaches its own rate and stops growing. Walk the kinks.
    """
    slope = sum(m.frame_s for m in messages)  # bus seconds per cycle at low rates
    fixed = 0.0  # bus seconds per second of the periodic messages at their own rate
    for m in sorted((m for m in messages if m.period_s is not None), key=lambda m: -m.period_s):
        cap = 1.0 / m.period_s
        if slope * cap + fixed >= limit:
            break
        slope -= m.frame_s
        fixed += cap * m.frame_s
    return (limit - fixed) / slope if slope > 0 else math.inf


@dataclass(frozen=True)
class MessageLoad:
    """One message's share of the bus at one control rate."""

    name: str
    frame_id: int
    length: int
    fd: bool
    sent: str
    state: str
    counted: bool  # part of the worst cycle (False: the lighter of operational and safe state)
    frames_per_s: float
    bits: FrameBits
    frame_us: float
    load: float  # share of bus time


@dataclass(frozen=True)
class BusLoad:
    """The worst-case load of one DBC at one control rate on one bus."""

    dbc_path: Path
    rate_hz: float
    bus: BusConfig
    messages: tuple[MessageLoad, ...]
    excluded_senders: tuple[str, ...]
    max_rate_hz: float  # the highest control rate within bus.load_limit
    source: str = ""  # what the frames are, when more than the DBC's (the CiA 402 rig's)

    @property
    def what(self) -> str:
        return self.source or self.dbc_path.name

    @property
    def load(self) -> float:
        return sum(m.load for m in self.messages if m.counted)

    @property
    def fits(self) -> bool:
        return self.load <= self.bus.load_limit

    @property
    def frames_per_s(self) -> float:
        return sum(m.frames_per_s for m in self.messages if m.counted)

    @property
    def bus_time_per_cycle_us(self) -> float:
        return self.load / self.rate_hz * 1e6

    def to_dict(self) -> dict:
        return {
            "dbc": str(self.dbc_path), "source": self.what, "rate_hz": self.rate_hz, "bus": describe_bus(self.bus),
            "bitrate": self.bus.bitrate, "fd": self.bus.fd,
            "data_bitrate": self.bus.data_bitrate if self.bus.fd else None,
            "load_limit": self.bus.load_limit, "excluded_senders": list(self.excluded_senders),
            "load": self.load, "fits": self.fits, "frames_per_s": self.frames_per_s,
            "bus_time_per_cycle_us": self.bus_time_per_cycle_us,
            "max_rate_hz": None if math.isinf(self.max_rate_hz) else self.max_rate_hz,
            "messages": [{
                "name": m.name, "frame_id": m.frame_id, "bytes": m.length, "fd": m.fd, "sent": m.sent,
                "send_state": m.state, "counted": m.counted, "frames_per_s": m.frames_per_s,
                "bits_nominal": m.bits.nominal, "bits_data": m.bits.data, "frame_us": m.frame_us, "load": m.load,
            } for m in self.messages],
        }


@dataclass(frozen=True)
class Schedule:
    """The rate-independent part of the budget: each message's frame time and rule."""

    dbc_path: Path
    bus: BusConfig
    messages: tuple[ScheduledMessage, ...]
    excluded_senders: tuple[str, ...] = ()
    source: str = ""  # what the frames are, when more than the DBC's (see BusLoad)

    def _cycles(self) -> dict[str, list[ScheduledMessage]]:
        """The messages of an operational and of a safe-state cycle."""
        return {state: [m for m in self.messages if m.state in (ALWAYS, state)] for state in (OPERATIONAL, SAFE_STATE)}

    def _load(self, messages: list[ScheduledMessage], rate_hz: float) -> float:
        return sum(m.frames_per_s(rate_hz) * m.frame_s for m in messages)

    def load(self, rate_hz: float) -> float:
        return max(self._load(cycle, rate_hz) for cycle in self._cycles().values())

    def max_rate_hz(self, limit: float | None = None) -> float:
        """The highest control rate within ``limit`` (default: the bus's load limit)."""
        limit = self.bus.load_limit if limit is None else limit
        # Both kinds of cycle must fit: the lower of their highest rates.
        return min(_max_rate_hz(cycle, limit) for cycle in self._cycles().values())

    def without(self, node: str) -> Schedule:
        """This schedule without the frames whose only sender is ``node``."""
        return replace(self, messages=tuple(m for m in self.messages if not _only(m, node)),
                       excluded_senders=(*self.excluded_senders, node))

    def sends(self, node: str) -> bool:
        """Whether some frame's only sender is ``node``."""
        return any(_only(m, node) for m in self.messages)

    def at(self, rate_hz: float) -> BusLoad:
        if not rate_hz > 0:
            raise ValueError(f"the control rate must be > 0 Hz, got {rate_hz}")
        cycles = self._cycles()
        worst = max(cycles, key=lambda state: self._load(cycles[state], rate_hz))
        rows = tuple(
            MessageLoad(m.name, m.frame_id, m.length, m.fd, m.sent, m.state, m.state in (ALWAYS, worst),
                        m.frames_per_s(rate_hz), m.bits, m.frame_s * 1e6, m.frames_per_s(rate_hz) * m.frame_s)
            for m in self.messages
        )
        return BusLoad(self.dbc_path, rate_hz, self.bus, rows, self.excluded_senders, self.max_rate_hz(),
                       self.source)


def _only(message: ScheduledMessage, node: str) -> bool:
    return bool(message.senders) and set(message.senders) <= {node}


def _send_state(path: Path, db, message) -> str:
    definition = db.dbc.attribute_definitions.get(SEND_STATE_ATTRIBUTE) if db.dbc else None
    if definition is None:
        return ALWAYS
    attribute = message.dbc.attributes.get(SEND_STATE_ATTRIBUTE) if message.dbc else None
    state = definition.default_value if attribute is None else definition.choices[attribute.value]
    if state not in (ALWAYS, OPERATIONAL, SAFE_STATE):
        raise DbcError(f"{path}: message {message.name}: {SEND_STATE_ATTRIBUTE} {state!r} is none of "
                       f"{ALWAYS}, {OPERATIONAL}, {SAFE_STATE}")
    return state


def load_schedule(dbc_path: Path | str, bus: BusConfig, exclude_senders: tuple[str, ...] = ()) -> Schedule:
    """Read a DBC and work out each message's worst-case frame on ``bus``;
    raises :class:`DbcError` for a DBC the bus cannot carry."""
    path = Path(dbc_path)
    db = FrameCodec(path, required=()).db
    base_ms = min((m.cycle_time for m in db.messages if m.cycle_time), default=None)
    data_bitrate = bus.data_bitrate if bus.fd else bus.bitrate
    messages = []
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        if m.senders and set(m.senders) <= set(exclude_senders):
            continue
        if m.is_fd and not bus.fd:
            raise DbcError(f"{path}: message {m.name} is a CAN FD frame ({m.length} bytes): "
                           "it needs a CAN FD bus ([bus] fd = true, or --fd)")
        if m.is_fd:
            bits, length = fd_frame_bits(m.length, m.is_extended_frame), fd_data_length(m.length)
        else:
            bits, length = FrameBits(classic_frame_bits(m.length, m.is_extended_frame)), m.length
        if not m.cycle_time:
            sent, period = "event", None
        elif m.cycle_time == base_ms:
            sent, period = "cycle", None
        else:
            sent, period = f"{m.cycle_time} ms", m.cycle_time / 1000.0
        messages.append(ScheduledMessage(m.name, m.frame_id, tuple(m.senders), length, m.is_fd, sent, period,
                                         _send_state(path, db, m), bits, bits.seconds(bus.bitrate, data_bitrate)))
    return Schedule(path, bus, tuple(messages), tuple(exclude_senders))


SYNC_BYTES = 1  # CiA 301's SYNC with its counter (0x1019 > 0)
HEARTBEAT_BYTES = 1  # CiA 301's heartbeat: the NMT state
RPDO_BASE, TPDO_BASE, HEARTBEAT_BASE = 0x200, 0x180, 0x700  # + the node ID: the predefined COB-IDs


def cia402_schedule(config: Config, bus: BusConfig, exclude_senders: tuple[str, ...] = ()) -> Schedule:
    """The bus of the CiA 402 rig (``[rig] driver = "cia402"``, docs/deploy.md):
    each control cycle the controller's SYNC and every drive's RPDO1, every
    drive's TPDO1 answering it (their lengths the mapped objects' of the
    drives' EDS), the DBC's frames the bus still carries (the sensors', the
    simulator's truth) as the DBC schedules them, and every drive's heartbeat
    (one byte) at the period the rig writes to 0x1017, the DBC's heartbeat
    cycle time. Not counted: NMT and SDO, which go before the first cycle,
    and EMCY, sent when a drive's error changes, not cyclically."""
    cia = load_cia402(config)
    binding = DbcBinding.build(FrameCodec(config.dbc_path), config)
    od = canopen.import_od(str(cia.eds))
    dbc = load_schedule(config.dbc_path, bus, exclude_senders)
    kept = {m.name for m in bus_frames(binding)}
    controller, heartbeat_ms = binding.control.node, int(round(binding.heartbeat_period_s * 1000))

    def frame(name: str, frame_id: int, sender: str, n_bytes: int, period_s: float | None) -> ScheduledMessage:
        bits = FrameBits(classic_frame_bits(n_bytes))  # CANopen's PDOs are classic frames, on a CAN FD bus too
        return ScheduledMessage(name, frame_id, (sender,), n_bytes, False,
                                "cycle" if period_s is None else f"{heartbeat_ms} ms", period_s, ALWAYS, bits,
                                bits.seconds(bus.bitrate, bus.bitrate))

    rpdo_bytes, tpdo_bytes = (sum(len(od[index]) for index in objects) // 8 for objects in (RPDO_OBJECTS, TPDO_OBJECTS))
    canopen_frames = [frame("SYNC", SYNC_ID, controller, SYNC_BYTES, None)]
    for d in cia.drives:
        # The RPDO goes in the safe state too (a quick stop's, a hold's controlword): always.
        canopen_frames += [frame(f"{d.winch}_RPDO1", RPDO_BASE + d.node_id, controller, rpdo_bytes, None),
                           frame(f"{d.winch}_TPDO1", TPDO_BASE + d.node_id, d.winch, tpdo_bytes, None),
                           frame(f"{d.winch}_HB", HEARTBEAT_BASE + d.node_id, d.winch, HEARTBEAT_BYTES,
                                 binding.heartbeat_period_s)]
    canopen_frames = [m for m in canopen_frames if not set(m.senders) <= set(exclude_senders)]
    messages = sorted([*canopen_frames, *(m for m in dbc.messages if m.name in kept)], key=lambda m: m.frame_id)
    return replace(dbc, messages=tuple(messages),
                   source=f"{config.path.name}'s {len(cia.drives)} CiA 402 drives and {config.dbc_path.name}'s sensors")


def config_schedule(config: Config, bus: BusConfig, exclude_senders: tuple[str, ...] = (),
                    dbc_path: Path | str | None = None) -> Schedule:
    """The schedule of ``config``'s rig on ``bus``: the CiA 402 rig's
    (:func:`cia402_schedule`) or a DBC's, ``dbc_path`` (default: the config's)."""
    if dbc_path is None and config.rig_driver == CIA402_DRIVER:
        return cia402_schedule(config, bus, exclude_senders)
    return load_schedule(config.dbc_path if dbc_path is None else dbc_path, bus, exclude_senders)


def bus_with(config: Config, bitrate: int | None = None, fd: bool | None = None,
             data_bitrate: int | None = None) -> BusConfig:
    """The configured bus with command-line overrides (python-can's ``-b``, ``--fd``,
    ``--data-bitrate``), checked like the configuration."""
    bus = config.bus
    fd = bus.fd if fd is None else fd
    if data_bitrate is not None and not fd:
        raise ConfigError(config.path, "bus.fd", "a data bit rate needs a CAN FD bus (--fd)")
    bus = replace(bus, bitrate=bus.bitrate if bitrate is None else bitrate, fd=fd,
                  data_bitrate=bus.data_bitrate if data_bitrate is None else data_bitrate)
    low, high = NOMINAL_BITRATE_RANGE
    if not low <= bus.bitrate <= high:
        raise ConfigError(config.path, "bus.bitrate", f"must be within {low}..{high} bit/s, got {bus.bitrate}")
    if fd and not bus.bitrate <= bus.data_bitrate <= MAX_DATA_BITRATE:
        raise ConfigError(config.path, "bus.data_bitrate", f"must be within the nominal bit rate "
                                                           f"{bus.bitrate}..{MAX_DATA_BITRATE} bit/s, got {bus.data_bitrate}")
    return bus


@dataclass(frozen=True)
class Verdict:
    """What ``run`` and ``simulate`` judge of a schedule at one rate: the rig's
    frames (every sender but the simulator's, :data:`SIMULATOR_NODE`) within
    the bus's load limit, and all of them, the simulator's too, within the
    bus (:data:`BUS_CAPACITY`). The simulator's frames have the highest IDs
    of the stack's DBCs, so on a real bus they lose every arbitration and
    delay a rig frame by one frame at most (docs/bus-load.md)."""

    all: BusLoad  # every frame of the schedule
    rig: BusLoad  # without the simulator's
    max_rate_hz: float  # the highest rate accepted

    @property
    def simulator_load(self) -> float:
        """What the simulator's frames add to the worst cycle."""
        return self.all.load - self.rig.load

    @property
    def accepted(self) -> bool:
        return self.rig.fits and self.all.load <= BUS_CAPACITY

    def to_dict(self) -> dict:
        return {**self.all.to_dict(), "rig_load": self.rig.load, "simulator_load": self.simulator_load,
                "simulator_node": SIMULATOR_NODE, "accepted": self.accepted,
                "accepted_max_rate_hz": None if math.isinf(self.max_rate_hz) else self.max_rate_hz}


def judge(schedule: Schedule, rate_hz: float) -> Verdict:
    """The verdict on ``schedule`` at ``rate_hz`` (see :class:`Verdict`)."""
    rig = schedule.without(SIMULATOR_NODE) if schedule.sends(SIMULATOR_NODE) else schedule
    top = min(rig.max_rate_hz(), schedule.max_rate_hz(BUS_CAPACITY))
    return Verdict(schedule.at(rate_hz), rig.at(rate_hz), top)


def _shown(path: Path) -> str:
    """A path as a user at the shell would type it: relative to here where it is below."""
    relative = os.path.relpath(path)
    return str(path) if relative.startswith("..") else relative


class BusLoadError(ConfigError):
    """A schedule ``run`` or ``simulate`` refuse: says what would fit."""

    def __init__(self, config: Config, verdict: Verdict):
        rig, everything = verdict.rig, verdict.all
        where = f"{everything.what} on {describe_bus(everything.bus)}"
        if not rig.fits:
            apart = f", without the simulator's {SIMULATOR_NODE} frames" if rig.excluded_senders else ""
            what = (f"worst-case bus load of the rig's frames {rig.load:.1%} at {rig.rate_hz:g} Hz ({where}{apart}) "
                    f"exceeds the limit of {rig.bus.load_limit:.0%}")
        else:
            what = (f"the rig's frames take {rig.load:.1%} at {rig.rate_hz:g} Hz ({where}), within the limit of "
                    f"{rig.bus.load_limit:.0%}, but with the simulator's {SIMULATOR_NODE} frames "
                    f"({verdict.simulator_load:.1%}) {everything.load:.1%}: more than the bus carries")
        fit = (f"this message set and bus carry up to {math.floor(verdict.max_rate_hz)} Hz"
               if verdict.max_rate_hz >= 1 else "this message set and bus do not carry 1 Hz")
        if everything.bus.fd:
            way = "a faster data phase ([bus] data_bitrate) or a lower rate"
        elif config.rig_driver == CIA402_DRIVER:
            way = "the CiA 402 drives' PDOs are classic CAN frames: a lower rate ([control] rate_hz)"
        else:
            way = f"the CAN FD configuration (--config {_shown(FD_CONFIG)}) carries up to 1000 Hz"
        super().__init__(config.path, "bus.load_limit", f"{what}: {fit}; {way} (docs/bus-load.md; "
                                                        "--ignore-bus-load runs it anyway)")
        self.verdict, self.what = verdict, what


def check_bus_load(config: Config, dbc_path: Path | str | None = None, rate_hz: float | None = None, *,
                   bitrate: int | None = None, fd: bool | None = None, data_bitrate: int | None = None,
                   exclude_senders: tuple[str, ...] = ()) -> Verdict:
    """The verdict on a schedule (default: the configured DBC, rate and bus);
    raises :class:`BusLoadError` when ``run`` and ``simulate`` refuse it."""
    bus = bus_with(config, bitrate, fd, data_bitrate)
    path = config.dbc_path if dbc_path is None else Path(dbc_path)
    check_fd_bus(FrameCodec(path, required=()), config, bus.fd)  # named by the config's key, not the DBC's frame
    schedule = config_schedule(config, bus, exclude_senders, dbc_path)
    verdict = judge(schedule, config.control.rate_hz if rate_hz is None else rate_hz)
    if not verdict.accepted:
        raise BusLoadError(config, verdict)
    return verdict


def _bit_rate(bps: int) -> str:
    if bps >= 1_000_000:
        return f"{bps / 1e6:g} Mbit/s"
    return f"{bps / 1e3:g} kbit/s"


def describe_bus(bus: BusConfig) -> str:
    if not bus.fd:
        return f"classic CAN {_bit_rate(bus.bitrate)}"
    if bus.data_bitrate == bus.bitrate:
        return f"CAN FD {_bit_rate(bus.bitrate)}, no bit-rate switch"
    return f"CAN FD {_bit_rate(bus.bitrate)} / {_bit_rate(bus.data_bitrate)} data"


_STATE_COLUMN = {ALWAYS: "always", OPERATIONAL: "oper", SAFE_STATE: "safe"}


def _share(m: MessageLoad) -> str:
    return f"{m.load:.2%}" if m.counted else f"({m.load:.2%})"


def format_bus_load(verdicts: list[Verdict]) -> str:
    """One table: a row per message, a load column per control rate, then the
    totals and the verdict of ``run`` and ``simulate``.

    All verdicts share one schedule (same DBC, bus and exclusions) at different rates.
    """
    results = [v.all for v in verdicts]
    first = results[0]
    excluded = f", without {', '.join(first.excluded_senders)}" if first.excluded_senders else ""
    limit = f"{first.bus.load_limit:.0%}"
    lines = [f"worst-case bus load: {first.what} on {describe_bus(first.bus)}{excluded}, limit {limit}"]
    head = f"{'message':<16} {'id':>5} {'bytes':>5} {'fmt':>3} {'sent':>6} {'when':>6} {'bits':>7} {'us/frame':>8}"
    lines.append(head + "".join(f"{f'{r.rate_hz:g} Hz':>10}" for r in results))
    for i, m in enumerate(first.messages):
        bits = f"{m.bits.nominal}+{m.bits.data}" if m.fd else f"{m.bits.total}"
        row = (f"{m.name:<16} {m.frame_id:>#5x} {m.length:>5} {'FD' if m.fd else 'CAN':>3} {m.sent:>6} "
               f"{_STATE_COLUMN[m.state]:>6} {bits:>7} {m.frame_us:>8.1f}")
        lines.append(row + "".join(f"{_share(r.messages[i]):>10}" for r in results))
    simulated = len(verdicts[0].rig.messages) != len(first.messages)  # the simulator's frames apart
    totals = [
        ("frames/s", [f"{r.frames_per_s:.0f}" for r in results]),
        ("bus time per cycle, us", [f"{r.bus_time_per_cycle_us:.1f}" for r in results]),
        ("load", [f"{r.load:.2%}" for r in results]),
    ]
    if simulated:
        totals += [
            (f"  the rig's (all but {SIMULATOR_NODE})", [f"{v.rig.load:.2%}" for v in verdicts]),
            (f"  the simulator's ({SIMULATOR_NODE})", [f"{v.simulator_load:.2%}" for v in verdicts]),
            (f"accepted (rig within {limit}, all 100%)", ["yes" if v.accepted else "NO" for v in verdicts]),
        ]
    else:
        totals.append((f"within {limit}", ["yes" if v.accepted else "NO" for v in verdicts]))
    for label, values in totals:
        lines.append(f"{label:<{len(head)}}" + "".join(f"{v:>10}" for v in values))

    def rate(hz: float) -> str:
        return "any" if math.isinf(hz) else f"{hz:.1f} Hz"

    if simulated:
        lines.append(f"highest control rate run and simulate accept: {rate(verdicts[0].max_rate_hz)} "
                     f"(every frame within {limit}: {rate(first.max_rate_hz)})")
    else:
        lines.append(f"highest control rate within the limit: {rate(verdicts[0].max_rate_hz)}")
    lines.append("bits: worst-case stuffing, 3 intermission bits included; FD: nominal + data phase")
    if any(not m.counted for r in results for m in r.messages):
        lines.append("(x %): not in the worst cycle (operational and safe-state frames never share a cycle)")
    return "\n".join(lines)

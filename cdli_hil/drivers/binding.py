"""The wire binding: which DBC message and signal carries which platform's
cable, sensor axis or node, read once from the DBC and shared by the
controller (:class:`~cdli_hil.drivers.nodes.RigIO`) and the simulated firmware.

Both programs used to spell the per-winch messages of ``cdli.dbc`` out on
their own, so a DBC packing the same signals otherwise (``cdli_fd.dbc``: one
frame per platform) could not run. The signals' names follow one convention
in every DBC of the stack; the messages holding them may differ. So a signal
is bound by its name alone, whatever message carries it::

    SETPOINT_<side><cable>_Tension
    WINCH_<side><cable>_FB_{CableLength,Tension,BrakeEngaged,Fault}
    FTS_<side>_FORCE_{Fx,Fy,Fz,Saturated}   FTS_<side>_TORQUE_{Mx,My,Mz,Saturated}
    SIM_TRUTH_<side>_POS_{X,Y,Z}   SIM_TRUTH_<side>_ROT_{Rx,Ry,Rz}   (simulator only: optional)
    SIM_CONTACT_<side>_{Released,Support,Depth,Tension,Age}        (simulator only: optional)
    SIM_FOOT_<side>_{POS_X,POS_Y,POS_Z,ROT_Rx,ROT_Ry,ROT_Rz,Stance,WalkerX}   (simulator only: optional)
    HB_WINCH_<side><cable>_State   HB_FTS_<side>_State

The platforms (sides, in the order the DBC first names them) and the cables
per platform come from these names; the controller's own messages (SYNC,
HB_CTRL, BRAKE_CMD, BRAKE_CMD_INV) are named outright. Periods, counter
widths and ranges are the DBC's as cantools reads them. Each message lists
the slots it carries, so a sender fills a whole (packed) message at once and
a receiver applies a whole message's values at once; the cell of every slot
in a flattened per-platform array is worked out here, once, so the 1 kHz
loops index arrays and format no names.

``SIM_CONTACT`` is the platform's deepest cable-cable contact in progress, as
the simulator folds the cables (the paper's section III-A): the released and
the support cable's numbers (0 for none; the released cable is the platform's,
its support 1-8 the platform's too or 9-16 cable 1-8 of the other platform, a
contact between both platforms), the depth of the straight released
cable inside the touching distance (m), the released cable's true tension (N)
and the time since the cables touched (s), in the order of
:data:`~cdli_hil.cycle.data.CONTACT_FIELDS`, the columns of
:attr:`~cdli_hil.cycle.data.CycleInputs.contacts`. Like the true pose it is
truth for scoring a run, never an input to control, and either all of it is in
the DBC or none. So is ``SIM_FOOT``: the walker's foot as the simulator moves it
(its sole centre's pose, frame axes), whether it bears weight on its platform
(``Stance``) and the walker's pelvis along x (``WalkerX``: its drift), in the
order of :data:`~cdli_hil.cycle.data.FOOT_FIELDS`, the columns of
:attr:`~cdli_hil.cycle.data.CycleInputs.feet`.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from cantools.database.can import Signal

from ..config import Config, ConfigError
from .codec import DbcError, FrameBlock, FrameCodec, MessageCodec

WINCH = "WINCH_{side}{cable}"  # a winch, as faults and the classic DBC's nodes name it
SENSOR = "FTS_{side}"  # a platform's wrench sensor
WRENCH_AXES = ("FORCE_Fx", "FORCE_Fy", "FORCE_Fz", "TORQUE_Mx", "TORQUE_My", "TORQUE_Mz")
POSE_AXES = ("POS_X", "POS_Y", "POS_Z", "ROT_Rx", "ROT_Ry", "ROT_Rz")
CONTACT_AXES = ("Released", "Support", "Depth", "Tension", "Age")  # CONTACT_FIELDS, as the signals name them
FOOT_AXES = (*POSE_AXES, "Stance", "WalkerX")  # FOOT_FIELDS, as the signals name them


class Quantity(Enum):
    """What a signal carries (the value says it in words)."""

    SETPOINT = "tension setpoint"
    LENGTH = "cable length"
    TENSION = "measured tension"
    BRAKE = "brake engaged flag"
    FAULT = "winch fault flag"
    WRENCH = "wrench axis"
    FORCE_SATURATED = "force saturated flag"
    TORQUE_SATURATED = "torque saturated flag"
    TRUTH = "simulator true pose axis"
    CONTACT = "simulator cable contact field"
    FOOT = "simulator foot truth field"
    WINCH_STATE = "winch heartbeat state"
    SENSOR_STATE = "sensor heartbeat state"


@dataclass(frozen=True)
class _Convention:
    """A quantity's signal name: ``{side}``, and ``{cable}`` (numbered from 1)
    or ``{axis}`` (one of ``axes``) where there are several per platform."""

    quantity: Quantity
    template: str
    axes: tuple[str, ...] = ()

    @property
    def per_cable(self) -> bool:
        return "{cable}" in self.template

    def count(self, cables: int) -> int:
        """Signals of this quantity per platform: its columns in the arrays."""
        return cables if self.per_cable else max(len(self.axes), 1)

    def pattern(self) -> re.Pattern:
        fields = {"side": "(?P<side>[A-Z]+)", "cable": "(?P<cable>[1-9][0-9]*)",
                  "axis": "(?P<axis>" + "|".join(self.axes) + ")"}
        parts = re.split(r"\{(\w+)\}", self.template)  # literal, field, literal, ...
        return re.compile("".join(fields[p] if i % 2 else re.escape(p) for i, p in enumerate(parts)))

    def name(self, side: str, index: int) -> str:
        return self.template.format(side=side, cable=index + 1, axis=self.axes[index] if self.axes else "")


CONVENTIONS = (
    _Convention(Quantity.SETPOINT, "SETPOINT_{side}{cable}_Tension"),
    _Convention(Quantity.LENGTH, WINCH + "_FB_CableLength"),
    _Convention(Quantity.TENSION, WINCH + "_FB_Tension"),
    _Convention(Quantity.BRAKE, WINCH + "_FB_BrakeEngaged"),
    _Convention(Quantity.FAULT, WINCH + "_FB_Fault"),
    _Convention(Quantity.WRENCH, SENSOR + "_{axis}", WRENCH_AXES),
    _Convention(Quantity.FORCE_SATURATED, SENSOR + "_FORCE_Saturated"),
    _Convention(Quantity.TORQUE_SATURATED, SENSOR + "_TORQUE_Saturated"),
    _Convention(Quantity.TRUTH, "SIM_TRUTH_{side}_{axis}", POSE_AXES),
    _Convention(Quantity.CONTACT, "SIM_CONTACT_{side}_{axis}", CONTACT_AXES),
    _Convention(Quantity.FOOT, "SIM_FOOT_{side}_{axis}", FOOT_AXES),
    _Convention(Quantity.WINCH_STATE, "HB_" + WINCH + "_State"),
    _Convention(Quantity.SENSOR_STATE, "HB_" + SENSOR + "_State"),
)

# What a message is for, by the quantities it carries: each message serves one
# role (a frame has one sender); the roles are DbcBinding's fields.
ROLES = (
    ("setpoints", (Quantity.SETPOINT,)),
    ("feedback", (Quantity.LENGTH, Quantity.TENSION, Quantity.BRAKE, Quantity.FAULT)),
    ("wrench", (Quantity.WRENCH, Quantity.FORCE_SATURATED, Quantity.TORQUE_SATURATED)),
    ("truth", (Quantity.TRUTH, Quantity.CONTACT, Quantity.FOOT)),
    ("heartbeats", (Quantity.WINCH_STATE, Quantity.SENSOR_STATE)),
)
OPTIONAL = frozenset({Quantity.TRUTH, Quantity.CONTACT, Quantity.FOOT})  # each all of it or none: real firmware never sends them
# What the rig reports each cycle, as both programs lay it out in one vector of
# values (:meth:`DbcBinding.layout`); the force and torque frames' saturation
# flags carry one flag per platform between them.
READINGS = ((Quantity.LENGTH,), (Quantity.TENSION,), (Quantity.BRAKE,), (Quantity.FAULT,), (Quantity.WRENCH,),
            (Quantity.FORCE_SATURATED, Quantity.TORQUE_SATURATED), (Quantity.TRUTH,), (Quantity.CONTACT,), (Quantity.FOOT,))


@dataclass(frozen=True, slots=True)
class Slot:
    """One signal of a message and what it carries."""

    signal: str
    quantity: Quantity
    platform: int
    index: int  # the cable (from 0) or the axis; 0 for one per platform
    cell: int  # its place in a flattened (platforms, columns) array of its quantity
    minimum: float | None  # the signal's range (cantools' Signal.minimum/maximum)
    maximum: float | None


@dataclass(frozen=True, slots=True)
class MessageBinding:
    """A DBC message of a platform role and the slots it carries."""

    codec: MessageCodec
    name: str
    frame_id: int
    node: str  # the sending node (Message.senders)
    slots: tuple[Slot, ...]
    # (quantity, ((signal, cell), ...)) per quantity carried: fill looks each
    # quantity up once per frame (an Enum's hash runs in Python).
    _by_quantity: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        groups: dict[Quantity, list[tuple[str, int]]] = {}
        for s in self.slots:
            groups.setdefault(s.quantity, []).append((s.signal, s.cell))
        object.__setattr__(self, "_by_quantity", tuple((q, tuple(cells)) for q, cells in groups.items()))

    def fill(self, sources: Mapping[Quantity, Sequence]) -> dict[str, float]:
        """The message's values, each taken from the flat list of its
        quantity in ``sources`` (plain numbers, as the codec wants them)."""
        values = {}
        for quantity, cells in self._by_quantity:
            source = sources[quantity]
            for signal, cell in cells:
                values[signal] = source[cell]
        return values


@dataclass(frozen=True)
class Layout:
    """Where each quantity's (platforms, columns) array sits in one flat float
    vector, the values a :class:`~.codec.FrameBlock` codes: the cell c of
    quantity q at ``offsets[q] + c``."""

    offsets: Mapping[Quantity, int]
    shapes: Mapping[Quantity, tuple[int, int]]
    size: int

    def view(self, values: np.ndarray, quantity: Quantity) -> np.ndarray:
        """``quantity``'s cells of ``values``, as its (platforms, columns) array (a view)."""
        start, (rows, columns) = self.offsets[quantity], self.shapes[quantity]
        return values[start:start + rows * columns].reshape(rows, columns)

    def index(self, slot: Slot) -> int:
        return self.offsets[slot.quantity] + slot.cell


@dataclass(frozen=True)
class ControlMessages:
    """The controller's own messages and their signals."""

    node: str  # the controller's node (SYNC's sender)
    sync: MessageCodec
    sync_cycle: str  # SYNC's cycle counter signal
    sync_modulus: int  # 2 ** its bit length: SYNC carries k modulo this
    heartbeat: MessageCodec
    heartbeat_state: str
    brake: MessageCodec
    brake_engage: str
    brake_reason: str
    brake_inverse: MessageCodec
    brake_payload: str
    brake_mask: int  # all ones over the brake command's bytes: the payload's bit inversion


@dataclass(frozen=True)
class DbcBinding:
    """Which message and signal carries what, for both programs (see the module)."""

    codec: FrameCodec  # the DBC's messages
    sides: tuple[str, ...]  # platform p is sides[p]
    cables: int  # per platform
    winches: tuple[tuple[str, ...], ...]  # [p][i]: the winch's name (WINCH_L1, ...)
    sensors: tuple[str, ...]  # [p]: the wrench sensor's name (FTS_L, ...)
    setpoints: tuple[MessageBinding, ...]  # in the order the controller sends them
    feedback: tuple[MessageBinding, ...]  # the rig's answers to SYNC(k), stamped for k: winches...
    wrench: tuple[MessageBinding, ...]  # ...then the wrench sensors
    truth: tuple[MessageBinding, ...]  # simulator ground truth, not stamped; () when the DBC has none
    heartbeats: tuple[MessageBinding, ...]  # the rig's nodes'
    control: ControlMessages
    heartbeat_period_s: float  # GenMsgCycleTime of every heartbeat

    @classmethod
    def build(cls, codec: FrameCodec, config: Config | None = None) -> DbcBinding:
        """Bind ``codec``'s DBC; with ``config``, check that its platforms are
        the DBC's. Raises :class:`DbcError` naming the file and what is wrong."""
        return _build(codec, config)

    @property
    def nodes(self) -> tuple[str, ...]:
        """The rig's nodes, by their heartbeats."""
        return tuple(m.node for m in self.heartbeats)

    @property
    def answers(self) -> tuple[MessageBinding, ...]:
        """Every message the rig sends stamped for cycle k, in the order it sends them."""
        return self.feedback + self.wrench

    def columns(self, quantity: Quantity) -> int:
        """Per-platform width of ``quantity``'s arrays: cables, axes or 1."""
        return next(c for c in CONVENTIONS if c.quantity is quantity).count(self.cables)

    def layout(self, *groups: tuple[Quantity, ...]) -> Layout:
        """The quantities of ``groups`` one after the other in a vector of values;
        the quantities of one group share their cells (one value per cell: a
        later frame's overwrites an earlier one's)."""
        offsets, shapes, size = {}, {}, 0
        for group in groups:
            shape = (len(self.sides), self.columns(group[0]))
            for quantity in group:
                offsets[quantity], shapes[quantity] = size, shape
            size += shape[0] * shape[1]
        return Layout(offsets, shapes, size)

    def block(self, messages: Sequence[MessageBinding], layout: Layout) -> FrameBlock:
        """``messages`` coded whole, their slots at their places in ``layout``'s values;
        a :class:`DbcError` where a message has a signal that carries nothing of the stack."""
        try:
            return FrameBlock([m.codec for m in messages], [{s.signal: layout.index(s) for s in m.slots}
                                                             for m in messages])
        except ValueError as exc:
            raise _error(self.codec, str(exc)) from None

    def limits(self, quantity: Quantity) -> tuple[np.ndarray, np.ndarray]:
        """The DBC's range of each of ``quantity``'s signals, (platforms,
        columns) arrays of minima and maxima (-inf/inf where it sets none)."""
        shape = (len(self.sides), self.columns(quantity))
        low, high = np.full(shape, -np.inf), np.full(shape, np.inf)
        for message in (*self.setpoints, *self.answers, *self.truth, *self.heartbeats):
            for s in message.slots:
                if s.quantity is quantity:
                    low.flat[s.cell] = -np.inf if s.minimum is None else s.minimum
                    high.flat[s.cell] = np.inf if s.maximum is None else s.maximum
        return low, high

    def sync_counter(self, k: int) -> int:
        """The SYNC cycle counter of cycle ``k``."""
        return k % self.control.sync_modulus

    def read_sync(self, data: bytes) -> int:
        """The cycle counter of a SYNC frame; raises :class:`~.codec.E2EError` when it fails its check."""
        return int(self.control.sync.decode(data)[self.control.sync_cycle])

    def unwrap_sync(self, counter: int, last: int | None) -> int:
        """The cycle of a SYNC counter, the last cycle being ``last`` (the
        first SYNC's counter is its cycle)."""
        return counter if last is None else last + (counter - last) % self.control.sync_modulus


def _error(codec: FrameCodec, what: str) -> DbcError:
    return DbcError(f"{codec.path}: {what}")


def _signal(codec: FrameCodec, message: MessageCodec, suffix: str) -> Signal:
    """A signal of one of the controller's messages, by its name's suffix."""
    name = f"{message.name}_{suffix}"
    try:
        return message.message.get_signal_by_name(name)
    except KeyError:
        raise _error(codec, f"message {message.name} lacks the signal {name}") from None


def _sender(codec: FrameCodec, message: MessageCodec) -> str:
    senders = [s for s in message.message.senders if s != "Vector__XXX"]
    if not senders:
        raise _error(codec, f"message {message.name} names no sending node")
    return senders[0]


def _control(codec: FrameCodec) -> ControlMessages:
    sync, heartbeat = codec["SYNC"], codec["HB_CTRL"]
    brake, inverse = codec["BRAKE_CMD"], codec["BRAKE_CMD_INV"]
    cycle = _signal(codec, sync, "Cycle")
    if cycle.is_signed or (cycle.scale, cycle.offset) != (1, 0) or cycle.minimum not in (None, 0) \
            or cycle.maximum not in (None, (1 << cycle.length) - 1):
        raise _error(codec, f"signal {cycle.name} must be a plain unsigned counter over its "
                            f"{cycle.length} bits (0..{(1 << cycle.length) - 1}, scale 1, offset 0)")
    payload = _signal(codec, inverse, "Payload")
    if payload.length != 8 * brake.message.length:
        raise _error(codec, f"signal {payload.name} has {payload.length} bits where the inverted copy of "
                            f"{brake.name} needs {8 * brake.message.length}")
    for message in (sync, heartbeat, brake):
        _check_protected(codec, message)
    return ControlMessages(
        node=_sender(codec, sync), sync=sync, sync_cycle=cycle.name, sync_modulus=1 << cycle.length,
        heartbeat=heartbeat, heartbeat_state=_signal(codec, heartbeat, "State").name,
        brake=brake, brake_engage=_signal(codec, brake, "Engage").name,
        brake_reason=_signal(codec, brake, "Reason").name,
        brake_inverse=inverse, brake_payload=payload.name, brake_mask=(1 << payload.length) - 1,
    )


def _check_protected(codec: FrameCodec, message: MessageCodec) -> None:
    """Cycle-stamped and counted frames carry the E2E alive counter (the codec
    holds it to Profile 1's place and width)."""
    if not message.protected:
        raise _error(codec, f"message {message.name} lacks E2E protection (signals {message.name}_CRC "
                            f"and {message.name}_Alive): its receiver judges its alive counter")


def _found(codec: FrameCodec) -> dict[tuple[Quantity, str, int], tuple[MessageCodec, Signal]]:
    """Every conventionally named signal: (quantity, side, index) -> (message, signal)."""
    patterns = [(c, c.pattern()) for c in CONVENTIONS]
    found: dict[tuple[Quantity, str, int], tuple[MessageCodec, Signal]] = {}
    for message in sorted(codec.db.messages, key=lambda m: m.frame_id):
        for signal in message.signals:  # cantools orders them by start bit
            for convention, pattern in patterns:
                match = pattern.fullmatch(signal.name)
                if match is None:
                    continue
                fields = match.groupdict()
                index = int(fields["cable"]) - 1 if convention.per_cable else \
                    convention.axes.index(fields["axis"]) if convention.axes else 0
                key = (convention.quantity, fields["side"], index)
                if key in found:
                    raise _error(codec, f"signal {signal.name} is in both {found[key][0].name} and {message.name}")
                found[key] = (codec[message.name], signal)
    return found


def _expected(sides: tuple[str, ...], cables: int, found) -> list[tuple[_Convention, str, int]]:
    """Every (convention, side, index) the stack needs, optional ones where present."""
    optional = {q for q, _, _ in found if q in OPTIONAL}
    return [(c, side, index) for c in CONVENTIONS if c.quantity not in OPTIONAL or c.quantity in optional
            for side in sides for index in range(c.count(cables))]


def check_fd_bus(codec: FrameCodec, config: Config, fd: bool | None = None) -> None:
    """A DBC with CAN FD frames needs a CAN FD bus (``fd``, default the config's
    ``[bus] fd``): raises :class:`ConfigError` naming the config's key."""
    frames = [m.name for m in codec.db.messages if m.is_fd]
    if frames and not (config.bus.fd if fd is None else fd):
        more = ", ..." if len(frames) > 3 else ""
        raise ConfigError(config.path, "bus.fd", f"false, but {codec.path} has CAN FD frames ({', '.join(frames[:3])}"
                                                 f"{more}): set fd = true for a CAN FD bus (config/cdli_fd.toml), "
                                                 "or use the classic cdli.dbc")


def _check_config(codec: FrameCodec, config: Config, sides: tuple[str, ...], cables: int) -> None:
    check_fd_bus(codec, config)
    wanted = tuple(p.side for p in config.platforms)
    counts = {len(p.anchors) for p in config.platforms}
    if wanted != sides or counts != {cables}:
        configured = ", ".join(f"{p.name} ({p.side}, {len(p.anchors)} cables)" for p in config.platforms)
        raise _error(codec, f"its platforms {', '.join(sides)} with {cables} cables each (from its signal names) "
                            f"are not the platforms of {config.path}: {configured}")


def _build(codec: FrameCodec, config: Config | None) -> DbcBinding:
    found = _found(codec)
    sides = tuple(dict.fromkeys(side for _, side, _ in found))
    if not sides:
        raise _error(codec, "no platform signals (SETPOINT_<side><cable>_Tension, ...): not a DBC of this rig")
    per_cable = {c.quantity for c in CONVENTIONS if c.per_cable}
    cables = 1 + max((index for q, _, index in found if q in per_cable), default=0)
    if config is not None:
        _check_config(codec, config, sides, cables)
    expected = _expected(sides, cables, found)
    missing = [c.name(side, index) for c, side, index in expected if (c.quantity, side, index) not in found]
    if missing:
        more = f" and {len(missing) - 4} more" if len(missing) > 4 else ""
        raise _error(codec, f"missing signal(s) the stack needs: {', '.join(missing[:4])}{more}")

    slots: dict[str, list[Slot]] = {}
    for convention, side, index in expected:
        message, signal = found[(convention.quantity, side, index)]
        p = sides.index(side)
        cell = p * convention.count(cables) + index
        slots.setdefault(message.name, []).append(
            Slot(signal.name, convention.quantity, p, index, cell, signal.minimum, signal.maximum))
    role_of = {q: role for role, quantities in ROLES for q in quantities}
    roles: dict[str, list[MessageBinding]] = {role: [] for role, _ in ROLES}
    for name, carried in slots.items():
        message = codec[name]
        served = sorted({role_of[s.quantity] for s in carried})
        if len(served) > 1:
            raise _error(codec, f"message {name} mixes {' and '.join(served)} signals: each role has its own frames")
        if served[0] != "truth":
            _check_protected(codec, message)
        carried.sort(key=_place)
        roles[served[0]].append(MessageBinding(message, name, message.frame_id, _sender(codec, message),
                                               tuple(carried)))
    for messages in roles.values():
        messages.sort(key=lambda m: _place(m.slots[0]))
    control = _control(codec)
    heartbeats = [control.heartbeat, *(m.codec for m in roles["heartbeats"])]
    return DbcBinding(
        codec=codec, sides=sides, cables=cables,
        winches=tuple(tuple(WINCH.format(side=side, cable=i + 1) for i in range(cables)) for side in sides),
        sensors=tuple(SENSOR.format(side=side) for side in sides),
        **{role: tuple(messages) for role, messages in roles.items()},
        control=control, heartbeat_period_s=_heartbeat_period(codec, heartbeats),
    )


def _place(slot: Slot) -> tuple[int, int, int]:
    """Where a slot comes in a sending order: per platform, by quantity, by cable
    or axis (so frames go out in the order the per-winch DBC always had)."""
    return slot.platform, list(Quantity).index(slot.quantity), slot.index


def _heartbeat_period(codec: FrameCodec, heartbeats: list[MessageCodec]) -> float:
    """The one period (GenMsgCycleTime) of every heartbeat, the controller's
    first, in seconds."""
    unset = [m.name for m in heartbeats if not m.message.cycle_time]
    if unset:
        raise _error(codec, f"heartbeat message(s) without a GenMsgCycleTime: {', '.join(unset)}")
    first, ms = heartbeats[0].name, heartbeats[0].message.cycle_time
    other = [f"{m.name} {m.message.cycle_time} ms" for m in heartbeats if m.message.cycle_time != ms]
    if other:
        raise _error(codec, f"heartbeat GenMsgCycleTime {', '.join(other)} where {first} has {ms} ms: "
                            "the stack runs one heartbeat period")
    return ms / 1000.0

"""The DBC's names for what the watchdog judges: which node sent which
reading, in which message and signal, and what its value means there.

The watchdog works on arrays indexed by platform and cable or axis; a trip's
detail is read by a person at the rig, who knows the DBC's nodes and
messages. The names come from the binding (:mod:`.binding`), so a packed DBC
names what it really has: winch R8's fault flag is ``WINCH_R8_FB_Fault`` in
``WINCH_R8_FB`` from node ``WINCH_R8`` on ``cdli.dbc``, in ``WINCH_R_FB`` from
node ``WINCH_R`` on ``cdli_fd.dbc``. Rendered only when something trips.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from ..config import Config
from .binding import WRENCH_AXES, DbcBinding, Quantity
from .codec import FrameCodec


@dataclass(frozen=True)
class NamedSignal:
    """One signal of the rig's messages, as the DBC names and describes it."""

    name: str
    message: str
    node: str  # the message's sender
    unit: str
    comment: str | None  # the DBC's CM_ for the signal
    choices: Mapping[int, str]  # its VAL_ table

    def value(self, value: float) -> str:
        """``value`` as the DBC spells it: its VAL_ name, or the number and unit."""
        number = f"{value:.5g}" + (f" {self.unit}" if self.unit else "")
        choice = self.choices.get(int(value)) if float(value).is_integer() else None
        return number + (f" {choice}" if choice else "")


@dataclass(frozen=True)
class DbcNames:
    """The DBC's names of the rig's readings, by (quantity, platform, cable or axis)."""

    sides: tuple[str, ...]  # platform p is sides[p]
    signals: Mapping[tuple[Quantity, int, int], NamedSignal]
    senders: Mapping[str, str]  # message -> its sending node
    heartbeats: Mapping[str, str]  # node -> its heartbeat message

    @classmethod
    def of(cls, binding: DbcBinding) -> DbcNames:
        signals = {}
        for message in (*binding.setpoints, *binding.answers, *binding.truth, *binding.heartbeats):
            for slot in message.slots:
                signal = message.codec.message.get_signal_by_name(slot.signal)
                signals[slot.quantity, slot.platform, slot.index] = NamedSignal(
                    slot.signal, message.name, message.node, signal.unit or "", signal.comment,
                    {int(k): str(v) for k, v in (signal.choices or {}).items()})
        messages = (*binding.setpoints, *binding.answers, *binding.truth, *binding.heartbeats)
        return cls(binding.sides, signals, {m.name: m.node for m in messages},
                   {m.node: m.name for m in binding.heartbeats})

    @classmethod
    def load(cls, config: Config) -> DbcNames:
        """The names of ``config``'s DBC; raises :class:`~.codec.DbcError` as the rig would."""
        return cls.of(DbcBinding.build(FrameCodec(config.dbc_path), config))

    def platform(self, p: int) -> str:
        return f"platform {self.sides[p]}"

    def reading(self, quantity: Quantity, p: int, index: int, value: float, also: Quantity | None = None) -> str:
        """``WINCH_R8 reported WINCH_R8_FB_Fault = 1 (Winch fault latched) in
        WINCH_R8_FB``; ``also``: a quantity sharing the reading's cell (a wrench
        sensor's force and torque saturation flags), named beside it."""
        found = [self.signals[q, p, index] for q in (quantity, also) if q is not None]
        first = found[0]
        meaning = f" ({first.comment})" if first.comment and also is None else ""
        nodes = " and ".join(dict.fromkeys(s.node for s in found))
        messages = " or ".join(dict.fromkeys(s.message for s in found))
        return (f"{nodes} reported {' or '.join(s.name for s in found)} = {first.value(value)}{meaning} "
                f"in {messages}")

    def readings(self, quantity: Quantity, cells, value: float, shown: int = 4) -> str:
        """Several readings of one quantity and value, (platform, index) each: the
        first in full (:meth:`reading`), the others by their signals."""
        cells = [(int(p), int(i)) for p, i in cells]
        others = [self.signal(quantity, p, i) for p, i in cells[1:]]
        more = f" and {len(others) - shown} more" if len(others) > shown else ""
        likewise = f"; likewise {', '.join(others[:shown])}{more}" if others else ""
        return self.reading(quantity, *cells[0], value) + likewise

    def signal(self, quantity: Quantity, p: int, index: int) -> str:
        """A signal's name, without its message."""
        return self.signals[quantity, p, index].name

    def sensor(self, p: int) -> str:
        """``FTS_R (FTS_R_FORCE, FTS_R_TORQUE)``: a platform's wrench sensor, by its node and messages."""
        axes = [self.signals[Quantity.WRENCH, p, a] for a in range(len(WRENCH_AXES))]
        return (f"{' and '.join(dict.fromkeys(s.node for s in axes))} "
                f"({', '.join(dict.fromkeys(s.message for s in axes))})")

    def message(self, name: str) -> str:
        """``WINCH_L6_FB from WINCH_L6``: a message and its sender (a name not the DBC's as it is)."""
        node = self.senders.get(name)
        return name if node is None else f"{name} from {node}"

    def node(self, node: str) -> str:
        """``WINCH_L4 (HB_WINCH_L4)``: a node and its heartbeat message."""
        heartbeat = self.heartbeats.get(node)
        return node if heartbeat is None else f"{node} ({heartbeat})"

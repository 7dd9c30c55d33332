"""The wire format: every frame is encoded and decoded through cantools with the
one DBC file, and end-to-end protected where the DBC says so.

A message is E2E protected when it has the signals ``<NAME>_CRC`` and
``<NAME>_Alive``. The protection is AUTOSAR E2E Profile 1 (CRC-8 SAE J1850 over
the 16-bit data ID and the payload, 4-bit alive counter) as implemented by the
``autosar-e2e`` package; the data ID is the frame ID. Profile 1 fixes where the
CRC and the counter sit (byte 0, low nibble of byte 1), so the DBC is checked
against that when it is loaded.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cantools
import e2e

REQUIRED_MESSAGES = (
    ["BRAKE_CMD", "BRAKE_CMD_INV", "SYNC"]
    + [f"SETPOINT_{p}{i}" for p in "LR" for i in range(1, 9)]
    + [f"WINCH_{p}{i}_FB" for p in "LR" for i in range(1, 9)]
    + [f"FTS_{p}_{kind}" for p in "LR" for kind in ("FORCE", "TORQUE")]
    + ["HB_CTRL"]
)


ALIVE_MODULO = 15  # E2E Profile 1 counters run 0..14; 15 is invalid


def alive_for(count: int) -> int:
    """Alive counter of the ``count``-th transmission (or of cycle ``count``)."""
    return count % ALIVE_MODULO


class DbcError(ValueError):
    """The DBC cannot serve the stack: names the file, the message and why."""


class E2EError(ValueError):
    """A received frame failed its end-to-end check."""


@dataclass(frozen=True)
class MessageCodec:
    """Encoder/decoder of one DBC message."""

    message: cantools.database.can.Message
    protected: bool

    @property
    def name(self) -> str:
        return self.message.name

    @property
    def frame_id(self) -> int:
        return self.message.frame_id

    def encode(self, values: dict[str, float], alive: int | None = None) -> bytes:
        """Encode physical values (strictly range-checked by cantools).

        Protected messages take the alive counter and get their CRC here.
        """
        if self.protected:
            values = {**values, f"{self.name}_Alive": alive_for(alive), f"{self.name}_CRC": 0}
        data = bytearray(self.message.encode(values, strict=True))
        if self.protected:
            e2e.p01.e2e_p01_protect(data, self.frame_id, increment_counter=False)
        return bytes(data)

    def decode(self, data: bytes) -> dict[str, float]:
        """Decode to physical values; raises :class:`E2EError` on a CRC mismatch
        or a wrong length (the alive counter is judged by the receiver)."""
        if len(data) != self.message.length:
            raise E2EError(f"{self.name}: length {len(data)}, DBC says {self.message.length}")
        if self.protected and not e2e.p01.e2e_p01_check(bytearray(data), self.frame_id):
            raise E2EError(f"{self.name}: CRC mismatch")
        return self.message.decode(data, decode_choices=False)

    def alive(self, values: dict[str, float]) -> int:
        return int(values[f"{self.name}_Alive"])


class FrameCodec:
    """All messages of one DBC, looked up by name or by frame ID."""

    def __init__(self, dbc_path: Path | str, required: list[str] | tuple[str, ...] = REQUIRED_MESSAGES):
        self.path = Path(dbc_path)
        try:
            self.db = cantools.database.load_file(str(self.path), strict=True)
        except FileNotFoundError:
            raise DbcError(f"{self.path}: file not found") from None
        except Exception as exc:  # cantools raises several parser error types
            raise DbcError(f"{self.path}: cannot parse DBC: {exc}") from None
        self._by_name: dict[str, MessageCodec] = {}
        for message in self.db.messages:
            names = {s.name for s in message.signals}
            protected = f"{message.name}_CRC" in names and f"{message.name}_Alive" in names
            if protected:
                self._check_e2e_layout(message)
            self._by_name[message.name] = MessageCodec(message, protected)
        self._by_id = {c.frame_id: c for c in self._by_name.values()}
        self._check_data_ids()
        missing = [name for name in required if name not in self._by_name]
        if missing:
            raise DbcError(f"{self.path}: missing message(s) the stack needs: {', '.join(missing)}")

    def _check_e2e_layout(self, message) -> None:
        crc = message.get_signal_by_name(f"{message.name}_CRC")
        alive = message.get_signal_by_name(f"{message.name}_Alive")
        if (crc.start, crc.length, alive.start, alive.length) != (0, 8, 8, 4) or crc.byte_order != "little_endian":
            raise DbcError(
                f"{self.path}: message {message.name}: E2E Profile 1 needs the CRC in byte 0 "
                "and the alive counter in the low nibble of byte 1"
            )

    def _check_data_ids(self) -> None:
        """Two protected messages of one length whose data IDs leave CRC-8 in
        the same state would accept each other's frames: refuse such a DBC."""
        seen: dict[tuple[int, int], str] = {}
        for c in self._by_name.values():
            if not c.protected:
                continue
            state = e2e.crc.calculate_crc8(c.frame_id.to_bytes(2, "little"))
            other = seen.setdefault((c.message.length, state), c.name)
            if other != c.name:
                raise DbcError(f"{self.path}: messages {other} and {c.name} have frame IDs that E2E Profile 1 "
                               "cannot tell apart (same CRC-8 of the data ID): change one frame ID")

    def __getitem__(self, name: str) -> MessageCodec:
        try:
            return self._by_name[name]
        except KeyError:
            raise DbcError(f"{self.path}: no message {name}") from None

    def by_id(self, frame_id: int) -> MessageCodec | None:
        return self._by_id.get(frame_id)

    def get(self, name: str) -> MessageCodec | None:
        return self._by_name.get(name)

"""The wire format: every frame is encoded and decoded as cantools does with the
one DBC file, and end-to-end protected where the DBC says so.

A message is E2E protected when it has the signals ``<NAME>_CRC`` and
``<NAME>_Alive``. The protection is AUTOSAR E2E Profile 1 (CRC-8 SAE J1850 over
the 16-bit data ID and the payload, 4-bit alive counter) as implemented by the
``autosar-e2e`` package; the data ID is the frame ID. Profile 1 fixes where the
CRC and the counter sit (byte 0, low nibble of byte 1), so the DBC is checked
against that when it is loaded.
"""

from __future__ import annotations

import math
from pathlib import Path

import cantools
import e2e
from cantools.database.conversion import IdentityConversion, LinearConversion, LinearIntegerConversion

# The controller's own messages, which every DBC of the stack names alike; the
# platforms' messages are found by their signals, however a DBC packs them
# (:mod:`cdli_hil.drivers.binding`).
REQUIRED_MESSAGES = ("BRAKE_CMD", "BRAKE_CMD_INV", "SYNC", "HB_CTRL")


ALIVE_MODULO = 15  # E2E Profile 1 counters run 0..14; 15 is invalid


def alive_for(count: int) -> int:
    """Alive counter of the ``count``-th transmission (or of cycle ``count``)."""
    return count % ALIVE_MODULO


class DbcError(ValueError):
    """The DBC cannot serve the stack: names the file, the message and why."""


class E2EError(ValueError):
    """A received frame failed its end-to-end check."""


class MessageCodec:
    """Encoder/decoder of one DBC message.

    cantools' strict encode spends most of its time per frame on generic
    validation, and its decode on generic unpacking; cantools has no cheaper
    strict path (``strict=False`` drops the range checks and is still far
    slower than the tables; figures in docs/performance.md). So both are
    compiled here once, from the cantools
    signals, for the layouts this stack uses (little-endian integer
    signals): a frame is one integer, each signal a shift and a mask, scaled
    as its cantools conversion scales, range checked against the limits
    cantools strict applies. Whatever the tables do not vouch for (a value
    out of range, NaN, not a plain int or float, a missing or extra signal;
    another layout) goes through cantools strict itself, so bytes, values
    and errors are cantools' throughout.
    """

    __slots__ = ("message", "protected", "name", "frame_id", "fd", "_length", "_alive_name", "_crc_name",
                 "_pack_fields", "_alive_start", "_unpack_fields")

    def __init__(self, message: cantools.database.can.Message, protected: bool):
        self.message = message
        self.protected = protected
        self.name = message.name
        self.frame_id = message.frame_id
        self.fd = message.is_fd  # a CAN FD frame (the DBC's VFrameFormat)
        self._length = message.length
        self._alive_name = f"{self.name}_Alive"
        self._crc_name = f"{self.name}_CRC"
        compiled = _compile(message, protected)
        # None: encode and decode through cantools alone.
        self._pack_fields, self._alive_start, self._unpack_fields = compiled or (None, None, None)

    @property
    def compiled(self) -> bool:
        """True when this message's layout has the compiled tables; False: every
        frame of it goes through cantools strict."""
        return self._pack_fields is not None

    def encode(self, values: dict[str, float], alive: int | None = None) -> bytes:
        """Encode physical values (strictly range-checked, as cantools strict).

        Protected messages take the alive counter and get their CRC here.
        """
        fields = self._pack_fields
        word = None
        if fields is not None and type(values) is dict and len(values) == len(fields):
            try:
                word = _pack(fields, values)
            except KeyError:
                pass  # cantools names the missing signal
        if word is None:
            return self._encode_strict(values, alive)
        if not self.protected:
            return word.to_bytes(self._length, "little")
        counter = alive_for(alive)
        if type(counter) is not int:
            return self._encode_strict(values, alive)
        data = bytearray((word | counter << self._alive_start).to_bytes(self._length, "little"))
        e2e.p01.e2e_p01_protect(data, self.frame_id, increment_counter=False)
        return bytes(data)

    def _encode_strict(self, values: dict[str, float], alive: int | None) -> bytes:
        if self.protected:
            values = {**values, self._alive_name: alive_for(alive), self._crc_name: 0}
        data = bytearray(self.message.encode(values, strict=True))
        if self.protected:
            e2e.p01.e2e_p01_protect(data, self.frame_id, increment_counter=False)
        return bytes(data)

    def decode(self, data: bytes) -> dict[str, float]:
        """Decode to physical values; raises :class:`E2EError` on a CRC mismatch
        or a wrong length (the alive counter is judged by the receiver)."""
        if len(data) != self._length:
            raise E2EError(f"{self.name}: length {len(data)}, DBC says {self._length}")
        if self.protected and not e2e.p01.e2e_p01_check(bytearray(data), self.frame_id):
            raise E2EError(f"{self.name}: CRC mismatch")
        fields = self._unpack_fields
        if fields is None:
            return self.message.decode(data, decode_choices=False)
        word = int.from_bytes(data, "little")
        values = {}
        for name, start, mask, sign, scale, offset, to_scaled in fields:
            raw = (word >> start) & mask
            if raw & sign:
                raw -= sign << 1
            values[name] = raw * scale + offset if to_scaled is None else to_scaled(raw, False)
        return values

    def alive(self, values: dict[str, float]) -> int:
        return int(values[self._alive_name])


def _pack(fields: tuple, values: dict[str, float]) -> int | None:
    """The payload as a little-endian integer, or None where cantools must judge."""
    word = 0
    for name, lo, hi, scale, offset, to_raw, raw_lo, raw_hi, start, mask in fields:
        value = values[name]
        if type(value) not in (float, int) or not lo <= value <= hi:
            return None
        raw = round((value - offset) / scale) if to_raw is None else to_raw(value)
        if not raw_lo <= raw <= raw_hi:
            return None  # does not fit its bits
        word |= (raw & mask) << start
    return word


def _compile(message: cantools.database.can.Message, protected: bool) -> tuple | None:
    """Per-signal tables for :func:`_pack` and :meth:`MessageCodec.decode`,
    from the cantools signals; None for a layout they do not cover (container,
    multiplexed, big-endian or floating-point signals, or an E2E header that
    is not plain 0..14 / 0)."""
    signals = message.signals
    if message.is_container or message.is_multiplexed() or any(
            s.byte_order != "little_endian" or s.is_float for s in signals):
        return None
    alive_name, crc_name = f"{message.name}_Alive", f"{message.name}_CRC"
    header = (alive_name, crc_name) if protected else ()
    pack, unpack, alive_start = [], [], 0
    for s in signals:
        conv = s.conversion
        tolerance = abs(conv.scale) * 1e-6  # the slack cantools strict allows
        lo = -math.inf if s.minimum is None else s.minimum - tolerance
        hi = math.inf if s.maximum is None else s.maximum + tolerance
        mask = (1 << s.length) - 1
        raw_lo, raw_hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, mask)
        # cantools' conversions, inlined where they are plain arithmetic (a
        # method call per signal would be a large share of the frame's work).
        to_scaled = None if type(conv) in (IdentityConversion, LinearIntegerConversion, LinearConversion) \
            else conv.raw_to_scaled
        to_raw = {LinearConversion: None, IdentityConversion: round}.get(type(conv), conv.numeric_scaled_to_raw)
        sign = 1 << (s.length - 1) if s.is_signed else 0
        unpack.append((s.name, s.start, mask, sign, conv.scale, conv.offset, to_scaled))
        if s.name not in header:
            pack.append((s.name, lo, hi, conv.scale, conv.offset, to_raw, raw_lo, raw_hi, s.start, mask))
            continue
        # encode fills the header in raw: alive_for(alive), and a CRC of 0 until protected.
        top = ALIVE_MODULO - 1 if s.name == alive_name else 0
        if (conv.scale, conv.offset, s.is_signed) != (1, 0, False) or not (lo <= 0 and top <= min(hi, raw_hi)):
            return None
        if s.name == alive_name:
            alive_start = s.start
    return tuple(pack), alive_start, tuple(unpack)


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

"""The wire format: every frame is encoded and decoded as cantools does with the
one DBC file, and end-to-end protected where the DBC says so.

A message is E2E protected when it has the signals ``<NAME>_CRC`` and
``<NAME>_Alive``. The protection is AUTOSAR E2E Profile 1 (CRC-8 SAE J1850 over
the 16-bit data ID and the payload, 4-bit alive counter) as implemented by the
``autosar-e2e`` package; the data ID is the frame ID. Profile 1 fixes where the
CRC and the counter sit (byte 0, low nibble of byte 1), so the DBC is checked
against that when it is loaded.

Both programs code a cycle's frames of one kind (the rig's answers, the
setpoints) as a :class:`FrameBlock`: every message of the set in one compiled
call from the per-signal tables each :class:`MessageCodec` compiles at load.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import cantools
import e2e
import numpy as np
from cantools.database.conversion import (
    BaseConversion,
    IdentityConversion,
    LinearConversion,
    LinearIntegerConversion,
    NamedSignalConversion,
)
from numba import njit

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
    and errors are cantools' throughout. The same tables code whole sets of
    messages at once in :class:`FrameBlock`.
    """

    __slots__ = ("message", "protected", "name", "frame_id", "fd", "length", "signals", "_alive_name", "_crc_name",
                 "_pack_fields", "_alive_start", "_unpack_fields")

    def __init__(self, message: cantools.database.can.Message, protected: bool):
        self.message = message
        self.protected = protected
        self.name = message.name
        self.frame_id = message.frame_id
        self.fd = message.is_fd  # a CAN FD frame (the DBC's VFrameFormat)
        self.length = message.length
        self._alive_name = f"{self.name}_Alive"
        self._crc_name = f"{self.name}_CRC"
        # None: encode and decode through cantools alone.
        self.signals: tuple[SignalCode, ...] | None = _compile(message, protected)
        if self.signals is None:
            self._pack_fields = self._alive_start = self._unpack_fields = None
            return
        self._alive_start = next((c.start for c in self.signals if c.name == self._alive_name), 0)
        self._pack_fields = tuple((c.name, c.lo, c.hi, c.scale, c.offset, c.to_raw, c.raw_lo, c.raw_hi, c.start,
                                   c.mask) for c in self.signals if not c.header)
        self._unpack_fields = tuple((c.name, c.start, c.mask, c.sign, c.scale, c.offset, c.to_scaled)
                                    for c in self.signals)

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
            return word.to_bytes(self.length, "little")
        counter = alive_for(alive)
        if type(counter) is not int:
            return self._encode_strict(values, alive)
        data = bytearray((word | counter << self._alive_start).to_bytes(self.length, "little"))
        e2e.p01.e2e_p01_protect(data, self.frame_id, increment_counter=False)
        return bytes(data)

    def _encode_strict(self, values: dict[str, float], alive: int | None) -> bytes:
        if self.protected:
            values = {**values, self._alive_name: alive_for(alive), self._crc_name: 0}
        data = bytearray(self.message.encode(values, strict=True))
        if self.protected:
            e2e.p01.e2e_p01_protect(data, self.frame_id, increment_counter=False)
        return bytes(data)

    def intact(self, data: bytes | bytearray) -> bool:
        """The frame has the DBC's length and, where protected, its Profile 1 CRC."""
        if len(data) != self.length:
            return False
        return not self.protected or e2e.p01.e2e_p01_check(
            data if type(data) is bytearray else bytearray(data), self.frame_id)

    def decode(self, data: bytes) -> dict[str, float]:
        """Decode to physical values; raises :class:`E2EError` on a CRC mismatch
        or a wrong length (the alive counter is judged by the receiver)."""
        if len(data) != self.length:
            raise E2EError(f"{self.name}: length {len(data)}, DBC says {self.length}")
        if not self.intact(data):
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


def frame_alive(data: bytes | bytearray) -> int:
    """The alive counter of a protected frame, where Profile 1 puts it (the low
    nibble of byte 1; :class:`FrameCodec` holds every protected message to that)."""
    return data[1] & 0x0F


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


@dataclass(frozen=True, slots=True)
class SignalCode:
    """One signal's compiled table, from its cantools signal: where its bits
    are, its conversion and the limits cantools strict applies."""

    name: str
    start: int
    length: int
    signed: bool
    scale: float | int
    offset: float | int
    lo: float  # physical limits, with the slack cantools strict allows
    hi: float
    raw_lo: int  # what its bits can carry
    raw_hi: int
    header: bool  # the E2E CRC or alive counter, which encode fills in itself
    # cantools' conversion where it is not plain arithmetic (None: raw * scale + offset,
    # round((value - offset) / scale)), for the per-frame path
    to_scaled: Callable | None
    to_raw: Callable | None
    # raw * scale + offset and round((value - offset) / scale) are exactly
    # cantools' conversion, in float64 (at most 52 bits): :class:`FrameBlock` can code it
    arithmetic: bool

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    @property
    def sign(self) -> int:
        return 1 << (self.length - 1) if self.signed else 0


PLAIN_CONVERSIONS = (IdentityConversion, LinearIntegerConversion, LinearConversion)
FLOAT_EXACT_BITS = 52  # raw values a float64 holds exactly, sign included


def _compile(message: cantools.database.can.Message, protected: bool) -> tuple[SignalCode, ...] | None:
    """The per-signal tables of :func:`_pack`, :meth:`MessageCodec.decode` and
    :class:`FrameBlock`, from the cantools signals; None for a layout they do not
    cover (container, multiplexed, big-endian or floating-point signals, or an E2E
    header that is not plain 0..14 / 0)."""
    signals = message.signals
    if message.is_container or message.is_multiplexed() or any(
            s.byte_order != "little_endian" or s.is_float for s in signals):
        return None
    alive_name, crc_name = f"{message.name}_Alive", f"{message.name}_CRC"
    header = (alive_name, crc_name) if protected else ()
    codes = []
    for s in signals:
        conv = s.conversion
        tolerance = abs(conv.scale) * 1e-6  # the slack cantools strict allows
        lo = -math.inf if s.minimum is None else s.minimum - tolerance
        hi = math.inf if s.maximum is None else s.maximum + tolerance
        mask = (1 << s.length) - 1
        raw_lo, raw_hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, mask)
        # cantools' conversions, inlined where they are plain arithmetic (a
        # method call per signal would be a large share of the frame's work).
        to_scaled = None if type(conv) in PLAIN_CONVERSIONS else conv.raw_to_scaled
        to_raw = {LinearConversion: None, IdentityConversion: round}.get(type(conv), conv.numeric_scaled_to_raw)
        # A value table decodes (without its choices) and encodes numbers as its
        # plain conversion does (the one cantools' own factory gives it).
        plain = type(conv) in PLAIN_CONVERSIONS or type(conv) is NamedSignalConversion and type(
            BaseConversion.factory(scale=conv.scale, offset=conv.offset, is_float=conv.is_float)) in PLAIN_CONVERSIONS
        arithmetic = plain and s.length <= FLOAT_EXACT_BITS
        codes.append(SignalCode(s.name, s.start, s.length, s.is_signed, conv.scale, conv.offset, lo, hi, raw_lo,
                                raw_hi, s.name in header, to_scaled, to_raw, arithmetic))
        if s.name not in header:
            continue
        # encode fills the header in raw: alive_for(alive), and a CRC of 0 until protected.
        top = ALIVE_MODULO - 1 if s.name == alive_name else 0
        if (conv.scale, conv.offset, s.is_signed) != (1, 0, False) or not (lo <= 0 and top <= min(hi, raw_hi)):
            return None
    return tuple(codes)


# -- whole sets of messages at once ----------------------------------------------------------

# The columns of a block's signal table (float64: every integer in it is far below 2**53).
_ROW, _INDEX, _START, _LENGTH, _SIGNED, _SCALE, _OFFSET, _LO, _HI, _RAW_LO, _RAW_HI = range(11)
# The columns of its message table: the payload's first byte in the block, its
# length, the alive counter's first bit (-1: not protected), its E2E data ID (the frame ID).
_FIRST_BYTE, _BYTES, _ALIVE_BIT, _DATA_ID = range(4)
E2E_P01_POLYNOMIAL = 0x1D  # CRC-8 SAE J1850


@njit(cache=True)
def _crc8_byte(crc, byte):
    """CRC-8 SAE J1850 (polynomial 0x1D, MSB first) of ``crc`` extended by ``byte``."""
    crc ^= byte
    for _ in range(8):
        crc = ((crc << 1) ^ E2E_P01_POLYNOMIAL) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


@njit(cache=True)
def _p01_crc(data, first_byte, length, data_id):
    """E2E Profile 1's CRC of the frame at ``first_byte`` (data ID mode BOTH, as
    ``e2e.p01.e2e_p01_protect`` computes it): start value 0, no final XOR, over
    the data ID's low and high byte, then the payload after the CRC byte."""
    crc = _crc8_byte(0, data_id & 0xFF)
    crc = _crc8_byte(crc, (data_id >> 8) & 0xFF)
    for b in range(first_byte + 1, first_byte + length):
        crc = _crc8_byte(crc, np.int64(data[b]))
    return crc


@njit(cache=True)
def _put_bits(out, first_byte, start, length, raw):
    """``raw``'s low ``length`` bits (two's complement) at little-endian bit ``start``."""
    bits = raw & ((np.int64(1) << length) - 1)
    while length > 0:
        byte, shift = first_byte + start // 8, start % 8
        n = min(8 - shift, length)
        out[byte] |= (bits & ((1 << n) - 1)) << shift
        bits >>= n
        start += n
        length -= n


@njit(cache=True)
def _get_bits(data, first_byte, start, length):
    """The ``length`` bits at little-endian bit ``start``, unsigned."""
    raw, done = np.int64(0), 0
    while done < length:
        byte, shift = first_byte + start // 8, start % 8
        n = min(8 - shift, length - done)
        raw |= ((np.int64(data[byte]) >> shift) & ((1 << n) - 1)) << done
        start += n
        done += n
    return raw


@njit(cache=True)
def _pack_block(values, alive, signals, messages, out, bad):
    """Every message's frame into ``out`` (back to back), ``values[index]`` per
    signal as :func:`_pack` does it, E2E protected as :meth:`MessageCodec.encode`
    protects it; ``bad[m]``: a value of message m that the tables cannot vouch
    for (out of range, NaN, beyond its bits). Returns how many such messages."""
    out[:] = 0
    for m in range(messages.shape[0]):
        bad[m] = False
        if messages[m, _ALIVE_BIT] >= 0:
            _put_bits(out, messages[m, _FIRST_BYTE], messages[m, _ALIVE_BIT], 4, alive[m] % 15)
    for s in range(signals.shape[0]):
        m = int(signals[s, _ROW])
        value = values[int(signals[s, _INDEX])]
        if not signals[s, _LO] <= value <= signals[s, _HI]:  # NaN too
            bad[m] = True
            continue
        raw = np.rint((value - signals[s, _OFFSET]) / signals[s, _SCALE])  # round half to even, as round()
        if not signals[s, _RAW_LO] <= raw <= signals[s, _RAW_HI]:
            bad[m] = True
            continue
        _put_bits(out, messages[m, _FIRST_BYTE], int(signals[s, _START]), int(signals[s, _LENGTH]), np.int64(raw))
    n_bad = 0
    for m in range(messages.shape[0]):
        n_bad += bad[m]
        if messages[m, _ALIVE_BIT] >= 0 and not bad[m]:
            first = messages[m, _FIRST_BYTE]
            out[first] = _p01_crc(out, first, messages[m, _BYTES], messages[m, _DATA_ID])
    return n_bad


@njit(cache=True)
def _unpack_block(data, rows, signals, first, count, messages, values):
    """Frames of messages ``rows`` (their payloads back to back in ``data``), in
    that order, into ``values[index]`` per signal, as :meth:`MessageCodec.decode`
    scales them: a later frame overwrites an earlier one's values."""
    at = 0
    for j in range(rows.shape[0]):
        m = rows[j]
        for s in range(first[m], first[m] + count[m]):
            length = int(signals[s, _LENGTH])
            raw = _get_bits(data, at, int(signals[s, _START]), length)
            if signals[s, _SIGNED] != 0.0 and raw >= np.int64(1) << (length - 1):
                raw -= np.int64(1) << length
            values[int(signals[s, _INDEX])] = raw * signals[s, _SCALE] + signals[s, _OFFSET]
        at += messages[m, _BYTES]


class FrameBlock:
    """A fixed set of messages coded whole: the values of all their signals in
    one flat float64 vector, each signal at the index the caller gives it, and
    one compiled call (the messages' :class:`SignalCode` tables, as arrays) per
    set instead of Python per signal. E2E Profile 1 as in :class:`MessageCodec`
    (autosar-e2e). Bytes, values and errors are :class:`MessageCodec`'s: a
    message whose values the tables cannot vouch for is encoded by its codec
    (cantools strict: it encodes them or raises cantools' error), and a block
    with a message the tables cannot code at all codes every message by its codec.
    """

    def __init__(self, codecs: Sequence[MessageCodec], indices: Sequence[Mapping[str, int]]):
        """``indices[m]``: where each signal of ``codecs[m]`` sits in the values;
        encoding needs every signal but the E2E header, decoding writes those given."""
        self.codecs = tuple(codecs)
        self._indices = tuple(dict(i) for i in indices)
        self.size = 1 + max((i for m in self._indices for i in m.values()), default=-1)
        for codec, index in zip(self.codecs, self._indices):
            unknown = set(index) - {s.name for s in codec.message.signals}
            if unknown:
                raise ValueError(f"message {codec.name} has no signal {', '.join(sorted(unknown))}")
        self.compiled = all(c.signals is not None and all(s.arithmetic for s in c.signals) for c in self.codecs)
        lengths = np.array([c.length for c in self.codecs], np.int64)
        ends = np.cumsum(lengths).tolist()
        starts = [0, *ends[:-1]]
        self._bounds = tuple(zip(starts, ends))
        if not self.compiled:
            return
        self._messages = np.stack([starts, lengths, [c._alive_start if c.protected else -1 for c in self.codecs],
                                   [c.frame_id for c in self.codecs]], axis=1).astype(np.int64)
        self._encode_table = self._table(encode=True)
        self._decode_table = self._table(encode=False)
        rows = self._decode_table[:, _ROW].astype(np.int64)
        self._first = np.searchsorted(rows, np.arange(len(self.codecs))).astype(np.int64)
        self._count = np.bincount(rows, minlength=len(self.codecs)).astype(np.int64)
        self._out = np.zeros(int(lengths.sum()), np.uint8)
        self._bad = np.zeros(len(self.codecs), np.bool_)
        self._warm_up()

    def _table(self, encode: bool) -> np.ndarray:
        """The signal table, message by message: to encode, every payload signal
        (one without an index is a ValueError); to decode, those with one."""
        table = []
        for row, (codec, index) in enumerate(zip(self.codecs, self._indices)):
            for s in codec.signals:
                if s.header or (not encode and s.name not in index):
                    continue
                if s.name not in index:
                    raise ValueError(f"message {codec.name}: signal {s.name} has no place in the values to encode")
                table.append((row, index[s.name], s.start, s.length, s.signed, s.scale, s.offset, s.lo, s.hi,
                              s.raw_lo, s.raw_hi))
        return np.array(table, np.float64).reshape(-1, 11)

    def _warm_up(self) -> None:
        """Load the kernels from numba's cache (or compile them) before the first frame,
        with arguments of the types of every later call (a frame's payloads read-only)."""
        values, alive = np.zeros(self.size), np.zeros(len(self.codecs), np.int64)
        _pack_block(values, alive, self._encode_table[:0], self._messages, self._out, self._bad)
        _unpack_block(np.frombuffer(bytes(1), np.uint8), alive[:0], self._decode_table, self._first, self._count,
                      self._messages, values)

    def encode(self, values: np.ndarray, alive: np.ndarray) -> list[bytes]:
        """Every message's frame, from ``values`` (float64) with ``alive[m]`` the
        alive counter's source of message m (an int64 array; ignored where not protected).
        Compiled, the frames' bytes are built in one pass, CRCs included, and cut from one buffer."""
        if not self.compiled:
            return [c.encode(self._values_of(m, values), int(alive[m])) for m, c in enumerate(self.codecs)]
        bad = _pack_block(values, alive, self._encode_table, self._messages, self._out, self._bad)
        raw = self._out.tobytes()
        frames = [raw[a:b] for a, b in self._bounds]
        if bad:
            for m in np.flatnonzero(self._bad).tolist():
                frames[m] = self.codecs[m].encode(self._values_of(m, values), int(alive[m]))
        return frames

    def _values_of(self, m: int, values: np.ndarray) -> dict[str, float]:
        codec, index = self.codecs[m], self._indices[m]
        return {s.name: float(values[index[s.name]]) for s in codec.message.signals
                if s.name in index and s.name not in (codec._alive_name, codec._crc_name)}

    def decode_into(self, rows: Sequence[int], frames: Sequence[bytes], values: np.ndarray) -> None:
        """Intact frames (:meth:`MessageCodec.intact`) of messages ``rows``, in
        that order, into ``values``: a later frame overwrites an earlier one's."""
        if not rows:
            return
        if not self.compiled:
            for m, data in zip(rows, frames):
                decoded, index = self.codecs[m].decode(bytes(data)), self._indices[m]
                for name, i in index.items():
                    values[i] = decoded[name]
            return
        data = np.frombuffer(b"".join(frames), np.uint8)  # read-only, as in _warm_up
        _unpack_block(data, np.array(rows, np.int64), self._decode_table, self._first, self._count, self._messages,
                      values)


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

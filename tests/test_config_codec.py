"""Configuration validation and the CAN wire format (DBC + AUTOSAR E2E Profile 1)."""

from __future__ import annotations

import math
import random
import re
import shutil
from pathlib import Path

import cantools
import e2e
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cdli_hil.config import DEFAULT_CONFIG, ConfigError, load_config
from cdli_hil.drivers.codec import (
    ALIVE_MODULO,
    REQUIRED_MESSAGES,
    DbcError,
    E2EError,
    FrameBlock,
    FrameCodec,
    MessageCodec,
    alive_for,
)

CONFIG_DIR = DEFAULT_CONFIG.parent
DEFAULT_DBC = CONFIG_DIR / "cdli.dbc"
TOML_TEXT = DEFAULT_CONFIG.read_text()
DBC_TEXT = DEFAULT_DBC.read_text()

SAFETY_PATTERN = re.compile(r"^(BRAKE_CMD|SYNC|SETPOINT_[LR][1-8]|WINCH_[LR][1-8]_FB|FTS_[LR]_(FORCE|TORQUE)|HB_.+)$")


# ------------------------------------------------------------------ helpers


def write_config(tmp_path: Path, text: str, with_dbc: bool = True) -> Path:
    path = tmp_path / "cdli.toml"
    path.write_text(text)
    if with_dbc:
        shutil.copy(DEFAULT_DBC, tmp_path / "cdli.dbc")
    return path


def replace_once(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


def crc8_sae_j1850(data: bytes, init: int = 0xFF, xorout: int = 0xFF) -> int:
    """Bitwise CRC-8, polynomial 0x1D (SAE J1850)."""
    crc = init
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ xorout


def profile1_crc(frame_id: int, payload: bytes) -> int:
    """E2E Profile 1 CRC, data ID mode BOTH: CRC-8 J1850 over the data ID low
    byte, high byte, then the payload after the CRC byte; the start value and
    final XOR of the chained AUTOSAR calls cancel out."""
    return crc8_sae_j1850(bytes([frame_id & 0xFF, frame_id >> 8]) + payload[1:], init=0x00, xorout=0x00)


def signal_values(message, rng: np.random.Generator, which: str) -> dict[str, float]:
    """Physical values on the signal's raw grid: its minimum, maximum or a
    random grid point, excluding the E2E header signals."""
    values = {}
    for sig in message.signals:
        if sig.name in (f"{message.name}_CRC", f"{message.name}_Alive"):
            continue
        lo, hi, scale = sig.minimum, sig.maximum, sig.scale
        if which == "min":
            v = lo
        elif which == "max":
            v = hi
        else:
            steps = int(round((hi - lo) / scale))
            v = lo + int(rng.integers(0, steps + 1)) * scale
        values[sig.name] = float(min(max(v, lo), hi))
    return values


# ------------------------------------------------------------------- config


def test_default_config_loads(config):
    assert config.path == DEFAULT_CONFIG
    assert [p.name for p in config.platforms] == ["left", "right"]
    for p in config.platforms:
        assert p.anchors.shape == (8, 3)
        assert p.attachments.shape == (8, 3)
        assert p.home.shape == (6,)
    assert config.dbc_path == DEFAULT_DBC.resolve()
    assert config.control.rate_hz == 100.0
    assert config.control.period_s == pytest.approx(0.01)
    assert 0 <= config.tension.min_n < config.tension.reference_n < config.tension.max_n
    # The right platform mirrors the left in y.
    left, right = config.platforms
    np.testing.assert_array_equal(right.anchors * [1, -1, 1], left.anchors)
    np.testing.assert_array_equal(right.attachments * [1, -1, 1], left.attachments)
    assert isinstance(config.dkp.max_iterations, int)


def test_default_config_loads_from_a_copy(tmp_path):
    path = write_config(tmp_path, TOML_TEXT)
    cfg = load_config(path)
    assert cfg.dbc_path == (tmp_path / "cdli.dbc").resolve()


def _assert_config_error(path: Path, key: str, reason_words: tuple[str, ...]):
    with pytest.raises(ConfigError) as info:
        load_config(path)
    err = info.value
    message = str(err)
    assert str(path) in message
    assert err.path == str(path)
    assert key in message
    assert err.key == key
    for word in reason_words:
        assert word.lower() in message.lower(), (word, message)
    assert err.reason and err.reason in message
    return err


def test_malformed_toml(tmp_path):
    path = write_config(tmp_path, TOML_TEXT.replace("rate_hz = 100.0", "rate_hz = = 100.0", 1))
    _assert_config_error(path, "-", ("malformed",))


def test_tension_limits_out_of_order(tmp_path):
    text = replace_once(TOML_TEXT, "min_n = 20.0", "min_n = 2500.0")
    path = write_config(tmp_path, text)
    _assert_config_error(path, "tension.max_n", ("out of order",))


def test_missing_rate(tmp_path):
    text = re.sub(r"(?m)^rate_hz = .*\n", "", TOML_TEXT)
    assert "rate_hz" not in text
    path = write_config(tmp_path, text)
    _assert_config_error(path, "control.rate_hz", ("missing",))


def test_rate_too_high(tmp_path):
    text = replace_once(TOML_TEXT, "rate_hz = 100.0", "rate_hz = 5000.0")
    path = write_config(tmp_path, text)
    _assert_config_error(path, "control.rate_hz", ("1..1000", "5000"))


def test_rate_in_range_accepted(tmp_path):
    text = replace_once(TOML_TEXT, "rate_hz = 100.0", "rate_hz = 1000.0")
    cfg = load_config(write_config(tmp_path, text))
    assert cfg.control.rate_hz == 1000.0


def left_anchor_line(cable: int) -> str:
    """The line of ``cable``'s anchor in the left platform's table."""
    block = TOML_TEXT[TOML_TEXT.index("[platform.left]"):]
    block = block[block.index("anchors = ["):]
    return next(line for line in block.splitlines() if line.endswith(f"# cable {cable}"))


def test_anchors_wrong_shape(tmp_path):
    # Drop cable 8's anchor row of the left platform: a (7, 3) array.
    text = replace_once(TOML_TEXT, left_anchor_line(8) + "\n", "")
    path = write_config(tmp_path, text)
    _assert_config_error(path, "platform.left.anchors", ("shape", "(8, 3)", "(7, 3)"))


def test_anchors_not_numbers(tmp_path):
    line = left_anchor_line(1)
    text = replace_once(TOML_TEXT, line,
                        line[:line.index("[") + 1] + '"a", ' + line[line.index(",") + 1:])
    path = write_config(tmp_path, text)
    _assert_config_error(path, "platform.left.anchors", ("number",))


def test_missing_dbc_file(tmp_path):
    """Neither beside the config nor one of the package's DBCs (those it finds: tests/test_config_show.py)."""
    path = write_config(tmp_path, replace_once(TOML_TEXT, 'dbc = "cdli.dbc"', 'dbc = "lab.dbc"'), with_dbc=False)
    _assert_config_error(path, "bus.dbc", ("not found",))


def test_missing_config_file(tmp_path):
    path = tmp_path / "nope.toml"
    _assert_config_error(path, "-", ("not found",))


def test_missing_dkp_integer_key_names_key(tmp_path):
    text = re.sub(r"(?m)^max_iterations = .*\n", "", TOML_TEXT)
    path = write_config(tmp_path, text)
    _assert_config_error(path, "dkp.max_iterations", ())


def test_with_rate_checks_range(config):
    assert config.with_rate(500.0).control.rate_hz == 500.0
    with pytest.raises(ConfigError, match=r"control\.rate_hz"):
        config.with_rate(5000.0)


def test_rate_not_dividing_physics_step_rejected(tmp_path):
    text = replace_once(TOML_TEXT, "rate_hz = 100.0", "rate_hz = 300.0")
    path = write_config(tmp_path, text)
    _assert_config_error(path, "firmware.physics_dt_s", ("divide",))


def test_with_rate_applies_the_same_checks_as_the_file(config):
    with pytest.raises(ConfigError, match=r"physics_dt_s"):
        config.with_rate(300.0)


# -------------------------------------------------------------------- codec


def test_every_message_round_trips(codec):
    rng = np.random.default_rng(200)
    assert len(codec.db.messages) >= len(REQUIRED_MESSAGES)
    for message in codec.db.messages:
        mc = codec[message.name]
        assert codec.by_id(message.frame_id) is mc
        for k, which in enumerate(["min", "max", "rand", "rand", "rand"]):
            values = signal_values(message, rng, which)
            data = mc.encode(values, alive=k) if mc.protected else mc.encode(values)
            assert len(data) == message.length
            decoded = mc.decode(data)
            for sig in message.signals:
                if sig.name in values:
                    assert abs(decoded[sig.name] - values[sig.name]) <= sig.scale / 2 + 1e-12, (
                        message.name, sig.name, values[sig.name], decoded[sig.name])
            if mc.protected:
                assert mc.alive(decoded) == alive_for(k)
                assert decoded[f"{message.name}_CRC"] == data[0]


def test_protected_frames_carry_profile1_crc(codec):
    """The CRC byte equals an independently computed Profile 1 CRC, and the
    alive counter is the low nibble of byte 1."""
    rng = np.random.default_rng(201)
    for message in codec.db.messages:
        mc = codec[message.name]
        if not mc.protected:
            continue
        for alive in (0, 5, 14):
            data = mc.encode(signal_values(message, rng, "rand"), alive=alive)
            assert data[0] == profile1_crc(message.frame_id, data)
            assert data[1] & 0x0F == alive


def test_single_bit_flips_are_rejected(codec):
    rng = np.random.default_rng(202)
    checked = 0
    for message in codec.db.messages:
        mc = codec[message.name]
        if not mc.protected:
            continue
        data = mc.encode(signal_values(message, rng, "rand"), alive=int(rng.integers(15)))
        mc.decode(data)  # intact frame accepted
        for bit in range(8 * len(data)):
            corrupted = bytearray(data)
            corrupted[bit // 8] ^= 1 << (bit % 8)
            with pytest.raises(E2EError):
                mc.decode(bytes(corrupted))
            checked += 1
    assert checked > 1000


def test_wrong_length_rejected(codec):
    mc = codec["SETPOINT_L1"]
    data = mc.encode({"SETPOINT_L1_Tension": 100.0}, alive=1)
    with pytest.raises(E2EError):
        mc.decode(data[:-1])
    with pytest.raises(E2EError):
        mc.decode(data + b"\x00")


def test_masquerading_frame_is_rejected(codec):
    """A SETPOINT_L1 payload received as SETPOINT_L2 fails (the data ID is the
    frame ID), for every alive value and several tensions."""
    l1, l2 = codec["SETPOINT_L1"], codec["SETPOINT_L2"]
    assert l1.frame_id != l2.frame_id
    for alive in range(15):
        for tension in (0.0, 150.0, 1999.95, 3276.75):
            data = l1.encode({"SETPOINT_L1_Tension": tension}, alive=alive)
            assert l1.decode(data)["SETPOINT_L1_Tension"] == pytest.approx(tension, abs=0.025)
            with pytest.raises(E2EError):
                l2.decode(data)


def _cross_decodes(codec):
    """Pairs (sender, receiver) of same-length protected messages where the
    receiver accepts the sender's frame, with the independent prediction."""
    rng = np.random.default_rng(203)
    protected = [codec[m.name] for m in codec.db.messages if codec[m.name].protected]
    accepted, predicted = set(), set()
    for a in protected:
        data = a.encode(signal_values(a.message, rng, "rand"), alive=3)
        for b in protected:
            if b is a or b.message.length != a.message.length:
                continue
            try:
                b.decode(data)
                accepted.add((a.name, b.name))
            except E2EError:
                pass
            if profile1_crc(b.frame_id, data) == data[0]:
                predicted.add((a.name, b.name))
    return accepted, predicted


def test_masquerading_detection_matches_profile1_crc(codec):
    """A frame is accepted under another frame ID exactly when the Profile 1
    CRC of the other data ID happens to be the same (CRC-8 is linear, so this
    depends on the two IDs and the length only)."""
    accepted, predicted = _cross_decodes(codec)
    assert accepted == predicted
    # Almost every pair is told apart.
    assert len(accepted) <= 4


def test_no_two_protected_frames_share_their_crc(codec):
    accepted, _ = _cross_decodes(codec)
    assert accepted == set()


def test_alive_counter_round_trip(codec):
    mc = codec["SYNC"]
    assert ALIVE_MODULO == 15
    for count in range(40):
        data = mc.encode({"SYNC_Cycle": count}, alive=count)
        decoded = mc.decode(data)
        assert mc.alive(decoded) == count % 15
        assert decoded["SYNC_Cycle"] == count
    for a in range(15):
        assert alive_for(a) == a
        decoded = mc.decode(mc.encode({"SYNC_Cycle": 7}, alive=a))
        assert mc.alive(decoded) == a
    assert alive_for(15) == 0


def test_crc8_check_value():
    assert e2e.crc.calculate_crc8(b"123456789") == 0x4B
    assert crc8_sae_j1850(b"123456789") == 0x4B


def test_encode_is_range_checked(codec):
    mc = codec["SETPOINT_L1"]
    with pytest.raises(cantools.database.errors.EncodeError):
        mc.encode({"SETPOINT_L1_Tension": 4000.0}, alive=0)


# ---------------------------------------------------------------- DBC checks


def test_dbc_missing_required_message(tmp_path):
    block = re.search(r"BO_ 144 SYNC:.*?\n\n", DBC_TEXT, flags=re.S)
    assert block is not None
    text = DBC_TEXT.replace(block.group(0), "")
    # Drop the attributes and comments that refer to frame 144 (0x090) too.
    text = "\n".join(line for line in text.splitlines() if not re.search(r"\b(BO_|SG_) 144 ", line)) + "\n"
    path = tmp_path / "cdli.dbc"
    path.write_text(text)
    with pytest.raises(DbcError) as info:
        FrameCodec(path)
    message = str(info.value)
    assert str(path) in message
    assert "SYNC" in message
    assert "missing" in message


def test_dbc_required_nonexistent_message():
    with pytest.raises(DbcError) as info:
        FrameCodec(DEFAULT_DBC, required=list(REQUIRED_MESSAGES) + ["NO_SUCH_MSG"])
    assert str(DEFAULT_DBC) in str(info.value)
    assert "NO_SUCH_MSG" in str(info.value)


def test_dbc_missing_file(tmp_path):
    with pytest.raises(DbcError) as info:
        FrameCodec(tmp_path / "absent.dbc")
    assert "absent.dbc" in str(info.value)


def test_dbc_bad_e2e_layout(tmp_path):
    text = DBC_TEXT.replace(
        " SG_ SYNC_Alive : 8|4@1+ (1,0) [0|14]", " SG_ SYNC_Alive : 12|4@1+ (1,0) [0|14]", 1
    )
    assert text != DBC_TEXT
    path = tmp_path / "cdli.dbc"
    path.write_text(text)
    with pytest.raises(DbcError) as info:
        FrameCodec(path)
    assert "SYNC" in str(info.value) and str(path) in str(info.value)


def test_unknown_message_lookup(codec):
    with pytest.raises(DbcError):
        codec["NO_SUCH_MSG"]
    assert codec.get("NO_SUCH_MSG") is None
    assert codec.by_id(0x7FF) is None


def test_every_message_has_cycle_time_and_safety_messages_are_protected(codec):
    db = cantools.database.load_file(str(DEFAULT_DBC))
    names = {m.name for m in db.messages}
    for name in REQUIRED_MESSAGES:
        assert name in names
    safety = 0
    for m in db.messages:
        assert m.cycle_time is not None and m.cycle_time > 0, m.name
        if SAFETY_PATTERN.match(m.name):
            safety += 1
            assert codec[m.name].protected, m.name
            sigs = {s.name: s for s in m.signals}
            crc, alive = sigs[f"{m.name}_CRC"], sigs[f"{m.name}_Alive"]
            assert (crc.start, crc.length, alive.start, alive.length) == (0, 8, 8, 4)
            assert alive.maximum == 14
    # 1 brake + 1 sync + 16 setpoints + 16 feedbacks + 4 FTS + 19 heartbeats.
    assert safety == 1 + 1 + 16 + 16 + 4 + 19
    # Control-cycle frames run at the 100 Hz control rate.
    for m in db.messages:
        if m.name.startswith(("SETPOINT_", "WINCH_", "FTS_", "SYNC", "BRAKE_CMD")):
            assert m.cycle_time == 10, m.name


def test_brake_inverse_is_not_protected(codec):
    assert not codec["BRAKE_CMD_INV"].protected
    assert codec["BRAKE_CMD"].protected


# ------------------------------------------- fast path against plain cantools

# Layouts the stack's DBCs do not use: offsets, integer scales, scaled value
# tables (one with a float scale, which cantools decodes to ints), 64 bits
# (beyond a float's integers), a range wider than the signal's bits,
# big-endian and float signals.
ODD_DBC = """VERSION ""

BS_:

BU_: CTRL

BO_ 32 WIDE_RANGE: 2 CTRL
 SG_ WIDE_RANGE_Value : 0|8@1+ (1,0) [0|300] "" Vector__XXX

BO_ 33 MOTOROLA: 4 CTRL
 SG_ MOTOROLA_Value : 7|16@0- (0.5,1) [-1000|1000] "" Vector__XXX

BO_ 34 FLOATING: 4 CTRL
 SG_ FLOATING_Value : 0|32@1- (1,0) [-1e6|1e6] "" Vector__XXX

BO_ 35 SCALED: 8 CTRL
 SG_ SCALED_Temp : 0|12@1- (0.25,-40) [-500|470] "" Vector__XXX
 SG_ SCALED_Count : 12|16@1+ (2,10) [10|131080] "" Vector__XXX
 SG_ SCALED_Mode : 28|8@1+ (2,0) [0|100] "" Vector__XXX
 SG_ SCALED_Level : 36|8@1+ (0.5,0) [0|100] "" Vector__XXX

BO_ 36 BIG: 8 CTRL
 SG_ BIG_Value : 0|64@1+ (1,0) [0|18446744073709551615] "" Vector__XXX

BO_ 37 FLOAT_SCALE: 1 CTRL
 SG_ FLOAT_SCALE_Mode : 0|8@1+ (2.0,0.0) [0|500] "" Vector__XXX

VAL_ 35 SCALED_Mode 0 "OFF" 3 "ON" ;
VAL_ 37 FLOAT_SCALE_Mode 0 "OFF" 3 "ON" ;
VAL_ 35 SCALED_Level 1 "LOW" 200 "HIGH" ;
SIG_VALTYPE_ 34 FLOATING_Value : 1;
"""
DBC_CODECS = [FrameCodec(DEFAULT_DBC), FrameCodec(CONFIG_DIR / "cdli_fd.dbc", required=())]
ODD_CODECS = [MessageCodec(m, protected=False) for m in cantools.database.load_string(ODD_DBC, strict=True).messages]
MESSAGES = [c[m.name] for c in DBC_CODECS for m in c.db.messages] + ODD_CODECS


def test_odd_layouts_take_both_paths():
    fast = {mc.name for mc in ODD_CODECS if mc.compiled}
    assert fast == {"WIDE_RANGE", "SCALED", "BIG", "FLOAT_SCALE"}


def cantools_encode(mc, values: dict, alive: int) -> bytes:
    """The reference: cantools strict encode, then Profile 1 protection."""
    if mc.protected:
        values = {**values, f"{mc.name}_Alive": alive_for(alive), f"{mc.name}_CRC": 0}
    data = bytearray(mc.message.encode(values, strict=True))
    if mc.protected:
        e2e.p01.e2e_p01_protect(data, mc.frame_id, increment_counter=False)
    return bytes(data)


def outcome(encode, *args):
    """The bytes, or the error as (type, message)."""
    try:
        return encode(*args)
    except Exception as exc:  # noqa: BLE001 - compared with the reference's
        return type(exc), str(exc)


def payload_signals(message):
    return [s for s in message.signals if s.name not in (f"{message.name}_CRC", f"{message.name}_Alive")]


def in_range_value(sig):
    """Physical values within the DBC's range: grid points (as int where the
    grid is integral), arbitrary floats in [min, max], the bounds and a little
    beyond them (cantools allows a millionth of the scale), value table names."""
    lo, hi = sig.minimum, sig.maximum
    slack = abs(sig.scale) * 1e-6
    raw_lo, raw_hi = round((lo - sig.offset) / sig.scale), round((hi - sig.offset) / sig.scale)
    grid = st.integers(raw_lo, raw_hi).map(lambda r: r * sig.scale + sig.offset)
    if float(sig.scale).is_integer() and float(sig.offset).is_integer():
        grid = st.one_of(grid, grid.map(int))
    grid = grid.filter(lambda v: lo <= v <= hi)
    values = st.one_of(grid, st.floats(float(lo), float(hi)), st.sampled_from([lo, hi, lo - slack / 2, hi + slack / 2]))
    if sig.choices:
        values = st.one_of(values, st.sampled_from([str(c) for c in sig.choices.values()]))
    return values


@st.composite
def message_values(draw):
    mc = draw(st.sampled_from(MESSAGES))
    values = {s.name: draw(in_range_value(s)) for s in payload_signals(mc.message)}
    return mc, values, draw(st.integers(0, 100))


def assert_same_values(got: dict, expected: dict):
    """Same keys in the same order, same values (NaN as NaN) of the same types."""
    assert list(got) == list(expected)
    for key, value in expected.items():
        same = got[key] == value or (value != value and got[key] != got[key])
        assert same and type(got[key]) is type(value), (key, got[key], value)


@settings(max_examples=800, deadline=None)
@given(message_values())
def test_fast_encode_is_cantools_strict(case):
    """Byte for byte what cantools strict encodes (and E2E protects), for every
    message of the DBCs; and decoded back to what cantools decodes."""
    mc, values, alive = case
    data = outcome(mc.encode, values, alive)
    assert data == outcome(cantools_encode, mc, values, alive)
    if mc not in ODD_CODECS:
        assert isinstance(data, bytes)
    if isinstance(data, bytes):
        assert_same_values(mc.decode(data), mc.message.decode(data, decode_choices=False))
        if mc.protected:
            assert mc.alive(mc.decode(data)) == alive_for(alive)


@settings(max_examples=800, deadline=None)
@given(st.sampled_from(MESSAGES), st.data())
def test_fast_decode_is_cantools_decode(mc, data):
    """Any payload (every raw value, in the DBC's range or not) decodes to what
    cantools decodes; a protected one once its CRC is right."""
    frame = bytearray(data.draw(st.binary(min_size=mc.message.length, max_size=mc.message.length)))
    if mc.protected:
        frame[1] = frame[1] & 0xF0 | (frame[1] & 0x0F) % ALIVE_MODULO  # 15 is no alive counter
        e2e.p01.e2e_p01_protect(frame, mc.frame_id, increment_counter=False)
    expected = mc.message.decode(bytes(frame), decode_choices=False)
    assert_same_values(mc.decode(bytes(frame)), expected)
    assert_same_values(mc.decode(frame), expected)


def out_of_range_value(sig):
    slack = abs(sig.scale) * 1e-6
    return st.one_of(
        st.floats(sig.maximum + 2 * slack, sig.maximum + 1e6 * abs(sig.scale)),
        st.floats(sig.minimum - 1e6 * abs(sig.scale), sig.minimum - 2 * slack),
        st.sampled_from([sig.maximum + 2 * slack, sig.minimum - 2 * slack, math.inf, -math.inf]),
        st.integers(int(sig.maximum) + 1, int(sig.maximum) + 1000),
    )


@settings(max_examples=400, deadline=None)
@given(message_values(), st.data())
def test_fast_encode_refuses_what_cantools_refuses(case, data):
    """Out of range, NaN, missing or extra signals: the same error as cantools
    strict, an EncodeError naming message, signal and value where a finite
    value is out of range (and no value table entry, which cantools lets pass)."""
    mc, values, alive = case
    sigs = payload_signals(mc.message)
    bad = dict(values)
    how = data.draw(st.sampled_from(["range", "nan", "missing", "extra"]))
    if how in ("range", "nan"):
        sig = data.draw(st.sampled_from(sigs))
        bad[sig.name] = math.nan if how == "nan" else data.draw(out_of_range_value(sig))
    elif how == "missing":
        del bad[data.draw(st.sampled_from(sorted(bad)))]
    else:
        bad[f"{mc.name}_Typo"] = 1.0
    expected = outcome(cantools_encode, mc, bad, alive)
    assert outcome(mc.encode, bad, alive) == expected
    if mc in ODD_CODECS:
        return  # cantools' own quirks there (bit overflow, NaN floats): compared above
    if how == "range" and math.isfinite(bad[sig.name]) and not sig.choices:  # cantools cannot round an infinity
        assert expected[0] is cantools.database.errors.EncodeError
        assert mc.name in expected[1] and sig.name in expected[1] and str(bad[sig.name]) in expected[1]
    elif how != "range":
        assert isinstance(expected, tuple)


def test_encode_accepts_what_cantools_accepts_beyond_the_fast_path(codec):
    """Choice names, numpy scalars and a float alive counter go the cantools way."""
    brake = codec["BRAKE_CMD"]
    for values, alive in (({"BRAKE_CMD_Engage": "ENGAGE", "BRAKE_CMD_Reason": 3}, 2),
                          ({"BRAKE_CMD_Engage": np.float64(1.0), "BRAKE_CMD_Reason": True}, 2),
                          ({"BRAKE_CMD_Engage": 1, "BRAKE_CMD_Reason": 3}, 2.0)):
        assert brake.encode(values, alive) == cantools_encode(brake, values, alive)


def test_integers_beyond_a_float_stay_exact():
    big = next(mc for mc in ODD_CODECS if mc.name == "BIG")
    for value in (2**53 + 1, 2**64 - 1):
        data = big.encode({"BIG_Value": value})
        assert data == cantools_encode(big, {"BIG_Value": value}, 0)
        assert big.decode(data) == {"BIG_Value": value}


# ------------------------------------ whole sets of messages against cantools


def block_of(codecs: list[MessageCodec]) -> tuple[FrameBlock, list[dict[str, int]]]:
    """A block of ``codecs``, their payload signals at consecutive places."""
    indices, n = [], 0
    for mc in codecs:
        indices.append({s.name: n + i for i, s in enumerate(payload_signals(mc.message))})
        n += len(indices[-1])
    return FrameBlock(codecs, indices), indices


BLOCKS = {str(c.path.name): block_of([c[m.name] for m in c.db.messages]) for c in DBC_CODECS}
ODD_BLOCK = block_of([mc for mc in ODD_CODECS if mc.name in ("WIDE_RANGE", "SCALED", "FLOAT_SCALE")])
UNCOMPILED_BLOCK = block_of([mc for mc in ODD_CODECS if mc.name in ("SCALED", "BIG", "MOTOROLA")])
ALL_BLOCKS = [*BLOCKS.values(), ODD_BLOCK, UNCOMPILED_BLOCK]


def test_the_blocks_of_the_stacks_dbcs_are_compiled():
    assert all(block.compiled for block, _ in BLOCKS.values()) and ODD_BLOCK[0].compiled
    assert not UNCOMPILED_BLOCK[0].compiled  # beyond a float's integers, big-endian: each message by its codec


def random_in_range(sig, rng: random.Random) -> float:
    """As :func:`in_range_value` (without value table names), drawn by a seeded
    generator: a block has too many signals to draw each through hypothesis."""
    lo, hi = float(sig.minimum), float(sig.maximum)
    slack = abs(sig.scale) * 1e-6
    kind = rng.randrange(4)
    if kind == 0:  # a grid point
        raw = rng.randint(round((lo - sig.offset) / sig.scale), round((hi - sig.offset) / sig.scale))
        return float(min(max(raw * sig.scale + sig.offset, lo), hi))
    if kind == 1:
        return rng.uniform(lo, hi)
    return rng.choice([lo, hi, lo - slack / 2, hi + slack / 2])


@st.composite
def block_values(draw):
    block, indices = draw(st.sampled_from(ALL_BLOCKS))
    rng = random.Random(draw(st.integers(0, 2**32 - 1)))
    values = np.zeros(block.size)
    for mc, index in zip(block.codecs, indices):
        for sig in payload_signals(mc.message):
            values[index[sig.name]] = random_in_range(sig, rng)
    return block, indices, values, np.array([rng.randint(-20, 100) for _ in block.codecs], np.int64)


def values_of(mc: MessageCodec, index: dict[str, int], values: np.ndarray) -> dict[str, float]:
    return {name: float(values[i]) for name, i in index.items()}


def assert_block_encodes_as_cantools(block, indices, values, alive):
    """Each message's frame as cantools strict encodes it (and E2E protects it);
    where cantools refuses one, the block raises the error of the first it refuses."""
    expected = [outcome(cantools_encode, mc, values_of(mc, index, values), counter)
                for mc, index, counter in zip(block.codecs, indices, alive.tolist())]
    refused = [e for e in expected if isinstance(e, tuple)]
    frames = outcome(block.encode, values, alive)
    if refused:
        assert frames == refused[0]
    else:
        assert [bytes(f) for f in frames] == expected


@settings(max_examples=100, deadline=None)
@given(block_values())
def test_block_encode_is_cantools_strict(case):
    """Every message of a block, encoded in one call from values within their
    DBC range (for some, beyond their bits: cantools refuses those)."""
    assert_block_encodes_as_cantools(*case)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(ALL_BLOCKS), st.data())
def test_block_decode_is_cantools_decode(case, data):
    """Any payloads of a block's messages, in any order and repeated, decode in
    one call to what cantools decodes from the last frame of each message; the
    signals of messages without a frame keep their values."""
    block, indices = case
    rows = data.draw(st.lists(st.integers(0, len(block.codecs) - 1), max_size=3 * len(block.codecs)))
    frames = []
    for m in rows:
        mc = block.codecs[m]
        frame = bytearray(data.draw(st.binary(min_size=mc.length, max_size=mc.length)))
        if mc.protected:
            frame[1] = frame[1] & 0xF0 | (frame[1] & 0x0F) % ALIVE_MODULO
            e2e.p01.e2e_p01_protect(frame, mc.frame_id, increment_counter=False)
        frames.append(bytes(frame))
    values = np.full(block.size, -7.5)  # what was there before
    block.decode_into(rows, frames, values)
    expected = np.full(block.size, -7.5)
    for m, frame in zip(rows, frames):
        decoded = block.codecs[m].message.decode(frame, decode_choices=False)
        for name, i in indices[m].items():
            expected[i] = decoded[name]
    np.testing.assert_array_equal(values, expected)


@settings(max_examples=100, deadline=None)
@given(block_values(), st.data())
def test_block_encode_beyond_the_range_is_cantools_strict(case, data):
    """A value out of range or NaN in any message of a block: cantools' error
    for that message (or its bytes, where a value table lets a number pass)."""
    block, indices, values, alive = case
    m = data.draw(st.integers(0, len(block.codecs) - 1))
    sig = data.draw(st.sampled_from(payload_signals(block.codecs[m].message)))
    values[indices[m][sig.name]] = data.draw(st.one_of(out_of_range_value(sig).map(float), st.just(math.nan)))
    assert_block_encodes_as_cantools(block, indices, values, alive)


def test_a_block_needs_a_place_for_every_payload_signal(codec):
    fb = codec["WINCH_L1_FB"]
    with pytest.raises(ValueError, match="WINCH_L1_FB_Tension"):
        FrameBlock([fb], [{"WINCH_L1_FB_CableLength": 0, "WINCH_L1_FB_BrakeEngaged": 1, "WINCH_L1_FB_Fault": 2}])
    with pytest.raises(ValueError, match="no signal WINCH_L2_FB_Tension"):
        FrameBlock([fb], [{"WINCH_L2_FB_Tension": 0}])

"""The wire binding: one reading of the DBC, whatever messages pack the signals,
shared by the controller's RigIO and the simulated firmware."""

from __future__ import annotations

import dataclasses
import re
import time

import can
import numpy as np
import pytest

from cdli_hil.config import DEFAULT_CONFIG, FD_CONFIG, load_config
from cdli_hil.drivers.binding import DbcBinding, Quantity
from cdli_hil.drivers.bus import CanPort
from cdli_hil.drivers.codec import DbcError, FrameCodec, alive_for
from cdli_hil.drivers.nodes import RigIO
from cdli_hil.harness.simulate import simulate
from firmware_sim.node import FirmwareNodes

CONFIG = load_config(DEFAULT_CONFIG)
PACKED_CONFIG = load_config(FD_CONFIG)  # the same rig on CAN FD
CLASSIC = DEFAULT_CONFIG.parent / "cdli.dbc"
FD = DEFAULT_CONFIG.parent / "cdli_fd.dbc"
HEARTBEATS = (Quantity.WINCH_STATE, Quantity.SENSOR_STATE)


def _bind(path) -> DbcBinding:
    """``path`` bound against the rig's config: its CAN FD one for a DBC of FD frames."""
    codec = FrameCodec(path)
    return DbcBinding.build(codec, PACKED_CONFIG if any(m.is_fd for m in codec.db.messages) else CONFIG)


def _written(tmp_path, text: str, name: str = "edited.dbc"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _without_signal(text: str, signal: str) -> str:
    """The DBC text without ``signal``, its comment and value names."""
    out = re.sub(rf"^( SG_ {signal} :|CM_ SG_ \d+ {signal} |VAL_ \d+ {signal} ).*\n", "", text, flags=re.MULTILINE)
    assert out != text
    return out


def _without_message(text: str, name: str) -> str:
    """The DBC text without message ``name``: its block, and every line naming its ID."""
    block = re.search(rf"^BO_ (\d+) {name}:.*?\n\n", text, flags=re.MULTILINE | re.DOTALL)
    frame_id = block.group(1)
    return "\n".join(line for line in text.replace(block.group(0), "").splitlines()
                     if not re.search(rf"\b(BO_|SG_) {frame_id} ", line)) + "\n"


def _with_cycle_time(text: str, name: str, ms: int) -> str:
    frame_id = re.search(rf"^BO_ (\d+) {name}:", text, flags=re.MULTILINE).group(1)
    out = re.sub(rf'^BA_ "GenMsgCycleTime" BO_ {frame_id} \d+;', f'BA_ "GenMsgCycleTime" BO_ {frame_id} {ms};',
                 text, flags=re.MULTILINE)
    assert out != text
    return out


def _slots(binding: DbcBinding) -> dict:
    """(quantity, platform, index) -> (message, signal) over every platform message."""
    messages = (*binding.setpoints, *binding.answers, *binding.truth, *binding.heartbeats)
    return {(s.quantity, s.platform, s.index): (m.name, s.signal) for m in messages for s in m.slots}


class _Capture:
    """A bus that keeps what is sent (the tests drive the nodes by hand)."""

    channel = "capture"

    def __init__(self):
        self.sent = []

    def send(self, msg, timeout=None):
        self.sent.append(msg)

    def set_filters(self, filters):
        pass


def _frames(bus: _Capture, codec: FrameCodec, name: str) -> list[dict]:
    message = codec[name]
    return [message.decode(bytes(m.data)) for m in bus.sent if m.arbitration_id == message.frame_id]


# -- the topology ------------------------------------------------------------------


def test_both_dbcs_bind_two_platforms_of_eight_cables_with_the_same_signals():
    classic, fd = _bind(CLASSIC), _bind(FD)
    for b in (classic, fd):
        assert (b.sides, b.cables) == (("L", "R"), 8)
        assert b.winches[1][2] == "WINCH_R3" and b.sensors == ("FTS_L", "FTS_R")
        assert b.heartbeat_period_s == pytest.approx(0.1)
        assert b.control.sync_modulus == 1 << 16 and b.control.brake_mask == 0xFFFFFFFF
        low, high = b.limits(Quantity.TENSION)
        assert low.shape == (2, 8) and np.all(low == 0.0) and np.all(high == 3276.75)
    slots = _slots(classic)
    # Per platform: 8 setpoints, 4 x 8 feedback, 6 wrench axes + 2 flags, 6 true pose axes, 5 contact fields,
    # 8 foot fields, 8 + 1 states.
    assert len(slots) == 2 * (8 + 32 + 8 + 6 + 5 + 8 + 9)
    # The same signal carries the same thing in both; only the messages holding them differ.
    assert {key: signal for key, (_, signal) in slots.items()} == \
        {key: signal for key, (_, signal) in _slots(fd).items()}
    for key, per_winch, packed in [
        ((Quantity.SETPOINT, 1, 2), "SETPOINT_R3", "SETPOINT_R"),
        ((Quantity.TENSION, 0, 7), "WINCH_L8_FB", "WINCH_L_FB"),
        ((Quantity.WRENCH, 1, 5), "FTS_R_TORQUE", "FTS_R"),
        ((Quantity.TORQUE_SATURATED, 0, 0), "FTS_L_TORQUE", "FTS_L"),
        ((Quantity.TRUTH, 1, 3), "SIM_TRUTH_R_ROT", "SIM_TRUTH"),
        ((Quantity.CONTACT, 0, 4), "SIM_CONTACT_L", "SIM_TRUTH"),
        ((Quantity.FOOT, 0, 7), "SIM_FOOT_L_STATE", "SIM_FOOT"),
        ((Quantity.FOOT, 1, 2), "SIM_FOOT_R_POS", "SIM_FOOT"),
        ((Quantity.WINCH_STATE, 0, 4), "HB_WINCH_L5", "HB_WINCH_L"),
    ]:
        assert (slots[key][0], _slots(fd)[key][0]) == (per_winch, packed), key
    assert slots[(Quantity.WRENCH, 1, 5)][1] == "FTS_R_TORQUE_Mz"
    assert slots[(Quantity.LENGTH, 1, 0)][1] == "WINCH_R1_FB_CableLength"
    # One message per winch, or per platform; the rig's nodes are the heartbeats' senders.
    assert [len(b.setpoints) for b in (classic, fd)] == [16, 2]
    assert [m.name for m in fd.answers] == ["WINCH_L_FB", "WINCH_R_FB", "FTS_L", "FTS_R"]
    assert len(fd.answers[0].slots) == 32
    assert classic.nodes[:9] == tuple(f"WINCH_L{i}" for i in range(1, 9)) + ("FTS_L",)
    assert fd.nodes == ("WINCH_L", "FTS_L", "WINCH_R", "FTS_R")
    assert classic.control.node == fd.control.node == "CTRL"


def test_slot_cells_place_values_in_flattened_platform_arrays():
    b = _bind(FD)
    values = np.arange(16.0).reshape(2, 8)
    filled = b.setpoints[1].fill({Quantity.SETPOINT: values.ravel().tolist()})
    assert filled == {f"SETPOINT_R{i}_Tension": values[1, i - 1] for i in range(1, 9)}
    wrench = {s.signal: s.cell for s in b.wrench[1].slots}
    assert wrench["FTS_R_FORCE_Fx"] == 6 and wrench["FTS_R_TORQUE_Mz"] == 11 and wrench["FTS_R_FORCE_Saturated"] == 1


# -- refused DBCs ------------------------------------------------------------------------


@pytest.mark.parametrize("dbc, signal", [(CLASSIC, "WINCH_R5_FB_Fault"), (FD, "FTS_L_TORQUE_My"),
                                         (FD, "HB_WINCH_R8_State"), (CLASSIC, "SIM_TRUTH_L_ROT_Ry")])
def test_a_dbc_without_a_signal_is_refused_naming_it(tmp_path, dbc, signal):
    path = _written(tmp_path, _without_signal(dbc.read_text(), signal))
    with pytest.raises(DbcError) as info:
        _bind(path)
    message = str(info.value)
    assert str(path) in message and signal in message and "missing" in message and "\n" not in message


def test_a_dbc_without_a_message_is_refused_naming_what_it_carried(tmp_path):
    path = _written(tmp_path, _without_message(CLASSIC.read_text(), "SETPOINT_R8"))
    with pytest.raises(DbcError, match=r"missing signal\(s\) the stack needs: SETPOINT_R8_Tension$") as info:
        _bind(path)
    assert str(path) in str(info.value)
    # A packed message takes many signals with it: the first named, the rest counted.
    path = _written(tmp_path, _without_message(FD.read_text(), "WINCH_R_FB"), "fd.dbc")
    with pytest.raises(DbcError, match=r"WINCH_R1_FB_CableLength, WINCH_R2_FB_CableLength, .* and 28 more"):
        _bind(path)
    # The controller's own messages are named outright.
    path = _written(tmp_path, _without_message(CLASSIC.read_text(), "BRAKE_CMD_INV"), "brake.dbc")
    with pytest.raises(DbcError, match="BRAKE_CMD_INV") as info:
        DbcBinding.build(FrameCodec(path, required=()))
    assert str(path) in str(info.value)


def test_a_platform_message_with_a_signal_the_stack_does_not_know_is_refused(tmp_path):
    """A spare signal in a setpoint frame: nothing would fill it, so the rig
    refuses the DBC when it opens (naming file and signal), not at the first setpoint."""
    tension = ' SG_ SETPOINT_L1_Tension : 16|16@1+ (0.05,0) [0|3276.75] "N" Vector__XXX\n'
    spare = ' SG_ SETPOINT_L1_Spare : 12|4@1+ (1,0) [0|15] "" Vector__XXX\n'
    path = _written(tmp_path, CLASSIC.read_text().replace(tension, tension + spare, 1))
    codec = FrameCodec(path)
    binding = DbcBinding.build(codec, CONFIG)  # the binding itself has all it needs
    with pytest.raises(DbcError, match="message SETPOINT_L1: signal SETPOINT_L1_Spare has no place") as info:
        RigIO(codec, CanPort(_Capture()), CONFIG.control.period_s, lockstep=True, binding=binding)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_a_stamped_message_without_an_alive_counter_is_refused(tmp_path):
    text = _without_signal(_without_signal(CLASSIC.read_text(), "WINCH_L2_FB_Alive"), "WINCH_L2_FB_CRC")
    with pytest.raises(DbcError, match="message WINCH_L2_FB lacks E2E protection"):
        _bind(_written(tmp_path, text))


def test_dbc_platforms_that_are_not_the_configs_are_refused(tmp_path):
    # The right platform's signals named X instead of R: a DBC of other platforms.
    path = _written(tmp_path, re.sub(r"(?<=_)R(?=[0-9_:\s])", "X", CLASSIC.read_text()))
    assert DbcBinding.build(FrameCodec(path)).sides == ("L", "X")
    with pytest.raises(DbcError) as info:
        _bind(path)
    message = str(info.value)
    assert "platforms L, X with 8 cables" in message and "right (R, 8 cables)" in message
    assert str(CONFIG.path) in message and str(path) in message


# -- periods and counters from the DBC ------------------------------------------------------


def _with_heartbeat_period(text: str, binding: DbcBinding, ms: int) -> str:
    for m in (binding.control.heartbeat, *binding.heartbeats):
        text = _with_cycle_time(text, m.name, ms)
    return text


def test_the_heartbeat_period_is_the_dbcs_in_both_programs(tmp_path):
    path = _written(tmp_path, _with_heartbeat_period(CLASSIC.read_text(), _bind(CLASSIC), 200))
    codec = FrameCodec(path)
    assert DbcBinding.build(codec).heartbeat_period_s == pytest.approx(0.2)
    # The controller's heartbeat: every 20 cycles at 100 Hz (every 10 on the default DBC).
    bus = _Capture()
    io = RigIO(codec, CanPort(bus), CONFIG.control.period_s, lockstep=True)
    for k in range(45):
        io.read(k, time.perf_counter())
    assert [frame["HB_CTRL_Alive"] for frame in _frames(bus, codec, "HB_CTRL")] == [0, 1, 2]
    # The nodes' heartbeats, on SYNC in lock-step.
    bus = _Capture()
    nodes = FirmwareNodes(dataclasses.replace(CONFIG, dbc_path=path), CanPort(bus))
    for k in range(45):
        nodes.handle(*_sync(codec, k))
    assert len(_frames(bus, codec, "HB_WINCH_R8")) == len(_frames(bus, codec, "HB_FTS_L")) == 3


def test_heartbeats_of_different_periods_are_refused(tmp_path):
    path = _written(tmp_path, _with_cycle_time(CLASSIC.read_text(), "HB_FTS_R", 250))
    with pytest.raises(DbcError, match=r"GenMsgCycleTime HB_FTS_R 250 ms where HB_CTRL has 100 ms"):
        _bind(path)


def _sync(codec: FrameCodec, counter: int, alive: int | None = None) -> tuple[int, bytes]:
    sync = codec["SYNC"]
    return sync.frame_id, sync.encode({"SYNC_Cycle": counter}, counter if alive is None else alive)


def test_sync_unwraps_across_the_16_bit_wrap():
    b = _bind(CLASSIC)
    assert [b.sync_counter(k) for k in (65535, 65536, 65537)] == [65535, 0, 1]
    assert b.unwrap_sync(0, 65535) == 65536 and b.unwrap_sync(1, 65535) == 65537
    assert b.unwrap_sync(2, 3 * 65536 + 65534) == 4 * 65536 + 2
    assert b.unwrap_sync(7, None) == 7 and b.unwrap_sync(65535, 65535) == 65535
    # The simulator counts on across the wrap: its answers are stamped for the unwrapped cycle.
    bus = _Capture()
    nodes = FirmwareNodes(CONFIG, CanPort(bus))
    codec = nodes.codec
    for k in (65534, 65535, 65536, 65537):
        nodes.handle(*_sync(codec, k % 65536, alive=k))
    assert (nodes.cycle, nodes.elapsed) == (65537, 65537)
    assert _frames(bus, codec, "WINCH_L1_FB")[-1]["WINCH_L1_FB_Alive"] == alive_for(65537)


def test_the_sync_counter_width_is_the_dbcs(tmp_path):
    text = CLASSIC.read_text().replace(" SG_ SYNC_Cycle : 16|16@1+ (1,0) [0|65535]", " SG_ SYNC_Cycle : 16|12@1+ (1,0) [0|4095]")
    path = _written(tmp_path, text)
    codec = FrameCodec(path)
    assert DbcBinding.build(codec).control.sync_modulus == 4096
    bus = _Capture()
    io = RigIO(codec, CanPort(bus), CONFIG.control.period_s, lockstep=True)
    io.read(5000, time.perf_counter())
    assert _frames(bus, codec, "SYNC")[0]["SYNC_Cycle"] == 5000 - 4096
    # A 12-bit counter wraps after 4095: the next cycle, not a restarted controller.
    nodes = FirmwareNodes(dataclasses.replace(CONFIG, dbc_path=path), CanPort(_Capture()))
    for k in (4094, 4095, 4096):
        nodes.handle(*_sync(codec, k % 4096, alive=k))
    assert nodes.cycle == 4096


def test_a_sync_counter_that_is_not_a_plain_counter_is_refused(tmp_path):
    text = CLASSIC.read_text().replace(" SG_ SYNC_Cycle : 16|16@1+ (1,0) [0|65535]",
                                       " SG_ SYNC_Cycle : 16|16@1+ (2,0) [0|131070]")
    with pytest.raises(DbcError, match="SYNC_Cycle must be a plain unsigned counter"):
        _bind(_written(tmp_path, text))


# -- the CAN FD packing, end to end ----------------------------------------------------------


def test_a_lockstep_trial_on_the_can_fd_dbc_is_the_classic_ones_bit_for_bit(tmp_path):
    """cdli_fd.dbc packs the same signals, at the same resolutions, into one
    frame per platform: the closed loop must not notice."""
    assert PACKED_CONFIG.dbc_path == FD  # the simulator reads config/cdli_fd.toml too, so it binds the FD DBC itself
    # cdli_fd.toml logs ieta_method's predictor alone: the classic run does the same, so that the DBC is all that differs
    alone = dataclasses.replace(CONFIG.interference, log_predictors=PACKED_CONFIG.interference.log_predictors)
    classic = simulate(dataclasses.replace(CONFIG, interference=alone).with_duration(1.0), tmp_path / "classic",
                       show_progress=False).summary
    packed = simulate(PACKED_CONFIG.with_duration(1.0), tmp_path / "fd", show_progress=False).summary
    assert packed["safety_state"] == "ok" and packed["frames_missing"] == packed["frames_rejected"] == 0
    assert packed["log_sha256"] == classic["log_sha256"]
    with can.LogReader(str(tmp_path / "fd" / "can.log")) as log:
        frames = list(log)
    assert {len(m.data) for m in frames} == {3, 4, 12, 16, 20, 48}  # SIM_TRUTH, with the contacts, is 48 too
    # As the DBC's VFrameFormat says, the frames over 8 bytes included; with the bit-rate
    # switch, as the data phase (5 Mbit/s) is faster than the arbitration (1 Mbit/s).
    assert all(m.is_fd and m.bitrate_switch for m in frames)

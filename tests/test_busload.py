"""The bus-load budget: worst-case frame lengths, the per-cycle rules, the limit."""

from __future__ import annotations

import itertools
import json
import shutil
from dataclasses import replace
from pathlib import Path

import cantools
import pytest

from cdli_hil.cli import main
from cdli_hil.config import DEFAULT_CONFIG, BusConfig, ConfigError, load_config
from cdli_hil.drivers.busload import (
    FD_LENGTHS,
    BusLoadError,
    FrameBits,
    check_bus_load,
    classic_frame_bits,
    fd_data_length,
    fd_frame_bits,
    load_schedule,
)
from cdli_hil.drivers.cia402 import load_cia402
from cdli_hil.drivers.codec import DbcError, FrameCodec

CONFIG_DIR = DEFAULT_CONFIG.parent
CLASSIC_DBC = CONFIG_DIR / "cdli.dbc"
FD_DBC = CONFIG_DIR / "cdli_fd.dbc"
CLASSIC_1M = BusConfig(bitrate=1_000_000, fd=False, data_bitrate=1_000_000, load_limit=0.70)
FD_1M_5M = BusConfig(bitrate=1_000_000, fd=True, data_bitrate=5_000_000, load_limit=0.70)


# ------------------------------------------------------------ frame lengths


def stuffed_length(bits: list[int]) -> int:
    """Length after ISO 11898-1 bit stuffing: a complement after 5 equal bits,
    the stuff bit itself starting the next run."""
    out, run, last = 0, 0, None
    for b in bits:
        out += 1
        run = run + 1 if b == last else 1
        last = b
        if run == 5:
            out += 1
            last, run = 1 - b, 1
    return out


@pytest.mark.parametrize("length", range(1, 15))
def test_worst_case_stuffing_is_one_bit_per_four_after_the_first(length):
    # Exhaustive over every bit string: the formulas' floor((L - 1) / 4).
    worst = max(stuffed_length(list(bits)) - length for bits in itertools.product((0, 1), repeat=length))
    assert worst == (length - 1) // 4


def test_classic_frames_by_hand():
    # Davis et al. 2007: g + 8n bits exposed to stuffing (g = 34: SOF 1, ID 11, RTR, IDE,
    # r0, DLC 4, CRC 15), floor((g + 8n - 1)/4) stuff bits, 13 more (CRC delimiter,
    # ACK slot and delimiter, EOF 7, intermission 3).
    assert classic_frame_bits(8) == 98 + 24 + 13 == 135  # also Linux's "Classic CAN SFF bitstuffing"
    assert classic_frame_bits(4) == 66 + 16 + 13 == 95
    assert classic_frame_bits(3) == 58 + 14 + 13 == 85
    assert classic_frame_bits(0) == 34 + 8 + 13 == 55
    assert classic_frame_bits(8, extended=True) == 118 + 29 + 13 == 160  # Linux's EFF figure
    with pytest.raises(ValueError):
        classic_frame_bits(9)


def test_fd_frames_by_hand():
    # 48 bytes, 11-bit ID. Nominal: SOF..BRS 17 bits + 3 stuff bits inside them
    # (after bits 5, 9, 13) + 13 (CRC delimiter .. intermission) = 33.
    # Data phase: ESI + DLC 5, data 384, dynamic stuff floor((22 + 384 - 1)/4) = 101
    # minus the 3 above = 98, stuff count 4 + CRC-21 + 7 fixed stuff bits = 32: 519.
    assert fd_frame_bits(48) == FrameBits(33, 5 + 384 + 98 + 32) == FrameBits(33, 519)
    assert fd_frame_bits(48).seconds(1e6, 5e6) == pytest.approx(33e-6 + 519 / 5e6)
    # Linux include/linux/can/length.h, "CAN-FD SFF/EFF bitstuffing" at 64 bytes.
    assert fd_frame_bits(64).total == 712
    assert fd_frame_bits(64, extended=True).total == 736
    # 8 bytes: 22 + 64 = 86 dynamic bits, 21 stuff, CRC-17 field 4 + 17 + 6, tail 13.
    assert fd_frame_bits(8).total == 86 + 21 + 27 + 13 == 147
    # CRC-21 from 20 bytes: 32 more data bits, 8 more stuff bits, 4 more CRC bits, 1 fixed stuff bit.
    assert fd_frame_bits(20).total - fd_frame_bits(16).total == 32 + 8 + 4 + 1


def test_fd_lengths_pad_to_the_next_dlc():
    assert [fd_data_length(n) for n in (0, 8, 9, 13, 17, 25, 33, 49, 64)] == [0, 8, 12, 16, 20, 32, 48, 64, 64]
    assert fd_frame_bits(9) == fd_frame_bits(12)
    with pytest.raises(ValueError):
        fd_data_length(65)


def test_frames_grow_with_their_payload():
    classic = [classic_frame_bits(n) for n in range(9)]
    assert all(b > a for a, b in zip(classic, classic[1:]))
    fd = [fd_frame_bits(n) for n in FD_LENGTHS]
    assert all(b.total > a.total for a, b in zip(fd, fd[1:]))
    assert all(f.nominal == 33 for f in fd)  # only the data phase grows
    assert all(classic_frame_bits(n, True) > classic_frame_bits(n) for n in range(9))


# ------------------------------------------------------------ the default DBC


def test_default_dbc_load_is_the_sum_of_bits_times_rate(config):
    schedule = load_schedule(CLASSIC_DBC, CLASSIC_1M)
    for rate in (100, 250, 500, 1000):
        result = schedule.at(rate)
        assert result.load == pytest.approx(sum(m.frames_per_s * m.bits.total for m in result.messages) / 1e6)
    # By hand: per cycle 19 four-byte frames (SYNC, 16 setpoints, the brake command and
    # its copy, all counted: cdli.dbc has no CdliSendState) and 32 eight-byte frames
    # (16 winch feedbacks, 4 wrench, 4 simulator truth, 2 simulator contacts, 6 simulator
    # feet); 19 three-byte heartbeats at 10/s.
    per_cycle, heartbeats = 19 * 95 + 32 * 135, 19 * 85 * 10
    assert schedule.at(100).load == pytest.approx((100 * per_cycle + heartbeats) / 1e6)  # 62.87 %
    assert schedule.at(1000).load == pytest.approx((1000 * per_cycle + heartbeats) / 1e6)  # 614.1 %
    assert schedule.max_rate_hz() == pytest.approx((0.70e6 - heartbeats) / per_cycle)  # 111.6 Hz
    assert {m.sent for m in schedule.at(100).messages if m.name.startswith("HB_")} == {"100 ms"}


def test_load_grows_with_the_rate_and_the_highest_rate_is_at_the_limit():
    for dbc, bus in ((CLASSIC_DBC, CLASSIC_1M), (FD_DBC, FD_1M_5M)):
        schedule = load_schedule(dbc, bus)
        loads = [schedule.load(r) for r in (1, 5, 10, 50, 100, 500, 1000)]
        assert all(b > a for a, b in zip(loads, loads[1:]))
        top = schedule.max_rate_hz()
        assert schedule.load(top) == pytest.approx(0.70)
        assert schedule.at(top * 0.999).fits and not schedule.at(top * 1.001).fits


def test_excluding_the_simulator_drops_its_frames():
    full = load_schedule(CLASSIC_DBC, CLASSIC_1M).at(100)
    real = load_schedule(CLASSIC_DBC, CLASSIC_1M, ("SIM",)).at(100)
    assert full.frames_per_s - real.frames_per_s == 12 * 100  # SIM_TRUTH_*, SIM_CONTACT_* and SIM_FOOT_*
    assert full.load - real.load == pytest.approx(12 * 100 * 135 / 1e6)


# ------------------------------------------------------------ rules from the DBC

RULES_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 1 FAST: 8 A
 SG_ FAST_X : 0|8@1+ (1,0) [0|255] "" Vector__XXX
BO_ 2 EVENT: 2 A
 SG_ EVENT_X : 0|8@1+ (1,0) [0|255] "" Vector__XXX
BO_ 3 SLOW: 8 B
 SG_ SLOW_X : 0|8@1+ (1,0) [0|255] "" Vector__XXX
BO_ 4 VERYSLOW: 1 B
 SG_ VERYSLOW_X : 0|8@1+ (1,0) [0|255] "" Vector__XXX
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_ "GenMsgCycleTime" BO_ 1 10;
BA_ "GenMsgCycleTime" BO_ 3 50;
BA_ "GenMsgCycleTime" BO_ 4 1000;
"""


def test_cycle_times_from_the_dbc(tmp_path):
    path = tmp_path / "rules.dbc"
    path.write_text(RULES_DBC)
    schedule = load_schedule(path, replace(CLASSIC_1M, bitrate=10_000))
    at = {r.rate_hz: {m.name: m for m in r.messages} for r in (schedule.at(5), schedule.at(300))}
    assert [at[300][n].sent for n in ("FAST", "EVENT", "SLOW", "VERYSLOW")] == ["cycle", "event", "50 ms", "1000 ms"]
    assert at[300]["FAST"].frames_per_s == at[300]["EVENT"].frames_per_s == 300  # the shortest cycle time scales
    assert at[300]["SLOW"].frames_per_s == 20 and at[300]["VERYSLOW"].frames_per_s == 1
    assert at[5]["SLOW"].frames_per_s == 5  # slower than its period: once per cycle
    # The highest rate walks the kinks at 1 Hz and 20 Hz: compare with bisection on load().
    for limit in (0.03, 0.3, 0.7, 0.95):
        s = replace(schedule, bus=replace(schedule.bus, load_limit=limit))
        low, high = 0.0, 1e4
        for _ in range(100):
            mid = (low + high) / 2
            low, high = (mid, high) if s.load(mid) <= limit else (low, mid)
        assert s.max_rate_hz() == pytest.approx(low, rel=1e-9)


def test_an_unknown_send_state_is_refused(tmp_path):
    path = tmp_path / "states.dbc"
    path.write_text(RULES_DBC + 'BA_DEF_ BO_ "CdliSendState" ENUM "Always","Sometimes";\n'
                                'BA_DEF_DEF_ "CdliSendState" "Always";\nBA_ "CdliSendState" BO_ 2 1;\n')
    with pytest.raises(DbcError, match="EVENT: CdliSendState 'Sometimes'"):
        load_schedule(path, CLASSIC_1M)


# ------------------------------------------------------------ the CAN FD message set


def test_fd_dbc_loads_and_carries_every_signal_of_the_default_one():
    fd = cantools.database.load_file(str(FD_DBC), strict=True)
    assert all(m.is_fd for m in fd.messages)
    assert all(m.length in FD_LENGTHS for m in fd.messages)
    codec = FrameCodec(FD_DBC, required=())  # Profile 1 layout and distinct data IDs
    fd_signals = {s.name: s for m in fd.messages for s in m.signals}
    for message in cantools.database.load_file(str(CLASSIC_DBC)).messages:
        for s in message.signals:
            if s.name.endswith(("_CRC", "_Alive")):
                continue  # one pair per packed frame
            t = fd_signals[s.name]
            assert (t.length, t.is_signed, t.scale, t.offset, t.minimum, t.maximum, t.unit) == \
                   (s.length, s.is_signed, s.scale, s.offset, s.minimum, s.maximum, s.unit), s.name
    feedback = codec["WINCH_R_FB"]
    values = {s.name: (1 if s.length == 1 else 12.5) for s in feedback.message.signals
              if not s.name.endswith(("_CRC", "_Alive"))}
    decoded = feedback.decode(feedback.encode(values, 7))
    assert decoded["WINCH_R8_FB_Tension"] == 12.5 and feedback.alive(decoded) == 7


def test_fd_worst_cycle_counts_setpoints_or_brake_frames():
    result = load_schedule(FD_DBC, FD_1M_5M).at(1000)
    counted = {m.name for m in result.messages if m.counted}
    assert {"SETPOINT_L", "SETPOINT_R"} <= counted and not {"BRAKE_CMD", "BRAKE_CMD_INV"} & counted
    assert result.load == pytest.approx(sum(m.load for m in result.messages) - 2 * fd_frame_bits(4).seconds(1e6, 5e6) * 1000)


def test_fd_dbc_needs_an_fd_bus():
    with pytest.raises(DbcError, match="needs a CAN FD bus"):
        load_schedule(FD_DBC, CLASSIC_1M)


# ------------------------------------------------------------ the limit


def test_a_schedule_over_the_limit_is_refused_with_what_fits(config):
    assert check_bus_load(config).accepted  # the configured 100 Hz: 63 %, the rig's frames 46.7 %
    with pytest.raises(BusLoadError) as err:
        check_bus_load(config, rate_hz=250)
    assert isinstance(err.value, ConfigError) and err.value.key == "bus.load_limit"
    message = str(err.value)
    assert "the rig's frames 114.2% at 250 Hz" in message and "without the simulator's SIM frames" in message
    assert "limit of 70%" in message and "up to 151 Hz" in message and "cdli_fd.toml" in message
    assert "\n" not in message
    # The rig's frames reach the limit first: 151.8 Hz, where everything (16.2 % more at 100 Hz) takes 95 %.
    verdict = err.value.verdict
    assert verdict.max_rate_hz == pytest.approx(load_schedule(CLASSIC_DBC, CLASSIC_1M, ("SIM",)).max_rate_hz())
    assert verdict.max_rate_hz == pytest.approx(151.80, abs=0.01)
    assert check_bus_load(config, FD_DBC, 500, fd=True).all.load < 0.70
    fd = check_bus_load(config, FD_DBC, 1000, fd=True)  # everything 90.3 %: the rig's 62.9 % within the limit
    assert fd.accepted and not fd.all.fits
    # the simulator's two 48-byte frames (SIM_TRUTH, SIM_FOOT): 13.7 % each at 1 kHz
    assert fd.rig.load == pytest.approx(0.6293, abs=1e-4) and fd.simulator_load == pytest.approx(0.2736, abs=1e-4)
    assert fd.max_rate_hz == pytest.approx(1107.9, abs=0.1)  # everything within the bus binds now
    with pytest.raises(BusLoadError, match="faster data phase"):  # 2 Mbit/s data: the rig's frames alone 124 %
        check_bus_load(config, FD_DBC, 1000, fd=True, data_bitrate=2_000_000)
    with pytest.raises(ConfigError, match=r"\[bus.fd\]"):
        check_bus_load(config, data_bitrate=5_000_000)
    with pytest.raises(ConfigError, match=r"\[bus.fd\] false, but .*cdli_fd.dbc has CAN FD frames"):
        check_bus_load(config, FD_DBC, 100)


def _with_sim_truth_of(length: int, tmp_path) -> Path:
    """cdli_fd.dbc with a SIM_TRUTH of ``length`` bytes (its signals as they are)."""
    text = FD_DBC.read_text()
    assert text.count("BO_ 1664 SIM_TRUTH: 48 SIM") == 1
    path = tmp_path / "sim.dbc"
    path.write_text(text.replace("BO_ 1664 SIM_TRUTH: 48 SIM", f"BO_ 1664 SIM_TRUTH: {length} SIM"))
    return path


def test_the_simulators_frames_must_fit_in_the_share_the_rig_leaves(config, tmp_path):
    # 16 more bytes of simulator truth (64 in all): 17.1 % at 1 kHz, with SIM_FOOT's 13.7 %
    # everything 94 %, accepted.
    more = check_bus_load(config, _with_sim_truth_of(64, tmp_path), 1000, fd=True)
    assert more.accepted and more.simulator_load == pytest.approx(
        (fd_frame_bits(64).seconds(1e6, 5e6) + fd_frame_bits(48).seconds(1e6, 5e6)) * 1000)
    # A limit of 95 % at 2 Mbit/s data: the rig's frames alone would fit up to 766 Hz, all of them
    # up to 696 Hz within the bus: the simulator's frames bind.
    loose = replace(config, bus=replace(config.bus, load_limit=0.95))
    bus = dict(fd=True, data_bitrate=2_000_000)
    schedule = load_schedule(FD_DBC, replace(FD_1M_5M, data_bitrate=2_000_000, load_limit=0.95))
    top = schedule.max_rate_hz(1.0)
    assert schedule.without("SIM").max_rate_hz() > top
    assert check_bus_load(loose, FD_DBC, top * 0.99, **bus).accepted
    with pytest.raises(BusLoadError, match="more than the bus carries") as err:
        check_bus_load(loose, FD_DBC, top * 1.01, **bus)
    verdict = err.value.verdict
    assert verdict.rig.fits and verdict.all.load > 1.0 and verdict.max_rate_hz == pytest.approx(top)


def test_the_simulators_frames_lose_every_arbitration():
    """They delay a rig frame by one frame at most: the lowest priority, highest IDs."""
    for dbc in (CLASSIC_DBC, FD_DBC):
        messages = cantools.database.load_file(str(dbc)).messages
        sim = [m.frame_id for m in messages if m.senders == ["SIM"]]
        assert sim and min(sim) > max(m.frame_id for m in messages if "SIM" not in m.senders and m.cycle_time == 10)
        # The heartbeats (0x7xx) above them are 100 ms frames: the per-cycle rig frames all win.


def test_bus_section_of_the_config(tmp_path):
    text = DEFAULT_CONFIG.read_text()
    shutil.copy(CLASSIC_DBC, tmp_path / "cdli.dbc")
    path = tmp_path / "cdli.toml"
    start = text.index("bitrate = 1000000")
    bare = text[:start] + text[text.index("[control]"):]  # [bus] with only its dbc
    path.write_text(bare)
    assert load_config(path).bus == BusConfig(1_000_000, False, 1_000_000, 0.70)
    for line, key in (("load_limit = 1.5", "bus.load_limit"), ('fd = "yes"', "bus.fd"),
                      ("bitrate = 2000000", "bus.bitrate"), ("data_bitrate = 500000", "bus.data_bitrate")):
        path.write_text(bare.replace('dbc = "cdli.dbc"\n', f'dbc = "cdli.dbc"\n{line}\n'))
        with pytest.raises(ConfigError, match=rf"\[{key}\]"):
            load_config(path)


# ------------------------------------------------------------ the command


def test_bus_load_command_prints_and_writes_json(tmp_path, capsys):
    out = tmp_path / "load.json"
    assert main(["bus-load", "--rate", "100,250", "--rate", "1000", "--json", str(out)]) == 1  # 250, 1000 Hz over
    text = capsys.readouterr().out
    assert "cdli.dbc on classic CAN 1 Mbit/s" in text
    assert "WINCH_L1_FB      0x180     8 CAN  cycle always     135    135.0     1.35%     3.38%    13.50%" in text
    assert "62.87%   154.74%   614.11%" in text and "46.67%   114.24%   452.11%" in text
    assert "highest control rate run and simulate accept: 151.8 Hz (every frame within 70%: 111.6 Hz)" in text
    figures = json.loads(out.read_text())
    assert [f["rate_hz"] for f in figures] == [100, 250, 1000] and [f["accepted"] for f in figures] == [True, False, False]
    assert figures[0]["rig_load"] == pytest.approx(0.4667, abs=1e-4) and figures[0]["simulator_node"] == "SIM"
    assert main(["bus-load", "--dbc", str(FD_DBC), "--fd", "--data-bitrate", "5000000", "--rate", "500,1000"]) == 0
    text = capsys.readouterr().out
    assert "CAN FD 1 Mbit/s / 5 Mbit/s data" in text and "(2.39%)" in text  # brake frames not in the worst cycle
    assert "accepted (rig within 70%, all 100%)" in text and "1107.9 Hz (every frame within 70%: 774.7 Hz)" in text
    assert main(["bus-load", "--dbc", str(FD_DBC), "--fd", "--rate", "1000", "--exclude-sender", "SIM"]) == 0
    assert "highest control rate within the limit: 1112.9 Hz" in capsys.readouterr().out
    assert main(["bus-load", "--data-bitrate", "5000000"]) == 1
    assert "needs a CAN FD bus" in capsys.readouterr().err


# ------------------------------------------------------------ the CiA 402 rig's bus

CIA402_CONFIG = CONFIG_DIR / "cdli_cia402.toml"


def test_cia402_bus_is_the_drives_pdos_and_the_sensors_frames():
    """The CiA 402 rig's bus (CiA 301's predefined COB-IDs): per cycle SYNC (one
    byte, its counter), each drive's RPDO1 (controlword 2 + target torque 2 bytes)
    and TPDO1 (statusword 2 + position 4 + torque 2), the sensors' and the
    simulator's DBC frames; every drive's heartbeat (the NMT state, one byte) and
    the sensors' DBC heartbeats at 100 ms. None of the DBC's winch or controller frames."""
    config = load_config(CIA402_CONFIG)
    verdict = check_bus_load(config)  # what run admits: this schedule, not the DBC's
    result, nodes = verdict.all, [d.node_id for d in load_cia402(config).drives]
    assert nodes == list(range(1, 17))
    by_id = {m.frame_id: m for m in result.messages}
    assert by_id[0x080].name == "SYNC" and by_id[0x080].length == 1
    for n in nodes:
        assert (by_id[0x200 + n].length, by_id[0x180 + n].length, by_id[0x700 + n].length) == (4, 8, 1)
        assert by_id[0x700 + n].sent == "100 ms"
    names = {m.name for m in result.messages}
    assert not {"SETPOINT_L1", "WINCH_L1_FB", "BRAKE_CMD", "HB_CTRL", "HB_WINCH_L1"} & names
    assert {"FTS_L_FORCE", "FTS_R_TORQUE", "HB_FTS_L", "HB_FTS_R", "SIM_TRUTH_L_POS"} <= names
    # By hand (Davis et al.): SYNC 1 byte 65 bits, 16 RPDOs 95, 16 TPDOs 135, 4 wrench and
    # 12 simulator frames 135 each cycle: 49 frames; heartbeats 16 x 65 + 2 x 85 bits at 10/s.
    rig_cycle, sim_cycle, heartbeats = 65 + 16 * 95 + 16 * 135 + 4 * 135, 12 * 135, (16 * 65 + 2 * 85) * 10
    assert len([m for m in result.messages if m.sent == "cycle"]) == 1 + 16 + 16 + 4 + 12
    assert verdict.rig.load == pytest.approx((100 * rig_cycle + heartbeats) / 1e6)  # 44.06 %
    assert result.load == pytest.approx((100 * (rig_cycle + sim_cycle) + heartbeats) / 1e6)  # 60.26 %
    assert verdict.max_rate_hz == pytest.approx((0.70e6 - heartbeats) / rig_cycle)  # 160.5 Hz
    assert result.max_rate_hz == pytest.approx((0.70e6 - heartbeats) / (rig_cycle + sim_cycle))  # 116.5 Hz
    with pytest.raises(BusLoadError, match="cdli_cia402.toml's 16 CiA 402 drives.*PDOs are classic CAN frames"):
        check_bus_load(config, rate_hz=200)


def test_bus_load_command_on_the_cia402_config(capsys):
    assert main(["bus-load", "--config", str(CIA402_CONFIG), "--rate", "100"]) == 0
    text = capsys.readouterr().out
    assert "cdli_cia402.toml's 16 CiA 402 drives and cdli.dbc's sensors on classic CAN 1 Mbit/s" in text
    assert "WINCH_R8_TPDO1   0x190     8 CAN  cycle always     135    135.0     1.35%" in text
    assert "WINCH_L1_HB      0x701     1 CAN 100 ms always      65     65.0     0.07%" in text
    assert "highest control rate run and simulate accept: 160.5 Hz" in text
    # --dbc names a message set: the DBC's, whatever the rig
    assert main(["bus-load", "--config", str(CIA402_CONFIG), "--dbc", str(CLASSIC_DBC)]) == 0
    assert "WINCH_L1_FB" in capsys.readouterr().out

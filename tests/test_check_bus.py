"""check-bus hears the simulated rig's nodes and their rates, and sends nothing."""

from __future__ import annotations

import can

from cdli_hil.drivers.bus import BusOptions, CanPort, open_bus
from cdli_hil.drivers.checkbus import check_bus, format_check
from firmware_sim.node import FirmwareNodes


def test_check_bus_hears_every_node_at_its_heartbeat_rate_and_counts_e2e_errors(config, codec):
    options = BusOptions(interface="virtual", channel="check-bus-test")
    nodes = FirmwareNodes(config, CanPort(open_bus(options)), lockstep=False)
    nodes.start()
    listener = open_bus(options)
    intruder = open_bus(options)
    try:
        bad = bytearray(codec["HB_WINCH_L1"].encode({"HB_WINCH_L1_State": 1}, 0))
        bad[0] ^= 0xFF  # wrong CRC
        intruder.send(can.Message(arbitration_id=codec["HB_WINCH_L1"].frame_id, data=bad, is_extended_id=False))
        intruder.send(can.Message(arbitration_id=0x5AA, data=b"\x00", is_extended_id=False))
        check = check_bus(listener, codec, 1.0)
    finally:
        listener.shutdown()
        intruder.shutdown()
        nodes.stop()
    assert check.silent_nodes == [] and len(check.nodes_heard) == 18
    # Powered up held: the winches report their brakes, the wrench sensors are up.
    assert {node: state for node, state in check.nodes_heard.items() if state != "BRAKED"} == {
        node: "OPERATIONAL" for node in check.nodes_heard if "FTS" in node}
    heartbeat = next(m for m in check.messages if m.name == "HB_WINCH_R8")
    assert abs(heartbeat.rate_hz(check.listened_s) - heartbeat.expected_hz()) <= 2.0
    assert check.e2e_errors == 1 and check.unknown_ids == {0x5AA: 1} and not check.healthy
    text = format_check(check)
    assert "NOT ready" in text and "0x5aa x1" in text and "not heard" in text


def test_check_bus_names_a_silent_rig(codec):
    bus = open_bus(BusOptions(interface="virtual", channel="check-bus-empty"))
    try:
        check = check_bus(bus, codec, 0.2)
    finally:
        bus.shutdown()
    assert len(check.silent_nodes) == 18 and not check.healthy
    assert "silent: FTS_L" in format_check(check)

"""Heartbeat alive counters: a repeated counter is a stale copy, a skipped one a lost frame."""

from __future__ import annotations

import time

import can

from cdli_hil.drivers.bus import BusOptions, CanPort, open_bus
from cdli_hil.drivers.nodes import RigIO


def test_repeated_heartbeat_is_rejected_and_a_skip_is_counted(config, codec):
    options = BusOptions(interface="virtual", channel="heartbeat-test")
    io = RigIO(codec, CanPort(open_bus(options)), config.control.period_s, lockstep=False)
    node = open_bus(options)
    hb = codec["HB_WINCH_L4"]

    def cycle(k: int, counters: list[int]):
        for alive in counters:
            node.send(can.Message(arbitration_id=hb.frame_id, data=hb.encode({"HB_WINCH_L4_State": 1}, alive),
                                  is_extended_id=False))
        return io.read(k, time.perf_counter() + 0.05)

    try:
        assert (cycle(0, [0, 1]).rejected, cycle(1, [2]).heartbeat_gaps) == (0, 0)
        repeated = cycle(2, [2])
        assert repeated.rejected == 1 and repeated.heartbeat_gaps == 1
        skipped = cycle(3, [5])
        assert skipped.rejected == 0 and skipped.heartbeat_gaps == 1
        assert cycle(4, [6]).heartbeat_gaps == 0
    finally:
        node.shutdown()
        io.port.close()

"""The frame path: ``LocalVirtualBus`` behaves as python-can's virtual bus, and
``CandumpWriter`` writes the lines python-can's candump writer writes."""

import io
import threading
import time

import can
import pytest

from cdli_hil.drivers.bus import CandumpWriter, CanPort, LocalVirtualBus


def _frames() -> list[can.Message]:
    """Every kind of frame the candump format tells apart, with the timestamps it treats specially."""
    return [
        can.Message(timestamp=2.5, arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False, channel="cdli-sim"),
        can.Message(timestamp=2.5, arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False, is_rx=False,
                    channel="cdli-sim"),
        can.Message(timestamp=1.0, arbitration_id=0x1ABCDE, data=b"\xff" * 8, is_extended_id=True, channel=0),
        can.Message(timestamp=None, arbitration_id=0x7FF, is_remote_frame=True, dlc=4, is_extended_id=False),
        can.Message(timestamp=3.25, arbitration_id=0x40, is_error_frame=True, data=b"\x00" * 8, channel="1"),
        can.Message(timestamp=3.25, arbitration_id=0x181, data=bytes(range(12)), is_fd=True, bitrate_switch=True,
                    is_extended_id=False, channel="vcan0"),
        can.Message(timestamp=3.5, arbitration_id=0x181, data=bytes(range(64)), is_fd=True, error_state_indicator=True,
                    is_extended_id=False, channel=None),
        can.Message(timestamp=4.0, arbitration_id=0x010, data=b"", is_extended_id=False, channel="cdli-sim"),
    ]


def _written(writer_class, frames, batches) -> str:
    out = io.StringIO()
    writer = writer_class(out)
    for batch in batches:
        for n in batch:
            writer.on_message_received(frames[n])
        if isinstance(writer, CandumpWriter):
            writer.flush()
    return out.getvalue()


@pytest.mark.parametrize("first", [0, 3])  # a first frame with a time, and one without (the floor is then 0)
def test_candump_writer_writes_python_cans_lines(first):
    frames = _frames()
    order = [first, *[n for n in range(len(frames)) if n != first], 0, 5, 5]
    batches = [order[:3], order[3:4], [], order[4:]]
    expected = _written(can.CanutilsLogWriter, frames, batches)
    assert _written(CandumpWriter, frames, batches) == expected
    assert expected.count("\n") == len(order)


def test_candump_writer_flushes_on_stop(tmp_path):
    path = tmp_path / "x.log"
    writer = CandumpWriter(path)
    writer.on_message_received(_frames()[0])
    writer.stop()
    read = list(can.LogReader(path))
    assert [(m.arbitration_id, bytes(m.data)) for m in read] == [(0x123, b"\x01\x02")]


@pytest.mark.parametrize("suffix", [".log", ".blf", ".asc", ".csv"])
def test_port_logs_in_the_format_its_suffix_names(tmp_path, suffix):
    a, b = LocalVirtualBus(channel="io-log"), LocalVirtualBus(channel="io-log")
    port = CanPort(a, tmp_path / f"can{suffix}")
    try:
        for k in range(3):
            port.send(0x100 + k, bytes([k, 1, 2]), timestamp=0.01 * k)
            port.flush_log()
            if suffix == ".log":  # a cycle's frames are in the file once flushed: a crash loses no more
                assert (tmp_path / "can.log").read_text().count("\n") == k + 1
    finally:
        port.close()
        b.shutdown()
    read = list(can.LogReader(tmp_path / f"can{suffix}"))
    assert [(m.arbitration_id, bytes(m.data)) for m in read] == [(0x100 + k, bytes([k, 1, 2])) for k in range(3)]


def test_local_and_plain_virtual_buses_exchange_frames():
    local, plain = LocalVirtualBus(channel="io-mixed", preserve_timestamps=True), can.Bus(interface="virtual",
                                                                                          channel="io-mixed")
    try:
        sent = can.Message(timestamp=1.5, arbitration_id=0x42, data=b"\x01", is_extended_id=False)
        local.send(sent)
        got = plain.recv(1.0)
        assert (got.arbitration_id, bytes(got.data), got.timestamp, got.is_rx, got.channel) == (
            0x42, b"\x01", 1.5, True, "io-mixed")
        assert got is not sent and got.data is not sent.data
        plain.send(can.Message(arbitration_id=0x43, data=b"\x02", is_extended_id=False))
        got = local.recv(1.0)
        assert (got.arbitration_id, bytes(got.data)) == (0x43, b"\x02")
        assert local.recv(0.0) is None and plain.recv(0.0) is None  # nobody hears its own frames
    finally:
        local.shutdown()
        plain.shutdown()


FILTERS = [
    [{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}, {"can_id": 0x101, "can_mask": 0x7FF, "extended": False}],
    [{"can_id": 0x100, "can_mask": 0x7F0, "extended": False}],  # one mask: matched here
    [{"can_id": 0x100, "can_mask": 0x7FF}],  # no "extended": BusABC's loop
    [{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}, {"can_id": 0x1ABCDE, "can_mask": 0x1FFFFFFF,
                                                                "extended": True}],  # two masks: BusABC's loop
    None,
]


@pytest.mark.parametrize("filters", FILTERS)
def test_filters_match_as_python_cans(filters):
    frames = [(0x100, False), (0x101, False), (0x10F, False), (0x200, False), (0x100, True), (0x1ABCDE, True)]
    heard = {}
    for cls in (LocalVirtualBus, can.interfaces.virtual.VirtualBus):
        sender, receiver = can.Bus(interface="virtual", channel=f"io-filter-{cls.__name__}"), cls(
            channel=f"io-filter-{cls.__name__}")
        try:
            receiver.set_filters(filters)
            for frame_id, extended in frames:
                sender.send(can.Message(arbitration_id=frame_id, is_extended_id=extended, data=b""))
            heard[cls] = []
            while (msg := receiver.recv(0.05)) is not None:
                heard[cls].append((msg.arbitration_id, msg.is_extended_id))
        finally:
            sender.shutdown()
            receiver.shutdown()
    assert heard[LocalVirtualBus] == heard[can.interfaces.virtual.VirtualBus]


@pytest.mark.parametrize("filters", [FILTERS[0], None], ids=["filtered here", "no filters"])
def test_recv_waits_its_timeout_for_a_frame_that_passes(filters):
    """recv(timeout) skips frames its filters refuse, returns the first that
    passes as soon as it comes, and None once the timeout is over in all."""
    sender, receiver = can.Bus(interface="virtual", channel="io-wait"), LocalVirtualBus(channel="io-wait")
    try:
        receiver.set_filters(filters)
        assert receiver.recv(0) is None and receiver.recv(0.0) is None
        if filters is not None:
            for _ in range(3):
                sender.send(can.Message(arbitration_id=0x200, is_extended_id=False, data=b""))
            t0 = time.monotonic()
            assert receiver.recv(0.05) is None
            assert 0.04 < time.monotonic() - t0 < 1.0
        later = threading.Timer(0.05, lambda: sender.send(can.Message(arbitration_id=0x101, is_extended_id=False,
                                                                      data=b"\x01")))
        later.start()
        msg = receiver.recv(None)  # waits for ever: until the frame comes
        later.join()
        assert (msg.arbitration_id, bytes(msg.data)) == (0x101, b"\x01")
    finally:
        sender.shutdown()
        receiver.shutdown()


def test_bounded_queue_and_own_messages():
    bus = LocalVirtualBus(channel="io-own", receive_own_messages=True, rx_queue_size=1)
    try:
        bus.send(can.Message(arbitration_id=1, data=b"", is_extended_id=False))
        with pytest.raises(can.CanOperationError):
            bus.send(can.Message(arbitration_id=2, data=b"", is_extended_id=False), timeout=0.01)
        own = bus.recv(0.1)
        assert own.arbitration_id == 1 and own.is_rx is False
    finally:
        bus.shutdown()

"""Bus set-up and the logged port every node talks through.

Any python-can interface works; the in-process default is python-can's
``virtual`` bus. Every frame a port sends or receives is written to a CAN log in
a python-can format chosen by the file suffix (``.log`` is candump's format).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can


class BusError(RuntimeError):
    """A bus could not be opened: names the interface and channel, with a hint."""


@dataclass(frozen=True)
class BusOptions:
    """python-can's standard bus options (``-i/-c/-b/--fd/--data-bitrate/--bus-kwargs``)."""

    interface: str = "virtual"
    channel: str = "cdli"
    bitrate: int | None = None
    fd: bool = False
    data_bitrate: int | None = None
    kwargs: dict[str, Any] = field(default_factory=dict)
    ignore_config: bool = True


def open_bus(options: BusOptions, lockstep: bool = False) -> can.BusABC:
    """Open a python-can bus, turning every failure into a :class:`BusError`.

    In lock-step on the virtual bus the sender's (simulated) timestamps are kept,
    so the CAN log is as deterministic as the run.
    """
    kwargs: dict[str, Any] = dict(options.kwargs)
    if options.bitrate is not None:
        kwargs["bitrate"] = options.bitrate
    if options.fd:
        kwargs["fd"] = True
        if options.data_bitrate is not None:
            kwargs["data_bitrate"] = options.data_bitrate
    if options.interface == "virtual":
        kwargs.setdefault("preserve_timestamps", lockstep)
    try:
        return can.Bus(interface=options.interface, channel=options.channel, ignore_config=options.ignore_config, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        raise BusError(bus_failure(options.interface, options.channel, exc)) from None


def bus_failure(interface: str | None, channel: str | None, exc: BaseException) -> str:
    """The message for a bus that would not open, with a hint for SocketCAN."""
    hint = ""
    if interface == "socketcan":
        hint = (f" (hint: create it with 'sudo ip link add dev {channel} type vcan && "
                f"sudo ip link set up {channel}' for a virtual bus, or "
                f"'sudo ip link set {channel} up type can bitrate 1000000' for an adapter)")
    return f"cannot open CAN interface '{interface}' channel '{channel}': {exc}{hint}"


class _Frame(can.Message):
    """A sent frame. python-can's virtual bus hands each receiver a deep copy;
    ``copy.deepcopy`` of the data bytearray, through the generic reduce
    protocol, was most of a frame's cost there (docs/performance.md). The
    copy is built directly instead (as deep: the data is copied, the rest is
    immutable), without ``Message.__init__`` and its keyword handling, which
    took a third of the copy's time again."""

    __slots__ = ()

    def __deepcopy__(self, memo: dict | None) -> can.Message:
        copy = object.__new__(can.Message)  # its fields set below, each as it is here
        copy.timestamp = self.timestamp
        copy.arbitration_id = self.arbitration_id
        copy.is_extended_id = self.is_extended_id
        copy.is_remote_frame = self.is_remote_frame
        copy.is_error_frame = self.is_error_frame
        copy.channel = self.channel
        copy.dlc = self.dlc
        copy.data = bytearray(self.data)
        copy.is_fd = self.is_fd
        copy.is_rx = self.is_rx
        copy.bitrate_switch = self.bitrate_switch
        copy.error_state_indicator = self.error_state_indicator
        return copy


class CanPort:
    """A bus plus the CAN log of everything that crossed it here."""

    def __init__(self, bus: can.BusABC, log_path: Path | None = None):
        self.bus = bus
        self._log = can.Logger(str(log_path)) if log_path is not None else None
        # The writer's own method: no Listener.__call__ in between, per frame.
        self._write = self._log.on_message_received if self._log is not None else None
        # Named in the log beside each sent frame (received ones carry their own).
        channel = getattr(bus, "channel", None)  # the virtual bus keeps its peers there
        self.channel = channel if isinstance(channel, (str, int)) else getattr(bus, "channel_id", None)

    def send(self, frame_id: int, data: bytes, timestamp: float | None = None, fd: bool = False) -> can.Message:
        """Send one frame (a CAN FD one with ``fd``, as the DBC says of its message)."""
        msg = _Frame(
            arbitration_id=frame_id, data=data, is_extended_id=False, is_rx=False, channel=self.channel,
            timestamp=time.time() if timestamp is None else timestamp, is_fd=fd,
        )
        self.bus.send(msg)
        if self._write is not None:
            self._write(msg)
        return msg

    def recv(self, timeout: float) -> can.Message | None:
        msg = self.bus.recv(timeout=max(timeout, 0.0))
        if msg is not None and self._write is not None:
            self._write(msg)
        return msg

    def flush_log(self) -> None:
        """Push the CAN log to the file: the scheduler does it once per cycle,
        so a crash loses at most the cycle in progress."""
        if self._log is not None:
            self._log.file.flush()

    def close(self) -> None:
        if self._log is not None:
            self._log.stop()
            self._log = self._write = None
        self.bus.shutdown()

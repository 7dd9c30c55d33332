"""Bus set-up and the logged port every node talks through.

Any python-can interface works; the in-process default is python-can's
``virtual`` bus. Every frame a port sends or receives is written to a CAN log in
a python-can format chosen by the file suffix (``.log`` is candump's format).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import can

from ..config import BusConfig

CANFD_MTU = 72  # linux/can.h: a SocketCAN link that carries CAN FD frames; a classic one has 16
FD_PROTOCOLS = (can.CanProtocol.CAN_FD, can.CanProtocol.CAN_FD_NON_ISO)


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

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> BusOptions:
        """python-can's command-line bus options (``can.cli.add_bus_arguments``;
        it leaves out of ``args`` the ones not given)."""
        kwargs = dict(getattr(args, "bus_kwargs", None) or {})
        if getattr(args, "timing", None) is not None:
            kwargs["timing"] = args.timing
        return cls(interface=getattr(args, "interface", None), channel=getattr(args, "channel", None),
                   bitrate=getattr(args, "bitrate", None), fd=bool(getattr(args, "fd", False)),
                   data_bitrate=getattr(args, "data_bitrate", None), kwargs=kwargs,
                   ignore_config=getattr(args, "ignore_config", True))

    def on(self, bus: BusConfig) -> BusOptions:
        """These options for the configured bus: CAN FD where the config (or
        ``--fd``) says so, then with the config's bit rates where the command
        line gives none, for the adapters that take them (SocketCAN's are the link's)."""
        if not (self.fd or bus.fd):
            return self
        return replace(self, fd=True, bitrate=self.bitrate or bus.bitrate,
                       data_bitrate=self.data_bitrate or bus.data_bitrate)

    @property
    def bitrate_switch(self) -> bool:
        """CAN FD frames go with the bit-rate switch: the data phase is faster than the arbitration."""
        return self.fd and (self.data_bitrate or 0) > (self.bitrate or 0)


def open_bus(options: BusOptions, lockstep: bool = False) -> can.BusABC:
    """Open a python-can bus, turning every failure into a :class:`BusError`;
    with ``options.fd``, a bus that carries classic frames only is one too.

    In lock-step on the virtual bus the sender's (simulated) timestamps are kept,
    so the CAN log is as deterministic as the run.
    """
    kwargs: dict[str, Any] = dict(options.kwargs)
    if options.bitrate is not None:
        kwargs["bitrate"] = options.bitrate
    if options.fd:
        kwargs.setdefault("fd", True)  # --bus-kwargs fd=false stays, and is refused below
        if options.data_bitrate is not None:
            kwargs["data_bitrate"] = options.data_bitrate
    if options.interface == "virtual":
        kwargs.setdefault("preserve_timestamps", lockstep)
        if options.fd:
            kwargs.setdefault("protocol", can.CanProtocol.CAN_FD)  # python-can's virtual bus takes no fd
    try:
        bus = can.Bus(interface=options.interface, channel=options.channel, ignore_config=options.ignore_config, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        raise BusError(bus_failure(options.interface, options.channel, exc)) from None
    classic = _classic_only(bus) if options.fd else None
    if classic is not None:
        bus.shutdown()
        raise BusError(f"CAN interface '{options.interface}' channel '{options.channel}' carries classic CAN frames "
                       f"only ({classic}), and this configuration sends CAN FD frames ([bus] fd = true, or --fd)"
                       f"{_fd_hint(options)}")
    return bus


def _classic_only(bus: can.BusABC) -> str | None:
    """Why ``bus``, opened for CAN FD, carries classic frames only (None: it carries FD)."""
    if bus.protocol not in FD_PROTOCOLS:
        return f"python-can reports protocol {bus.protocol.name}"
    # python-can's SocketCAN bus reports CAN FD whenever fd=True was asked for; the
    # link's MTU says whether the kernel takes FD frames on it (it refuses each one otherwise).
    channel = getattr(bus, "channel", None)
    if type(bus).__name__ == "SocketcanBus" and isinstance(channel, str) and channel:
        try:
            mtu = int(Path(f"/sys/class/net/{channel}/mtu").read_text())
        except (OSError, ValueError):
            return None  # not readable here: the first frame will tell
        if mtu < CANFD_MTU:
            return f"link MTU {mtu}, CAN FD needs {CANFD_MTU}"
    return None


def _fd_hint(options: BusOptions) -> str:
    if options.interface != "socketcan":
        return " (hint: python-can's fd=True, on an FD-capable adapter; or the classic configuration config/cdli.toml)"
    ch = options.channel
    return (f" (hint: 'sudo ip link set {ch} down && sudo ip link set {ch} mtu {CANFD_MTU} && sudo ip link set {ch} up' "
            f"for vcan, 'sudo ip link set {ch} up type can bitrate 1000000 dbitrate 5000000 fd on' for an adapter; "
            "or the classic configuration config/cdli.toml)")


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

    def __init__(self, bus: can.BusABC, log_path: Path | None = None, bitrate_switch: bool = False):
        self.bus = bus
        self.bitrate_switch = bitrate_switch  # CAN FD frames go with BRS (BusOptions.bitrate_switch)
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
            timestamp=time.time() if timestamp is None else timestamp, is_fd=fd, bitrate_switch=fd and self.bitrate_switch,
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

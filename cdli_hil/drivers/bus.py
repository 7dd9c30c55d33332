"""Bus set-up and the logged port every node talks through.

Any python-can interface works; the in-process default is python-can's
``virtual`` bus. Every frame a port sends or receives is written to a CAN log in
a python-can format chosen by the file suffix (``.log`` is candump's format).
"""

from __future__ import annotations

import argparse
import logging
import queue
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import can
import can.interfaces.virtual
import can.io.canutils

from ..config import BusConfig

_LOG = logging.getLogger(__name__)
_BUS_LOG = logging.getLogger("can.bus")  # BusABC.recv's logger: a received frame logged where it would log it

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
    so the CAN log is as deterministic as the run. The virtual bus is
    :class:`LocalVirtualBus` (python-can's, less its per-frame overhead), unless
    python-can's configuration files are to be read (``ignore_config`` false):
    then ``can.Bus`` opens python-can's own, as it opens every other interface.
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
        if options.interface == "virtual" and options.ignore_config:
            bus = LocalVirtualBus(channel=options.channel, **kwargs)
        else:
            bus = can.Bus(interface=options.interface, channel=options.channel, ignore_config=options.ignore_config,
                          **kwargs)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        raise BusError(bus_failure(options.interface, options.channel, exc)) from None
    classic = _classic_only(bus) if options.fd else None
    if classic is not None:
        bus.shutdown()
        raise BusError(f"CAN interface '{options.interface}' channel '{options.channel}' carries classic CAN frames "
                       f"only ({classic}), and this configuration sends CAN FD frames ([bus] fd = true, or --fd)"
                       f"{_fd_hint(options)}")
    _LOG.info("bus opened: %s%s", bus_name(options), ", CAN FD" if options.fd else "")
    return bus


def bus_name(options: BusOptions) -> str:
    """The interface and channel a bus of ``options`` opens on: with python-can's
    config files read, as ``can.Bus`` resolves them (many buses' ``channel_info`` says "unknown")."""
    given = {"interface": options.interface, "channel": options.channel}
    if not options.ignore_config:
        given = can.util.load_config(config={k: v for k, v in given.items() if v is not None})
    channel = given.get("channel")
    return f"interface {given.get('interface')}, channel {'its default' if channel is None else channel}"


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


def _copy(msg: can.Message) -> can.Message:
    """A copy of ``msg`` as deep as ``copy.deepcopy`` makes it (the data is
    copied, the rest is immutable), built field by field: no ``Message.__init__``
    and its keyword handling, no deepcopy dispatch (docs/performance.md)."""
    copy = object.__new__(can.Message)  # its fields set below, each as it is in msg
    copy.timestamp = msg.timestamp
    copy.arbitration_id = msg.arbitration_id
    copy.is_extended_id = msg.is_extended_id
    copy.is_remote_frame = msg.is_remote_frame
    copy.is_error_frame = msg.is_error_frame
    copy.channel = msg.channel
    copy.dlc = msg.dlc
    copy.data = bytearray(msg.data)
    copy.is_fd = msg.is_fd
    copy.is_rx = msg.is_rx
    copy.bitrate_switch = msg.bitrate_switch
    copy.error_state_indicator = msg.error_state_indicator
    return copy


class _Frame(can.Message):
    """A sent frame. python-can's virtual bus hands each receiver a deep copy;
    ``copy.deepcopy`` of the data bytearray, through the generic reduce
    protocol, was most of a frame's cost there: the copy is built directly instead."""

    __slots__ = ()

    def __deepcopy__(self, memo: dict | None) -> can.Message:
        return _copy(self)


class LocalVirtualBus(can.interfaces.virtual.VirtualBus):
    """python-can's ``virtual`` bus, on its channels and with its frames, less
    four costs per frame that are pure overhead in one process (the lock-step
    simulation hands ~45 frames a cycle across it):

    - the receive queue is a ``queue.SimpleQueue`` (C) instead of a ``queue.Queue``
      (a Python ``Condition`` per put and get, which wakes a waiting receiver alike);
    - a sent frame's copy for each receiver is built directly (:func:`_copy`), not
      through ``copy.deepcopy``;
    - filters that name exact identifiers under one mask, as the simulator's nodes
      set, are matched in ``_recv_internal`` against a set, the hook python-can
      gives an interface that filters itself (it then skips ``BusABC``'s loop over
      the filter dicts); any other filters are left to ``BusABC``;
    - ``recv`` is ``BusABC.recv``'s loop and this ``_recv_internal`` in one call
      where the filters are matched here or there are none.

    Plain ``VirtualBus`` instances on the same channel send to it and receive from
    it as from one of their own. ``__init__`` is ``VirtualBus.__init__`` but for the
    queue: a bounded ``rx_queue_size`` keeps python-can's ``queue.Queue``."""

    def __init__(self, channel: Any = "channel-0", receive_own_messages: bool = False, rx_queue_size: int = 0,
                 preserve_timestamps: bool = False, protocol: can.CanProtocol = can.CanProtocol.CAN_20, **kwargs: Any):
        self._ids: frozenset | None = None  # filters matched here, (id & mask, extended); None: by BusABC
        self._mask = 0
        can.BusABC.__init__(self, channel=channel, receive_own_messages=receive_own_messages, **kwargs)
        self.channel_id = channel
        self._can_protocol = protocol
        self.channel_info = f"Virtual bus channel {self.channel_id}"
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self._open = True
        virtual = can.interfaces.virtual
        with virtual.channels_lock:
            self.channel = virtual.channels.setdefault(self.channel_id, [])
            self.queue = queue.Queue(rx_queue_size) if rx_queue_size else queue.SimpleQueue()
            self.channel.append(self.queue)

    def _apply_filters(self, filters) -> None:
        masks = {f["can_mask"] for f in filters or ()}
        if not filters or len(masks) != 1 or not all("extended" in f for f in filters):
            self._ids = None
            return
        self._mask = mask = masks.pop()
        self._ids = frozenset((f["can_id"] & mask, bool(f["extended"])) for f in filters)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._check_if_open()
        try:
            msg = self.queue.get(True, timeout)
        except queue.Empty:
            return None, False
        ids = self._ids
        if ids is None:
            return msg, False
        # Filtered out: None, and BusABC.recv waits again for what is left of the timeout.
        return (msg if (msg.arbitration_id & self._mask, msg.is_extended_id) in ids else None), True

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """``BusABC.recv`` in one call where no filters are set or they are
        matched here: the next frame that passes, waiting up to ``timeout`` in
        all (None: for ever), or None. Other filters: ``BusABC.recv`` itself."""
        ids = self._ids
        if ids is None and self._filters is not None:
            return super().recv(timeout)
        self._check_if_open()
        get, mask, now = self.queue.get, self._mask, time.monotonic
        end = None if timeout is None else now() + timeout
        while True:
            try:
                msg = get(True, None if end is None else max(end - now(), 0.0))
            except queue.Empty:
                return None
            if ids is None or (msg.arbitration_id & mask, msg.is_extended_id) in ids:
                if _BUS_LOG.isEnabledFor(self.RECV_LOGGING_LEVEL):
                    _BUS_LOG.log(self.RECV_LOGGING_LEVEL, "Received: %s", msg)
                return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """``VirtualBus.send``: a copy of ``msg`` to every other bus on the channel."""
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is self.queue and not self.receive_own_messages:
                continue
            copy = _copy(msg)
            copy.timestamp = timestamp
            copy.channel = self.channel_id
            copy.is_rx = bus_queue is not self.queue
            try:
                bus_queue.put(copy, True, timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")


class CandumpWriter(can.CanutilsLogWriter):
    """python-can's candump ``.log`` writer, line for line, formatting a cycle's
    frames together when they are flushed (:meth:`flush`) instead of one at a
    time: each frame's constant part (channel, identifier, flags) and each
    timestamp's text are formatted once and reused, which takes a frame's
    ~5 us in ``CanutilsLogWriter.on_message_received`` to about one. The frames
    are kept, not copied, until then: nobody changes a frame once sent or received."""

    def __init__(self, file, channel: str = "vcan0", append: bool = False, **kwargs: Any):
        super().__init__(file, channel=channel, append=append, **kwargs)
        self._pending: list[can.Message] = []
        self._heads: dict[tuple, tuple[str, str]] = {}  # a frame's constant part: its text before and after the data
        self._stamp: tuple[float | None, str] = (None, "")  # the last timestamp and its text

    def on_message_received(self, msg: can.Message) -> None:
        self._pending.append(msg)

    def _head(self, msg: can.Message) -> tuple[str, str]:
        """The line's text before the data and after it, as ``CanutilsLogWriter`` writes it."""
        channel = msg.channel if msg.channel is not None else self.channel
        if isinstance(channel, int) or (isinstance(channel, str) and channel.isdigit()):
            channel = f"can{channel}"
        if msg.is_error_frame:
            head = f" {channel} {can.io.canutils.CAN_ERR_FLAG | can.io.canutils.CAN_ERR_BUSERROR:08X}#"
        elif msg.is_extended_id:
            head = f" {channel} {msg.arbitration_id:08X}#"
        else:
            head = f" {channel} {msg.arbitration_id:03X}#"
        eol = "\n" if msg.is_error_frame else " R\n" if msg.is_rx else " T\n"
        if msg.is_remote_frame:
            return head + "R" + eol, ""
        if msg.is_fd:
            flags = (can.io.canutils.CANFD_BRS if msg.bitrate_switch else 0) | (
                can.io.canutils.CANFD_ESI if msg.error_state_indicator else 0)
            head += f"#{flags:X}"
        return head, eol

    def flush(self) -> None:
        """Write and flush the frames taken in since the last call."""
        pending = self._pending
        if not pending:
            self.file.flush()
            return
        if self.last_timestamp is None:  # CanutilsLogWriter: the first frame's time is the floor of all
            self.last_timestamp = pending[0].timestamp or 0.0
        floor, heads, lines = self.last_timestamp, self._heads, []
        last, stamp_text = self._stamp
        for msg in pending:
            key = (msg.channel, msg.arbitration_id, msg.is_extended_id, msg.is_error_frame, msg.is_remote_frame,
                   msg.is_rx, msg.is_fd, msg.bitrate_switch, msg.error_state_indicator)
            head = heads.get(key)
            if head is None:
                head = heads[key] = self._head(msg)
            timestamp = msg.timestamp
            if timestamp is None or timestamp < floor:
                timestamp = floor
            if timestamp != last:
                last, stamp_text = timestamp, f"({timestamp:f})"
            if head[1]:
                lines.append(f"{stamp_text}{head[0]}{msg.data.hex().upper()}{head[1]}")
            else:  # remote frames carry no data
                lines.append(f"{stamp_text}{head[0]}")
        self._stamp = (last, stamp_text)
        pending.clear()
        self.file.write("".join(lines))
        self.file.flush()

    def stop(self) -> None:
        self.flush()
        super().stop()


def open_can_log(path: Path) -> can.Listener:
    """The CAN log at ``path``, in the python-can format its suffix names: candump's
    ``.log`` by :class:`CandumpWriter`, every other by python-can's ``can.Logger``."""
    if path.suffix.lower() == ".log":
        return CandumpWriter(path)
    return can.Logger(str(path))


class CanPort:
    """A bus plus the CAN log of everything that crossed it here."""

    def __init__(self, bus: can.BusABC, log_path: Path | None = None, bitrate_switch: bool = False):
        self.bus = bus
        self.bitrate_switch = bitrate_switch  # CAN FD frames go with BRS (BusOptions.bitrate_switch)
        self._log = open_can_log(Path(log_path)) if log_path is not None else None
        # The writer's own method: no Listener.__call__ in between, per frame.
        self._write = self._log.on_message_received if self._log is not None else None
        # Named in the log beside each sent frame (received ones carry their own).
        channel = getattr(bus, "channel", None)  # the virtual bus keeps its peers there
        self.channel = channel if isinstance(channel, (str, int)) else getattr(bus, "channel_id", None)

    def send(self, frame_id: int, data: bytes, timestamp: float | None = None, fd: bool = False) -> can.Message:
        """Send one frame (a CAN FD one with ``fd``, as the DBC says of its message)."""
        # Message(arbitration_id=frame_id, data=data, is_extended_id=False, is_rx=False, ...), field by field.
        msg = object.__new__(_Frame)
        msg.timestamp = time.time() if timestamp is None else timestamp
        msg.arbitration_id = frame_id
        msg.is_extended_id = msg.is_remote_frame = msg.is_error_frame = msg.is_rx = msg.error_state_indicator = False
        msg.channel = self.channel
        msg.data = bytearray(data)
        msg.dlc = len(msg.data)
        msg.is_fd = fd
        msg.bitrate_switch = fd and self.bitrate_switch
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
        if isinstance(self._log, CandumpWriter):
            self._log.flush()
        elif self._log is not None:
            self._log.file.flush()

    def close(self) -> None:
        if self._log is not None:
            self._log.stop()
            self._log = self._write = None
        self.bus.shutdown()

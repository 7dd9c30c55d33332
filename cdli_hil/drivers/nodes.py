"""The controller's view of the rig's nodes: the encoders and tension sensors of
16 winches, two wrench sensors, the winch setpoint inputs and the brakes.

``RigIO.read`` sends SYNC(k) and gathers the frames stamped for k until the set
is complete or the deadline passes; a missing frame keeps its last value and is
reported, so the watchdog can bridge a single loss and trip on a run of them.
Listen-only (commissioning) sends nothing at all: another controller's SYNC
frames pace the cycles (:meth:`RigIO.await_sync`).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..cycle.data import CycleInputs
from ..cycle.rig import Rig
from ..config import Config
from .bus import BusOptions, CanPort, open_bus
from .codec import E2EError, FrameCodec, MessageCodec, alive_for

SIDES = "LR"  # platform 0 is the left foot, 1 the right
HEARTBEAT_S = 0.1
CAN_ERR_BUSOFF = 0x40  # linux/can/error.h


class RigIO(Rig):
    """The rig over one CAN port, all through the DBC: the :class:`Rig` of the
    prototype's firmware and of ``firmware_sim``."""

    def __init__(self, codec: FrameCodec, port: CanPort, period_s: float, lockstep: bool,
                 heartbeat_timeout_s: float = 3.5 * HEARTBEAT_S, listen_only: bool = False):
        self.codec = codec
        self.port = port
        self.period = period_s
        self.lockstep = lockstep
        self.listen_only = listen_only
        self._lengths = np.full((2, 8), np.nan)
        self._tensions = np.zeros((2, 8))
        self._brakes = np.zeros((2, 8), bool)
        self._faults = np.zeros((2, 8), bool)
        self._wrench = np.zeros((2, 6))
        self._saturated = np.zeros(2, bool)
        self._truth = np.full((2, 6), np.nan)
        self._heartbeat_every = max(1, int(round(HEARTBEAT_S / period_s)))
        self._heartbeat_slot: int | None = None
        self._brake_alive = 0
        self._rejected = 0  # frames failing their check in the cycle being read
        self._next_sync: int | None = None  # listen-only: a SYNC seen while reading the cycle before
        # frame id -> (message name, codec, handler, stamped for the cycle it answers)
        self._handlers: dict[int, tuple[str, MessageCodec, object, bool]] = {}
        self._required: list[str] = []
        for p, side in enumerate(SIDES):
            for i in range(8):
                self._register(f"WINCH_{side}{i + 1}_FB", self._winch_handler(p, i), required=True)
            self._register(f"FTS_{side}_FORCE", self._wrench_handler(p, 0, "F"), required=True)
            self._register(f"FTS_{side}_TORQUE", self._wrench_handler(p, 3, "M"), required=True)
            for kind, offset, axes in (("POS", 0, "XYZ"), ("ROT", 3, ("Rx", "Ry", "Rz"))):
                if codec.get(f"SIM_TRUTH_{side}_{kind}") is not None:
                    self._register(f"SIM_TRUTH_{side}_{kind}", self._truth_handler(p, offset, axes), required=False)
        self.required = tuple(self._required)
        # Heartbeats of the rig's nodes: the cycle each was last heard in.
        self._nodes = [f"WINCH_{side}{i + 1}" for side in SIDES for i in range(8)] + [f"FTS_{side}" for side in SIDES]
        self._heard = {node: 0 for node in self._nodes}
        self._heartbeat_alive: dict[str, int] = {}
        self._heartbeat_gaps = 0  # this cycle's heartbeats that repeated or skipped alive counters
        self._heartbeat_limit = int(np.ceil(heartbeat_timeout_s / period_s))
        self._cycle = 0
        for node in self._nodes:
            self._register(f"HB_{node}", self._heartbeat_handler(node), required=False)
        self._winch_frames = [[f"WINCH_{side}{i + 1}_FB" for i in range(8)] for side in SIDES]
        # Per setpoint, in the order sent: its codec and its signal's name.
        setpoints = [[codec[f"SETPOINT_{side}{i + 1}"] for i in range(8)] for side in SIDES]
        self._setpoints = [[(c, f"{c.name}_Tension") for c in row] for row in setpoints]
        self._sync = codec["SYNC"]
        self._hb_ctrl = codec["HB_CTRL"]
        self._brake_cmd = codec["BRAKE_CMD"]
        self._brake_inv = codec["BRAKE_CMD_INV"]

    def _register(self, name: str, handler, required: bool) -> None:
        codec = self.codec[name]
        # Required frames are stamped for the cycle they answer.
        self._handlers[codec.frame_id] = (name, codec, handler, required)
        if required:
            self._required.append(name)

    def _winch_handler(self, p: int, i: int):
        prefix = f"WINCH_{SIDES[p]}{i + 1}_FB"
        length, tension, brake, fault = (f"{prefix}_{s}" for s in ("CableLength", "Tension", "BrakeEngaged", "Fault"))

        def handle(values: dict) -> None:
            self._lengths[p, i] = values[length]
            self._tensions[p, i] = values[tension]
            self._brakes[p, i] = values[brake] == 1
            self._faults[p, i] = values[fault] == 1
        return handle

    def _wrench_handler(self, p: int, offset: int, letter: str):
        name = f"FTS_{SIDES[p]}_{'FORCE' if letter == 'F' else 'TORQUE'}"
        axes = [f"{name}_{letter}{axis}" for axis in "xyz"]
        saturated = f"{name}_Saturated"

        def handle(values: dict) -> None:
            wrench = self._wrench[p]
            wrench[offset], wrench[offset + 1], wrench[offset + 2] = [values[a] for a in axes]
            self._saturated[p] = values[saturated] == 1
        return handle

    def _heartbeat_handler(self, node: str):
        codec = self.codec[f"HB_{node}"]

        def handle(values: dict) -> bool:
            """A heartbeat repeating its predecessor's alive counter is a stale
            copy (not heard); one skipping counters is heard, the gap counted."""
            alive, last = codec.alive(values), self._heartbeat_alive.get(node)
            self._heartbeat_alive[node] = alive
            if last is not None and alive != alive_for(last + 1):
                self._heartbeat_gaps += 1
                if alive == last:
                    return False
            self._heard[node] = self._cycle
            return True
        return handle

    def _truth_handler(self, p: int, offset: int, axes):
        name = f"SIM_TRUTH_{SIDES[p]}_{'POS' if offset == 0 else 'ROT'}"
        signals = [f"{name}_{axis}" for axis in axes]

        def handle(values: dict) -> None:
            truth = self._truth[p]
            truth[offset], truth[offset + 1], truth[offset + 2] = [values[s] for s in signals]
        return handle

    def _stamp(self, k: int) -> float | None:
        return k * self.period if self.lockstep else None

    def _send(self, codec: MessageCodec, values: dict, alive: int | None, k: int) -> None:
        self.port.send(codec.frame_id, codec.encode(values, alive), self._stamp(k))

    def await_sync(self, deadline: float) -> int | None:
        """Listen-only: wait for another controller's SYNC and return its 16-bit
        cycle counter (None at ``deadline``); heartbeats meanwhile are heard."""
        if self._next_sync is not None:  # it ended the last read
            counter, self._next_sync = self._next_sync, None
            return counter
        while (remaining := deadline - time.perf_counter()) > 0:
            msg = self.port.recv(timeout=remaining)
            if msg is None or msg.is_error_frame or msg.is_remote_frame:
                continue
            if msg.arbitration_id == self._sync.frame_id:
                counter = self._sync_counter(msg)
                if counter is not None:
                    return counter
                continue
            self._accept(msg, None)
        return None

    def await_cycle(self, after: int | None, deadline: float) -> int | None:
        """Listen-only: the cycle of another controller's next SYNC, its 16-bit
        counter unwrapped from ``after``."""
        counter = self.await_sync(deadline)
        if counter is None or after is None:
            return counter
        return after + ((counter - after) & 0xFFFF)

    def _sync_counter(self, msg) -> int | None:
        """The cycle counter of another controller's SYNC; None if it fails its check."""
        try:
            return int(self._sync.decode(bytes(msg.data))["SYNC_Cycle"])
        except E2EError:
            return None

    def _accept(self, msg, k: int | None) -> str | None:
        """Decode and apply one frame; returns the message's name, or None when
        it is not ours or fails its check (E2E, or not stamped for cycle ``k``)."""
        entry = self._handlers.get(msg.arbitration_id)
        if entry is None:
            return None  # frames of other nodes
        name, codec, handler, stamped = entry
        try:
            values = codec.decode(bytes(msg.data))
        except E2EError:
            self._rejected += 1
            return None
        if stamped and (k is None or codec.alive(values) != alive_for(k)):
            self._rejected += 1  # stale or early: not a frame for cycle k
            return None
        if handler(values) is False:  # heartbeats judge their own alive counter
            self._rejected += 1
            return None
        return name

    def read(self, k: int, deadline: float) -> CycleInputs:
        """Send SYNC(k) (unless listening only) and gather the frames for k until
        ``deadline`` (perf_counter)."""
        if not self.listen_only:
            self._send(self._sync, {"SYNC_Cycle": k & 0xFFFF}, k, k)
            slot = k // self._heartbeat_every
            if slot != self._heartbeat_slot:  # a heartbeat period began (skipped cycles included)
                self._heartbeat_slot = slot
                self._send(self._hb_ctrl, {"HB_CTRL_State": 1}, slot, k)
        self._cycle = k
        pending = set(self.required)
        self._rejected = 0
        self._heartbeat_gaps = 0
        bus_off = False
        recv, accept, clock = self.port.recv, self._accept, time.perf_counter
        sync_id = self._sync.frame_id if self.listen_only else None
        while pending:
            remaining = deadline - clock()
            if remaining <= 0:
                break
            msg = recv(timeout=remaining)
            if msg is None or msg.is_remote_frame:
                continue
            if msg.is_error_frame:
                # SocketCAN error frames carry their class in the ID (CAN_ERR_BUSOFF).
                bus_off = bus_off or bool(msg.arbitration_id & CAN_ERR_BUSOFF)
                continue
            if msg.arbitration_id == sync_id:  # listen-only
                self._next_sync = self._sync_counter(msg)
                if self._next_sync is not None:
                    break  # the next cycle began: this one's frames are all in
                continue
            pending.discard(accept(msg, k))
        fresh = np.array([[name not in pending for name in row] for row in self._winch_frames])
        return CycleInputs(
            cycle=k,
            lengths=self._lengths.copy(),
            lengths_fresh=fresh,
            tensions=self._tensions.copy(),
            brakes=self._brakes.copy(),
            winch_faults=self._faults.copy(),
            foot_wrench=self._wrench.copy(),
            wrench_saturated=self._saturated.copy(),
            true_poses=self._truth.copy(),
            missing=tuple(sorted(pending)),
            rejected=self._rejected,
            silent_nodes=tuple(n for n in self._nodes if k - self._heard[n] > self._heartbeat_limit),
            bus_off=bus_off,
            heartbeat_gaps=self._heartbeat_gaps,
        )

    def write(self, k: int, setpoints: np.ndarray) -> None:
        """Send the 16 tension setpoints for cycle k (listen-only: nothing)."""
        if self.listen_only:
            return
        send, stamp = self.port.send, self._stamp(k)
        # tolist: plain floats, as float() of each element would give.
        for row, values in zip(self._setpoints, np.asarray(setpoints, dtype=float).tolist(), strict=True):
            for (codec, signal), value in zip(row, values, strict=True):
                send(codec.frame_id, codec.encode({signal: value}, k), stamp)

    def brake(self, k: int, reason_code: int) -> None:
        """Send the brake command and its bit-inverted copy (SRDO style);
        listen-only sends nothing, the watchdog's verdict is only logged."""
        if self.listen_only:
            return
        brake = self._brake_cmd
        data = brake.encode({"BRAKE_CMD_Engage": 1, "BRAKE_CMD_Reason": reason_code}, self._brake_alive)
        self._brake_alive += 1
        self.port.send(brake.frame_id, data, self._stamp(k))
        inverted = int.from_bytes(data, "little") ^ 0xFFFFFFFF
        self._send(self._brake_inv, {"BRAKE_CMD_INV_Payload": inverted}, None, k)

    def flush(self) -> None:
        self.port.flush_log()

    def close(self) -> None:
        self.port.close()


def open_dbc_rig(config: Config, bus: BusOptions, mode: str, can_log: Path | None) -> RigIO:
    """Entry point ``cdli_hil.rig:dbc``: the rig of ``config``'s DBC on the bus
    ``bus`` names, every frame logged to ``can_log`` (None: no log)."""
    codec = FrameCodec(config.dbc_path)  # a DBC lacking a message fails here, before the bus opens
    port = CanPort(open_bus(bus, lockstep=mode == "lock-step"), can_log)
    return RigIO(codec, port, config.control.period_s, mode == "lock-step", config.safety.heartbeat_timeout_s,
                 listen_only=mode == "listen-only")

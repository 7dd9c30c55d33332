"""Fault injection for the simulated prototype.

A scenario's faults arrive as plain dicts, checked by
:mod:`cdli_hil.harness.scenarios` (which lists the kinds and what each
targets): ``kind``, ``target`` (a winch such as ``WINCH_L3`` or, ``WINCH_L``,
every winch of a platform; a wrench sensor such as ``FTS_R``; a node; ``RIG``;
a DBC message name for bus faults), ``start_s`` and ``end_s`` in simulated
time, and a ``value`` where the kind needs one.

Simulator faults: ``encoder_freeze``, ``encoder_jump`` (value: m),
``cable_break``, ``winch_stuck``, ``winch_fault_flag``, ``tension_drift`` (the
reading drifts from the true tension by value N/s since the onset; the drive
still follows its setpoint), ``wrench_saturation``, ``wrench_nan`` (the
sensor's reading is not a number: its node, which no signal lets send one,
raises its saturation flag), ``wrench_freeze`` (the reading repeats its value
at the onset, bit for bit), ``node_dead``, ``node_stale`` (answers carry the
previous cycle's stamp: a slow node), ``heartbeat_stop``, ``estop`` (target
``RIG``: the emergency stop acts on every drive's brake directly, past the
controller), ``sync_loss`` (target ``RIG``: no node receives SYNC, so none
runs its period or answers; the periods missed run at the next SYNC that
arrives).

Bus faults, applied by :class:`FaultyBus` between the nodes and the bus to the
frames they send: ``drop``, ``duplicate``, ``corrupt`` (a flipped payload bit),
``delay`` (held back one cycle), ``inject`` (a forged frame with the same ID
before each genuine one) and ``babble`` (value frames per cycle on the
highest-priority ID 0x000, as a node gone mad), ``bus_off`` (an error frame
with the bus-off class, as SocketCAN delivers it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import can

from cdli_hil.harness.scenarios import FAULT_KINDS

BUS_KINDS = ("drop", "duplicate", "corrupt", "delay", "inject", "babble", "bus_off")
SIM_KINDS = tuple(k for k in FAULT_KINDS if k not in BUS_KINDS)


@dataclass(frozen=True)
class Fault:
    """One injected fault: its kind, target, active in simulated time from
    ``start_s`` until before ``end_s``, and a value where the kind needs one."""

    kind: str
    target: str
    start_s: float
    end_s: float = math.inf
    value: float = 0.0

    @classmethod
    def from_dict(cls, data: dict) -> Fault:
        kind = data.get("kind")
        if kind not in SIM_KINDS + BUS_KINDS:
            raise ValueError(f"unknown fault kind {kind!r}; known: {', '.join(SIM_KINDS + BUS_KINDS)}")
        return cls(kind, str(data.get("target", "")), float(data.get("start_s", 0.0)),
                   float(data.get("end_s", math.inf)), float(data.get("value", 0.0)))

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.end_s


class SimulatorFaults:
    """The simulator faults of a scenario, asked by the nodes what to do;
    ``groups`` names targets that stand for several (a platform's winches)."""

    def __init__(self, faults: list[Fault], groups: Mapping[str, tuple[str, ...]] | None = None):
        self.faults = [f for f in faults if f.kind in SIM_KINDS]
        self.kinds = frozenset(f.kind for f in self.faults)  # the nodes skip the checks of kinds absent
        self._by_target: dict[tuple[str, str], list[Fault]] = {}
        for f in self.faults:
            # A group's name stays a target too: on cdli_fd.dbc WINCH_L is also a node.
            for target in dict.fromkeys((f.target, *(groups or {}).get(f.target, ()))):
                self._by_target.setdefault((f.kind, target), []).append(f)

    def active(self, kind: str, target: str, t: float) -> Fault | None:
        """The first fault (in scenario order) of ``kind`` on ``target`` active at ``t``."""
        return next((f for f in self._by_target.get((kind, target), ()) if f.active(t)), None)

    def silenced(self, node: str, heartbeat: bool, t: float) -> bool:
        if self.active("node_dead", node, t):
            return True
        return heartbeat and self.active("heartbeat_stop", node, t) is not None


class FaultyBus(can.BusABC):
    """A python-can bus wrapper that applies bus faults to the frames sent
    through it; ``now`` gives the simulated time of the frame being sent and
    ``frame_ids`` maps message names to frame IDs."""

    def __init__(self, bus: can.BusABC, faults: list[Fault], frame_ids: dict[str, int], now: Callable[[], float]):
        self.bus = bus
        self.now = now
        unknown = [f.target for f in faults if f.kind in BUS_KINDS and f.kind not in ("babble", "bus_off")
                   and f.target not in frame_ids]
        if unknown:
            raise ValueError(f"bus fault on unknown message(s): {', '.join(unknown)}")
        self.faults = [(f, frame_ids.get(f.target)) for f in faults if f.kind in BUS_KINDS]
        self._held: list[can.Message] = []
        self._held_cycle: float | None = None
        self._babbled_at: float | None = None
        self.channel_info = f"faulty({bus.channel_info})"
        super().__init__(channel=None)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        t = self.now()
        if self._held and self._held_cycle != t:
            for held in self._held:  # a cycle late: now stale
                self.bus.send(held, timeout)
            self._held = []
        for fault, frame_id in self.faults:
            if not fault.active(t):
                continue
            if fault.kind == "bus_off":
                self.bus.send(can.Message(arbitration_id=0x40, is_error_frame=True, data=b"\x00" * 8,
                                          is_extended_id=False, timestamp=msg.timestamp), timeout)
                continue
            if fault.kind == "babble" and self._babbled_at != t:
                self._babbled_at = t
                for _ in range(int(fault.value)):
                    self.bus.send(can.Message(arbitration_id=0x000, data=b"\xff" * 8, is_extended_id=False,
                                              timestamp=msg.timestamp), timeout)
            if frame_id != msg.arbitration_id:
                continue
            if fault.kind == "drop":
                return
            if fault.kind == "delay":
                self._held.append(msg)
                self._held_cycle = t
                return
            if fault.kind == "corrupt":
                data = bytearray(msg.data)
                data[min(2, len(data) - 1)] ^= 0x10
                msg = can.Message(arbitration_id=msg.arbitration_id, data=bytes(data), is_extended_id=False,
                                  is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch, timestamp=msg.timestamp)
            if fault.kind == "inject":
                forged = bytes(b ^ 0x5A for b in msg.data)
                self.bus.send(can.Message(arbitration_id=msg.arbitration_id, data=forged, is_extended_id=False,
                                          is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch, timestamp=msg.timestamp),
                              timeout)
            if fault.kind == "duplicate":
                self.bus.send(msg, timeout)
        self.bus.send(msg, timeout)

    def _recv_internal(self, timeout: float | None):
        return self.bus.recv(timeout), False

    def shutdown(self) -> None:
        super().shutdown()
        self.bus.shutdown()

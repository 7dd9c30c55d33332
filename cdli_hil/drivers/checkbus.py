"""``cdli-hil check-bus``: what is on the bus, before anything is commanded.

Listens (sends nothing) for a few seconds and reports the nodes heard by their
heartbeats, each DBC message's rate against its ``GenMsgCycleTime``, the frames
failing their end-to-end check, frames the DBC does not know, error frames and
the bus state where the interface reports one.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field

import can

from .binding import DbcBinding
from .codec import E2EError, FrameCodec, MessageCodec
from .nodes import CAN_ERR_BUSOFF


@dataclass
class MessageSeen:
    """One DBC message as heard on the bus: its frames and E2E errors, and its
    DBC cycle time to compare the rate with."""

    name: str
    frame_id: int
    cycle_time_ms: int  # 0 for event messages
    frames: int = 0
    e2e_errors: int = 0

    def rate_hz(self, listened_s: float) -> float:
        return self.frames / listened_s

    def expected_hz(self) -> float | None:
        return 1000.0 / self.cycle_time_ms if self.cycle_time_ms else None


@dataclass
class BusCheck:
    """What ``check-bus`` heard: per message, the nodes by their heartbeats,
    unknown IDs, error frames and the bus state. Healthy: every node heard, no
    E2E error, not bus-off."""

    listened_s: float
    messages: list[MessageSeen]
    nodes_expected: list[str]
    nodes_heard: dict[str, str]  # node -> its last heartbeat's states (distinct ones, in order)
    unknown_ids: Counter = field(default_factory=Counter)
    error_frames: int = 0
    bus_off: bool = False
    bus_state: str | None = None

    @property
    def silent_nodes(self) -> list[str]:
        return [n for n in self.nodes_expected if n not in self.nodes_heard]

    @property
    def e2e_errors(self) -> int:
        return sum(m.e2e_errors for m in self.messages)

    @property
    def healthy(self) -> bool:
        return not self.silent_nodes and self.e2e_errors == 0 and not self.bus_off


def _states(message: MessageCodec, signals: list[str]) -> list[tuple[str, dict]]:
    """A heartbeat's state signals, each with its value names (OPERATIONAL, ...)."""
    return [(signal, message.message.get_signal_by_name(signal).choices or {}) for signal in signals]


def check_bus(bus: can.BusABC, codec: FrameCodec, listen_s: float) -> BusCheck:
    """Listen on ``bus`` for ``listen_s`` seconds; the bus is not written to."""
    binding = DbcBinding.build(codec)
    seen = {m.frame_id: MessageSeen(m.name, m.frame_id, m.cycle_time or 0) for m in codec.db.messages}
    control = binding.control
    # frame id -> (node, its state signals with their value names)
    heartbeats = {control.heartbeat.frame_id: (control.node, _states(control.heartbeat, [control.heartbeat_state]))}
    for m in binding.heartbeats:
        heartbeats[m.frame_id] = (m.node, _states(m.codec, [s.signal for s in m.slots]))
    # The controller's own heartbeat is not the rig's: it is heard, not expected.
    check = BusCheck(listen_s, list(seen.values()), sorted(binding.nodes), {})
    end = time.perf_counter() + listen_s
    while (remaining := end - time.perf_counter()) > 0:
        msg = bus.recv(timeout=remaining)
        if msg is None or msg.is_remote_frame:
            continue
        if msg.is_error_frame:
            check.error_frames += 1
            check.bus_off = check.bus_off or bool(msg.arbitration_id & CAN_ERR_BUSOFF)
            continue
        entry = seen.get(msg.arbitration_id)
        if entry is None:
            check.unknown_ids[msg.arbitration_id] += 1
            continue
        entry.frames += 1
        try:
            values = codec[entry.name].decode(bytes(msg.data))
        except E2EError:
            entry.e2e_errors += 1
            continue
        heartbeat = heartbeats.get(msg.arbitration_id)
        if heartbeat is not None:
            node, states = heartbeat
            named = (str(choices.get(int(values[signal]), values[signal])) for signal, choices in states)
            check.nodes_heard[node] = ", ".join(dict.fromkeys(named))
    state = getattr(bus, "state", None)
    check.bus_state = None if state is None else getattr(state, "name", str(state))
    return check


def format_check(check: BusCheck, rate_tolerance: float = 0.2) -> str:
    lines = [f"listened {check.listened_s:g} s; bus state {check.bus_state or 'not reported'}; "
             f"{check.error_frames} error frames{' (bus-off)' if check.bus_off else ''}"]
    lines.append(f"nodes heard {len(check.nodes_heard)} of {len(check.nodes_expected)}"
                 + (f"; silent: {', '.join(check.silent_nodes)}" if check.silent_nodes else ""))
    for node, state in sorted(check.nodes_heard.items()):
        lines.append(f"  {node:<12}{state}")
    lines.append(f"{'message':<18}{'id':>6}{'frames':>8}{'rate Hz':>9}{'expected':>10}{'e2e err':>9}  verdict")
    silent = [m.name for m in check.messages if m.frames == 0]
    for m in check.messages:
        if m.frames == 0:
            continue
        rate = m.rate_hz(check.listened_s)
        expected = m.expected_hz()
        if expected is None:
            verdict = "event"
        elif abs(rate - expected) <= rate_tolerance * expected:
            verdict = "ok"
        else:
            verdict = "off rate"
        if m.e2e_errors:
            verdict += ", e2e errors"
        lines.append(f"{m.name:<18}{m.frame_id:>#6x}{m.frames:>8}{rate:>9.1f}{'-' if expected is None else f'{expected:.1f}':>10}"
                     f"{m.e2e_errors:>9}  {verdict}")
    if silent:
        lines.append(f"not heard ({len(silent)}): {', '.join(silent)}")
    if check.unknown_ids:
        lines.append("frames not in the DBC: " + ", ".join(f"{i:#x} x{n}" for i, n in sorted(check.unknown_ids.items())))
    lines.append("verdict: " + ("every node heard, no end-to-end error" if check.healthy else "NOT ready"))
    return "\n".join(lines)

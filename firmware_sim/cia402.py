"""The prototype's winches as CANopen CiA 402 servo drives, beside the DBC's wrench sensors.

Each winch is a drive of the config's ``[cia402]`` table: a canopen
``LocalNode`` over the shipped EDS (its SDO server, NMT slave and heartbeat
producer, EMCY producer, PDO maps), the CiA 402 state machine
(:mod:`cdli_hil.drivers.cia402`) on its controlword, in cyclic synchronous
torque mode. The physics is the DBC simulator's (:class:`~firmware_sim.node.FirmwareNodes`,
whose prototype, faults, sensor frames and simulator truth this reuses): only
the winches' side of the bus differs.

The drives power up (boot-up, pre-operational), answer NMT commands (reset
communication resets their communication objects and boots again; start
makes their PDOs of the communication objects then held live), and
on SYNC (COB-ID 0x080, its counter giving the cycle) apply the RPDOs that
came since the last one (controlword: the state's transition; target
torque: the winch's tension setpoint), run the period, and answer: the
simulator's truth, every drive's TPDO (statusword, position actual value,
torque actual value: the encoder's cable length and the measured tension in
counts and thousandths of the rated torque), the sensors' DBC frames. A drive's
brake is released only in Operation enabled. A drive faults (and sends its
EMCY, then stays in Fault until a fault reset) on an injected fault flag
(0x1000), an over-tension (0x8311) or a controller gone silent in Operation
enabled (no RPDO for ``firmware.setpoint_timeout_s``: 0x8250). Heartbeats
(canopen's producer, its period the one the controller writes to 0x1017) go
out on the nodes' clock: simulated time in lock-step, as every frame here.
Controlword writes over SDO act at once, as a commissioning tool's do.
"""

from __future__ import annotations

import time
from fractions import Fraction

import canopen
import numpy as np

from cdli_hil.config import Config
from cdli_hil.drivers.binding import DbcBinding, Quantity
from cdli_hil.drivers.bus import CanPort
from cdli_hil.drivers.cia402 import (
    CONTROLWORD,
    EMCY_EXCESS_TORQUE,
    EMCY_GENERIC,
    EMCY_RPDO_TIMEOUT,
    ENCODER_RESOLUTION,
    ERROR_CODE,
    GEAR_RATIO,
    MODES_DISPLAY,
    MODES_OF_OPERATION,
    POSITION_ACTUAL,
    RATED_TORQUE,
    STATUSWORD,
    SYNC_COUNTER_OVERFLOW,
    SYNC_ID,
    TARGET_TORQUE,
    TORQUE_ACTUAL,
    Command,
    State,
    brake_engaged,
    counts_of,
    drive_frames,
    field_of,
    load_cia402,
    next_state,
    pdo_dtype,
    per_mille_of,
    record_bytes,
    tension_n,
)
from cdli_hil.drivers.codec import FrameCodec
from firmware_sim.faults import Fault
from firmware_sim.node import RIG, FirmwareNodes, stale_into

NMT_COMMAND_ID, NMT_START, NMT_RESET_NODE, NMT_RESET_COMMUNICATION = 0x000, 0x01, 0x81, 0x82
NMT_OPERATIONAL = 5
ERROR_REGISTER = 0x1001
COMMUNICATION_OBJECTS = range(0x1000, 0x2000)  # what reset communication returns to the EDS's values


class _ClockedTask:
    """A frame a canopen node sends periodically (its heartbeat), sent by the
    nodes' own clock rather than a thread of python-can's."""

    def __init__(self, can_id: int, data, period_s: float):
        self.can_id, self.data, self.period_s, self.running = can_id, bytes(data), period_s, True

    def update(self, data) -> None:
        self.data = bytes(data)

    def stop(self) -> None:
        self.running = False


class _SimNetwork(canopen.Network):
    """canopen's network of the drives, over the nodes' port: each frame stamped
    with the nodes' time, each periodic one a :class:`_ClockedTask`."""

    def __init__(self, nodes: Cia402Nodes):
        super().__init__()
        self.sim = nodes
        self.tasks: dict[int, _ClockedTask] = {}

    def send_message(self, can_id: int, data, remote: bool = False) -> None:
        self.sim.port.send(can_id, bytes(data), self.sim.stamp())

    def send_periodic(self, can_id, data, period, remote=False) -> _ClockedTask:
        self.tasks[can_id] = task = _ClockedTask(can_id, data, period)
        return task


class Cia402Nodes(FirmwareNodes):
    """The prototype behind CiA 402 drive nodes and the DBC's sensor nodes, on one port."""

    def __init__(self, config: Config, port: CanPort, lockstep: bool = True, faults: list[Fault] = ()):
        super().__init__(config, port, lockstep, faults)
        binding = self.binding
        self.cia = load_cia402(config)
        self.drives = self.cia.drives
        self._mechanics = self.cia.arrays()
        self._platforms = np.array([d.platform for d in self.drives], np.int64)
        self._cables = np.array([d.cable for d in self.drives], np.int64)
        # The DBC's frames here: the simulator's truth and the sensors' answers, and their heartbeats.
        self._truth_count = len(binding.truth)
        self._answers = (*binding.truth, *binding.wrench)
        self._answer_block = binding.block(self._answers, self._layout)
        self._answer_sends = [(m.frame_id, m.codec.fd) for m in self._answers]
        self._counters = np.zeros(len(self._answers), np.int64)
        self._answer_block.encode(self._readings.copy(), self._counters)  # its kernel loaded before the first SYNC
        self._sensor_heartbeats = [n for n, m in enumerate(binding.heartbeats)
                                   if m.slots[0].quantity is Quantity.SENSOR_STATE]
        n = len(self.drives)
        self.states = [State.SWITCH_ON_DISABLED] * n
        self._last_word = np.zeros(n, np.int64)  # each drive's last controlword applied
        self._received = np.zeros(n, bool)  # an RPDO came since the last SYNC ...
        self._received_word = np.zeros(n, np.int64)  # ... with this controlword
        self._received_torque = np.zeros(n)  # ... and target torque
        self._tpdo = None  # the TPDO's layout once the drives are started (from their own map)
        self._rpdo = None
        self.network = _SimNetwork(self)
        self.locals: list[canopen.LocalNode] = []
        self._by_rpdo: dict[int, int] = {}
        for j, drive in enumerate(self.drives):
            node = canopen.LocalNode(drive.node_id, str(self.cia.eds))
            self.network.add_node(node)
            node.add_read_callback(self._reader(j))
            node.add_write_callback(self._writer(j))
            self.locals.append(node)
            self._by_rpdo[0x200 + drive.node_id] = j
        self.network.subscribe(NMT_COMMAND_ID, self._on_nmt)  # after each node's own: it has taken the command
        filters = (NMT_COMMAND_ID, SYNC_ID, *self._by_rpdo, *(0x600 + d.node_id for d in self.drives))
        port.bus.set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in filters])
        self.commanded_hold = True  # no drive asked for Operation enabled yet
        for j in range(n):
            self._power_up(j, communication_only=False)

    @staticmethod
    def frame_ids(config: Config) -> dict[str, int]:
        """The DBC's names of the frames the drives send in the winches' place, for
        the bus faults (:func:`~cdli_hil.drivers.cia402.drive_frames`)."""
        binding = DbcBinding.build(FrameCodec(config.dbc_path), config)
        return {name: cob for name, (cob, _) in drive_frames(load_cia402(config), binding).items()}

    # -- the object dictionary's live values ------------------------------------
    def _reader(self, j: int):
        def read(index: int, subindex: int, od) -> int | None:
            """What the drive reports now of the objects its state and the prototype make."""
            if index == STATUSWORD:
                return self._statusword(j)
            if index == MODES_DISPLAY:
                return self.locals[j].sdo[MODES_OF_OPERATION].raw
            return None
        return read

    def _writer(self, j: int):
        def write(index: int, subindex: int, od, data: bytes) -> None:
            """A controlword written over SDO acts at once (commissioning)."""
            if index == CONTROLWORD:
                word = int.from_bytes(data, "little")
                self.states[j] = next_state(self.states[j], word, int(self._last_word[j]))
                self._last_word[j] = word
        return write

    def _statusword(self, j: int) -> int:
        return self.states[j].statusword

    def _power_up(self, j: int, communication_only: bool) -> None:
        """Drive ``j`` boots (its object dictionary's values back to the EDS's: all of them,
        or the communication objects), sends its boot-up and enters pre-operational."""
        node = self.locals[j]
        for index in list(node.data_store):
            if not communication_only or index in COMMUNICATION_OBJECTS:
                del node.data_store[index]
        if not communication_only:
            drive = self.drives[j]
            gear = Fraction(drive.gear_ratio).limit_denominator(1000)
            for index, sub, value in ((RATED_TORQUE, 0, int(round(drive.rated_torque_nm * 1000))),
                                      (ENCODER_RESOLUTION, 1, drive.counts_per_rev), (ENCODER_RESOLUTION, 2, 1),
                                      (GEAR_RATIO, 1, gear.numerator), (GEAR_RATIO, 2, gear.denominator)):
                obj = node.object_dictionary[index]
                var = obj if sub == 0 and not hasattr(obj, "subindices") else obj[sub]
                node.data_store.setdefault(index, {})[sub] = var.encode_raw(value)
            self.states[j] = State.SWITCH_ON_DISABLED
        node.nmt.stop_heartbeat()
        node.nmt.send_command(NMT_RESET_NODE)  # state 0: the boot-up goes out
        node.nmt.send_command(0x80)  # pre-operational: the heartbeat of 0x1017 starts (none at 0)

    def _on_nmt(self, can_id: int, data, timestamp) -> None:
        """An NMT command the nodes took: a reset boots the drive again, a start makes its PDOs live."""
        command, target = data[0], data[1]
        for j, drive in enumerate(self.drives):
            if target not in (0, drive.node_id):
                continue
            if command in (NMT_RESET_NODE, NMT_RESET_COMMUNICATION):
                self._power_up(j, communication_only=command == NMT_RESET_COMMUNICATION)
            elif command == NMT_START:
                node = self.locals[j]
                node.tpdo.read(from_od=False)  # its own objects, as the controller wrote them
                node.rpdo.read(from_od=False)
                tpdo, rpdo = pdo_dtype(node.tpdo[1].map), pdo_dtype(node.rpdo[1].map)
                if self._tpdo not in (None, tpdo) or self._rpdo not in (None, rpdo):
                    raise ValueError(f"{drive.winch}: its PDOs are mapped unlike the other drives'")
                self._tpdo, self._rpdo = tpdo, rpdo

    # -- one frame in ---------------------------------------------------------------
    def stamp(self) -> float | None:
        """The time the nodes' frames are stamped with now: simulated time in lock-step."""
        return self.elapsed * self.period if self.lockstep else None

    def handle(self, frame_id: int, data: bytes | bytearray) -> None:
        if frame_id == SYNC_ID:
            self._on_canopen_sync(bytes(data))
            return
        j = self._by_rpdo.get(frame_id)
        if j is not None:
            if self._rpdo is None or self.locals[j].nmt.state != "OPERATIONAL" or len(data) != self._rpdo.itemsize:
                return  # no PDO is processed before the NMT start
            record = np.frombuffer(bytes(data), self._rpdo)[0]
            self._received[j] = True
            self._received_word[j] = record[field_of(CONTROLWORD)]
            self._received_torque[j] = record[field_of(TARGET_TORQUE)]
            self._last_setpoint[self._platforms[j], self._cables[j]] = self.elapsed if self.lockstep else \
                time.monotonic()
            return
        self.network.notify(frame_id, data, 0.0)

    def _apply_rpdos(self) -> None:
        """The RPDOs that came since the last SYNC, as CANopen's synchronous ones act:
        each controlword's transition, each target torque the winch's setpoint."""
        received = np.flatnonzero(self._received)
        if not len(received):
            return
        for j in received:
            word = int(self._received_word[j])
            self.states[j] = next_state(self.states[j], word, int(self._last_word[j]))
            self._last_word[j] = word
        tensions = tension_n(self._received_torque[received], self._mechanics.take(received))
        self.prototype.apply_setpoints(self._platforms[received], self._cables[received], tensions)
        self._received[:] = False
        # A trial is over once every drive was told to hold (trial_over): none asked to enable.
        self.commanded_hold = not (self._last_word & 0x8F == Command.ENABLE_OPERATION.word).any()

    def _brakes_follow_states(self) -> None:
        """Each drive's brake output as its state sets it."""
        engaged = np.zeros(self.prototype.winches.brake.shape, bool)
        engaged[self._platforms, self._cables] = [brake_engaged(s) for s in self.states]
        brake = self.prototype.winches.brake
        if (engaged & ~brake).any():
            self.prototype.engage_brakes(engaged & ~brake)
        if (~engaged & brake).any():
            self.prototype.release_brakes(~engaged & brake)

    def _fault(self, j: int, code: int) -> None:
        """Drive ``j`` faults: Fault state (brake engaged), its error code and register, its EMCY."""
        if self.states[j] is State.FAULT:
            return
        self.states[j] = State.FAULT
        node = self.locals[j]
        node.data_store.setdefault(ERROR_CODE, {})[0] = code.to_bytes(2, "little")
        node.data_store.setdefault(ERROR_REGISTER, {})[0] = bytes([0x01])  # generic error
        if node.nmt.state in ("OPERATIONAL", "PRE-OPERATIONAL") and not self._silent(j, heartbeat=False):
            node.emcy.send(code, 0x01)

    def _apply_physics_faults(self, t: float) -> None:
        """As the DBC's winches, and an emergency stop cuts every drive's power stage
        (its safe torque off): each not in Fault drops to Switch on disabled, brake
        engaged, and stays there while it lasts, whatever its controlword asks."""
        if "estop" in self.faults.kinds and self.faults.active("estop", RIG, t):
            self.states = [s if s is State.FAULT else State.SWITCH_ON_DISABLED for s in self.states]
        super()._apply_physics_faults(t)

    def _brake_stale_winches(self, now: float, limit: float) -> None:
        """No RPDO for longer than ``limit`` (CANopen's RPDO timeout): an enabled drive faults."""
        stale = self._stale
        stale_into(now, self._last_setpoint, limit, self.prototype.winches.brake, stale)
        for j in range(len(self.drives)):
            if stale[self._platforms[j], self._cables[j]] and self.states[j] is State.OPERATION_ENABLED:
                self._fault(j, EMCY_RPDO_TIMEOUT)
        self._brakes_follow_states()

    def _silent(self, j: int, heartbeat: bool) -> bool:
        faults = self.faults
        return bool(faults.kinds) and faults.silenced(self.drives[j].winch, heartbeat, self.elapsed * self.period)

    def _on_canopen_sync(self, data: bytes) -> None:
        """SYNC: its counter's cycle (1..240: k mod 240 + 1); the RPDOs applied, the
        periods since the last SYNC run, the answer sent."""
        if self.cycle is None:
            k = data[0] - 1 if data else 0
            self.first_elapsed, gap = k, 0
        else:
            gap = (data[0] - 1 - self.cycle) % SYNC_COUNTER_OVERFLOW if data else 1
            k = self.cycle + gap
        elapsed = (k if self.cycle is None else self.elapsed + gap)
        if "sync_loss" in self.faults.kinds and self.faults.active("sync_loss", RIG, elapsed * self.period):
            return  # it never reached the nodes
        self._apply_rpdos()
        self._brakes_follow_states()
        t = self._run_periods(k, elapsed)
        stamp = self.stamp()
        readings = self._readings
        self._sample(t)
        for j in np.flatnonzero(self._faulty[self._platforms, self._cables]):
            flagged = self._flags[self._platforms[j], self._cables[j]]
            self._fault(j, EMCY_GENERIC if flagged else EMCY_EXCESS_TORQUE)
        self._brakes_follow_states()
        # The answer: the truth, the drives' TPDOs, the sensors' frames.
        counters, silenced = self._answer_counters(k)
        frames = self._answer_block.encode(readings, counters)
        send = self.port.send
        for m in range(self._truth_count):
            if m not in silenced:
                send(self._answer_sends[m][0], frames[m], stamp, False)
        self._send_tpdos(stamp)
        for m in range(self._truth_count, len(frames)):
            if m not in silenced:
                frame_id, fd = self._answer_sends[m]
                send(frame_id, frames[m], stamp, fd)
        self.prototype.draw_ahead()
        self.prototype.load_ahead()
        slot = k // self._heartbeat_every
        if self.lockstep and slot != self._heartbeat_slot:
            self._heartbeat_slot = slot
            self._send_heartbeats(stamp)

    def _send_tpdos(self, stamp: float | None) -> None:
        """Every started drive's TPDO1, coded in one call from the readings just sampled."""
        if self._tpdo is None:
            return
        lengths = self._lengths[self._platforms, self._cables]
        tensions = self._tensions[self._platforms, self._cables]
        records = np.zeros(len(self.drives), self._tpdo)
        records[field_of(STATUSWORD)] = [self._statusword(j) for j in range(len(self.drives))]
        records[field_of(POSITION_ACTUAL)] = np.clip(counts_of(lengths, self._mechanics), -2 ** 31, 2 ** 31 - 1)
        records[field_of(TORQUE_ACTUAL)] = np.clip(per_mille_of(tensions, self._mechanics), -32768, 32767)
        for j, data in enumerate(record_bytes(records)):
            node = self.locals[j]
            if node.nmt.state == "OPERATIONAL" and not self._silent(j, heartbeat=False):
                pdo = node.tpdo[1]
                pdo.data = bytearray(data)
                pdo.transmit()

    def _send_heartbeats(self, stamp: float | None, winches: np.ndarray | None = None) -> None:
        """The sensors' DBC heartbeats and every drive's CANopen one (canopen's
        producer: its NMT state, one byte), as the faults let them."""
        binding = self.binding
        for n in self._sensor_heartbeats:
            message = binding.heartbeats[n]
            alive = self._faulted(message, self._heartbeats_sent[n], heartbeat=True)
            if alive is not None:
                sources = {Quantity.SENSOR_STATE: [1] * len(binding.sensors)}
                self._put(message, message.codec.encode(message.fill(sources), alive), stamp)
            self._heartbeats_sent[n] += 1
        for j, node in enumerate(self.locals):
            task = self.network.tasks.get(0x700 + node.id)
            if task is not None and task.running and not self._silent(j, heartbeat=True):
                self.port.send(task.can_id, task.data, stamp)

    def hold(self) -> None:
        """The drives shut down as the program ends: each Switch on disabled, its brake engaged, said so."""
        self.states = [State.FAULT if s is State.FAULT else State.SWITCH_ON_DISABLED for s in self.states]
        self._brakes_follow_states()
        super().hold()

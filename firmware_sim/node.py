"""The prototype's CAN nodes: 16 winch drives and two wrench sensors.

Cycle-driven like the real firmware: on SYNC(k) the nodes first let the
prototype run one control period under the setpoints they hold (none before the
first SYNC), then sample and answer with frames stamped for k, their readings
coded whole (:class:`~cdli_hil.drivers.codec.FrameBlock`, the controller's codec).
On the wall clock the same is done ahead, so that the answer leaves as its SYNC
comes: once cycle k's setpoints are all in (every brake released), or
``AHEAD_SHARE`` of the period after SYNC(k) whatever came, the period k -> k+1
is run and its readings sampled; SYNC(k+1) then only codes and sends them (the
brakes changed since as they are now). A setpoint later than that acts from
k+1 on, as one after SYNC(k+1) does; a SYNC that skipped cycles runs the rest of
its periods and samples afresh; with ``sync_loss`` faults (a SYNC whose period
must not run) nothing is run ahead, nor by the CiA 402 drives (their RPDOs act
at SYNC).
Brake commands are applied as they arrive; setpoints wait for the next frame
that is none (in lock-step; on the wall clock they are applied at once), then
are decoded in one call and applied, each winch's last: every SYNC and brake
command finds the state that applying each at once gives. Every node sends its heartbeat once
per the DBC's heartbeat period: of simulated time in lock-step, of its own wall
clock otherwise (then with or without SYNC). Frames failing their E2E check are
ignored. Which message and signal carry what is the DBC binding's
(:mod:`cdli_hil.drivers.binding`), built here from the config's DBC as the
controller builds its own: nothing but frames crosses between them.

The rig powers up pretensioned and held, every brake engaged, as a real one
does; a valid ``BRAKE_CMD`` releases them (RELEASE) or engages them (ENGAGE),
and nothing else releases a brake. Each winch engages its own brake on its own
faults (its fault flag, over-tension) and when no valid setpoint has reached it for
``firmware.setpoint_timeout_s`` (the controller crashed or hung): measured in
simulated time at each SYNC in lock-step, and on the wall clock otherwise, so a
controller that dies altogether is caught too.
"""

from __future__ import annotations

import threading
import time

import numpy as np
from numba import njit

from cdli_hil.config import Config
from cdli_hil.drivers.binding import READINGS, WINCH, DbcBinding, MessageBinding, Quantity
from cdli_hil.drivers.bus import CanPort
from cdli_hil.drivers.codec import E2EError, FrameCodec
from firmware_sim.faults import BUS_KINDS, Fault, FaultyBus, SimulatorFaults
from firmware_sim.physics import AT_LENGTH, AT_SATURATED, AT_TENSION, AT_WRENCH
from firmware_sim.prototype import Prototype

RIG = "RIG"  # the target of faults acting on the whole rig
MAX_SKIPPED_CYCLES = 1000  # a longer SYNC gap is a restarted controller
# Wall clock: the share of a period after SYNC(k) past which the answer to SYNC(k+1) is computed
# without waiting for more setpoints (late ones act a period later); the rest is the computation's.
AHEAD_SHARE = 0.7
STATE_OPERATIONAL, STATE_BRAKED = 1, 2
SENSOR_FAULTS = ("encoder_freeze", "encoder_jump", "tension_drift", "wrench_saturation", "wrench_nan", "wrench_freeze")
PHYSICS_FAULTS = ("estop", "cable_break", "winch_stuck")


@njit(cache=True)
def saturate_into(readings, low, high, at, fault_at, flags, max_tension, brake, faulty):
    """The answer's ``readings`` (laid out as :func:`~firmware_sim.physics.readings_into`
    writes them) saturated in place to the DBC range of their signals, ``low`` ..
    ``high`` (a NaN, which no integer signal can carry, is sent as 0 and flagged):
    a winch whose length or tension its frame cannot carry raises its fault flag
    (written from ``readings[fault_at]``, with the injected ``flags``), a sensor
    whose wrench it cannot its saturation flag. ``faulty`` (platforms, cables):
    the winches that brake on their own faults, their fault flag or over-tension;
    returns whether one of them is not braked yet."""
    n_platforms, n_cables = flags.shape
    beyond = np.empty(readings.shape[0], np.bool_)
    for j in range(readings.shape[0]):
        value = readings[j]
        beyond[j] = np.isnan(value) or value < low[j] or value > high[j]
        if beyond[j]:
            readings[j] = min(max(0.0 if np.isnan(value) else value, low[j]), high[j])
    newly = False
    for p in range(n_platforms):
        for i in range(n_cables):
            c = p * n_cables + i
            flag = flags[p, i] or beyond[at[AT_LENGTH] + c] or beyond[at[AT_TENSION] + c]
            readings[fault_at + c] = 1.0 if flag else 0.0
            # a tension saturated here is flagged already: the one compared is the one read
            faulty[p, i] = flag or readings[at[AT_TENSION] + c] >= max_tension
            newly |= faulty[p, i] and not brake[p, i]
        for a in range(6):
            if beyond[at[AT_WRENCH] + p * 6 + a]:
                readings[at[AT_SATURATED] + p] = 1.0
    return newly


@njit(cache=True)
def stale_into(now, last, limit, brake, stale):
    """``stale``: the winches whose last setpoint (``last``, NaN for none yet) is
    more than ``limit`` older than ``now``; returns whether one of them is not braked yet."""
    newly = False
    for p in range(last.shape[0]):
        for i in range(last.shape[1]):
            stale[p, i] = now - last[p, i] > limit
            newly |= stale[p, i] and not brake[p, i]
    return newly


class FirmwareNodes:
    """All firmware nodes of the prototype behind one CAN port."""

    def __init__(self, config: Config, port: CanPort, lockstep: bool = True, faults: list[Fault] = ()):
        self.config = config
        self.port = port
        self.lockstep = lockstep
        self.codec = FrameCodec(config.dbc_path)
        self.binding = binding = DbcBinding.build(self.codec, config)
        self.prototype = Prototype(config)
        self.prototype.hold_at_rest()  # powered up: pretensioned, braked until a controller releases it
        self.period = config.control.period_s
        self.cycle: int | None = None  # the last SYNC's cycle number (unwrapped), None before the first
        self.first_elapsed: int | None = None  # the first SYNC's elapsed periods: a trial's cycles count from it
        self.commanded_hold = False  # the last BRAKE_CMD engaged the brakes
        self.elapsed = 0  # simulated time in periods (the cycle number, unless a new controller restarted it)
        # A fault on WINCH_<side> acts on every winch of that platform.
        self.faults = SimulatorFaults(list(faults), {WINCH.format(side=side, cable=""): row
                                                     for side, row in zip(binding.sides, binding.winches)})
        self._frozen: dict[tuple[int, int], float] = {}
        self._frozen_wrench: dict[int, np.ndarray] = {}
        self.timeout = config.firmware.setpoint_timeout_s
        # Per winch: when its last valid setpoint came (cycle in lock-step, wall
        # clock otherwise); NaN until the first one, before which nothing moves.
        self._last_setpoint = np.full((len(binding.sides), binding.cables), np.nan)
        self._stop = threading.Event()
        self._serving = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: Exception | None = None
        self._heartbeat_every = max(1, int(round(binding.heartbeat_period_s / self.period)))
        self._heartbeat_slot: int | None = None  # the heartbeat period last served
        # Per heartbeat message: heartbeats sent, its alive counter's source (a
        # node's counter steps by one per heartbeat, periodic or not), and the
        # cells of the winches whose state it carries.
        self._heartbeats_sent = [0] * len(binding.heartbeats)
        self._heartbeat_cells = [[s.cell for s in m.slots if s.quantity is Quantity.WINCH_STATE]
                                 for m in binding.heartbeats]
        # Setpoint frames wait, intact, until a frame that is no setpoint (or, on the
        # wall clock, at once): then all of them are decoded in one call and applied in order.
        setpoint_layout = binding.layout((Quantity.SETPOINT,))
        self._setpoint_block = binding.block(binding.setpoints, setpoint_layout)
        self._setpoint_values = np.zeros(setpoint_layout.size)
        # frame id -> (its row in the block, its codec); per row the setpoints it carries: (platform, cable, index)
        self._setpoints = {m.frame_id: (row, m.codec) for row, m in enumerate(binding.setpoints)}
        # Per row the winches whose setpoint it carries and where: platforms, cables, indices in the values.
        self._setpoint_cells = [tuple(np.array(column, np.int64) for column in
                                      zip(*((s.platform, s.index, setpoint_layout.index(s)) for s in m.slots)))
                                for m in binding.setpoints]
        winches = [(p, i) for platforms, cables, _ in self._setpoint_cells for p, i in zip(platforms, cables)]
        if len(set(winches)) != len(winches):  # applied at once, a winch's setpoint must come in one message
            raise ValueError(f"{config.dbc_path}: a winch's setpoint is carried by more than one message")
        self._arrived_rows: list[int] = []
        self._arrived_frames: list[bytes] = []
        # Wall clock: the setpoint messages come since the last SYNC, when it came (None: nothing to run
        # ahead), the elapsed periods the physics was run to ahead of it (None: not yet), and the brakes then.
        self._rows_in: set[int] = set()
        self._synced_at: float | None = None
        self._ahead: int | None = None
        self._ahead_brake = np.zeros(self._last_setpoint.shape, bool)
        # A cycle's setpoints as they usually come, every message once in order: its cells concatenated once.
        self._every_row = list(range(len(binding.setpoints)))
        self._every_cell = tuple(np.concatenate(column) for column in zip(*self._setpoint_cells))
        # The readings of one answer, all in one vector, coded whole: the simulator's frames, then the answers.
        self._layout = layout = binding.layout(*READINGS)
        self._readings = np.zeros(layout.size)
        # Where the prototype writes each reading (physics.readings_into's AT_* order) and where the flags go.
        self._at = np.array([layout.offsets[q] for q in (Quantity.LENGTH, Quantity.TENSION, Quantity.BRAKE,
                                                         Quantity.WRENCH, Quantity.FORCE_SATURATED, Quantity.TRUTH,
                                                         Quantity.CONTACT)], np.int64)
        self._fault_at = layout.offsets[Quantity.FAULT]
        self._feet = layout.view(self._readings, Quantity.FOOT)  # the walker's feet (truth), written by the prototype
        # The readings the sensor faults act on (views into them).
        self._lengths, self._tensions, self._wrench, self._saturated = (
            layout.view(self._readings, q) for q in (Quantity.LENGTH, Quantity.TENSION, Quantity.WRENCH,
                                                     Quantity.FORCE_SATURATED))
        self._brakes_read = layout.view(self._readings, Quantity.BRAKE)  # an answer run ahead: brakes changed since
        shape = self._last_setpoint.shape
        self._flags = np.zeros(shape, bool)  # the injected winch fault flags (winch_fault_flag)
        self._faulty, self._stale = np.zeros(shape, bool), np.zeros(shape, bool)
        self._max_tension = float(config.firmware.winch_max_tension_n)
        # The checks of each group of faults run only where the scenario has one.
        self._physics_faults = not self.faults.kinds.isdisjoint(PHYSICS_FAULTS)
        self._sensor_faults = not self.faults.kinds.isdisjoint(SENSOR_FAULTS)
        self._answers = (*binding.truth, *binding.answers)
        self._answer_block = binding.block(self._answers, layout)
        self._answer_sends = [(m.frame_id, m.codec.fd) for m in self._answers]
        self._counters = np.zeros(len(self._answers), np.int64)
        # The DBC's range of each reading's signals: what a node cannot encode it saturates and flags.
        self._low, self._high = np.full(layout.size, -np.inf), np.full(layout.size, np.inf)
        for quantity in (Quantity.LENGTH, Quantity.TENSION, Quantity.WRENCH, Quantity.TRUTH, Quantity.CONTACT,
                         Quantity.FOOT):
            layout.view(self._low, quantity)[:], layout.view(self._high, quantity)[:] = binding.limits(quantity)
        # The winches and sensors as faults name them.
        self._winches = [(p, i, name) for p, row in enumerate(binding.winches) for i, name in enumerate(row)]
        self._sensors = binding.sensors
        self._sync_id = binding.control.sync.frame_id
        self._brake_id = binding.control.brake.frame_id
        # Only what the nodes listen to: other traffic (and, on interfaces that
        # echo a node's own frames, its own) is filtered before any decoding.
        port.bus.set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False}
                              for i in (self._sync_id, self._brake_id, *self._setpoints)])
        self._warm_up()

    def _warm_up(self) -> None:
        """Load the nodes' kernels (the prototype loads its own) before the first
        SYNC: a numba cache load inside a real-time SYNC takes milliseconds. On
        scratch copies, with arguments of the types of every later call; the
        prototype's state and its noise are left as they were."""
        brake, readings = self.prototype.winches.brake, self._readings.copy()
        # One answer's path through, but the noise and the sending: the first SYNC finds it warm (its
        # first calls cost several times the later ones: rotation_vector's, each kernel's, the block's).
        self.prototype.dry_sample_into(readings, self._at)
        self.prototype.feet_into(self._feet.copy())
        saturate_into(readings, self._low, self._high, self._at, self._fault_at, self._flags, self._max_tension,
                      brake, self._faulty.copy())
        self._answer_block.encode(readings, self._counters)
        stale_into(0.0, self._last_setpoint, 0.0, brake, self._stale.copy())

    # -- one frame in ------------------------------------------------------------
    def handle(self, frame_id: int, data: bytes | bytearray) -> None:
        setpoint = self._setpoints.get(frame_id)
        if setpoint is not None:
            row, codec = setpoint
            if codec.intact(data):  # the others are ignored
                self._arrived_rows.append(row)
                self._arrived_frames.append(data)
                if not self.lockstep:
                    self._rows_in.add(row)
                    self._apply_setpoints()
                    self._answer_ahead_if_due(time.monotonic())
            return
        self._apply_setpoints()  # those that came before this frame
        codec = self.codec.by_id(frame_id)
        if codec is None:
            return
        try:
            values = codec.decode(data)
        except E2EError:
            return
        if frame_id == self._sync_id:
            self._on_sync(int(values[self.binding.control.sync_cycle]))
        elif frame_id == self._brake_id:
            self.commanded_hold = values[self.binding.control.brake_engage] == 1
            if self.commanded_hold:
                self.prototype.engage_brakes()
            else:
                self.prototype.release_brakes()
                if not self.lockstep:  # a release after the setpoints: the period may run now
                    self._answer_ahead_if_due(time.monotonic())

    def _apply_setpoints(self) -> None:
        """The setpoint frames that arrived, in one decoding, each winch's last one
        applied, stamped with when it came: the cycle in lock-step (they wait no
        longer than the next SYNC), the wall clock otherwise (they wait for nothing)."""
        rows = self._arrived_rows
        if not rows:
            return
        values = self._setpoint_values
        self._setpoint_block.decode_into(rows, self._arrived_frames, values)
        now = self.elapsed if self.lockstep else time.monotonic()
        if rows == self._every_row:
            platforms, cables, indices = self._every_cell
        else:
            cells = [self._setpoint_cells[row] for row in dict.fromkeys(rows)]
            platforms, cables, indices = (np.concatenate(column) for column in zip(*cells))
        self.prototype.apply_setpoints(platforms, cables, values[indices])
        self._last_setpoint[platforms, cables] = now
        rows.clear()
        self._arrived_frames.clear()

    def _brake_stale_winches(self, now: float, limit: float) -> None:
        stale, brake = self._stale, self.prototype.winches.brake
        if stale_into(now, self._last_setpoint, limit, brake, stale):
            newly = stale & ~brake
            self.prototype.engage_brakes(stale)
            if not self.lockstep:
                # No SYNC may ever come again (the controller died): report the
                # new state at once, as a CANopen node's EMCY would.
                self._send_heartbeats(None, newly)

    def _on_sync(self, sync_cycle: int) -> None:
        """SYNC(k): run the periods since the last SYNC (more than one when the
        controller skipped overrun cycles, or SYNC was lost), then answer stamped for k."""
        if self.cycle is None:
            k, elapsed = sync_cycle, sync_cycle
            self.first_elapsed = elapsed
        else:
            gap = self.binding.unwrap_sync(sync_cycle, self.cycle) - self.cycle
            if gap > MAX_SKIPPED_CYCLES:
                # A new controller counting from its own start: answer in its
                # count, while simulated time goes on by one period.
                k, gap = sync_cycle, 1
            else:
                k = self.cycle + gap
            elapsed = self.elapsed + gap
        if "sync_loss" in self.faults.kinds and self.faults.active("sync_loss", RIG, elapsed * self.period):
            return  # it never reached the nodes: no period run, no answer
        ahead, self._ahead, self._rows_in = self._ahead, None, set()
        if ahead is not None and gap == 1:  # its answer was sampled ahead: the brakes changed since as they are
            self.cycle, self.elapsed, t = k, elapsed, elapsed * self.period
            brake = self.prototype.winches.brake
            changed = brake != self._ahead_brake
            self._brakes_read[changed] = brake[changed]
        else:
            if ahead is not None:  # skipped or repeated: the physics is one period on already
                self.elapsed, elapsed = ahead, max(elapsed, ahead)
            t = self._run_periods(k, elapsed)
            if self._sample(t):
                self.prototype.engage_brakes(self._faulty)
        if not self.lockstep and "sync_loss" not in self.faults.kinds:
            self._synced_at = time.monotonic()  # the next period runs ahead of the next SYNC
        stamp = t if self.lockstep else None
        readings = self._readings
        counters, silenced = self._answer_counters(k)
        send = self.port.send  # as _put sends, less its call per frame
        for m, ((frame_id, fd), data) in enumerate(zip(self._answer_sends, self._answer_block.encode(readings,
                                                                                                     counters))):
            if m not in silenced:
                send(frame_id, data, stamp, fd)
        self.prototype.draw_ahead()  # the answer is out: the next one's noise and the walker's load now
        self.prototype.load_ahead()
        slot = k // self._heartbeat_every
        if self.lockstep and slot != self._heartbeat_slot:  # a heartbeat period began (skipped cycles included)
            self._heartbeat_slot = slot
            self._send_heartbeats(stamp)

    def _answer_ahead_if_due(self, now: float) -> None:
        """Wall clock: run the period after the last SYNC and sample the next
        answer now (``now``, monotonic) if it is due: the cycle's setpoint
        messages all came and no brake is engaged (a release follows the
        setpoints it comes with), or ``AHEAD_SHARE`` of the period passed since
        the SYNC. As the next SYNC would: the period run under the setpoints
        held, the physics faults applied at its end, the readings sampled, a
        winch that faulted braked."""
        if self._synced_at is None or self._ahead is not None:
            return
        complete = len(self._rows_in) == len(self._setpoints) and not self.prototype.winches.brake.any()
        if not complete and now - self._synced_at < AHEAD_SHARE * self.period:
            return
        elapsed = self.elapsed + 1
        self.prototype.advance(self.period)
        t = elapsed * self.period
        if self._physics_faults:
            self._apply_physics_faults(t)
        if self._sample(t):
            self.prototype.engage_brakes(self._faulty)
        self._ahead = elapsed
        self._ahead_brake[:] = self.prototype.winches.brake

    def _ahead_due(self) -> float | None:
        """When (monotonic) the next answer is to be run ahead at the latest; None when none waits."""
        if self._synced_at is None or self._ahead is not None:
            return None
        return self._synced_at + AHEAD_SHARE * self.period

    def _run_periods(self, k: int, elapsed: int) -> float:
        """The physics run to SYNC(k), ``elapsed`` periods from the start (the
        winches braked that waited too long for a setpoint, the physics faults
        applied); its time."""
        if self.cycle is not None:
            self.prototype.advance((elapsed - self.elapsed) * self.period)
        self.cycle, self.elapsed = k, elapsed
        if self.lockstep:
            # Counted in whole cycles, so the limit does not hang on round-off.
            self._brake_stale_winches(float(self.elapsed), float(round(self.timeout / self.period)))
        t = self.elapsed * self.period
        if self._physics_faults:
            self._apply_physics_faults(t)
        return t

    def _sample(self, t: float) -> bool:
        """The readings at ``t`` into ``self._readings`` (the true poses and feet
        too: the simulator's node has no flag to raise), the sensor faults and
        the winches' fault flags applied, the readings saturated; whether a winch
        faulted (``self._faulty``): its fault flag, or over-tension. A winch
        whose reading its frame cannot carry says so with its fault flag, a
        sensor with its saturation flag."""
        readings = self._readings
        self.prototype.sample_into(readings, self._at)
        self.prototype.feet_into(self._feet)
        if self._sensor_faults:
            self._apply_sensor_faults(t)
        if "winch_fault_flag" in self.faults.kinds:
            for p, i, node in self._winches:
                self._flags[p, i] = self.faults.active("winch_fault_flag", node, t) is not None
        return bool(saturate_into(readings, self._low, self._high, self._at, self._fault_at, self._flags,
                                  self._max_tension, self.prototype.winches.brake, self._faulty))

    def _answer_counters(self, k: int) -> tuple[np.ndarray, set[int] | tuple[()]]:
        """The alive counter of each answer message for SYNC(k), and the answers the faults silence."""
        counters, silenced = self._counters, ()
        counters[:] = k
        if self.faults.kinds:
            faulted = [self._faulted(message, k, heartbeat=False) for message in self._answers]
            silenced = {m for m, alive in enumerate(faulted) if alive is None}
            counters[:] = [k if alive is None else alive for alive in faulted]
        return counters, silenced

    def _apply_physics_faults(self, t: float) -> None:
        faults = self.faults
        if "estop" in faults.kinds and faults.active("estop", RIG, t) and not self.prototype.winches.brake.all():
            self.prototype.engage_brakes()
        if "cable_break" in faults.kinds:
            for p, i, node in self._winches:
                self.prototype.winches.broken[p, i] |= faults.active("cable_break", node, t) is not None
        if "winch_stuck" in faults.kinds:
            for p, i, node in self._winches:
                self.prototype.winches.stuck[p, i] = faults.active("winch_stuck", node, t) is not None

    def _apply_sensor_faults(self, t: float) -> None:
        """The sensor faults, on the readings just sampled (before their saturation)."""
        faults, lengths, wrench = self.faults, self._lengths, self._wrench
        if not faults.kinds.isdisjoint(("encoder_freeze", "encoder_jump")):
            for p, i, node in self._winches:
                if faults.active("encoder_freeze", node, t):
                    lengths[p, i] = self._frozen.setdefault((p, i), lengths[p, i])
                jump = faults.active("encoder_jump", node, t)
                if jump:
                    lengths[p, i] += jump.value
        if "tension_drift" in faults.kinds:
            for p, i, node in self._winches:
                drift = faults.active("tension_drift", node, t)
                if drift:
                    self._tensions[p, i] += drift.value * (t - drift.start_s)
        if not faults.kinds.isdisjoint(("wrench_saturation", "wrench_nan", "wrench_freeze")):
            for p, node in enumerate(self._sensors):
                if faults.active("wrench_freeze", node, t):
                    wrench[p] = self._frozen_wrench.setdefault(p, wrench[p].copy())
                if faults.active("wrench_nan", node, t):
                    wrench[p] = np.nan
                if faults.active("wrench_saturation", node, t):
                    wrench[p, 2] = -self.config.firmware.force_range_n
                    self._saturated[p] = 1.0

    def _send_heartbeats(self, stamp: float | None, winches: np.ndarray | None = None) -> None:
        """Every node's heartbeat, or only those carrying a state of ``winches``
        (a (platforms, cables) mask)."""
        brake = self.prototype.winches.brake
        sources = {Quantity.WINCH_STATE: np.where(brake, STATE_BRAKED, STATE_OPERATIONAL).ravel().tolist(),
                   Quantity.SENSOR_STATE: [STATE_OPERATIONAL] * len(self.binding.sensors)}
        for n, (message, cells) in enumerate(zip(self.binding.heartbeats, self._heartbeat_cells)):
            if winches is None or winches.flat[cells].any():
                alive = self._faulted(message, self._heartbeats_sent[n], heartbeat=True)
                if alive is not None:
                    self._put(message, message.codec.encode(message.fill(sources), alive), stamp)
                self._heartbeats_sent[n] += 1

    def _faulted(self, message: MessageBinding, alive: int, heartbeat: bool) -> int | None:
        """The alive counter ``message`` goes out with, as the simulator faults on
        its node let it: None when they silence it."""
        faults = self.faults
        if faults.kinds:
            t = self.elapsed * self.period
            if faults.silenced(message.node, heartbeat, t):
                return None
            if not heartbeat and message.codec.protected and faults.active("node_stale", message.node, t):
                return alive - 1  # a slow node: its answer belongs to the previous cycle
        return alive

    def _put(self, message: MessageBinding, data: bytes, stamp: float | None) -> None:
        """The one place a node's frame goes on the bus."""
        self.port.send(message.frame_id, data, stamp, message.codec.fd)

    # -- the node's own loop -----------------------------------------------------
    def trial_over(self, cycles: int, quiet_s: float) -> bool:
        """Whether a controller's trial of ``cycles`` cycles has ended: its last
        cycle served and then its brake command (the normal end), or, after a
        trip, its brake command and the bus quiet since for longer than a
        lock-step exchange may take (``quiet_s``)."""
        if self.cycle is None or not self.commanded_hold:
            return False
        return self.elapsed - self.first_elapsed >= cycles - 1 or quiet_s > self.config.control.lockstep_timeout_s

    def serve(self, poll_s: float = 0.05, cycles: int | None = None) -> None:
        """Handle frames until :meth:`stop` is called, or with ``cycles`` until
        a trial of that many cycles is over (:meth:`trial_over`). An exception
        stops the nodes (they fall silent, as crashed firmware would) and is
        kept in ``self.error``."""
        try:
            # Fine enough that a stale setpoint brakes within timeout + one period.
            poll_s = min(poll_s, self.timeout / 4, self.period / 4)
            self._serving.set()
            started = heard = time.monotonic()
            while not self._stop.is_set():
                due = None if self.lockstep else self._ahead_due()
                msg = self.port.recv(timeout=poll_s if due is None else min(poll_s, due - time.monotonic()))
                if msg is not None and not msg.is_error_frame and not msg.is_remote_frame:
                    self.handle(msg.arbitration_id, msg.data)  # a received frame's data: no one changes it
                if cycles is not None:
                    heard = time.monotonic() if msg is not None else heard
                    if self.trial_over(cycles, time.monotonic() - heard):
                        return
                if not self.lockstep:
                    now = time.monotonic()
                    self._brake_stale_winches(now, float(self.timeout))
                    # Heartbeats on the node's own clock, SYNC or not, as a CANopen
                    # heartbeat producer: check-bus hears the rig before any controller runs.
                    slot = int((now - started) / self.binding.heartbeat_period_s)
                    if slot != self._heartbeat_slot:
                        self._heartbeat_slot = slot
                        self._send_heartbeats(None)
                    self._answer_ahead_if_due(now)  # after the stale winches braked: the period runs with them
        except Exception as exc:  # noqa: BLE001 - reported by stop()
            self.error = exc

    def request_stop(self) -> None:
        """Ask :meth:`serve` to return after the frame in hand (a signal handler may)."""
        self._stop.set()

    def hold(self) -> None:
        """Engage every brake and report it in every node's heartbeat, as the
        rig's firmware does when it shuts down."""
        self._apply_setpoints()  # those that came before: the log shows them applied, then the hold
        self.prototype.engage_brakes()
        self._send_heartbeats(self.elapsed * self.period if self.lockstep else None)

    def start(self) -> None:
        """Serve in a thread; returns once the nodes listen (no SYNC is lost)."""
        self._thread = threading.Thread(target=self.serve, name="firmware-sim", daemon=True)
        self._thread.start()
        self._serving.wait(timeout=5.0)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.port.close()


def start_in_process(config_path: str, interface: str, channel: str, lockstep: bool, rate_hz: float,
                     faults: list[dict] = (), duration_s: float | None = None) -> FirmwareNodes:
    """Entry point ``cdli_hil.firmware:sim``: the prototype's nodes in a thread of
    this process, on their own bus. Takes plain values only, so the caller needs
    nothing of this package but the CAN frames. ``rate_hz`` is the controller's
    SYNC rate: each SYNC advances the prototype by one period of it. ``faults``
    are a scenario's faults as plain dicts (:mod:`firmware_sim.faults`). ``duration_s``
    is the controller's trial length (default: the config's), which the walker's gait ends with."""
    from cdli_hil.config import load_config
    from cdli_hil.drivers.bus import BusOptions, open_bus

    config = load_config(config_path).with_rate(rate_hz)
    if duration_s is not None:
        config = config.with_duration(duration_s)
    options = BusOptions(interface=interface, channel=channel).on(config.bus)  # CAN FD where the config says so
    bus = open_bus(options, lockstep=lockstep)
    nodes = nodes_on_bus(config, bus, lockstep, faults, bitrate_switch=options.bitrate_switch)
    nodes.start()
    return nodes


def nodes_on_bus(config: Config, bus, lockstep: bool, faults: list[dict] = (), log_path: str | None = None,
                 bitrate_switch: bool = False) -> FirmwareNodes:
    """The prototype's nodes on ``bus``, behind a :class:`FaultyBus` when
    ``faults`` (plain dicts) include bus faults; their CAN FD frames go with
    the bit-rate switch with ``bitrate_switch``."""
    parsed = [Fault.from_dict(f) for f in faults]
    nodes_class = FirmwareNodes
    if config.rig_driver == "cia402":  # the winches are CiA 402 drives (the rig of the same name drives them)
        from firmware_sim.cia402 import Cia402Nodes
        nodes_class = Cia402Nodes
    faulty = None
    if any(f.kind in BUS_KINDS for f in parsed):
        frame_ids = {m.name: m.frame_id for m in FrameCodec(config.dbc_path).db.messages}
        if nodes_class is not FirmwareNodes:  # a winch's DBC messages name its drive's CANopen frames
            frame_ids.update(nodes_class.frame_ids(config))
        bus = faulty = FaultyBus(bus, parsed, frame_ids, now=lambda: 0.0)
    nodes = nodes_class(config, CanPort(bus, log_path, bitrate_switch), lockstep=lockstep, faults=parsed)
    if faulty is not None:
        faulty.now = lambda: nodes.elapsed * nodes.period  # the time of the frames being sent
    return nodes

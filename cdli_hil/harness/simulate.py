"""``cdli-hil simulate``: the closed loop against the simulated prototype.

The firmware backend is found by name in the ``cdli_hil.firmware`` entry-point
group (the simulator registers ``sim``), started with plain values (config path,
bus interface and channel, control rate, faults, the trial's length: its walker's gait ends with
the controller's) and reached only through CAN frames, exactly as the real firmware would be.
It returns a handle with ``stop()`` and, where the backend reports one, ``error`` (the
exception that stopped its nodes, None while they serve): a simulator that fails fails the
run, with its error in one line (:class:`SimulatorError`), rather than leaving a trip on
silent nodes for the real cause.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path

from ..config import Config
from ..cycle.controller import check_gait_in_box
from ..cycle.data import CycleInputs
from ..cycle.rig import Rig, RigError, rig_factory
from ..drivers.bus import BusOptions
from ..plugins import FIRMWARE, entry_point
from ..runtime.affinity import one_cpu
from ..runtime.trial import TrialOutcome, admit_schedule, prepare_run_folder, run_trial

SIM_CHANNEL = "cdli-sim"
REALTIME_SWITCH_INTERVAL_S = 0.0005


class SimulatorError(RigError):
    """The simulator stopped on an error of its own: the trial says nothing of the controller."""


class _WatchedRig(Rig):
    """The DBC rig, watching the in-process simulator it talks to: once the
    simulator has stopped on an error nothing will answer, so its cycles are
    read without waiting for frames (the watchdog trips on them at once and
    the run ends in a few cycles, not a lock-step timeout each)."""

    def __init__(self, rig: Rig, firmware):
        self.rig, self.firmware = rig, firmware
        self.names = rig.names
        self.failed_at: int | None = None  # the first cycle read with the simulator stopped

    def read(self, k: int, deadline: float) -> CycleInputs:
        if getattr(self.firmware, "error", None) is not None:
            self.failed_at = k if self.failed_at is None else self.failed_at
            deadline = time.perf_counter()
        return self.rig.read(k, deadline)

    def prepare(self) -> None:
        self.rig.prepare()

    def write(self, k: int, setpoints) -> None:
        self.rig.write(k, setpoints)

    def brake(self, k: int, reason: int) -> None:
        self.rig.brake(k, reason)

    def release(self, k: int) -> None:
        self.rig.release(k)

    def flush(self) -> None:
        self.rig.flush()

    def config_tables(self) -> dict:
        return self.rig.config_tables()

    def close(self) -> None:
        self.rig.close()


def start_firmware(name: str, config: Config, options: BusOptions, lockstep: bool, faults: tuple[dict, ...] = ()):
    start = entry_point(FIRMWARE, name).load()  # raises PluginError, naming what is installed
    return start(str(config.path), options.interface, options.channel, lockstep, config.control.rate_hz, list(faults),
                 config.trial.duration_s)


def simulate(config: Config, out: Path, lockstep: bool = True, show_progress: bool = True,
             firmware: str = "sim", faults: tuple[dict, ...] = (), on_cycle: Callable[[int], None] | None = None,
             can_log: str = "can.log", ignore_bus_load: bool = False, any_cpu: bool = False,
             overwrite: bool = False) -> TrialOutcome:
    """Run one trial and write the run folder ``out``; ``faults`` (a scenario's)
    are handed to the firmware backend; ``on_cycle`` as for :func:`run_trial`;
    ``can_log``'s suffix picks the CAN log's python-can format (.log, .blf, .asc...).
    The virtual bus carries anything, so the schedule is judged against the
    configured bus, as ``run`` judges it (:func:`admit_schedule`; ``ignore_bus_load``
    runs one over the limit, with a warning).
    In lock-step the controller's and the simulator's threads share one CPU
    (:func:`~cdli_hil.runtime.affinity.one_cpu`; ``any_cpu``:
    wherever the kernel puts them), recorded as ``cpu`` in the summary.
    A run already in ``out`` is refused unless ``overwrite`` (:func:`prepare_run_folder`).
    The simulated rig is never latched: the latch is a real rig's (``cdli-hil run``).
    Raises :class:`SimulatorError` when the simulator stopped on an error
    (the run folder is written all the same)."""
    bus_load = admit_schedule(config, ignore_bus_load)  # before the run folder: a refused run leaves none
    if config.control.mode == "prescribed":
        check_gait_in_box(config)
    prepare_run_folder(out, overwrite, can_log)
    options = BusOptions(interface="virtual", channel=SIM_CHANNEL)
    mode = "lock-step" if lockstep else "real-time"
    # The config's rig driver (the DBC's, or the CiA 402 drives'): a DBC lacking a message fails here, before anything starts
    rig = rig_factory(config.rig_driver)(config, options, mode, out / can_log)
    # The simulator's thread, started in the block, inherits the CPU.
    with one_cpu(lockstep and not any_cpu) as cpu:
        try:
            firmware_nodes = start_firmware(firmware, config, options, lockstep, faults)
        except BaseException:
            rig.close()
            raise
        switch_interval = sys.getswitchinterval()
        if not lockstep:
            # Controller and simulator threads share one interpreter: hand it over
            # every 0.5 ms instead of 5 ms, or frames miss a 10 ms period's deadline.
            sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)
        watched = _WatchedRig(rig, firmware_nodes)
        try:
            outcome = run_trial(config, out, watched, mode, show_progress,
                                extra_summary={"bus_load": bus_load, "cpu": cpu, "can_log": can_log}, on_cycle=on_cycle)
        finally:
            sys.setswitchinterval(switch_interval)
            firmware_nodes.stop()
    error = getattr(firmware_nodes, "error", None)
    if error is not None:
        at = "" if watched.failed_at is None else f" before cycle {watched.failed_at}"
        raise SimulatorError(f"the simulator '{firmware}' stopped on an error{at}: {type(error).__name__}: "
                             f"{' '.join(str(error).split())} (the run in {out} is void)")
    return outcome


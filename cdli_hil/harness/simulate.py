"""``cdli-hil simulate``: the closed loop against the simulated prototype.

The firmware backend is found by name in the ``cdli_hil.firmware`` entry-point
group (the simulator registers ``sim``), started with plain values (config path,
bus interface and channel, control rate, faults, the trial's length: its walker's gait ends with
the controller's) and reached only through CAN frames, exactly as the real firmware would be.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from importlib.metadata import entry_points
from pathlib import Path

from ..config import Config
from ..drivers.bus import BusOptions
from ..drivers.nodes import open_dbc_rig
from ..runtime.trial import TrialOutcome, run_trial

SIM_CHANNEL = "cdli-sim"
REALTIME_SWITCH_INTERVAL_S = 0.0005


def start_firmware(name: str, config: Config, options: BusOptions, lockstep: bool, faults: tuple[dict, ...] = ()):
    found = entry_points(group="cdli_hil.firmware", name=name)
    if not found:
        raise RuntimeError(f"no firmware backend '{name}' installed (entry-point group cdli_hil.firmware); "
                           "install the project with pip install -e .")
    start = next(iter(found)).load()
    return start(str(config.path), options.interface, options.channel, lockstep, config.control.rate_hz, list(faults),
                 config.trial.duration_s)


def simulate(config: Config, out: Path, lockstep: bool = True, show_progress: bool = True,
             firmware: str = "sim", faults: tuple[dict, ...] = (), on_cycle: Callable[[int], None] | None = None,
             can_log: str = "can.log") -> TrialOutcome:
    """Run one trial and write the run folder ``out``; ``faults`` (a scenario's)
    are handed to the firmware backend; ``on_cycle`` as for :func:`run_trial`;
    ``can_log``'s suffix picks the CAN log's python-can format (.log, .blf, .asc...)."""
    out.mkdir(parents=True, exist_ok=True)
    options = BusOptions(interface="virtual", channel=SIM_CHANNEL)
    mode = "lock-step" if lockstep else "real-time"
    rig = open_dbc_rig(config, options, mode, out / can_log)  # a DBC lacking a message fails here, before anything starts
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
    try:
        return run_trial(config, out, rig, mode, show_progress, on_cycle=on_cycle)
    finally:
        sys.setswitchinterval(switch_interval)
        firmware_nodes.stop()


"""``cdli-hil simulate``: the closed loop against the simulated prototype.

The firmware backend is found by name in the ``cdli_hil.firmware`` entry-point
group (the simulator registers ``sim``), started with plain values (config path,
bus interface and channel, control rate) and reached only through CAN frames, exactly as the
real firmware would be.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path

from tqdm import tqdm

from .config import Config
from .controller import Controller
from .drivers.bus import BusOptions, CanPort, open_bus
from .drivers.codec import FrameCodec
from .drivers.nodes import RigIO
from .runlog import CycleLog, plot_run, summarise, write_summary
from .safety.watchdog import Watchdog
from .scheduler import LockStepClock, RealTimeClock, Scheduler

SIM_CHANNEL = "cdli-sim"
REALTIME_SWITCH_INTERVAL_S = 0.0005


def start_firmware(name: str, config: Config, options: BusOptions, lockstep: bool, faults: tuple[dict, ...] = ()):
    found = entry_points(group="cdli_hil.firmware", name=name)
    if not found:
        raise RuntimeError(f"no firmware backend '{name}' installed (entry-point group cdli_hil.firmware); "
                           "install the project with pip install -e .")
    start = next(iter(found)).load()
    return start(str(config.path), options.interface, options.channel, lockstep, config.control.rate_hz, list(faults))


@dataclass(frozen=True)
class SimulationOutcome:
    summary: dict
    exit_code: int
    out: Path


def simulate(config: Config, out: Path, lockstep: bool = True, show_progress: bool = True,
             firmware: str = "sim", faults: tuple[dict, ...] = ()) -> SimulationOutcome:
    """Run one trial and write the run folder ``out``; ``faults`` (a scenario's)
    are handed to the firmware backend."""
    out.mkdir(parents=True, exist_ok=True)
    codec = FrameCodec(config.dbc_path)
    options = BusOptions(interface="virtual", channel=SIM_CHANNEL)
    period = config.control.period_s
    cycles = int(round(config.trial.duration_s / period))
    firmware_nodes = start_firmware(firmware, config, options, lockstep, faults)
    port = CanPort(open_bus(options, lockstep=lockstep), out / "can.log")
    log = CycleLog(out / "cycles.csv")
    clock = (LockStepClock(period, config.control.lockstep_timeout_s) if lockstep
             else RealTimeClock(period, config.control.deadline_fraction))
    scheduler = Scheduler(config, RigIO(codec, port, period, lockstep, config.safety.heartbeat_timeout_s), Controller(config), Watchdog(config), log, clock)
    wall0 = time.perf_counter()
    def on_signal(signum, frame):
        scheduler.request_stop(signal.Signals(signum).name)

    handlers = {}
    if threading.current_thread() is threading.main_thread():
        handlers = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    switch_interval = sys.getswitchinterval()
    if not lockstep:
        # Controller and simulator threads share one interpreter: hand it over
        # every 0.5 ms instead of 5 ms, or frames miss a 10 ms period's deadline.
        sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)
    try:
        with tqdm(total=cycles, unit="cycle", disable=not show_progress, leave=False) as bar:
            result = scheduler.run(cycles, progress=lambda n: bar.update(1))
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        sys.setswitchinterval(switch_interval)
        log.close()
        port.close()
        firmware_nodes.stop()
    wall = time.perf_counter() - wall0
    summary = summarise(out / "cycles.csv", config.control.rate_hz, result.safety_state, {
        "mode": "lock-step" if lockstep else "real-time",
        "trip": result.trip_detail,
        "overruns": result.overruns,
        "trip_cycle": None if scheduler.watchdog.trip is None else scheduler.watchdog.trip.cycle,
        "brakes_engaged_cycle": result.brakes_confirmed_cycle,
        "sim_speed_x_realtime": result.cycles * period / wall,
        "config": str(config.path),
    })
    write_summary(out, summary)
    if scheduler.trip_record is not None:
        (out / "trip.json").write_text(json.dumps(scheduler.trip_record, indent=2, default=float) + "\n")
    plot_run(out, out / "cycles.csv")
    return SimulationOutcome(summary, exit_code(result.safety_state, scheduler.stop_reason), out)


def exit_code(safety_state: str, stop_reason: str | None) -> int:
    """0 for a normal end, 2 for the safe state, 128 + the signal's number for
    a run interrupted by SIGINT or SIGTERM (the shell's convention)."""
    if stop_reason is not None and safety_state == "interrupted":
        return 128 + int(signal.Signals[stop_reason])
    return 0 if safety_state == "ok" else 2


def format_summary(summary: dict) -> str:
    lines = [f"{'cycles':<28}{summary['cycles']} at {summary['rate_hz']:g} Hz ({summary['mode']})"]
    for name, p in summary["platforms"].items():
        te = p["tracking_error_mm"]
        wr = p["wrench_residual_n"]
        lines.append(f"{name + ' tracking error':<28}rms {te['rms']:.3f} mm, max {te['max']:.3f} mm")
        lines.append(f"{name + ' wrench residual':<28}rms {wr['rms']:.2e} N, max {wr['max']:.2e} N")
    tn = summary["tension_n"]
    lines.append(f"{'tension setpoints':<28}{tn['min']:.1f} .. {tn['max']:.1f} N, largest step {summary['max_tension_step_n']:.1f} N")
    ct = summary["cycle_time_us"]
    lines.append(f"{'cycle time':<28}p50 {ct['p50']:.0f} us, p99 {ct['p99']:.0f} us, max {ct['max']:.0f} us")
    lines.append(f"{'simulation speed':<28}{summary['sim_speed_x_realtime']:.1f} x real time")
    lines.append(f"{'safety state':<28}{summary['safety_state']}" + (f" ({summary['trip']})" if summary["trip"] else ""))
    lines.append(f"{'log sha256':<28}{summary['log_sha256'][:16]}...")
    return "\n".join(lines)

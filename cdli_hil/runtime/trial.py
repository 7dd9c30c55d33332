"""One trial of the controller on an open CAN port, written to a run folder.

Shared by ``simulate`` (the simulator on the virtual bus), ``replay`` and
``run`` (any rig): the scheduler's loop with SIGINT/SIGTERM turned into a safe
stop, every file closed on every exit path, then ``summary.json``, ``trip.json``
(when tripped) and the plots.
"""

from __future__ import annotations

import json
import logging
import signal
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from ..config import Config
from ..cycle.controller import Controller
from ..cycle.rig import Rig
from ..drivers.busload import BusLoadError, check_bus_load, describe_bus
from ..safety.watchdog import Watchdog
from .exitcode import ExitCode
from .runlog import CycleLog, plot_run, summarise, write_summary
from .scheduler import LockStepClock, ObservedClock, RealTimeClock, RunResult, Scheduler

# Listen-only: how long without another controller's SYNC before a cycle is
# counted as missed, and how long to wait for the first one.
_LOG = logging.getLogger(__name__)
SYNC_SILENCE_PERIODS = 10
FIRST_SYNC_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class TrialOutcome:
    """A trial's summary, exit code and run folder; ``message`` the one line
    for stderr when the trial ended in error rather than in a state."""

    summary: dict
    exit_code: ExitCode
    out: Path
    message: str | None = None


def admit_schedule(config: Config, ignore: bool = False, bitrate: int | None = None, fd: bool | None = None,
                   data_bitrate: int | None = None) -> dict:
    """The bus-load check of ``run`` and ``simulate``, before anything is sent:
    raises :class:`BusLoadError` for a schedule over the limit (see
    :class:`~cdli_hil.drivers.busload.Verdict`) unless ``ignore``, which warns
    on stderr instead. Returns ``summary.json``'s ``bus_load`` record."""
    try:
        verdict, ignored = check_bus_load(config, bitrate=bitrate, fd=fd, data_bitrate=data_bitrate), False
    except BusLoadError as exc:
        if not ignore:
            raise
        verdict, ignored = exc.verdict, True
        print(f"cdli-hil: warning: bus-load limit ignored (--ignore-bus-load): {exc.what}", file=sys.stderr)
    load = verdict.all
    return {"dbc": load.dbc_path.name, "bus": describe_bus(load.bus), "rate_hz": load.rate_hz,
            "load": load.load, "rig_load": verdict.rig.load, "simulator_load": verdict.simulator_load,
            "limit": load.bus.load_limit, "accepted": verdict.accepted, "ignored": ignored,
            "max_rate_hz": None if verdict.max_rate_hz == float("inf") else verdict.max_rate_hz}


def make_clock(config: Config, mode: str, rig: Rig):
    period = config.control.period_s
    if mode == "lock-step":
        return LockStepClock(period, config.control.lockstep_timeout_s)
    if mode == "real-time":
        return RealTimeClock(period, config.control.deadline_fraction)
    return ObservedClock(rig, period, SYNC_SILENCE_PERIODS * period, FIRST_SYNC_TIMEOUT_S)


def run_trial(config: Config, out: Path, rig: Rig, mode: str, show_progress: bool = True,
              extra_summary: dict | None = None, on_cycle: Callable[[int], None] | None = None,
              cycles: int | None = None, controller: Controller | None = None) -> TrialOutcome:
    """Run ``config``'s trial on ``rig`` (closed by the time this returns).

    ``mode`` is ``lock-step``, ``real-time`` or ``listen-only``. ``on_cycle`` is
    called after every cycle with the number done (progress, tests). ``cycles``
    (default: the trial's duration) stops it earlier or later than the gait's
    end, as a replay of a recording that ended early (a trip) does.
    ``controller``: one built before ``rig`` was opened (its kernels load in
    seconds, and an open bus meanwhile queues frames: a full receive buffer
    drops the first cycle's answers); built here otherwise.
    """
    period = config.control.period_s
    if cycles is None:
        cycles = int(round(config.trial.duration_s / period))
    requested: list[str] = []  # signals, from before the scheduler exists on
    scheduler: Scheduler | None = None

    def on_signal(signum, frame):
        requested.append(signal.Signals(signum).name)
        if scheduler is not None:
            scheduler.request_stop(requested[0])

    handlers = {}
    if threading.current_thread() is threading.main_thread():
        handlers = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    log = None
    _LOG.info("trial: %d cycles at %g Hz, %s, into %s", cycles, config.control.rate_hz, mode, out)
    try:
        log = CycleLog(out / "cycles.csv", 2.0 * config.tension.min_n)
        # Building the controller loads (or compiles) its kernels: a signal meanwhile
        # stops the trial at its first cycle, through the safe state like any other.
        scheduler = Scheduler(config, rig, controller or Controller(config), Watchdog(config), log,
                              make_clock(config, mode, rig))
        if requested:
            scheduler.request_stop(requested[0])
        with tqdm(total=cycles, unit="cycle", disable=not show_progress, leave=False) as bar:
            def progress(done: int) -> None:
                bar.update(1)
                if on_cycle is not None:
                    on_cycle(done)
            result = scheduler.run(cycles, progress=progress)
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        if log is not None:
            log.close()
        rig.close()
    summary = summarise(out / "cycles.csv", config.control.rate_hz, result.safety_state, {
        "mode": mode,
        "duration_s": config.trial.duration_s,
        "trip": result.trip_detail,
        "overruns": result.overruns,
        "trip_cycle": None if scheduler.watchdog.trip is None else scheduler.watchdog.trip.cycle,
        "brakes_engaged_cycle": result.brakes_confirmed_cycle,
        "config": str(config.path),
        "cycles_heard": log.cycles_heard,
        **(extra_summary or {}),
    })
    summary["wall_s"] = result.wall_s
    summary["sim_speed_x_realtime"] = result.cycles * period / result.wall_s if result.wall_s > 0 else None
    write_summary(out, summary)
    if scheduler.trip_record is not None:
        (out / "trip.json").write_text(json.dumps(scheduler.trip_record, indent=2, default=float) + "\n")
    plot_run(out, out / "cycles.csv")
    _LOG.info("trial ended after %d cycles: %s", result.cycles, summary["safety_state"])
    return TrialOutcome(summary, exit_code(result, scheduler.stop_reason), out)


def exit_code(result: RunResult, stop_reason: str | None) -> ExitCode:
    """A normal end, the safe state, or the signal that interrupted the run
    (128 + its number, the shell's convention)."""
    if stop_reason is not None and result.safety_state == "interrupted":
        return ExitCode.TERMINATED if stop_reason == "SIGTERM" else ExitCode.INTERRUPTED
    return ExitCode.OK if result.safety_state == "ok" else ExitCode.SAFE_STATE

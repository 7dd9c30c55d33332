"""``cdli-hil run``: the controller as its own program on any python-can bus.

``--realtime`` here is the process's real-time tuning (SCHED_FIFO, locked
memory, frozen garbage collector); the clock is chosen by the mode options.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .common import ExitCode, add_bus, add_trial, bus_options, command_config, count, overwrites, print_trial


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("run", help="the controller on a CAN bus (vcan0, an adapter), real time")
    add_trial(p, "runs/run")
    p.add_argument("--realtime", action="store_true", help="ask for SCHED_FIFO, locked memory and a frozen garbage collector")
    p.add_argument("--priority", type=count(1, 99), default=80, help="SCHED_FIFO priority with --realtime (default: %(default)s)")
    modes = p.add_mutually_exclusive_group()
    modes.add_argument("--listen-only", action="store_true",
                       help="commissioning: follow another controller's SYNC, decode and estimate, send nothing")
    modes.add_argument("--lockstep", action="store_true",
                       help="simulated time, one period per exchange (with python -m firmware_sim --lockstep)")
    add_bus(p)
    return p


def handle(args) -> ExitCode:
    from ..runtime.run import run

    mode = "listen-only" if args.listen_only else "lock-step" if args.lockstep else "real-time"
    config = command_config(args)
    return print_trial(run(config, Path(args.out), bus_options(args, config), mode,
                           realtime_priority=args.priority if args.realtime else None, show_progress=not args.quiet,
                           can_log=args.can_log, ignore_bus_load=args.ignore_bus_load,
                           overwrite=overwrites(args)))

"""``cdli-hil reset``: clear the latched safe state once a fresh look at the rig finds no cause.

A refusal (the cause persists) exits with the safe state's code: the rig stays latched.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .common import ExitCode, add_bus, add_config, bus_options, command_config, fail, number, out_folder


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("reset", help="clear the latched safe state once a fresh look at the rig finds no cause")
    add_config(p)
    p.add_argument("--runs", type=out_folder, default="runs",
                   help="the folder holding the run folders and latch.json (default: %(default)s)")
    p.add_argument("--seconds", type=number(unit="s"), default=0.5, help="how long the rig is judged (default: %(default)s)")
    add_bus(p)
    return p


def handle(args) -> ExitCode:
    from ..runtime.run import reset
    from ..safety.latch import LATCH_NAME, Latch
    from ..safety.watchdog import ResetRefused

    config = command_config(args)
    latch = Latch(Path(args.runs) / LATCH_NAME)
    cycles = max(1, int(round(args.seconds * config.control.rate_hz)))
    try:
        record = reset(config, bus_options(args, config), latch, cycles)
    except ResetRefused as exc:
        return fail(str(exc), ExitCode.SAFE_STATE)
    if record is None:
        print(f"nothing to reset: no {latch.path}")
    else:
        of = f" of {record['run']}" if record["run"] else ""
        print(f"reset: {record['reason']}{of} cleared after {cycles} clean cycles")
    return ExitCode.OK

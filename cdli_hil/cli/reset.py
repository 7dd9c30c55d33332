"""``cdli-hil reset``: clear the latched safe state once a fresh look at the rig finds no cause.

The latch is the rig's, found by the same bus options (and config) the run was
given, in the state folder (:mod:`cdli_hil.safety.latch`). A refusal (the cause
persists) exits with the safe state's code: the rig stays latched.
"""

from __future__ import annotations

import argparse

from .common import ExitCode, add_bus, add_config, bus_options, command_config, fail, number


class _RunsIsGone(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        parser.exit(ExitCode.ERROR, f"{parser.prog}: error: --runs is gone: the latch belongs to the rig, not to a "
                                    "folder of runs; give the run's bus options (-i, -c) and nothing else\n")


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("reset", help="clear the latched safe state once a fresh look at the rig finds no cause",
                       description="Clear the rig's latch (the rig named by the bus options, as 'run' was given "
                                   "them; kept in $CDLI_HIL_STATE_DIR, else $XDG_STATE_HOME/cdli-hil, else "
                                   "~/.local/state/cdli-hil, under latch/) once a fresh look finds no cause.")
    add_config(p)
    p.add_argument("--seconds", type=number(unit="s"), default=0.5, help="how long the rig is judged (default: %(default)s)")
    p.add_argument("--runs", nargs="?", action=_RunsIsGone, help=argparse.SUPPRESS)
    add_bus(p)
    return p


def handle(args) -> ExitCode:
    from ..runtime.run import reset
    from ..safety.latch import Latch
    from ..safety.watchdog import ResetRefused

    config = command_config(args)
    options = bus_options(args, config)
    latch = Latch.of_rig(options)
    cycles = max(1, int(round(args.seconds * config.control.rate_hz)))
    try:
        record = reset(config, options, latch, cycles)
    except ResetRefused as exc:
        return fail(str(exc), ExitCode.SAFE_STATE)
    if record is None:
        print(f"nothing to reset: the rig ({latch.rig}) is not latched (no {latch.path})")
    else:
        of = f" of {record['run']}" if record["run"] else ""
        print(f"reset: {record['reason']}{of} cleared after {cycles} clean cycles")
    return ExitCode.OK

"""The ``cdli-hil`` command line: one module per command, joined here.

Each command module adds its subparser (``add_parser``) and handles it
(``handle``); what several share is in :mod:`.common`. ``main`` turns every
failure that escapes a handler into one line and its :class:`ExitCode`, so no
command ends in a traceback.
"""

from __future__ import annotations

import argparse
import traceback

from ..config import ConfigError
from ..cycle.rig import RigError
from ..drivers.bus import BusError
from ..drivers.codec import DbcError
from ..plugins import PluginError, installed_version
from ..runtime.logs import log_to_stderr
from ..safety.latch import Latched
from . import (
    bench,
    brake_test,
    bus_load,
    campaign,
    check_bus,
    config_cmd,
    experiment,
    faults,
    replay,
    reset,
    run,
    simulate,
    workspace,
)
from .common import ExitCode, fail

COMMANDS = (simulate, run, reset, check_bus, workspace, experiment, faults, bench, replay, bus_load, campaign, brake_test,
            config_cmd)


class _Parser(argparse.ArgumentParser):
    """argparse, with a bad command line exiting as any other bad input (argparse's
    own 2 is the safe state's code here) in one line, without the usage (``--help``
    has it); the subcommands' parsers inherit it."""

    def error(self, message: str):
        self.exit(ExitCode.ERROR, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _add_verbose(parser: argparse.ArgumentParser, default) -> None:
    parser.add_argument("-v", "--verbose", action="count", default=default,
                        help="log the stack's progress on stderr (bus opened, trial begun and ended, safe state); "
                             "-vv also its debugging messages")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cdli-hil", description="Hardware-in-the-loop stack of a cable-driven locomotion interface")
    parser.add_argument("--version", action="version", version=f"%(prog)s {installed_version() or '(not installed: no version)'}")
    _add_verbose(parser, 0)
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        p = command.add_parser(sub)
        p.set_defaults(handle=command.handle)
        _add_verbose(p, argparse.SUPPRESS)  # after the command too; absent there, the one before it stands
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log_to_stderr("cdli-hil", args.verbose)
    try:
        return args.handle(args)
    except Latched as exc:
        return fail(str(exc), ExitCode.SAFE_STATE)
    except (ConfigError, DbcError, BusError, RigError, PluginError) as exc:
        return fail(f"error: {exc}")
    except OSError as exc:
        return fail(f"error: {exc.filename}: {exc.strerror}" if exc.filename else f"error: {exc}")
    except KeyboardInterrupt:  # outside a trial, which turns SIGINT into a safe stop of its own
        return fail("interrupted", ExitCode.INTERRUPTED)
    except Exception as exc:
        where = traceback.extract_tb(exc.__traceback__)[-1]
        return fail(f"error: {type(exc).__name__}: {exc} ({where.filename}:{where.lineno})")

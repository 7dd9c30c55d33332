"""What several commands share, defined once so that it means the same on each:
the config file, python-can's bus options, the trial's options, ``--json``,
the one-line failure and the exit codes.

The command modules import the harness, runtime and drivers inside their
handlers, not here: ``--help`` and the quick commands then do not load the
compiled kernels.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import can.cli

from ..config import DEFAULT_CONFIG, Config, load_config
from ..drivers.bus import BusOptions
from ..runtime.exitcode import ExitCode

__all__ = ["ExitCode", "add_bus", "add_config", "add_json", "add_out", "add_quiet", "add_rate", "add_trial",
           "bus_options", "command_config", "fail", "print_trial", "write_json"]


def add_config(parser: argparse.ArgumentParser, default: str | None = str(DEFAULT_CONFIG),
               default_help: str = "%(default)s") -> None:
    parser.add_argument("--config", default=default, help=f"rig configuration (TOML); default: {default_help}")


def add_rate(parser: argparse.ArgumentParser, default_help: str = "from config") -> None:
    parser.add_argument("--rate", type=float, help=f"control rate in Hz, 1..1000 (default: {default_help})")


def add_out(parser: argparse.ArgumentParser, default: str, what: str = "run folder") -> None:
    parser.add_argument("--out", default=default, help=f"{what} (default: %(default)s)")


def add_quiet(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def add_json(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--json", help=f"also write the {what} as JSON")


def add_trial(parser: argparse.ArgumentParser, out: str) -> None:
    """The options of a trial that ``simulate`` and ``run`` both start."""
    add_config(parser)
    add_out(parser, out)
    parser.add_argument("--duration", type=float, help="trial length in seconds (default: from config)")
    add_rate(parser)
    add_quiet(parser)
    parser.add_argument("--can-log", default="can.log", help="the CAN log's name in the run folder; its suffix "
                                                             "picks the python-can format (.log candump, .blf, .asc, .csv)")


def add_bus(parser: argparse.ArgumentParser) -> None:
    """python-can's standard bus options, and whether to read its config files."""
    parser.add_argument("--ignore-config", action="store_true", help="do not read python-can's configuration files")
    can.cli.add_bus_arguments(parser)


def bus_options(args: argparse.Namespace) -> BusOptions:
    """The options of :func:`add_bus` as BusOptions (python-can leaves out of
    ``args`` the ones not given)."""
    kwargs = dict(getattr(args, "bus_kwargs", None) or {})
    if getattr(args, "timing", None) is not None:
        kwargs["timing"] = args.timing
    return BusOptions(interface=getattr(args, "interface", None), channel=getattr(args, "channel", None),
                      bitrate=getattr(args, "bitrate", None), fd=bool(getattr(args, "fd", False)),
                      data_bitrate=getattr(args, "data_bitrate", None), kwargs=kwargs, ignore_config=args.ignore_config)


def command_config(args: argparse.Namespace) -> Config:
    """``--config`` with ``--rate`` and ``--duration`` applied where the command has them and they were given."""
    config = load_config(args.config)
    if getattr(args, "rate", None) is not None:
        config = config.with_rate(args.rate)
    if getattr(args, "duration", None) is not None:
        config = config.with_duration(args.duration)
    return config


def write_json(path: str, data) -> None:
    Path(path).write_text(json.dumps(data, indent=2) + "\n")


def print_trial(outcome) -> ExitCode:
    """A trial's summary table and run folder; its exit code."""
    from ..harness.simulate import format_summary

    print(format_summary(outcome.summary))
    print(f"run folder: {outcome.out}")
    return ExitCode(outcome.exit_code)


def fail(message: str, code: ExitCode = ExitCode.ERROR) -> ExitCode:
    """The one line on stderr that a failure gets; ``code`` to return."""
    print(f"cdli-hil: {message}", file=sys.stderr)
    return code

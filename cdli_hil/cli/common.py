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
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path

import can.cli
from can.io.logger import MESSAGE_WRITERS

from ..config import DEFAULT_CONFIG, Config, load_config
from ..drivers.bus import BusOptions
from ..runtime.exitcode import ExitCode

__all__ = ["ExitCode", "add_bus", "add_config", "add_json", "add_out", "add_quiet", "add_rate", "add_trial",
           "bus_options", "command_config", "count", "fail", "number", "out_folder", "overwrites", "print_trial",
           "write_json"]


def number(low: float = 0.0, high: float = math.inf, above: bool = True, unit: str = "") -> Callable[[str], float]:
    """An argparse type: a finite number above ``low`` (or from it, ``above=False``)
    up to ``high``; inf, nan and values out of range are refused by argparse."""
    unit = f" {unit}" if unit else ""
    if high < math.inf and not above:
        wanted = f"within {low:g}..{high:g}{unit}"
    else:
        wanted = f"{'>' if above else '>='} {low:g}{unit}" + (f" and <= {high:g}{unit}" if high < math.inf else "")

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and (value > low if above else value >= low) and value <= high):
            raise argparse.ArgumentTypeError(f"must be a finite number {wanted}, got {text!r}")
        return value

    return parse


def count(low: int = 1, high: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer from ``low`` (up to ``high``)."""
    wanted = f"within {low}..{high}" if high is not None else f">= {low}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer {wanted}, got {text!r}") from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be an integer {wanted}, got {text!r}")
        return value

    return parse


def out_folder(text: str) -> Path:
    """An argparse type: a folder that exists or can be created (the nearest
    existing ancestor is a writable folder), checked before anything runs."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} exists and is not a folder")
    existing = next(p for p in (path, *path.parents, Path(".")) if p.exists())
    if not existing.is_dir():
        raise argparse.ArgumentTypeError(f"{text} cannot be created: {existing} is a file")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"{text} cannot be created: {existing} is not writable")
    return path


def _can_log_name(text: str) -> str:
    """An argparse type: a file name in the run folder whose suffix python-can
    writes (optionally compressed, ``.gz``)."""
    if not text or Path(text).name != text:
        raise argparse.ArgumentTypeError(f"must be a file name in the run folder, not a path, got {text!r}")
    suffixes = Path(text).suffixes
    suffix = suffixes[-2] if len(suffixes) > 1 and suffixes[-1] == ".gz" else Path(text).suffix
    if suffix.lower() not in MESSAGE_WRITERS:
        raise argparse.ArgumentTypeError(f"{text!r}: python-can writes no {suffix or 'suffix-less'} log; "
                                         f"use one of {', '.join(sorted(MESSAGE_WRITERS))}")
    return text


def add_config(parser: argparse.ArgumentParser, default: str | None = str(DEFAULT_CONFIG),
               default_help: str = "%(default)s") -> None:
    parser.add_argument("--config", default=default, help=f"rig configuration (TOML); default: {default_help}")


def add_rate(parser: argparse.ArgumentParser, default_help: str = "from config") -> None:
    parser.add_argument("--rate", type=number(1.0, 1000.0, above=False, unit="Hz"),
                        help=f"control rate in Hz, 1..1000 (default: {default_help})")


def add_out(parser: argparse.ArgumentParser, default: str, what: str = "run folder") -> None:
    parser.add_argument("--out", type=out_folder, default=default, help=f"{what} (default: %(default)s)")


def add_quiet(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def add_json(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--json", help=f"also write the {what} as JSON")


def add_trial(parser: argparse.ArgumentParser, out: str, scratch: bool = False) -> None:
    """The options of a trial that ``simulate`` and ``run`` both start; with
    ``scratch``, the default folder ``out`` is the command's own, replaced by
    each run (:func:`overwrites`)."""
    add_config(parser)
    add_out(parser, out)
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the run the folder holds already (its files only: other files stay); without "
                             "it, a folder holding a run is refused" + (f", {out} excepted" if scratch else ""))
    parser.set_defaults(scratch_out=out if scratch else None)
    parser.add_argument("--duration", type=number(unit="s"), help="trial length in seconds (default: from config)")
    add_rate(parser)
    add_quiet(parser)
    parser.add_argument("--can-log", type=_can_log_name, default="can.log",
                        help="the CAN log's name in the run folder; its suffix picks the python-can format "
                             "(.log candump, .blf, .asc, .csv)")
    parser.add_argument("--ignore-bus-load", action="store_true",
                        help="run a schedule over the bus-load limit (docs/bus-load.md) anyway, with a warning; "
                             "summary.json records it")


def overwrites(args: argparse.Namespace) -> bool:
    """Whether the trial replaces a run its folder holds: ``--overwrite``, or
    the command's own scratch folder (:func:`add_trial`), however it is spelt."""
    scratch = args.scratch_out
    return args.overwrite or (scratch is not None and Path(args.out).resolve() == Path(scratch).resolve())


def add_bus(parser: argparse.ArgumentParser) -> None:
    """python-can's standard bus options, and whether to read its config files."""
    parser.add_argument("--ignore-config", action="store_true", help="do not read python-can's configuration files")
    can.cli.add_bus_arguments(parser)


def bus_options(args: argparse.Namespace, config: Config) -> BusOptions:
    """The options of :func:`add_bus` (python-can leaves out of ``args`` the ones not
    given) for ``config``'s bus, checked before anything opens (``BusOptions.on``)."""
    return BusOptions.from_args(args).on(config.bus)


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
    """A trial's summary table and run folder; its exit code, and the one line
    on stderr of a trial that ended in error (nothing heard on the bus)."""
    from ..runtime.runlog import format_summary

    print(format_summary(outcome.summary))
    print(f"run folder: {outcome.out}")
    if outcome.message is not None:
        return fail(outcome.message, outcome.exit_code)
    return ExitCode(outcome.exit_code)


def fail(message: str, code: ExitCode = ExitCode.ERROR) -> ExitCode:
    """The one line on stderr that a failure gets; ``code`` to return."""
    print(f"cdli-hil: {message}", file=sys.stderr)
    return code

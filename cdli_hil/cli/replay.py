"""``cdli-hil replay LOG``: a recorded CAN log's sensor frames fed to the controller, its setpoints compared.

Three outcomes: every frame matches, a divergence (the first one printed), or a
log or config that cannot be replayed (one line naming the file and why).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..config import DEFAULT_CONFIG
from .common import ExitCode, add_config, add_out, add_quiet, add_rate, fail, overwrites


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("replay", help="feed a recorded CAN log's sensor frames to the controller, compare its setpoints",
                       epilog=f"exit status: {ExitCode.OK:d} every setpoint matches, {ExitCode.DIVERGED:d} a divergence "
                              f"(the first one is printed), {ExitCode.ERROR:d} an unreadable log or config")
    p.add_argument("log", help="a run's CAN log (can.log; any python-can format by suffix: .log, .blf, ...)")
    add_config(p, None, f"the one in summary.json beside LOG, else {DEFAULT_CONFIG}")
    add_rate(p, "summary.json beside LOG, else config")
    add_out(p, "runs/replay", "the replay's own run folder")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the run the folder holds already; without it, a folder holding a run is refused, "
                        "runs/replay excepted")
    p.set_defaults(scratch_out="runs/replay")
    add_quiet(p)
    return p


def handle(args) -> ExitCode:
    from ..harness.replay import ReplayError, format_replay, replay, replay_config

    try:
        config = replay_config(Path(args.log), args.config, args.rate)
        result = replay(Path(args.log), config, Path(args.out), show_progress=not args.quiet, overwrite=overwrites(args))
    except ReplayError as exc:
        return fail(f"error: {exc}")
    print(format_replay(result))
    return result.exit_code

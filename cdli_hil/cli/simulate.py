"""``cdli-hil simulate``: the closed loop against the simulated prototype on python-can's virtual bus.

Lock-step by default. ``--wall-clock`` runs the simulator in a thread on the wall
clock; it was ``--realtime``, which ``run`` uses for SCHED_FIFO, locked memory and a
frozen garbage collector, so the old spelling is refused with the new name rather
than left to mean two things. Its default folder, ``runs/simulate``, is its
scratch folder, replaced by each run (the README's first command is run again
and again); any other folder holding a run is refused unless ``--overwrite``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .common import ExitCode, add_trial, command_config, overwrites, print_trial


class _RenamedToWallClock(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        parser.exit(ExitCode.ERROR, f"{parser.prog}: error: --realtime is now --wall-clock "
                                    "(run --realtime is SCHED_FIFO, locked memory and a frozen GC)\n")


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("simulate", help="closed loop against the simulated prototype on python-can's virtual bus")
    add_trial(p, "runs/simulate", scratch=True)
    p.add_argument("--wall-clock", action="store_true",
                   help="the simulator in a thread on the wall clock instead of lock-step (a quick look only)")
    p.add_argument("--any-cpu", action="store_true",
                   help="lock-step threads wherever the kernel puts them (default: both on one CPU, "
                        "which hands over faster; docs/performance.md)")
    p.add_argument("--realtime", nargs=0, action=_RenamedToWallClock, help=argparse.SUPPRESS)
    p.add_argument("--scenario", help="inject the faults of config/scenarios/NAME.toml (or a path)")
    return p


def handle(args) -> ExitCode:
    from ..harness.scenarios import load_scenario
    from ..harness.simulate import simulate

    config = command_config(args)
    faults = ()
    if args.scenario:
        scenario = load_scenario(args.scenario, config)
        faults = scenario.faults
        if args.duration is None:
            config = config.with_duration(scenario.duration_s)
    return print_trial(simulate(config, Path(args.out), lockstep=not args.wall_clock, show_progress=not args.quiet,
                                faults=faults, can_log=args.can_log, ignore_bus_load=args.ignore_bus_load,
                                any_cpu=args.any_cpu, overwrite=overwrites(args)))

"""``cdli-hil bench``: per-stage timings of the controller cycle, the baselines and the simulation speed.

It measures and reports; no figure makes it fail.
"""

from __future__ import annotations

import argparse

from .common import ExitCode, add_config, add_json, command_config, count, number, write_json


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("bench", help="per-stage timings of the controller cycle and the simulation speed")
    add_config(p)
    p.add_argument("--cycles", type=count(1), default=1000, help="cycles to time")
    p.add_argument("--soak-minutes", type=number(above=False), default=0.0,
                   help="also run a lock-step simulation this long and report its resident memory (issue target: 10)")
    add_json(p, "figures")
    return p


def handle(args) -> ExitCode:
    from ..harness.bench import format_bench, format_soak, run_bench, soak

    config = command_config(args)
    result = run_bench(config, cycles=args.cycles)
    print(format_bench(result))
    if args.soak_minutes:
        result["soak"] = soak(config, args.soak_minutes)
        print(format_soak(result["soak"]))
    if args.json:
        write_json(args.json, result)
    return ExitCode.OK

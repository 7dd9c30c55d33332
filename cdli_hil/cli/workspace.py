"""``cdli-hil workspace``: the wrench-closure margin and the closest cable pairs along the default gait.

Exits with ERROR where closure is lost anywhere: the geometry cannot carry the trial.
"""

from __future__ import annotations

import argparse

from .common import ExitCode, add_config, add_json, command_config, count, number, write_json


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("workspace", help="wrench-closure margin and closest cable pairs along the default gait")
    add_config(p)
    p.add_argument("--step", type=number(unit="s"), default=0.01, help="sampling step along the trial in seconds")
    p.add_argument("--top", type=count(0), default=8, help="closest pairs to list")
    add_json(p, "report")
    return p


def handle(args) -> ExitCode:
    from ..harness.workspace_report import format_report, workspace_report

    report = workspace_report(command_config(args), step_s=args.step)
    print(format_report(report, top=args.top))
    if args.json:
        write_json(args.json, report)
    return ExitCode.OK if report["closure_everywhere"] else ExitCode.ERROR

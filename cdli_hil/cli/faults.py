"""``cdli-hil faults``: every scenario of ``config/scenarios/`` and the fault matrix.

Exits with ERROR when a scenario's reaction is not the one expected of it (a
scenario whose fault the config's rig cannot show is listed with the reason, not run).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .common import ExitCode, add_config, add_json, add_out, command_config, write_json


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("faults", help="run every fault scenario and print the fault matrix")
    add_config(p)
    add_out(p, "runs/faults", "run folders")
    add_json(p, "matrix")
    return p


def handle(args) -> ExitCode:
    from ..harness.faultmatrix import format_matrix, run_fault_matrix

    rows = run_fault_matrix(command_config(args), Path(args.out))
    print(format_matrix(rows))
    if args.json:
        write_json(args.json, rows)
    return ExitCode.OK if all(r["passed"] is not False for r in rows) else ExitCode.ERROR

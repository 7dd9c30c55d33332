"""``cdli-hil experiment ieta``: the paper's section V, the default trial with IETA off and on.

Exits with SAFE_STATE when either run tripped: its figures would not show the release.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .common import ExitCode, add_config, add_out, command_config


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("experiment", help="reproduce the paper's results (section V)")
    p.add_argument("name", choices=["ieta"], help="the experiment: ieta = releases without and with IETA")
    add_config(p)
    add_out(p, "runs/experiment-ieta", "output folder")
    return p


def handle(args) -> ExitCode:
    from ..harness.experiment import format_report, run_ieta_experiment

    report = run_ieta_experiment(command_config(args), Path(args.out))
    print(format_report(report))
    print(f"figures and ieta_report.json in {args.out}")
    return ExitCode.OK if all(r["safety_state"] == "ok" for r in report["runs"].values()) else ExitCode.SAFE_STATE

"""``cdli-hil campaign SPEC``: the trials of a spec's axes on a process pool or a Dask cluster, one table, one picture.

Exits with ERROR when a trial did not run to its own end (it failed, crashed or
timed out); the other trials are in the table all the same.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from .common import ExitCode, add_quiet, fail


def _workers(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("campaign", help="many trials (the product of a spec's axes) on a process pool or a Dask cluster")
    p.add_argument("spec", help="campaign spec (TOML), or the name of one in config/campaigns/")
    p.add_argument("--out", help="folder of the table, the picture and one run folder per trial "
                                 "(default: runs/campaign/SPEC'S NAME)")
    p.add_argument("--workers", type=_workers, default=os.cpu_count() or 1,
                   help="processes of the local pool (default: the number of cores, %(default)s)")
    p.add_argument("--scheduler", help="address of a dask.distributed scheduler (tcp://HOST:PORT) to run the trials on "
                                       "instead (pip install 'cdli-hil[dask]'); its workers must see this checkout "
                                       "and the --out folder")
    add_quiet(p)
    return p


def handle(args) -> ExitCode:
    from ..harness.campaign import CampaignError, campaign_exit_code, format_campaign, load_campaign, run_campaign

    # absolute: each trial's process runs from the package's checkout, not from here
    out = (Path(args.out) if args.out else Path("runs/campaign") / Path(args.spec).stem).resolve()
    campaign = load_campaign(args.spec, out)
    try:
        rows = run_campaign(campaign, out, args.workers, args.scheduler, show_progress=not args.quiet)
    except CampaignError as exc:
        return fail(f"error: {exc}")
    print(format_campaign(campaign, rows))
    print(f"table: {out / 'campaign.csv'}, {out / 'campaign.json'}; picture: {out / 'campaign.png'}")
    return campaign_exit_code(rows)

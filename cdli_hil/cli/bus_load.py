"""``cdli-hil bus-load``: the DBC's worst-case bus load per message and in total, and the highest rate that fits.

Computed from the DBC alone, so its bus options describe a bus rather than open
one (python-can's are for ``run``, ``reset`` and ``check-bus``).
"""

from __future__ import annotations

import argparse

from ..config import load_config
from .common import ExitCode, add_config, add_json, write_json


def _rate_list(text: str) -> list[float]:
    """``--rate 100,250`` as [100.0, 250.0]."""
    try:
        rates = [float(r) for r in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a rate in Hz or a comma list of them: {text!r}") from None
    if not all(0 < r < float("inf") for r in rates):
        raise argparse.ArgumentTypeError(f"rates must be > 0 Hz: {text!r}")
    return rates


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("bus-load", help="worst-case bus load of the DBC per message and in total, and the highest rate that fits",
                       epilog=f"exit status: {ExitCode.OK:d} every rate accepted by run and simulate (the rig's frames, all "
                              f"but the simulator's SIM, within [bus] load_limit; all within the bus), "
                              f"{ExitCode.ERROR:d} one refused (or a bad config or DBC)")
    add_config(p)
    p.add_argument("--dbc", help="the message set (default: the config's [bus] dbc; with [rig] driver = "
                                 "\"cia402\", the CiA 402 drives' frames and the DBC's sensors)")
    p.add_argument("--rate", type=_rate_list, action="extend", help="control rate(s) in Hz, repeatable or a comma "
                                                                     "list, e.g. 100,250,500,1000 (default: from config)")
    p.add_argument("-b", "--bitrate", type=int, help="nominal bit rate, bit/s (default: [bus] bitrate)")
    p.add_argument("--fd", action="store_true", default=None, help="a CAN FD bus (default: [bus] fd)")
    p.add_argument("--data-bitrate", type=int, help="CAN FD data phase bit rate, bit/s (default: [bus] data_bitrate)")
    p.add_argument("--exclude-sender", action="append", default=[], metavar="NODE",
                   help="leave out the frames of a sender node, e.g. SIM (the simulator's ground truth); repeatable")
    add_json(p, "figures")
    return p


def handle(args) -> ExitCode:
    from ..drivers.busload import bus_with, config_schedule, format_bus_load, judge

    config = load_config(args.config)
    bus = bus_with(config, args.bitrate, args.fd, args.data_bitrate)
    schedule = config_schedule(config, bus, tuple(args.exclude_sender), args.dbc)
    verdicts = [judge(schedule, rate) for rate in args.rate or [config.control.rate_hz]]
    print(format_bus_load(verdicts))
    if args.json:
        write_json(args.json, [v.to_dict() for v in verdicts])
    return ExitCode.OK if all(v.accepted for v in verdicts) else ExitCode.ERROR

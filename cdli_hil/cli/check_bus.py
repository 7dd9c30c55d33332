"""``cdli-hil check-bus``: listen to a bus and judge it against the DBC, sending nothing.

Exits with ERROR when a rig node is not heard or a frame fails its E2E check, so
that a commissioning script stops before ``run``.
"""

from __future__ import annotations

import argparse

from .common import ExitCode, add_bus, add_config, bus_options, command_config, number


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("check-bus", help="listen: nodes heard, message rates against the DBC, E2E errors, bus state")
    add_config(p)
    p.add_argument("--seconds", type=number(unit="s"), default=3.0, help="how long to listen (default: %(default)s)")
    add_bus(p)
    return p


def handle(args) -> ExitCode:
    from ..drivers.binding import DbcBinding
    from ..drivers.bus import open_bus
    from ..drivers.checkbus import check_bus, format_check
    from ..drivers.codec import FrameCodec

    config = command_config(args)
    codec = FrameCodec(config.dbc_path)
    DbcBinding.build(codec, config)  # the DBC against the config (its platforms, its bus), before the bus opens
    bus = open_bus(bus_options(args, config))  # a CAN FD one where the config says so: FD frames are heard
    try:
        check = check_bus(bus, codec, args.seconds)
    finally:
        bus.shutdown()
    print(format_check(check))
    return ExitCode.OK if check.healthy else ExitCode.ERROR

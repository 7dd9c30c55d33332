"""``python -m firmware_sim``: the simulated prototype as its own program on any
python-can bus (python-can's standard options -i/-c/-b/--fd/--data-bitrate/--bus-kwargs).

It serves until interrupted; time advances one control period per SYNC frame.
"""

from __future__ import annotations

import argparse
import sys

import can.cli

from cdli_hil.config import DEFAULT_CONFIG, ConfigError, load_config
from cdli_hil.drivers.binding import DbcBinding
from cdli_hil.drivers.bus import BusError, BusOptions, open_bus
from cdli_hil.drivers.codec import DbcError, FrameCodec
from cdli_hil.harness.scenarios import load_scenario
from firmware_sim.node import nodes_on_bus


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m firmware_sim", description=__doc__)
    parser.add_argument("--config", default=str(DEFAULT_CONFIG), help="rig configuration (default: %(default)s)")
    parser.add_argument("--log", help="CAN log of the frames this node saw (suffix picks the format)")
    parser.add_argument("--lockstep", action="store_true", help="stamp frames with simulated time")
    parser.add_argument("--rate", type=float, help="the controller's SYNC rate in Hz (default: from config)")
    parser.add_argument("--duration", type=float,
                        help="the controller's trial length in s, which the walker's gait ends with (default: from config)")
    parser.add_argument("--scenario", help="inject the faults of config/scenarios/NAME.toml (or a path)")
    parser.add_argument("--ignore-config", action="store_true", help="do not read python-can's configuration files")
    can.cli.add_bus_arguments(parser)
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config)
        if args.rate is not None:
            config = config.with_rate(args.rate)
        if args.duration is not None:
            config = config.with_duration(args.duration)
        faults = list(load_scenario(args.scenario, config).faults) if args.scenario else []
        DbcBinding.build(FrameCodec(config.dbc_path), config)  # a DBC this rig cannot serve fails before the bus opens
        options = BusOptions.from_args(args).on(config.bus)  # CAN FD where the config says so
        bus = open_bus(options, lockstep=args.lockstep)
    except (ConfigError, DbcError, BusError) as exc:
        print(f"firmware_sim: error: {exc}", file=sys.stderr)
        return 1
    try:
        nodes = nodes_on_bus(config, bus, args.lockstep, faults, args.log, options.bitrate_switch)
    except ValueError as exc:  # a scenario's fault of an unknown kind or message
        bus.shutdown()
        print(f"firmware_sim: error: {args.scenario}: {exc}", file=sys.stderr)
        return 1
    print(f"firmware_sim: serving on {bus.channel_info}; Ctrl-C to stop", file=sys.stderr)
    try:
        nodes.serve()
    except KeyboardInterrupt:
        pass
    finally:
        nodes.port.close()
    if nodes.error is not None:
        print(f"firmware_sim: stopped on error: {nodes.error!r}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

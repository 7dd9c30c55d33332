"""``python -m firmware_sim``: the simulated prototype as its own program on any
python-can bus (python-can's standard options -i/-c/-b/--fd/--data-bitrate/--bus-kwargs).

It serves until interrupted, or with ``--duration`` until the controller's trial
of that length is over; time advances one control period per SYNC frame. On
SIGINT or SIGTERM it engages every brake, reports them in its heartbeats and
closes its log, then exits 130 or 143.
"""

from __future__ import annotations

import argparse
import gc
import signal
import sys
import threading

import can
import can.cli

from cdli_hil.config import DEFAULT_CONFIG, ConfigError, load_config
from cdli_hil.drivers.binding import DbcBinding
from cdli_hil.drivers.bus import BusError, BusOptions, bus_name, open_bus
from cdli_hil.drivers.codec import DbcError, FrameCodec
from cdli_hil.harness.scenarios import load_scenario
from cdli_hil.runtime.exitcode import ExitCode
from cdli_hil.runtime.logs import log_to_stderr
from firmware_sim.node import nodes_on_bus
from firmware_sim.walker import load_simulator


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m firmware_sim", description=__doc__)
    parser.add_argument("--config", default=str(DEFAULT_CONFIG), help="rig configuration (default: %(default)s)")
    parser.add_argument("--log", help="CAN log of the frames this node saw (suffix picks the format)")
    parser.add_argument("--lockstep", action="store_true", help="stamp frames with simulated time")
    parser.add_argument("--rate", type=float, help="the controller's SYNC rate in Hz (default: from config)")
    parser.add_argument("--duration", type=float,
                        help="the controller's trial length in s, which the walker's gait ends with; the program "
                             "ends with the trial (default: from config, and serve until stopped)")
    parser.add_argument("--scenario", help="inject the faults of config/scenarios/NAME.toml (or a path)")
    parser.add_argument("--ignore-config", action="store_true", help="do not read python-can's configuration files")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="log the stack's progress on stderr")
    can.cli.add_bus_arguments(parser)
    args = parser.parse_args(argv)
    log_to_stderr("firmware_sim", args.verbose)
    signals: list[int] = []
    nodes = None

    def on_signal(signum, frame):
        signals.append(signum)
        if nodes is not None:
            nodes.request_stop()

    if threading.current_thread() is threading.main_thread():  # signal.signal is the main thread's alone
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, on_signal)  # this function is the program: nothing to restore
    try:
        config = load_config(args.config)
        if args.rate is not None:
            config = config.with_rate(args.rate)
        if args.duration is not None:
            config = config.with_duration(args.duration)
        faults = list(load_scenario(args.scenario, config).faults) if args.scenario else []
        load_simulator(config.path)  # the simulator's own tables ([simulator.walker]): checked before the bus opens
        DbcBinding.build(FrameCodec(config.dbc_path), config)  # a DBC this rig cannot serve fails before the bus opens
        options = BusOptions.from_args(args).on(config.bus)  # CAN FD where the config says so
        bus = open_bus(options, lockstep=args.lockstep)
    except (ConfigError, DbcError, BusError) as exc:
        print(f"firmware_sim: error: {exc}", file=sys.stderr)
        return 1
    try:
        nodes = nodes_on_bus(config, bus, args.lockstep, faults, args.log, options.bitrate_switch)
    except ValueError as exc:  # a scenario's fault of an unknown kind or message; a rig's table (ConfigError) names its file
        bus.shutdown()
        where = "" if isinstance(exc, ConfigError) or args.scenario is None else f"{args.scenario}: "
        print(f"firmware_sim: error: {where}{exc}", file=sys.stderr)
        return 1
    cycles = None if args.duration is None else int(round(config.trial.duration_s / config.control.period_s))
    # The set-up's objects (numba's, cantools', canopen's) out of the collector's sight: a full
    # collection of them takes many real-time periods; what serving allocates is still collected.
    gc.collect()
    gc.freeze()
    try:
        if not signals:  # none while the nodes' kernels loaded
            print(f"firmware_sim: serving on {bus_name(options)}; Ctrl-C to stop", file=sys.stderr)
            nodes.serve(cycles=cycles)
        if nodes.error is None:
            nodes.hold()  # as the rig's firmware shuts down: every brake engaged, and said so
    except (can.CanError, OSError) as exc:  # the bus failed under the last heartbeats
        nodes.error = exc
    finally:
        nodes.port.close()
    if nodes.error is not None:
        print(f"firmware_sim: stopped on error: {nodes.error!r}", file=sys.stderr)
        return 1
    if signals:
        return ExitCode.TERMINATED if signals[0] == signal.SIGTERM else ExitCode.INTERRUPTED
    return ExitCode.OK


if __name__ == "__main__":
    sys.exit(main())

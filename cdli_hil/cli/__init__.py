"""The ``cdli-hil`` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import can.cli

from ..config import DEFAULT_CONFIG, ConfigError, load_config
from ..drivers.bus import BusError, BusOptions
from ..drivers.codec import DbcError
from ..safety.latch import Latched
from ..safety.watchdog import ResetRefused

EXIT_OK, EXIT_ERROR, EXIT_SAFE_STATE = 0, 1, 2
CAN_LOG_HELP = "the CAN log's name in the run folder; its suffix picks the python-can format (.log candump, .blf, .asc, .csv)"


def _config(args) -> object:
    config = load_config(args.config)
    if getattr(args, "rate", None) is not None:
        config = config.with_rate(args.rate)
    if getattr(args, "duration", None) is not None:
        config = config.with_duration(args.duration)
    return config


def cmd_simulate(args) -> int:
    from ..harness.scenarios import load_scenario
    from ..harness.simulate import format_summary, simulate

    config = _config(args)
    faults = ()
    if args.scenario:
        scenario = load_scenario(args.scenario)
        faults = scenario.faults
        if args.duration is None:
            config = config.with_duration(scenario.duration_s)
    outcome = simulate(config, Path(args.out), lockstep=not args.realtime, show_progress=not args.quiet, faults=faults,
                       can_log=args.can_log)
    print(format_summary(outcome.summary))
    print(f"run folder: {outcome.out}")
    return outcome.exit_code


def bus_options(args, ignore_config: bool) -> BusOptions:
    """python-can's standard bus options (``can.cli.add_bus_arguments``) as BusOptions."""
    kwargs = dict(getattr(args, "bus_kwargs", None) or {})
    if getattr(args, "timing", None) is not None:
        kwargs["timing"] = args.timing
    return BusOptions(interface=getattr(args, "interface", None), channel=getattr(args, "channel", None),
                      bitrate=getattr(args, "bitrate", None), fd=bool(getattr(args, "fd", False)),
                      data_bitrate=getattr(args, "data_bitrate", None), kwargs=kwargs, ignore_config=ignore_config)


def cmd_run(args) -> int:
    from ..runtime.run import run
    from ..harness.simulate import format_summary

    mode = "listen-only" if args.listen_only else "lock-step" if args.lockstep else "real-time"
    outcome = run(_config(args), Path(args.out), bus_options(args, args.ignore_config), mode,
                  realtime_priority=args.priority if args.realtime else None, show_progress=not args.quiet,
                  can_log=args.can_log)
    print(format_summary(outcome.summary))
    print(f"run folder: {outcome.out}")
    return outcome.exit_code


def cmd_reset(args) -> int:
    from ..runtime.run import reset
    from ..safety.latch import LATCH_NAME, Latch

    latch = Latch(Path(args.runs) / LATCH_NAME)
    cycles = max(1, int(round(args.seconds * _config(args).control.rate_hz)))
    try:
        record = reset(_config(args), bus_options(args, args.ignore_config), latch, cycles)
    except ResetRefused as exc:
        print(f"cdli-hil: {exc}", file=sys.stderr)
        return EXIT_SAFE_STATE
    if record is None:
        print(f"nothing to reset: no {latch.path}")
    else:
        print(f"reset: {record['reason']} of {record['run']} cleared after {cycles} clean cycles")
    return EXIT_OK


def cmd_check_bus(args) -> int:
    from ..drivers.checkbus import check_bus, format_check
    from ..drivers.bus import open_bus
    from ..drivers.codec import FrameCodec

    codec = FrameCodec(_config(args).dbc_path)
    bus = open_bus(bus_options(args, args.ignore_config))
    try:
        check = check_bus(bus, codec, args.seconds)
    finally:
        bus.shutdown()
    print(format_check(check))
    return EXIT_OK if check.healthy else EXIT_ERROR


def cmd_workspace(args) -> int:
    from ..harness.workspace_report import format_report, workspace_report

    report = workspace_report(_config(args), step_s=args.step)
    print(format_report(report, top=args.top))
    if args.json:
        import json

        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    return EXIT_OK if report["closure_everywhere"] else EXIT_ERROR


def cmd_bench(args) -> int:
    from ..harness.bench import format_bench, format_soak, run_bench, soak

    result = run_bench(_config(args), cycles=args.cycles)
    print(format_bench(result))
    if args.soak_minutes:
        result["soak"] = soak(_config(args), args.soak_minutes)
        print(format_soak(result["soak"]))
    if args.json:
        import json

        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return EXIT_OK


def cmd_experiment(args) -> int:
    from ..harness.experiment import format_report, run_ieta_experiment

    report = run_ieta_experiment(_config(args), Path(args.out))
    print(format_report(report))
    print(f"figures and ieta_report.json in {args.out}")
    return EXIT_OK if all(r["safety_state"] == "ok" for r in report["runs"].values()) else EXIT_SAFE_STATE


def cmd_faults(args) -> int:
    import json

    from ..harness.faultmatrix import format_matrix, run_fault_matrix

    rows = run_fault_matrix(_config(args), Path(args.out))
    print(format_matrix(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return EXIT_OK if all(r["passed"] for r in rows) else EXIT_ERROR


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cdli-hil", description="Hardware-in-the-loop stack of a cable-driven locomotion interface")
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p):
        p.add_argument("--config", default=str(DEFAULT_CONFIG), help="rig configuration (TOML); default: %(default)s")

    def trial_arguments(p, out: str):
        common(p)
        p.add_argument("--out", default=out, help="run folder (default: %(default)s)")
        p.add_argument("--duration", type=float, help="trial length in seconds (default: from config)")
        p.add_argument("--rate", type=float, help="control rate in Hz, 1..1000 (default: from config)")

    def bus_arguments(p):
        p.add_argument("--ignore-config", action="store_true", help="do not read python-can's configuration files")
        can.cli.add_bus_arguments(p)

    p = sub.add_parser("simulate", help="closed loop against the simulated prototype on python-can's virtual bus")
    trial_arguments(p, "runs/simulate")
    p.add_argument("--realtime", action="store_true", help="wall-clock scheduling instead of lock-step")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--scenario", help="inject the faults of config/scenarios/NAME.toml (or a path)")
    p.add_argument("--can-log", default="can.log", help=CAN_LOG_HELP)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("run", help="the controller on a CAN bus (vcan0, an adapter), real time")
    trial_arguments(p, "runs/run")
    p.add_argument("--realtime", action="store_true", help="ask for SCHED_FIFO, locked memory and a frozen garbage collector")
    p.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority with --realtime (default: %(default)s)")
    modes = p.add_mutually_exclusive_group()
    modes.add_argument("--listen-only", action="store_true", help="commissioning: follow another controller's SYNC, decode and estimate, send nothing")
    modes.add_argument("--lockstep", action="store_true", help="simulated time, one period per exchange (with python -m firmware_sim --lockstep)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--can-log", default="can.log", help=CAN_LOG_HELP)
    bus_arguments(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("reset", help="clear the latched safe state once a fresh look at the rig finds no cause")
    common(p)
    p.add_argument("--runs", default="runs", help="the folder holding the run folders and latch.json (default: %(default)s)")
    p.add_argument("--seconds", type=float, default=0.5, help="how long the rig is judged (default: %(default)s)")
    bus_arguments(p)
    p.set_defaults(func=cmd_reset)

    p = sub.add_parser("check-bus", help="listen: nodes heard, message rates against the DBC, E2E errors, bus state")
    common(p)
    p.add_argument("--seconds", type=float, default=3.0, help="how long to listen (default: %(default)s)")
    bus_arguments(p)
    p.set_defaults(func=cmd_check_bus)

    p = sub.add_parser("workspace", help="wrench-closure margin and closest cable pairs along the default gait")
    common(p)
    p.add_argument("--step", type=float, default=0.01, help="sampling step along the trial in seconds")
    p.add_argument("--top", type=int, default=8, help="closest pairs to list")
    p.add_argument("--json", help="also write the report as JSON")
    p.set_defaults(func=cmd_workspace)

    p = sub.add_parser("experiment", help="reproduce the paper's results (section V)")
    p.add_argument("name", choices=["ieta"], help="the experiment: ieta = releases without and with IETA")
    common(p)
    p.add_argument("--out", default="runs/experiment-ieta", help="output folder (default: %(default)s)")
    p.set_defaults(func=cmd_experiment)

    p = sub.add_parser("faults", help="run every fault scenario and print the fault matrix")
    common(p)
    p.add_argument("--out", default="runs/faults", help="run folders (default: %(default)s)")
    p.add_argument("--json", help="also write the matrix as JSON")
    p.set_defaults(func=cmd_faults)

    p = sub.add_parser("bench", help="per-stage timings of the controller cycle and the simulation speed")
    common(p)
    p.add_argument("--cycles", type=int, default=1000, help="cycles to time")
    p.add_argument("--soak-minutes", type=float, default=0.0,
                   help="also run a lock-step simulation this long and report its resident memory (issue target: 10)")
    p.add_argument("--json", help="also write the figures as JSON")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("replay", help="feed a recorded CAN log's sensor frames to the controller, compare its setpoints",
                       epilog="exit status: 0 every setpoint matches, 3 a divergence (the first one is printed), "
                              "1 an unreadable log or config")
    p.add_argument("log", help="a run's CAN log (can.log; any python-can format by suffix: .log, .blf, ...)")
    p.add_argument("--config", help="rig configuration (TOML); default: the one in summary.json beside LOG, "
                                    f"else {DEFAULT_CONFIG}")
    p.add_argument("--rate", type=float, help="control rate in Hz (default: summary.json beside LOG, else config)")
    p.add_argument("--out", default="runs/replay", help="the replay's own run folder (default: %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("bus-load", help="worst-case bus load of the DBC per message and in total, and the highest rate that fits",
                       epilog="exit status: 0 every rate within [bus] load_limit, 1 one over it (or a bad config or DBC)")
    common(p)
    p.add_argument("--dbc", help="the message set (default: the config's [bus] dbc)")
    p.add_argument("--rate", type=_rate_list, action="extend", help="control rate(s) in Hz, repeatable or a comma "
                                                                     "list, e.g. 100,250,500,1000 (default: from config)")
    p.add_argument("-b", "--bitrate", type=int, help="nominal bit rate, bit/s (default: [bus] bitrate)")
    p.add_argument("--fd", action="store_true", default=None, help="a CAN FD bus (default: [bus] fd)")
    p.add_argument("--data-bitrate", type=int, help="CAN FD data phase bit rate, bit/s (default: [bus] data_bitrate)")
    p.add_argument("--exclude-sender", action="append", default=[], metavar="NODE",
                   help="leave out the frames of a sender node, e.g. SIM (the simulator's ground truth); repeatable")
    p.add_argument("--json", help="also write the figures as JSON")
    p.set_defaults(func=cmd_bus_load)
    return parser


def _rate_list(text: str) -> list[float]:
    """``--rate 100,250`` as [100.0, 250.0]."""
    try:
        rates = [float(r) for r in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a rate in Hz or a comma list of them: {text!r}") from None
    if not all(0 < r < float("inf") for r in rates):
        raise argparse.ArgumentTypeError(f"rates must be > 0 Hz: {text!r}")
    return rates


def cmd_bus_load(args) -> int:
    from ..drivers.busload import bus_with, format_bus_load, load_schedule

    config = load_config(args.config)
    bus = bus_with(config, args.bitrate, args.fd, args.data_bitrate)
    schedule = load_schedule(args.dbc or config.dbc_path, bus, tuple(args.exclude_sender))
    results = [schedule.at(rate) for rate in args.rate or [config.control.rate_hz]]
    print(format_bus_load(results))
    if args.json:
        import json

        Path(args.json).write_text(json.dumps([r.to_dict() for r in results], indent=2) + "\n")
    return EXIT_OK if all(r.fits for r in results) else EXIT_ERROR


def cmd_replay(args) -> int:
    from ..harness.replay import ReplayError, format_replay, replay, replay_config

    try:
        config = replay_config(Path(args.log), args.config, args.rate)
        result = replay(Path(args.log), config, Path(args.out), show_progress=not args.quiet)
    except ReplayError as exc:
        print(f"cdli-hil: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    print(format_replay(result))
    return result.exit_code


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except Latched as exc:
        print(f"cdli-hil: {exc}", file=sys.stderr)
        return EXIT_SAFE_STATE
    except (ConfigError, DbcError, BusError) as exc:
        print(f"cdli-hil: error: {exc}", file=sys.stderr)
        return EXIT_ERROR


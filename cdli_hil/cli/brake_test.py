"""``cdli-hil brake-test``: release and engage every reel brake with the frames
a run sends, and report per winch when its answers showed each (commissioning,
docs/deploy.md).

Exits OK when every winch released and engaged within
``safety.brake_confirm_cycles``; ERROR when one did not (the fault the test
looks for); SAFE_STATE when the rig is latched, is not fit to be released
(nothing was released) or a cycle's inputs tripped the watchdog (braked).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .common import ExitCode, add_bus, add_config, bus_options, command_config, fail, number


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("brake-test", help="release and engage every reel brake with BRAKE_CMD; report each winch")
    add_config(p)
    p.add_argument("--seconds", type=number(unit="s"), default=0.5,
                   help="how long the rig is judged fit before the release (default: %(default)s)")
    p.add_argument("--can-log", type=Path, help="also record every frame to this file (its suffix picks the python-can format)")
    p.add_argument("--lockstep", action="store_true",
                   help="simulated time, one period per exchange (with python -m firmware_sim --lockstep)")
    add_bus(p)
    return p


def handle(args) -> ExitCode:
    from ..cycle.rig import rig_factory
    from ..safety.braketest import brake_test, format_brake_test
    from ..safety.latch import Latch
    from ..safety.watchdog import ResetRefused

    config = command_config(args)
    options = bus_options(args, config)
    Latch.of_rig(options).refuse_start()  # a latched rig is not released
    cycles = max(1, int(round(args.seconds * config.control.rate_hz)))
    rig = rig_factory(config.rig_driver)(config, options, "lock-step" if args.lockstep else "real-time", args.can_log)
    try:
        test = brake_test(rig, config, cycles)
    except ResetRefused as exc:
        return fail(f"brake test not started, nothing released: {exc}", ExitCode.SAFE_STATE)
    finally:
        rig.close()
    print(format_brake_test(test))
    if test.trip is not None:
        return fail(f"brake test stopped by the watchdog: {test.trip.reason.name.lower()}", ExitCode.SAFE_STATE)
    if not test.passed:
        late = [w.name for w in test.winches if w.released_after is None or w.engaged_after is None]
        return fail(f"brake test failed: {', '.join(late)} did not report the commanded brake state within "
                    f"{test.limit_cycles} cycles", ExitCode.ERROR)
    print(f"brake test passed: {len(test.winches)} winches released and engaged")
    return ExitCode.OK

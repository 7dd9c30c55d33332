"""Property: under any mix of dropped, duplicated, corrupted and stale sensor
frames, no value that failed its end-to-end check reaches the controller, and
the watchdog trips exactly when a frame has been missing for the stated number
of cycles in a row."""

from __future__ import annotations

import itertools
import time

import can
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cdli_hil.drivers.bus import BusOptions, CanPort, open_bus
from cdli_hil.drivers.nodes import RigIO
from cdli_hil.safety.watchdog import Reason, Watchdog

WINCHES = [f"WINCH_{s}{i}_FB" for s in "LR" for i in range(1, 9)]
FTS = [f"FTS_{s}_{k}" for s in "LR" for k in ("FORCE", "TORQUE")]
ACTIONS = ("deliver", "deliver", "deliver", "drop", "duplicate", "corrupt", "stale")
_channels = itertools.count()


def _genuine(name: str, k: int) -> dict:
    if name in WINCHES:
        i = WINCHES.index(name)
        return {f"{name}_BrakeEngaged": 0, f"{name}_Fault": 0,
                f"{name}_CableLength": round(1.0 + 0.001 * k + 0.0001 * i, 6), f"{name}_Tension": 100.0}
    axes = ("Fx", "Fy", "Fz") if name.endswith("FORCE") else ("Mx", "My", "Mz")
    return {f"{name}_Saturated": 0, **{f"{name}_{a}": round(1.0 + 0.1 * k, 1) for a in axes}}


def _poison(name: str) -> dict:
    """Values a frame that fails its check carries: never to be used."""
    if name in WINCHES:
        return {f"{name}_BrakeEngaged": 0, f"{name}_Fault": 0, f"{name}_CableLength": 9.0, f"{name}_Tension": 100.0}
    axes = ("Fx", "Fy", "Fz") if name.endswith("FORCE") else ("Mx", "My", "Mz")
    return {f"{name}_Saturated": 0, **{f"{name}_{a}": -300.0 for a in axes}}


@settings(max_examples=25, deadline=None)
@given(st.lists(st.lists(st.sampled_from(ACTIONS), min_size=20, max_size=20), min_size=1, max_size=8))
def test_no_value_that_failed_its_check_is_used(config, codec, plan):
    channel = f"e2e-property-{next(_channels)}"
    port = CanPort(open_bus(BusOptions(channel=channel), lockstep=True))
    feeder = open_bus(BusOptions(channel=channel), lockstep=True)
    io = RigIO(codec, port, config.control.period_s, lockstep=True)
    dog = Watchdog(config)
    names = WINCHES + FTS
    accepted = {name: None for name in names}  # the last genuine value that passed
    missing_run = {name: 0 for name in names}
    try:
        for k, actions in enumerate(plan):
            for name, action in zip(names, actions):
                message = codec[name]
                good = message.encode(_genuine(name, k), k)
                frames = []
                if action in ("deliver", "duplicate"):
                    frames = [good] * (2 if action == "duplicate" else 1)
                elif action == "corrupt":
                    bad = bytearray(message.encode(_poison(name), k))
                    bad[3] ^= 0x01
                    frames = [bytes(bad)]
                elif action == "stale":
                    frames = [message.encode(_poison(name), k - 1)]
                for data in frames:
                    feeder.send(can.Message(arbitration_id=message.frame_id, data=data, is_extended_id=False))
                if action in ("deliver", "duplicate"):
                    accepted[name] = k
                    missing_run[name] = 0
                else:
                    missing_run[name] += 1
            inputs = io.read(k, time.perf_counter() + 0.05)
            for p, side in enumerate("LR"):
                for i in range(8):
                    name = f"WINCH_{side}{i + 1}_FB"
                    if accepted[name] is None:
                        assert np.isnan(inputs.lengths[p, i])
                    else:
                        assert abs(inputs.lengths[p, i] - _genuine(name, accepted[name])[f"{name}_CableLength"]) < 1e-9
                force = f"FTS_{side}_FORCE"
                if accepted[force] is not None:
                    assert abs(inputs.foot_wrench[p, 0] - _genuine(force, accepted[force])[f"{force}_Fx"]) < 1e-9
            assert set(inputs.missing) == {n for n in names if missing_run[n] > 0}
            trip = dog.judge_inputs(inputs)
            # A reading never received is held as NaN and judged as missing, like one lost.
            must_trip = any(run >= config.safety.missing_frames_trip for run in missing_run.values())
            if must_trip:
                assert trip is not None and trip.reason == Reason.MISSING_FRAMES
                break
            assert trip is None
    finally:
        port.close()
        feeder.shutdown()

"""The safe state outlives the controller's process.

When a run ends in the safe state, the rig stays braked and a latch file records
why (next to the run folders, ``latch.json``). ``cdli-hil run`` refuses to start
while it exists; ``cdli-hil reset`` removes it only after a fresh look at the rig
(:func:`judge_rig`) finds no cause left, and files the reset in the tripped run's
folder. A latch file that cannot be read (corrupt, empty, of the wrong shape,
unreadable) counts as latched: it says no less than that a run tripped, and
``cdli-hil reset`` clears it after the same fresh look.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

from ..cycle.controller import Controller
from ..cycle.rig import Rig
from .release import judge_pretension, unheld
from .watchdog import ResetRefused, Watchdog

_LOG = logging.getLogger(__name__)
LATCH_NAME = "latch.json"
LATCH_FIELDS = ("run", "reason", "since")  # the text fields every record has; "detail" may be null


class Latched(RuntimeError):
    """The rig is latched in its safe state: names the run, the reason and the way out."""


class LatchUnreadable(Latched):
    """The latch file exists but says nothing readable: latched all the same."""


@dataclass(frozen=True)
class Latch:
    """The latch file of a folder of runs: engaged when a run ends in its safe
    state, checked before the next run starts, released by ``cdli-hil reset``."""

    path: Path

    @classmethod
    def beside(cls, run_folder: Path) -> Latch:
        return cls(run_folder.resolve().parent / LATCH_NAME)

    def read(self) -> dict | None:
        """The latch record, None when not latched; raises :class:`LatchUnreadable`
        for a file that exists but cannot be read as one."""
        if not self.path.exists():
            return None
        try:
            record = json.loads(self.path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise self._unreadable(getattr(exc, "strerror", None) or str(exc) or type(exc).__name__) from None
        if not isinstance(record, dict):
            raise self._unreadable(f"not a JSON object but {type(record).__name__}")
        wrong = [k for k in LATCH_FIELDS if not isinstance(record.get(k), str)]
        if wrong or not isinstance(record.get("detail", ""), (str, type(None))):
            raise self._unreadable(f"field {(wrong or ['detail'])[0]!r} missing or not text")
        return record

    def _unreadable(self, why: str) -> LatchUnreadable:
        return LatchUnreadable(f"latch file {self.path} cannot be read ({why}): treated as latched; check the rig, "
                               f"then 'cdli-hil reset --runs {self.path.parent}' with the same bus options clears it")

    def engage(self, run_folder: Path, reason: str, detail: str | None) -> None:
        self.path.write_text(json.dumps({"run": str(run_folder.resolve()), "reason": reason, "detail": detail,
                                         "since": time.strftime("%Y-%m-%dT%H:%M:%S%z")}, indent=2) + "\n")
        _LOG.info("rig latched in its safe state (%s): %s; 'cdli-hil reset' clears it", reason, self.path)

    def refuse_start(self) -> None:
        latched = self.read()
        if latched is not None:
            raise Latched(f"the rig is latched in its safe state since {latched['since']}: {latched['reason']} "
                          f"({latched['detail']}; run folder {latched['run']}); remove the cause, then "
                          f"'cdli-hil reset' with the same bus options (latch file {self.path})")

    def release(self, judged_cycles: int) -> dict:
        """Remove the latch file (an unreadable one too) and file the reset in
        the tripped run's folder where the record names one."""
        try:
            latched = self.read()
        except LatchUnreadable as exc:
            latched = {"run": None, "reason": "unreadable latch file", "detail": str(exc), "since": None}
        record = {**latched, "reset_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "judged_cycles": judged_cycles}
        if latched["run"] is not None and Path(latched["run"]).is_dir():
            (Path(latched["run"]) / "reset.json").write_text(json.dumps(record, indent=2) + "\n")
        self.path.unlink()
        return record


def judge_rig(rig: Rig, watchdog: Watchdog, cycles: int) -> None:
    """Read the rig for ``cycles`` periods (SYNC and answers only, no setpoint),
    judging every cycle from the first complete one as a running controller
    would (the brakes aside: they are the safe state) and as fit for the
    release a run starts with (:mod:`.release`: DKP converged, the pose in
    the safe box, every cable pretensioned), then :meth:`Watchdog.reset` on the
    last; raises :class:`ResetRefused` while a cause persists."""
    control = watchdog.config.control
    # Inputs and computation judged apart: the computed setpoints are never
    # sent, so the held tensions must not be judged against them.
    probe, computation = Watchdog(watchdog.config), Watchdog(watchdog.config)
    controller = Controller(watchdog.config)
    last = update = None
    start = time.perf_counter()
    for k in range(cycles):
        begin = start + k * control.period_s
        delay = begin - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        # Not a control cycle: the answers may take up to the lock-step limit.
        inputs = rig.read(k, time.perf_counter() + control.lockstep_timeout_s)
        if last is None and inputs.missing:
            continue  # not every node heard yet
        trip = probe.judge_inputs(unheld(inputs))
        if trip is None:
            update = controller.update(k * control.period_s, inputs)
            trip = computation.judge_update(k, update) or judge_pretension(computation, inputs)
        if trip is not None:
            raise ResetRefused(f"reset refused at cycle {k} of {cycles}, the cause persists: "
                               f"{trip.reason.name.lower()}: {trip.detail}")
        last = inputs
    if last is None:
        raise ResetRefused(f"reset refused: no complete set of frames in {cycles} cycles (is the rig powered and on this bus?)")
    watchdog.reset(last, update)

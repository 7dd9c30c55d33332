"""The safe state outlives the controller's process, and belongs to the rig.

When a run ends in the safe state, the rig stays braked and a latch file records
why. The file is the rig's, not a run folder's: one per rig, in the state folder
(:func:`state_dir`, ``latch/``), named after the bus the rig is reached on (its
python-can interface and channel, :meth:`Latch.of_rig`), so that every ``--out``
and every run folder, deleted or not, finds the same latch. ``cdli-hil run``
refuses to start while it exists; ``cdli-hil reset`` with the same bus options
removes it only after a fresh look at the rig (:func:`judge_rig`) finds no cause
left, and files the reset in the tripped run's folder. A latch file that cannot
be read (corrupt, empty, of the wrong shape, unreadable) counts as latched: it
says no less than that a run tripped, and ``cdli-hil reset`` clears it after the
same fresh look.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

from ..cycle.controller import Controller
from ..cycle.rig import Rig
from ..drivers.bus import BusOptions
from .release import judge_pretension, unheld
from .watchdog import ResetRefused, Watchdog

_LOG = logging.getLogger(__name__)
STATE_DIR_ENV = "CDLI_HIL_STATE_DIR"  # overrides the state folder (tests, a lab's shared disk)
LATCH_FOLDER = "latch"  # in the state folder: one file per rig
LATCH_FIELDS = ("run", "reason", "since")  # the text fields every record has; "detail" may be null


def state_dir() -> Path:
    """Where what outlives a process is kept: ``$CDLI_HIL_STATE_DIR``, else
    ``$XDG_STATE_HOME/cdli-hil``, else ``~/.local/state/cdli-hil`` (the XDG
    base directory specification's default; a relative XDG_STATE_HOME is ignored, as it says)."""
    if os.environ.get(STATE_DIR_ENV):
        return Path(os.environ[STATE_DIR_ENV])
    xdg = os.environ.get("XDG_STATE_HOME", "")
    return (Path(xdg) if os.path.isabs(xdg) else Path.home() / ".local" / "state") / "cdli-hil"


class Latched(RuntimeError):
    """The rig is latched in its safe state: names the run, the reason and the way out."""


class LatchUnreadable(Latched):
    """The latch file exists but says nothing readable: latched all the same."""


@dataclass(frozen=True)
class Latch:
    """The latch file of one rig (``rig``: its interface and channel, in words):
    engaged when a run ends in its safe state, checked before the next run
    starts, released by ``cdli-hil reset``."""

    path: Path
    rig: str

    @classmethod
    def of_rig(cls, options: BusOptions) -> Latch:
        """The latch of the rig on the bus ``options`` names, as :meth:`BusOptions.on`
        resolves them (python-can's configuration's interface and channel where it is
        read); the file name keeps interface and channel apart and readable
        (``socketcan+vcan0.json``), any character but letters, digits and ``_.-~`` percent-encoded."""
        interface, channel = str(options.interface or ""), "" if options.channel is None else str(options.channel)
        name = f"{quote(interface, safe='')}+{quote(channel, safe='')}.json"
        return cls(state_dir() / LATCH_FOLDER / name, f"{interface or '?'} channel {channel!r}")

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
        return LatchUnreadable(f"latch file {self.path} of the rig ({self.rig}) cannot be read ({why}): treated as "
                               f"latched; check the rig, then 'cdli-hil reset' with the same bus options clears it")

    def engage(self, run_folder: Path, reason: str, detail: str | None) -> None:
        # Written in place, not replaced atomically: a write cut short leaves a
        # corrupt file, which counts as latched, where a rename never made leaves none.
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.write_text(json.dumps({"run": str(run_folder.resolve()), "reason": reason, "detail": detail,
                                         "since": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "rig": self.rig},
                                        indent=2) + "\n")
        _LOG.info("rig latched in its safe state (%s): %s; 'cdli-hil reset' clears it", reason, self.path)

    def refuse_start(self) -> None:
        """Raise :class:`Latched` while the rig is latched, and an OSError where
        the latch could not be engaged at the end of the run (the state folder
        cannot be created or written): a trip must never go unlatched."""
        latched = self.read()
        if latched is not None:
            raise Latched(f"the rig ({self.rig}) is latched in its safe state since {latched['since']}: "
                          f"{latched['reason']} ({latched['detail']}; run folder {latched['run']}); remove the cause, "
                          f"then 'cdli-hil reset' with the same bus options (latch file {self.path})")
        folder = self.path.parent
        folder.mkdir(parents=True, exist_ok=True)
        if not os.access(folder, os.W_OK | os.X_OK):
            raise PermissionError(13, f"not writable: a trip could not latch the rig (set {STATE_DIR_ENV} to a "
                                      "writable folder)", str(folder))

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
    probe, computation = (Watchdog(watchdog.config, names=watchdog.names) for _ in range(2))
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

"""The rig interface: what the scheduler drives each cycle, and where a lab's
own rig plugs in.

In the spirit of python-can's ``BusABC`` and ros2_control's hardware interface:
a small abstract base with one implementation per kind of rig. Each cycle the
scheduler calls :meth:`Rig.read` (the sensors for cycle k), then either
:meth:`Rig.write` (the tension setpoints) or, once tripped, :meth:`Rig.brake`,
then :meth:`Rig.flush`. A rig starts held by its brakes: the first setpoints
go out with :meth:`Rig.release`, once the rig is judged fit, and a run that
ends holds it again (:meth:`Rig.brake` with reason 0). The DBC implementation over any python-can bus is
:class:`cdli_hil.drivers.nodes.RigIO`; a lab with other firmware writes one
subclass and a factory for it, registers the factory in its package's entry
points::

    [project.entry-points."cdli_hil.rig"]
    mylab = "mylab.rig:open_rig"

and selects it with ``[rig] driver = "mylab"`` in the config, without touching
the controller. A factory is called as ``factory(config, bus, mode, can_log)``:
the :class:`~cdli_hil.config.Config`, the command line's bus options
(:class:`cdli_hil.drivers.bus.BusOptions`, for rigs on a CAN bus), the mode
(``lock-step``, ``real-time`` or ``listen-only``) and where to record frames
(a path, or None).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from importlib.metadata import entry_points

import numpy as np

from .data import CycleInputs

__all__ = ["RIG_ENTRY_POINTS", "Rig", "RigError", "rig_factory"]

RIG_ENTRY_POINTS = "cdli_hil.rig"


class RigError(RuntimeError):
    """A rig that cannot be found, opened or used as asked; one line, naming it."""


class Rig(ABC):
    """One cycle's reads and writes of the whole rig: both platforms' winches
    (cable lengths, tensions, brakes, faults) and wrench sensors."""

    @abstractmethod
    def read(self, k: int, deadline: float) -> CycleInputs:
        """Start cycle ``k`` and return what the rig reports for it, waiting at
        most until ``deadline`` (``time.perf_counter``). A reading that did not
        come keeps its last value and is named in ``CycleInputs.missing``."""

    @abstractmethod
    def write(self, k: int, setpoints: np.ndarray) -> None:
        """Send cycle ``k``'s tension setpoints, (platforms, cables) N."""

    @abstractmethod
    def brake(self, k: int, reason: int) -> None:
        """Engage every reel brake in cycle ``k``; ``reason`` is the watchdog's
        code (:class:`cdli_hil.safety.watchdog.Reason`). Called every cycle
        until the brakes are confirmed in ``CycleInputs.brakes``; reason 0 is the
        hold at the normal end of a run."""

    @abstractmethod
    def release(self, k: int) -> None:
        """Release every reel brake in cycle ``k``, right after the cycle's
        setpoints (:meth:`write`), so that each winch's tension loop takes over
        the cable from its brake. Called only when the rig is judged fit
        (pretensioned, its pose known and in the safe box), every cycle until
        ``CycleInputs.brakes`` shows the brakes released."""

    def prepare(self) -> None:  # noqa: B027 - a rig that queues nothing has nothing to take in
        """Called once before the first cycle, before the clock starts: take in
        what the rig reported while the controller was being built, so that
        the first cycle's deadline is spent on the answers to its own start."""

    def flush(self) -> None:  # noqa: B027 - a rig that records nothing has nothing to flush
        """Make what the rig records (a frame log) durable; called after every
        cycle, so that a crash loses nothing of the cycles done."""

    def await_cycle(self, after: int | None, deadline: float) -> int | None:
        """Listen-only: wait until another controller starts a cycle and return
        its number (the first one when ``after`` is None, else counted on from
        ``after``), or None at ``deadline``. Rigs that cannot listen refuse."""
        raise RigError(f"{type(self).__name__} cannot follow another controller (listen-only)")

    @abstractmethod
    def close(self) -> None:
        """Release the rig's resources (bus, log files); called once, at the end."""


RigFactory = Callable[..., Rig]


def rig_factory(name: str) -> RigFactory:
    """The factory registered as ``name`` in the ``cdli_hil.rig`` entry points."""
    found = entry_points(group=RIG_ENTRY_POINTS, name=name)
    if not found:
        installed = ", ".join(sorted(e.name for e in entry_points(group=RIG_ENTRY_POINTS))) or "none"
        raise RigError(f"no rig driver '{name}' installed (entry-point group {RIG_ENTRY_POINTS}; installed: {installed})")
    return next(iter(found)).load()

"""Common-mode plausibility checks: faults whose readings agree with each other,
so that the per-reading checks of the watchdog pass them.

* **Pose against the dynamics.** All encoders of a platform frozen (or off by
  one common motion) still give a consistent set of lengths: DKP converges on
  a pose the platform has left. The rigid body cannot do as it likes, though:
  its centre accelerates as the cable wrench of the measured tensions, the
  measured foot wrench and gravity make it, ``a = (W t + R f) / m - g``. From
  the DKP positions of cycles k-n-1 and k-n (position and velocity) and the
  accelerations of cycles k-n-1 .. k, the centre is predicted n cycles on
  and compared with DKP's at k. Per step the second difference of the
  positions is matched against ``T^2 (a_{j-2} + 4 a_{j-1} + a_j) / 6`` (exact
  for an acceleration linear within each period); the prediction's error is
  the sum of these residuals, each weighted by the cycles it has acted since.
  Only cycles with a converged DKP, every tension and the wrench fresh and
  unsaturated, every tension within ``tension_deviation_n`` of its setpoint,
  one after another, count: any other cycle starts the window anew. A tension
  off its setpoint (a broken cable, a drifting reading) is the per-cable
  check's to name; a cable that snaps within a period is no acceleration linear
  within it.
* **A frozen wrench sensor.** A sensor whose noise exceeds its resolution
  never repeats all six axes exactly while the platform moves under it: the
  same fresh reading, bit for bit, ``wrench_frozen_cycles`` times in a row
  while the DKP pose moves by more than ``MOVED_M`` (or ``MOVED_RAD``) trips.
  A non-finite reading is the watchdog's to judge (``non_finite_input``).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from ..config import SIDES, Config
from ..control.gait import GRAVITY
from ..cycle.data import CycleInputs
from ..drivers.binding import SENSOR
from ..kinematics.geometry import geometry_into, rodrigues_into

WINDOW_CYCLES = 3  # the prediction's horizon: a common-mode fault shows within the 3-cycle budget
# A platform that moved: beyond the DKP's noise (micrometres) and the stretch of braked cables (1-2 mm).
MOVED_M = 5e-3
MOVED_RAD = 5e-2


class _Platform:
    """One platform's recent history: consecutive valid cycles (position and
    the acceleration the wrenches imply), the per-step residuals, and the run
    of identical wrench readings."""

    def __init__(self, window: int):
        self.cycles: deque[int] = deque(maxlen=3)
        self.positions: deque[np.ndarray] = deque(maxlen=3)
        self.accelerations: deque[np.ndarray] = deque(maxlen=3)
        self.residuals: deque[np.ndarray] = deque(maxlen=window)
        self.wrench: np.ndarray | None = None  # the last fresh reading
        self.repeats = 0  # fresh readings since, identical to it
        self.pose_at_reading: np.ndarray | None = None  # the DKP pose when it first came

    def restart(self) -> None:
        for history in (self.cycles, self.positions, self.accelerations, self.residuals):
            history.clear()


class Plausibility:
    """The common-mode checks of both platforms (see the module); fed each
    cycle's inputs and update by the watchdog, it returns what it found."""

    def __init__(self, config: Config):
        safety = config.safety
        self.period = config.control.period_s
        self.mass = config.body.mass_kg
        self.limit_m = safety.pose_prediction_limit_m
        self.deviation_n = safety.tension_deviation_n
        self.frozen_cycles = safety.wrench_frozen_cycles
        self.anchors = [np.ascontiguousarray(p.anchors, float) for p in config.platforms]
        self.attachments = [np.ascontiguousarray(p.attachments, float) for p in config.platforms]
        self.sensors = [SENSOR.format(side=side) for side in SIDES[:len(config.platforms)]]
        self.platforms = [_Platform(WINDOW_CYCLES) for _ in config.platforms]
        cables = len(self.anchors[0])
        self._rot, self._w, self._lengths = np.empty((3, 3)), np.empty((6, cables)), np.empty(cables)
        self.last_errors = np.zeros(len(config.platforms))  # each platform's last prediction error, m

    def _wrench_fresh(self, p: int, inputs: CycleInputs) -> bool:
        prefix = self.sensors[p]
        return not any(name == prefix or name.startswith(prefix + "_") for name in inputs.missing)

    def _acceleration(self, p: int, pose: np.ndarray, tensions: np.ndarray, foot: np.ndarray) -> np.ndarray:
        """The centre's acceleration the measured cable tensions and foot force
        make at ``pose`` (world frame)."""
        rot, w = self._rot, self._w
        rodrigues_into(float(pose[3]), float(pose[4]), float(pose[5]), rot)
        geometry_into(np.ascontiguousarray(pose[:3], dtype=float), rot, self.anchors[p], self.attachments[p],
                      self._lengths, w)
        force = w[:3] @ tensions + rot @ foot[:3]
        force[2] -= self.mass * GRAVITY
        return force / self.mass

    def judge(self, inputs: CycleInputs, update, setpoints: np.ndarray | None) -> tuple[str, str] | None:
        """This cycle's finding, ``(reason name, detail)``, or None; ``setpoints``
        are those the tensions were asked to follow (the last cycle's)."""
        k = inputs.cycle
        found = None
        for p, (history, rec) in enumerate(zip(self.platforms, update.platforms)):
            fresh_wrench = self._wrench_fresh(p, inputs) and not inputs.wrench_saturated[p]
            converged = rec.dkp.converged and not rec.dkp.skipped
            following = setpoints is None or bool(np.all(np.abs(inputs.tensions[p] - setpoints[p]) <= self.deviation_n))
            error = self._predict(p, history, k, rec.dkp.pose, inputs, converged and fresh_wrench and following
                                  and bool(inputs.lengths_fresh[p].all()))
            self.last_errors[p] = error
            if found is None and error > self.limit_m:
                found = ("pose_implausible",
                         f"platform {p}: DKP pose {error * 1e3:.1f} mm from where the measured tensions and foot "
                         f"wrench put it over {len(history.residuals)} cycle(s)")
            if fresh_wrench and converged and found is None:
                found = self._frozen(p, history, inputs.foot_wrench[p], rec.dkp.pose)
        return found

    def _predict(self, p: int, history: _Platform, k: int, pose: np.ndarray, inputs: CycleInputs, valid: bool) -> float:
        """Add cycle k to the platform's window; the prediction's error, m (0 until there is one)."""
        if not valid or (history.cycles and history.cycles[-1] != k - 1):
            history.restart()
            if not valid:
                return 0.0
        history.cycles.append(k)
        history.positions.append(pose[:3].copy())
        history.accelerations.append(self._acceleration(p, pose, inputs.tensions[p], inputs.foot_wrench[p]))
        if len(history.cycles) < 3:
            return 0.0
        x, a = history.positions, history.accelerations
        history.residuals.append(x[2] - 2.0 * x[1] + x[0] - self.period ** 2 * (a[0] + 4.0 * a[1] + a[2]) / 6.0)
        # A residual of step j has moved the prediction once at j, twice at j+1, ...
        n = len(history.residuals)
        error = sum((n - i) * r for i, r in enumerate(history.residuals))
        return float(np.linalg.norm(error))

    def _frozen(self, p: int, history: _Platform, reading: np.ndarray, pose: np.ndarray) -> tuple[str, str] | None:
        if history.wrench is not None and np.array_equal(reading, history.wrench):
            history.repeats += 1
        else:
            history.wrench, history.repeats, history.pose_at_reading = reading.copy(), 0, pose.copy()
            return None
        moved = pose - history.pose_at_reading
        if (history.repeats + 1 >= self.frozen_cycles
                and (np.linalg.norm(moved[:3]) > MOVED_M or np.linalg.norm(moved[3:]) > MOVED_RAD)):
            return ("wrench_frozen", f"platform {p}: the wrench reading repeated bit for bit {history.repeats + 1} "
                                     f"times while the platform moved {np.linalg.norm(moved[:3]) * 1e3:.1f} mm")
        return None

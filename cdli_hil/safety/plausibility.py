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

import numpy as np
from numba import njit

from ..config import SIDES, Config
from ..control.gait import GRAVITY
from ..cycle.data import CycleInputs
from ..drivers.binding import SENSOR
from ..drivers.names import DbcNames
from ..kinematics.geometry import geometry_into, rodrigues_into

WINDOW_CYCLES = 3  # the prediction's horizon: a common-mode fault shows within the 3-cycle budget
# A platform that moved: beyond the DKP's noise (micrometres) and the stretch of braked cables (1-2 mm).
MOVED_M = 5e-3
MOVED_RAD = 5e-2


@njit(cache=True)
def prediction_step(pose, tensions, foot, anchors, attachments, mass, gravity, period, count,
                    positions, accelerations, residuals):
    """Shift a valid cycle into one platform's window and return the error of
    the prediction (m; 0 until there is one), as the module describes.

    ``positions``/``accelerations`` (3, 3) hold the centre and its acceleration
    of the last three valid cycles, oldest first; ``residuals`` (window, 3) the
    last per-step residuals; ``count`` is how many consecutive valid cycles
    there are with this one."""
    rot = np.empty((3, 3))
    rodrigues_into(pose[3], pose[4], pose[5], rot)
    position = pose[:3].copy()
    w, lengths = np.empty((6, len(anchors))), np.empty(len(anchors))
    geometry_into(position, rot, anchors, attachments, lengths, w)
    for row in range(2):
        positions[row] = positions[row + 1]
        accelerations[row] = accelerations[row + 1]
    for a in range(3):
        force = rot[a, 0] * foot[0] + rot[a, 1] * foot[1] + rot[a, 2] * foot[2]
        for i in range(len(tensions)):
            force += w[a, i] * tensions[i]
        positions[2, a] = position[a]
        accelerations[2, a] = force / mass
    accelerations[2, 2] -= gravity
    if count < 3:
        return 0.0
    window = residuals.shape[0]
    for row in range(window - 1):
        residuals[row] = residuals[row + 1]
    x, acc, t2 = positions, accelerations, period * period
    for a in range(3):
        residuals[window - 1, a] = (x[2, a] - 2.0 * x[1, a] + x[0, a]
                                    - t2 * (acc[0, a] + 4.0 * acc[1, a] + acc[2, a]) / 6.0)
    # A residual of step j has moved the prediction once at j, twice at j+1, ...
    steps = min(count - 2, window)
    error_sq = 0.0
    for a in range(3):
        error = 0.0
        for j in range(steps):
            error += (steps - j) * residuals[window - steps + j, a]
        error_sq += error * error
    return np.sqrt(error_sq)


class _Platform:
    """One platform's recent history: the window of valid cycles, and the run
    of identical wrench readings."""

    def __init__(self):
        self.count = 0  # consecutive valid cycles in the window
        self.last_cycle = -1
        self.positions, self.accelerations = np.zeros((3, 3)), np.zeros((3, 3))
        self.residuals = np.zeros((WINDOW_CYCLES, 3))
        self.wrench: np.ndarray | None = None  # the last fresh reading
        self.repeats = 0  # fresh readings since, identical to it
        self.pose_at_reading: np.ndarray | None = None  # the DKP pose when it first came


class Plausibility:
    """The common-mode checks of both platforms (see the module); fed each
    cycle's inputs and update by the watchdog, it returns what it found,
    naming the platform and sensor as ``names`` (the DBC's) do."""

    def __init__(self, config: Config, names: DbcNames):
        self.names = names
        safety = config.safety
        self.period = config.control.period_s
        self.mass = config.body.mass_kg
        self.limit_m = safety.pose_prediction_limit_m
        self.deviation_n = safety.tension_deviation_n
        self.frozen_cycles = safety.wrench_frozen_cycles
        self.anchors = [np.ascontiguousarray(p.anchors, float) for p in config.platforms]
        self.attachments = [np.ascontiguousarray(p.attachments, float) for p in config.platforms]
        self.sensors = [SENSOR.format(side=side) for side in SIDES[:len(config.platforms)]]
        self.platforms = [_Platform() for _ in config.platforms]
        self.last_errors = np.zeros(len(config.platforms))  # each platform's last prediction error, m
        # Load the kernel now (a compile or a cache load takes longer than a period), on scratch arrays.
        scratch = _Platform()
        prediction_step(config.platforms[0].home, np.zeros(len(self.anchors[0])), np.zeros(6), self.anchors[0],
                        self.attachments[0], self.mass, GRAVITY, self.period, 3, scratch.positions,
                        scratch.accelerations, scratch.residuals)

    def _wrench_fresh(self, p: int, inputs: CycleInputs) -> bool:
        prefix = self.sensors[p]
        return not any(name == prefix or name.startswith(prefix + "_") for name in inputs.missing)

    def judge(self, inputs: CycleInputs, update, setpoints: np.ndarray | None) -> tuple[str, str] | None:
        """This cycle's finding, ``(reason name, detail)``, or None; ``setpoints``
        are those the tensions were asked to follow (the last cycle's)."""
        k = inputs.cycle
        found = None
        for p, (history, rec) in enumerate(zip(self.platforms, update.platforms)):
            fresh_wrench = self._wrench_fresh(p, inputs) and not inputs.wrench_saturated[p]
            converged = rec.dkp.converged and not rec.dkp.skipped
            tensions = inputs.tensions[p]
            following = setpoints is None or float(np.abs(tensions - setpoints[p]).max()) <= self.deviation_n
            if converged and fresh_wrench and following and inputs.lengths_fresh[p].all():
                history.count = history.count + 1 if history.last_cycle == k - 1 else 1
                history.last_cycle = k
                error = prediction_step(rec.dkp.pose, tensions, inputs.foot_wrench[p], self.anchors[p],
                                        self.attachments[p], self.mass, GRAVITY, self.period, history.count,
                                        history.positions, history.accelerations, history.residuals)
            else:
                history.count, error = 0, 0.0
            self.last_errors[p] = error
            if found is None and error > self.limit_m:
                steps = min(history.count - 2, WINDOW_CYCLES)
                found = ("pose_implausible",
                         f"{self.names.platform(p)}: DKP pose {error * 1e3:.1f} mm from where the measured tensions and foot "
                         f"wrench put it over {steps} cycle(s)")
            if fresh_wrench and converged and found is None:
                found = self._frozen(p, history, inputs.foot_wrench[p], rec.dkp.pose)
        return found

    def _frozen(self, p: int, history: _Platform, reading: np.ndarray, pose: np.ndarray) -> tuple[str, str] | None:
        if history.wrench is not None and (reading == history.wrench).all():
            history.repeats += 1
        else:
            history.wrench, history.repeats, history.pose_at_reading = reading.copy(), 0, pose.copy()
            return None
        moved = pose - history.pose_at_reading
        if (history.repeats + 1 >= self.frozen_cycles
                and (np.linalg.norm(moved[:3]) > MOVED_M or np.linalg.norm(moved[3:]) > MOVED_RAD)):
            return ("wrench_frozen", f"{self.names.sensor(p)} on {self.names.platform(p)}: the same wrench "
                                     f"reading, bit for bit, {history.repeats + 1} "
                                     f"cycles in a row while the platform moved {np.linalg.norm(moved[:3]) * 1e3:.1f} mm")
        return None

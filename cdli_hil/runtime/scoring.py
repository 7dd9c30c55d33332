"""What the walker feels (issue 26's scoring): ``summary.json``'s haptic figures
of each platform, from the simulator's truth, and the targets they are held to.

The columns (:mod:`.runlog`): ``fts_<side>_{fx,fy,fz,mx,my,mz}``, the wrench the
force-torque sensor measured (sensor frame); ``foot_<side>_{x,y,z,rx,ry,rz}``, the
true pose of the foot's sole centre (frame axes), ``foot_<side>_stance`` (1 while
the foot bears weight on its platform) and ``foot_<side>_walker_x`` (the walker's
pelvis along x), the simulator's ``SIM_FOOT`` truth, NaN throughout from a rig
that sends none; ``true_<side>_*``, the platform's true pose (its origin, the
sole ``sole_height_m`` above it along the platform's z); events.csv's ``begin``
(a cable released). A figure whose columns are absent or NaN is None, never a
guess: a real rig has no truth to score against.

- ``interaction_force_n``: the measured force's magnitude in the cycles the truth
  says swing (what the walker feels while the foot is in the air): RMS and max.
- ``foot_offset_mm``: the distance of the foot's sole centre from the platform's
  (zero while the foot sits on its sole), over every cycle: RMS and max.
- ``walker_drift_m``: how far the pelvis wandered, max ``|WalkerX - its first value|``.
- ``release_felt_n``: the felt change of the measured force at each release of a
  cable of the platform, see :func:`felt_change`: the largest over the releases
  scored, their count, and the releases ``skipped`` (their span holds a step on
  or off the platform, or runs off the log: no smooth force of the walker's own
  to tell the release's from).
- ``equilibrium_slack_n``: the largest equilibrium slack of the platform's OTD
  (``slack_<side>``: how far equilibrium gave way, a force the walker feels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import polynomial
from scipy.spatial.transform import Rotation

from ..cycle.data import POSE_AXES

FORCE = ("fx", "fy", "fz")
WRENCH = (*FORCE, "mx", "my", "mz")
# The felt change at a release (:func:`felt_change`), in seconds so that every rate scores alike.
RELEASE_BEFORE_S = 0.01  # the window starts this long before the release (the end of IETA's ramp)
RELEASE_AFTER_S = 0.03  # and ends this long after it (the winches and the platform answering the new setpoints)
BRIDGE_FIT_S = 0.05  # the walker's own force is fitted over this long on each side of the window
# A quartic in time: on the prescribed-gait trial's stance load at 100 Hz (nothing to feel there: the
# load is a function of time alone) a cubic bridge read close to the 5 N target, a quartic well below it.
BRIDGE_DEGREE = 4


@dataclass(frozen=True)
class Target:
    """A limit issue 26 sets on one figure of a platform: met when the figure is at most ``limit``."""

    name: str
    figure: str  # the platform summary's key
    part: str | None  # and the part of it (None: the figure is a number)
    limit: float
    unit: str


# The targets for walkers the controller was never tuned on; drift's is over a 60 s run.
TARGETS = (
    Target("swing_force_rms", "interaction_force_n", "swing_rms", 10.0, "N"),
    Target("swing_force_max", "interaction_force_n", "swing_max", 30.0, "N"),
    Target("foot_offset_max", "foot_offset_mm", "max", 15.0, "mm"),
    Target("walker_drift", "walker_drift_m", None, 0.3, "m"),
    Target("release_felt_max", "release_felt_n", "max", 5.0, "N"),
)


def _columns(log: dict[str, np.ndarray], names: list[str]) -> np.ndarray | None:
    """The named columns side by side, None when one is not in the log."""
    if any(n not in log for n in names):
        return None
    return np.column_stack([log[n] for n in names])


def swing_force(force: np.ndarray, stance: np.ndarray) -> dict[str, float | None]:
    """RMS and max of the force's magnitude (``force`` (n, 3)) over the cycles
    ``stance`` (n,) is 0: the interaction the walker feels with the foot in the air."""
    magnitude = np.linalg.norm(force, axis=1)
    swing = (stance == 0) & np.isfinite(magnitude)
    if not swing.any():
        return {"swing_rms": None, "swing_max": None}
    return {"swing_rms": float(np.sqrt(np.mean(magnitude[swing] ** 2))), "swing_max": float(magnitude[swing].max())}


def sole_offset(foot: np.ndarray, platform: np.ndarray, sole_height_m: float) -> np.ndarray:
    """The distance (m, (n,)) of the foot's sole centre ``foot`` (n, 3) from the
    platform's, ``sole_height_m`` above the origin of ``platform`` (n, 6) poses
    along its own z; NaN where either is unknown."""
    offset = np.full(len(foot), np.nan)
    known = np.isfinite(foot).all(axis=1) & np.isfinite(platform).all(axis=1)
    if known.any():
        sole = platform[known, :3] + Rotation.from_rotvec(platform[known, 3:]).apply([0.0, 0.0, sole_height_m])
        offset[known] = np.linalg.norm(foot[known] - sole, axis=1)
    return offset


def drift(walker_x: np.ndarray) -> float | None:
    """The largest distance of the pelvis ``walker_x`` (n,) from where it started; None: never reported."""
    known = walker_x[np.isfinite(walker_x)]
    return float(np.max(np.abs(known - known[0]))) if len(known) else None


def felt_change(force: np.ndarray, k0: int, before: int, after: int, fit: int) -> float:
    """The felt change of the measured force ``force`` (n, 3) at a release in cycle ``k0``.

    The walker's own force changes smoothly over a few cycles (its stance
    loading, the compliance of its foot); the release's disturbance is a
    transient of the platform, over the cycles the winches answer the new
    setpoints. The walker's own force across the window ``k0 - before`` ..
    ``k0 + after`` is bridged by a polynomial in time (``BRIDGE_DEGREE``) fitted (least squares, per axis)
    to the ``fit`` cycles on each side of it; the felt change is the largest
    magnitude of the measured force less that bridge within the window. A smooth
    force of the walker's scores near the sensor's noise, a transient its peak;
    the bridge's curvature error counts as felt (at 100 Hz a few N in stance). A
    change that lasts beyond the window is partly taken for the walker's own.
    NaN when the span runs off the log."""
    first, last = k0 - before - fit, k0 + after + fit
    if first < 0 or last >= len(force):
        return math.nan
    window = np.arange(k0 - before, k0 + after + 1)
    sides = np.r_[first:k0 - before, k0 + after + 1:last + 1]
    bridge = polynomial.polyfit(sides - k0, force[sides], BRIDGE_DEGREE)
    return float(np.linalg.norm(force[window] - polynomial.polyval(window - k0, bridge).T, axis=1).max())


def release_cycles(events: list[dict[str, str]], side: str) -> list[int]:
    """The cycles the cables of platform ``side`` were released in (events.csv's ``begin``)."""
    return [int(e["cycle"]) for e in events if e["kind"] == "begin" and e["cable"].rstrip("0123456789") == side]


def release_felt(force: np.ndarray, stance: np.ndarray, releases: list[int], period_s: float) -> list[float]:
    """The felt change (:func:`felt_change`) at each release in ``releases``; NaN for one
    whose span holds a change of ``stance`` (the foot stepping on or off: no smooth
    force of its own to bridge) or runs off the log."""
    before, after = (max(1, round(s / period_s)) for s in (RELEASE_BEFORE_S, RELEASE_AFTER_S))
    fit = max(BRIDGE_DEGREE // 2 + 1, round(BRIDGE_FIT_S / period_s))
    felt = []
    for k0 in releases:
        span = stance[max(k0 - before - fit, 0):k0 + after + fit + 1]
        steady = bool(len(span) and np.isfinite(span).all() and np.all(span == span[0]))
        felt.append(felt_change(force, k0, before, after, fit) if steady else math.nan)
    return felt


def on_cycles(cycles: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values`` (one row per logged cycle ``cycles``) on every cycle from 0 to the
    last logged, NaN in the periods a real-time run skipped: row k is cycle k."""
    full = np.full((int(cycles[-1]) + 1 if len(cycles) else 0, *values.shape[1:]), np.nan)
    full[cycles.astype(int)] = values
    return full


def felt_at_releases(log: dict[str, np.ndarray], side: str, releases: list[int], period_s: float) -> list[float] | None:
    """Platform ``side``'s felt change (:func:`release_felt`) at each of the
    ``releases`` (cycles; NaN: not scored, as is one whose span holds periods the
    run skipped); None without the sensor's wrench or the truth of the foot's stance."""
    force = _columns(log, [f"fts_{side}_{a}" for a in FORCE])
    stance = log.get(f"foot_{side}_stance")
    if force is None or stance is None or not np.isfinite(stance).any():
        return None
    cycles = log["cycle"]
    return release_felt(on_cycles(cycles, force), on_cycles(cycles, stance), releases, period_s)


def haptic_summary(log: dict[str, np.ndarray], events: list[dict[str, str]] | None, side: str, period_s: float,
                   sole_height_m: float | None) -> dict:
    """Platform ``side``'s haptic figures (the module's), each None where its
    columns are absent or NaN; ``events`` None: no events.csv, no releases to
    score; ``sole_height_m`` None: the platform's sole unknown, no offset."""
    force = _columns(log, [f"fts_{side}_{a}" for a in FORCE])
    foot = _columns(log, [f"foot_{side}_{a}" for a in POSE_AXES[:3]])
    stance, walker_x = log.get(f"foot_{side}_stance"), log.get(f"foot_{side}_walker_x")
    told = stance is not None and bool(np.isfinite(stance).any())  # the truth says when the foot is in the air

    interaction = swing_force(force, stance) if force is not None and told else {"swing_rms": None, "swing_max": None}
    offset = {"rms": None, "max": None}
    if foot is not None and sole_height_m is not None:
        platform = np.column_stack([log[f"true_{side}_{a}"] for a in POSE_AXES])
        distance_mm = 1000.0 * sole_offset(foot, platform, sole_height_m)
        distance_mm = distance_mm[np.isfinite(distance_mm)]
        if len(distance_mm):
            offset = {"rms": float(np.sqrt(np.mean(distance_mm**2))), "max": float(distance_mm.max())}
    felt = {"max": None, "count": None, "skipped": None}
    scored = None if events is None else felt_at_releases(log, side, release_cycles(events, side), period_s)
    if scored is not None:
        done = np.array([f for f in scored if np.isfinite(f)])
        felt = {"max": float(done.max()) if len(done) else None, "count": len(done), "skipped": len(scored) - len(done)}
    slack = log.get(f"slack_{side}")
    slack = slack[np.isfinite(slack)] if slack is not None else np.zeros(0)
    figures = {"interaction_force_n": interaction, "foot_offset_mm": offset,
               "walker_drift_m": drift(walker_x) if walker_x is not None else None, "release_felt_n": felt,
               "equilibrium_slack_n": {"max": float(slack.max()) if len(slack) else None}}
    return {**figures, "targets": targets(figures)}


def targets(figures: dict) -> dict[str, dict]:
    """Each target's figure, limit and whether it is met (None: no figure to judge)."""
    judged = {}
    for target in TARGETS:
        value = figures[target.figure]
        if target.part is not None:
            value = value[target.part]
        judged[target.name] = {"value": value, "limit": target.limit, "unit": target.unit,
                               "met": None if value is None else bool(value <= target.limit)}
    return judged

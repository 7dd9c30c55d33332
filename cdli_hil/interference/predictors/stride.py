"""IETA's learned method, "stride": the gait ahead from the strides already
walked (the paper's "estimate future trajectories by using previously
accumulated platform position data"), from the past only.

Each cycle the predictor stores every platform's estimated pose (the same
estimates the other predictors get) in a ring buffer (:class:`StrideMemory`).
Walking is nearly periodic: the stride period is the lag at which the last
``WINDOW_S`` of poses best matches the poses that lag earlier (stride matching:
the normalised mean squared difference, :func:`stride_scores`, its first
minimum below ``MATCH_SCORE`` within a human stride's range, refined by a
parabola). The gait's phase comes from the events seen in the measured pose:
the platform's lift-off and landing (its height crossing the stance's height
plus ``LIFT_M``, or back below ``LAND_M``). Asked for contacts, it aligns each of
the last ``STRIDES`` strides at the present phase: as many steps after the same
event j strides back as the present is after the latest one, refined within
``REFINE_REACH`` of the period by the match of the last ``ALIGN_S`` of poses
(:func:`align_lag`); a stride whose match is worse than ``SHAPE_TOLERANCE`` is
left out. It predicts the poses over the horizon as each stride's continuation,
shifted by the present offset from it (:func:`stride_futures`). Eqs (1)-(5) along each stride's poses give its contact
(:func:`~.model.model_steps`); the prediction is the contact along the
strides' mean poses, less the spread (standard deviation) of the strides' own
contacts, so that the gait's variability, the predictor's uncertainty, moves
the commit earlier by as much. The present state corrects it: where the quartic
(eq. 11 on the estimator's derivatives) sees the contact nearer and within
``PRESENT_S`` (the paper's methods are best below 7 steps at 100 Hz), its
contact is taken, since a stride aligned a few steps off its phase would
commit too late. Fig. 3 judges a release at the strides' mean pose
of the contact.

Until a platform has a period, ``STRIDES`` periods behind it and one stride
that matches the present (the gait's ramp-in, a standstill, strides that no
longer match) its pairs fall back to the quartic (eq. 11,
:class:`~.coplanar.CoplanarPredictor`).

Written here: the phase estimators published in Python (the ``adaptive-oscillator``
package on PyPI, an oscillator locked to one joint angle with its own plotting;
Revzen and Guckenheimer's ``phaser``) give a phase, not the poses ahead, and are
research code rather than kept libraries; the matching is a few numpy loops,
compiled (numba) since it runs every cycle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ...config import Config
from .base import Approach, Cables, Predictor
from .coplanar import CoplanarPredictor
from .model import model_steps

MIN_STRIDE_S = 0.6  # a stride's period is searched within these (100-200 steps/min down to 30)
MAX_STRIDE_S = 2.0
WINDOW_S = 1.0  # the poses matched to find the period
MATCH_SCORE = 0.05  # the period's match: mean squared difference over twice the window's variance, at most this
PERIOD_EVERY_S = 0.05  # the period is searched anew this often
ALIGN_S = 0.3  # the poses matched to align a stride at the present phase (0.1 s: a stance alone, no phase to see)
ALIGN_REACH = 0.1  # a stride is aligned within this fraction of the period of j periods back
STRIDES = 3  # the strides the prediction is made of, the last ones
MIN_STRIDES = 1  # of which at least these must match the present (none: the quartic)
SHAPE_TOLERANCE = 0.005  # a stride matches when its aligned shape error is at most this RMS (m, rad)
PRESENT_S = 0.07  # the quartic's reach: the paper's methods are best below 7 steps at 100 Hz
SEARCH_RATE_HZ = 100.0  # the period search's samples: every control step at 100 Hz, fewer above
LIFT_M = 0.01  # a lift-off: the platform rises this far above the stance's height (a step lifts it 5-10 cm)
LAND_M = 0.005  # a landing: back below this (hysteresis: the estimator's noise makes no events)
EVENT_REACH = 0.25  # the same event j strides back lies within this fraction of j periods of j periods
REFINE_REACH = 0.03  # from the events' lag, a stride is aligned within this fraction of the period


@dataclass
class StrideMemory:
    """What the predictor has learned, preallocated: the platforms' past poses
    (a ring buffer of ``capacity`` control steps) and each one's stride period."""

    poses: np.ndarray  # (P, capacity, 6) the estimated poses, the newest at ``newest``
    newest: int  # the ring buffer's newest row
    count: int  # cycles observed
    period: np.ndarray  # (P,) the stride period in control steps, NaN: none found
    score: np.ndarray  # (P,) its match (:data:`MATCH_SCORE`)
    scores: np.ndarray  # (lags,) scratch of the period search
    level: np.ndarray  # (P,) the stance's height: the lowest z over the period search's window, NaN: none yet
    aloft: np.ndarray  # (P,) bool: the foot's platform is lifted (between a lift-off and a landing)
    events: np.ndarray  # (P, 2, STRIDES + 1) the cycles (fractional) of the last lift-offs [0] and landings [1]
    latest: np.ndarray  # (P,) the kind of the latest event (0 lift-off, 1 landing), -1: none

    @classmethod
    def empty(cls, platforms: int, capacity: int, lags: int) -> StrideMemory:
        return cls(np.zeros((platforms, capacity, 6)), -1, 0, np.full(platforms, np.nan), np.full(platforms, np.inf),
                   np.empty(lags), np.full(platforms, np.nan), np.zeros(platforms, dtype=bool),
                   np.full((platforms, 2, STRIDES + 1), np.nan), np.full(platforms, -1))


@njit(cache=True)
def _sample(poses, newest, back, axis):
    """The pose ``back`` control steps before the newest (fractional: linear between steps), one axis."""
    whole = int(np.floor(back))
    frac = back - whole
    n = poses.shape[0]
    a = poses[(newest - whole) % n, axis]
    if frac == 0.0:
        return a
    return a + frac * (poses[(newest - whole - 1) % n, axis] - a)


@njit(cache=True)
def stride_scores(poses, newest, window, lo, step, out):
    """The match of the last ``window`` control steps of ``poses`` (capacity, 6),
    every ``step``-th, against the poses ``lag`` earlier, for the lags
    ``lo + i step`` (i over ``out``): the mean squared difference over twice
    the window's variance (summed over the axes), 0 for a periodic motion of
    that lag, about 1 for an unrelated one."""
    samples = window // step
    mean = np.zeros(6)
    for i in range(samples):
        for a in range(6):
            mean[a] += _sample(poses, newest, i * step, a)
    mean /= samples
    variance = 0.0
    for i in range(samples):
        for a in range(6):
            d = _sample(poses, newest, i * step, a) - mean[a]
            variance += d * d
    variance = max(variance / samples, 1e-18)
    for q in range(len(out)):
        lag = lo + q * step
        acc = 0.0
        for i in range(samples):
            for a in range(6):
                d = _sample(poses, newest, i * step, a) - _sample(poses, newest, i * step + lag, a)
                acc += d * d
        out[q] = acc / samples / (2.0 * variance)


@njit(cache=True)
def stride_period(scores, lo, step, limit):
    """The period (control steps, refined by a parabola through the minimum and
    its neighbours) at the first local minimum of ``scores`` at most ``limit``,
    and its score; NaN and inf: none."""
    for q in range(1, len(scores) - 1):
        if scores[q] <= limit and scores[q] <= scores[q - 1] and scores[q] <= scores[q + 1]:
            curvature = scores[q - 1] - 2.0 * scores[q] + scores[q + 1]
            shift = 0.5 * (scores[q - 1] - scores[q + 1]) / curvature if curvature > 0.0 else 0.0
            return lo + (q + shift) * step, scores[q]
    return np.nan, np.inf


@njit(cache=True)
def _shape_error(poses, newest, lag, window):
    """The squared difference of the last ``window`` steps of ``poses`` from
    those ``lag`` earlier shifted by the present offset: the error a stride
    that lag back makes as the prediction takes it, summed over steps and axes."""
    acc = 0.0
    for a in range(6):
        offset = poses[newest, a] - _sample(poses, newest, lag, a)
        for i in range(1, window):
            d = _sample(poses, newest, i, a) - _sample(poses, newest, i + lag, a) - offset
            acc += d * d
    return acc


@njit(cache=True)
def align_lag(poses, newest, guess, reach, window):
    """The lag within ``guess`` +- ``reach`` control steps at which the last
    ``window`` steps of ``poses`` best match those that lag earlier shifted
    by the present offset (:func:`_shape_error`, refined by a parabola): a
    past stride aligned at the present phase; and the RMS of that error per
    step and axis."""
    first = max(int(np.floor(guess - reach)), 1)
    last = int(np.ceil(guess + reach))
    best_lag = 0
    errors = np.empty(last - first + 1)
    for q in range(len(errors)):
        errors[q] = _shape_error(poses, newest, float(first + q), window)
        if errors[q] < errors[best_lag]:
            best_lag = q
    lag = float(first + best_lag)
    if 0 < best_lag < len(errors) - 1:
        curvature = errors[best_lag - 1] - 2.0 * errors[best_lag] + errors[best_lag + 1]
        if curvature > 0.0:
            lag += 0.5 * (errors[best_lag - 1] - errors[best_lag + 1]) / curvature
    return lag, np.sqrt(_shape_error(poses, newest, lag, window) / (6.0 * (window - 1)))


@njit(cache=True)
def stride_futures(poses, newest, lags, stride, out):
    """The poses each past stride predicts, ``out`` (strides, S+1, 6), ``stride``
    control steps apart: stride j's poses at the steps ahead, ``lags[j]``
    back (its continuation past the present phase), plus the present offset
    from it."""
    for j in range(len(lags)):
        for a in range(6):
            offset = poses[newest, a] - _sample(poses, newest, lags[j], a)
            for s in range(out.shape[1]):
                out[j, s, a] = _sample(poses, newest, lags[j] - s * stride, a) + offset


class StridePredictor(Predictor):
    """Stride matching on the estimated poses (module docstring); the quartic
    until a platform's strides are learned."""

    def __init__(self, config: Config, cables: Cables, estimate_order: int):
        super().__init__(config, cables, estimate_order)
        self.fallback = CoplanarPredictor(config, cables, estimate_order, order=2)
        self.model_stride = config.model_stride
        self.present_steps = PRESENT_S * self.fe
        self.samples = config.model_samples + 1
        fe = self.fe
        self.step = max(1, round(fe / SEARCH_RATE_HZ))
        self.window = round(WINDOW_S * fe)
        self.lo, self.hi = round(MIN_STRIDE_S * fe), round(MAX_STRIDE_S * fe)
        self.every = max(1, round(PERIOD_EVERY_S * fe))
        self.align = max(2, round(ALIGN_S * fe))
        capacity = round((STRIDES * (1.0 + ALIGN_REACH) * MAX_STRIDE_S + WINDOW_S) * fe) + self.align + 2
        lags = (self.hi - self.lo) // self.step + 1
        self.memory = StrideMemory.empty(len(config.platforms), capacity, lags)
        self._cycle = -1  # the cycle whose futures ``_futures`` holds
        self._futures = np.zeros((STRIDES, len(config.platforms), self.samples, 6))
        self._ready = np.zeros(len(config.platforms), dtype=bool)
        self._kept = np.zeros(len(config.platforms), dtype=int)  # the strides that matched, the first rows of _futures
        self._estimates = np.zeros((len(config.platforms), estimate_order + 1, 6))
        self._warm_up(capacity)

    def _warm_up(self, capacity: int) -> None:
        """Compile the kernels (or load them from numba's cache) on a scratch
        buffer before the first cycle, which runs them."""
        scratch = np.zeros((capacity, 6))
        scores = np.empty(2)
        stride_scores(scratch, 0, self.window, self.lo, self.step, scores)
        stride_period(scores, self.lo, self.step, MATCH_SCORE)
        lag, _ = align_lag(scratch, 0, float(self.hi), 1.0, self.align)
        # the layout the cycle passes (a platform's column of _futures): another would load in a cycle
        stride_futures(scratch, 0, np.array([lag]), self.model_stride, np.zeros_like(self._futures)[:, 0])

    def observe(self, estimates: np.ndarray) -> None:
        """Store the cycle's estimated poses; every ``PERIOD_EVERY_S`` search
        each platform's stride period anew."""
        m = self.memory
        m.newest = (m.newest + 1) % m.poses.shape[1]
        m.count += 1
        m.poses[:, m.newest] = estimates[:, 0]
        if m.count > 1:
            self._events(estimates[:, 0, 2], m.poses[:, m.newest - 1, 2])
        if m.count % self.every:
            return
        reach = min(self.hi, m.count - self.window - 1)
        lags = (reach - self.lo) // self.step + 1
        recent = (m.newest - np.arange(min(self.window, m.count))) % m.poses.shape[1]
        m.level[:] = m.poses[:, recent, 2].min(axis=1)
        for p in range(len(m.period)):
            if lags < 3:
                m.period[p], m.score[p] = np.nan, np.inf
                continue
            stride_scores(m.poses[p], m.newest, self.window, self.lo, self.step, m.scores[:lags])
            m.period[p], m.score[p] = stride_period(m.scores[:lags], self.lo, self.step, MATCH_SCORE)

    def _events(self, z: np.ndarray, before: np.ndarray) -> None:
        """The lift-offs and landings of the platforms whose heights went from
        ``before`` to ``z`` this cycle: the cycle (interpolated) z crossed the
        stance's height plus ``LIFT_M`` rising, or plus ``LAND_M`` falling."""
        m = self.memory
        for p in range(len(z)):
            kind = 1 if m.aloft[p] else 0  # the event awaited: a landing when aloft, else a lift-off
            threshold = m.level[p] + (LAND_M if kind else LIFT_M)
            if not (z[p] >= threshold if kind == 0 else z[p] < threshold):  # NaN (no level yet): no event
                continue
            back = (z[p] - threshold) / (z[p] - before[p]) if z[p] != before[p] else 0.0
            at = m.count - 1 - min(max(back, 0.0), 1.0)  # the crossing, between the last two cycles
            m.events[p, kind, :-1] = m.events[p, kind, 1:]
            m.events[p, kind, -1] = at
            m.aloft[p] = kind == 0
            m.latest[p] = kind

    def _predict(self) -> None:
        """Each platform's poses over the horizon by each of its last strides
        (``_futures``), once a cycle; ``_ready`` where the strides are learned."""
        m = self.memory
        if self._cycle == m.count:
            return
        self._cycle = m.count
        horizon = (self.samples - 1) * self.model_stride
        for p in range(len(m.period)):
            period = m.period[p]
            reach = ALIGN_REACH * period
            self._ready[p] = bool(np.isfinite(period)) and (
                STRIDES * period + reach + self.align < min(m.count, m.poses.shape[1]) - 1) and period - reach > horizon
            if not self._ready[p]:
                continue
            kept = []
            if m.latest[p] >= 0:
                times = m.events[p, m.latest[p]]  # the present's phase: the steps since the latest event
                for j in range(1, STRIDES + 1):
                    lag = times[-1] - times[-1 - j]
                    if abs(lag - j * period) <= EVENT_REACH * j * period:
                        lag, error = align_lag(m.poses[p], m.newest, lag, REFINE_REACH * period, self.align)
                        if error <= SHAPE_TOLERANCE:
                            kept.append(lag)
            self._ready[p] = len(kept) >= MIN_STRIDES
            if not self._ready[p]:
                continue
            self._kept[p] = len(kept)
            # the whole column, of which the kernel writes the kept rows: one layout, the one warmed up
            stride_futures(m.poses[p], m.newest, np.array(kept), self.model_stride, self._futures[:, p])
            for j in range(len(kept), STRIDES):  # the pairs across platforms take the strides side by side
                self._futures[j, p] = self._futures[j % len(kept), p]

    def steps(self, approach: Approach, pairs: np.ndarray) -> np.ndarray:
        self._predict()
        self._estimates[:] = approach.estimates
        c = self.cables
        platforms = c.platform_of
        learned = self._ready[platforms[c.pairs.first[pairs]]] & self._ready[platforms[c.pairs.second[pairs]]]
        out = np.full(len(pairs), np.nan)
        if (~learned).any():
            out[~learned] = self.fallback.steps(approach, pairs[~learned])
        if learned.any():
            chosen = pairs[learned]
            mean = self._futures[0].copy()  # a platform not learned: its cables are in no pair asked here
            for p in np.flatnonzero(self._ready).tolist():
                mean[p] = self._futures[:self._kept[p], p].mean(axis=0)
            contact = model_steps(mean, c.attachments, c.anchors, c.pairs.first, c.pairs.second, chosen, self.eps_e,
                                  self.model_stride)
            each = np.array([model_steps(self._futures[j], c.attachments, c.anchors, c.pairs.first, c.pairs.second,
                                         chosen, self.eps_e, self.model_stride) for j in range(STRIDES)])
            found = np.isfinite(each)
            spread = np.zeros(len(chosen))
            several = found.sum(axis=0) >= 2
            spread[several] = np.nanstd(np.where(found, each, np.nan)[:, several], axis=0)
            strides = np.maximum(contact - spread, 0.0)
            # corrected by the present state: a contact the quartic sees nearer, within its reach, is taken
            present = self.fallback.steps(approach, chosen)
            closer = present < np.minimum(self.present_steps, strides)
            out[learned] = np.where(closer, present, strides)
        return out

    def pose(self, estimate: np.ndarray, future: np.ndarray, steps: float) -> np.ndarray:
        """The strides' mean pose ``steps`` ahead of the platform whose ``estimate``
        this is, linear between the samples; eq. (14) for one not learned."""
        for p in range(len(self._ready)):
            if self._ready[p] and np.array_equal(estimate, self._estimates[p]):
                mean = self._futures[:self._kept[p], p].mean(axis=0)
                samples = steps / self.model_stride
                whole = min(int(samples), len(mean) - 2)
                frac = samples - whole
                return (1.0 - frac) * mean[whole] + frac * mean[whole + 1]
        return super().pose(estimate, future, steps)

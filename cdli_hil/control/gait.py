"""Normal-gait foot trajectory for a walker held in place: the desired pose.

On a locomotion interface the walker stays put: in stance the platform carries
the foot backwards at walking speed, in swing it brings it forward again, lifted
and pitched. The target profile of one stride is built from published normal-gait
parameters (cadence, speed, stance share; see ``config/cdli.toml``), then replaced
by its truncated Fourier series so that position, velocity, acceleration and jerk
are smooth, periodic and exact. An amplitude ramp, smooth up to the jerk, starts the trial from the
home pose at rest, or from where the platform is (:meth:`GaitTrajectory.starting_at`); its mirror
image ends it at the home pose at rest, exactly at the trial's end, where it stays. The walker's
load on the platform is the simulator's business (:mod:`cdli_hil.harness.walker`).

With ``[walker] variability`` above 0 no two strides are alike (:func:`gait_variation`): the
series is played on a warped time, each stride's duration varying, and scaled per stride, its
length (x, yaw) and its step height (z) varying, each by that coefficient of variation, drawn
from ``[walker] seed``'s generator, stride by stride, the same timing for both feet. Both vary
smoothly from one stride's value to the next (the ramp polynomial's blend, smooth to the jerk),
and the warp is a stride's timing offset, not an accumulated phase: it stays within a few percent
of a stride of the nominal phase. The walker's load (:mod:`cdli_hil.harness.walker`) follows the
warped time (:meth:`GaitTrajectory.warped_time`), so a stance's load comes with its stance.
0 (the default) is the periodic gait, every kernel's operations unchanged.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.polynomial import Polynomial

from ..config import Config, GaitParams

GRAVITY = 9.81
_SAMPLES = 2000  # grid of one stride for the Fourier fit
_RAMP = Polynomial([0, 0, 0, 0, 35, -84, 70, -20])  # 0 -> 1 with zero derivatives up to jerk at both ends


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _stride_profile(p: GaitParams, phase: np.ndarray) -> np.ndarray:
    """Target offsets from home (x, y, z, roll, pitch, yaw) over one stride."""
    out = np.zeros((len(phase), 6))
    half = p.stance_excursion_m / 2
    stance = phase < p.stance_fraction
    s_st = phase / p.stance_fraction
    s_sw = (phase - p.stance_fraction) / (1 - p.stance_fraction)
    out[:, 0] = np.where(stance, half - 2 * half * s_st, -half + 2 * half * _min_jerk(np.clip(s_sw, 0, 1)))
    out[:, 1] = p.lateral_sway_m * np.sin(2 * np.pi * phase)
    out[:, 2] = np.where(stance, 0.0, p.swing_height_m * np.sin(np.pi * np.clip(s_sw, 0, 1)) ** 2)
    # Pitch: toe up at heel strike, flat in mid-stance, toe down at toe-off.
    hs, to = p.heel_strike_pitch_rad, p.toe_off_pitch_rad
    pitch_stance = np.interp(s_st, [0.0, 0.25, 0.7, 1.0], [hs, 0.0, 0.0, to])
    pitch_swing = to + (hs - to) * _min_jerk(np.clip(s_sw, 0, 1))
    out[:, 4] = np.where(stance, pitch_stance, pitch_swing)
    return out


def gait_variation(params: GaitParams, duration_s: float, foot: int) -> np.ndarray:
    """The per-stride variation of foot ``foot`` (0 left, 1 right) over a trial
    of ``duration_s`` (module docstring), rows at the knots t_k = k T (T the
    nominal stride): the time offset delta_k (s) the series is played at, and
    the six axes' amplitude factors; (0, 7) for ``variability`` 0. One draw
    per knot of the walker's timing and of each foot's length and height
    (standard normals clipped at 3 sigma), from ``seed``'s generator. Stride k's
    time is T + delta_{k+1} - delta_k: delta_k of deviation sigma T / sqrt(2)
    gives it the coefficient of variation sigma. delta_0 = 0: the trial starts
    at the nominal phase."""
    sigma = params.variability
    if sigma <= 0.0:
        return np.zeros((0, 7))
    if not np.isfinite(duration_s):
        raise ValueError("a varied gait is drawn stride by stride over a trial of finite length")
    knots = int(np.ceil(duration_s / params.stride_s)) + 2
    e = np.clip(np.random.default_rng(params.seed).standard_normal((knots, 5)), -3.0, 3.0)
    out = np.ones((knots, 7))
    out[:, 0] = sigma * params.stride_s / np.sqrt(2.0) * e[:, 0]
    out[0, 0] = 0.0
    length, height = 1.0 + sigma * e[:, 1 + 2 * foot], 1.0 + sigma * e[:, 2 + 2 * foot]
    out[:, 1] = out[:, 6] = length  # x and yaw: the stride's travel
    out[:, 3] = height  # z: the step's lift
    return out


@dataclass(frozen=True)
class FourierSeries:
    """The truncated Fourier series of one stride's offsets from home, per axis:
    sum_k cos[k] cos(omega[k] t) + sin[k] sin(omega[k] t)."""

    omega: np.ndarray  # (K,) the stride's harmonics, rad/s
    cos: np.ndarray  # (K, 6)
    sin: np.ndarray  # (K, 6)


@njit(cache=True)
def _fourier_into(omega, cos_coef, sin_coef, t, out):
    """sum_k a_k cos(w_k t) + b_k sin(w_k t) and its time derivatives 0..len(out)-1:
    d^j/dt^j cos(w t) = w^j cos(w t + j pi/2), likewise for sin."""
    out[:] = 0.0
    for k in range(len(omega)):
        c, s = np.cos(omega[k] * t), np.sin(omega[k] * t)
        power = 1.0
        for j in range(out.shape[0]):
            turn = j % 4
            cj = c if turn == 0 else -s if turn == 1 else -c if turn == 2 else s
            sj = s if turn == 0 else c if turn == 1 else -s if turn == 2 else -c
            for axis in range(6):
                out[j, axis] += power * (cj * cos_coef[k, axis] + sj * sin_coef[k, axis])
            power *= omega[k]


@njit(cache=True)
def _fourier_poses_into(omega, cos_coef, sin_coef, times, out):
    """The series of :func:`_fourier_into` (no derivatives) at each of ``times``, rows of ``out``."""
    for i in range(len(times)):
        for axis in range(6):
            out[i, axis] = 0.0
        for k in range(len(omega)):
            c, s = np.cos(omega[k] * times[i]), np.sin(omega[k] * times[i])
            for axis in range(6):
                out[i, axis] += c * cos_coef[k, axis] + s * sin_coef[k, axis]


class GaitTrajectory:
    """Desired platform pose and its derivatives for one foot, over a trial of ``duration_s``.

    ``phase_offset`` is the fraction of a stride by which this foot leads (0 for
    one foot, 0.5 for the other); ``lateral_sign`` mirrors sideways quantities.
    The gait grows in over the first ``ramp_s`` of the trial and dies out over
    its last ``ramp_s``: its amplitude is the product of the rising and the
    falling ramp. In a trial shorter than two ramps they overlap, and the
    amplitude peaks below 1 at mid-trial: it still starts and ends at rest, and
    no steeper than a long trial's ramps (halving them instead, a 0.2 s trial
    walked into a UID within a few cycles).
    """

    def __init__(self, params: GaitParams, home: np.ndarray, phase_offset: float, lateral_sign: float,
                 duration_s: float, foot: int = 0):
        self.params = params
        self.home = np.ascontiguousarray(home, dtype=float)
        self.phase_offset = phase_offset
        self.lateral_sign = lateral_sign
        self.duration_s = duration_s
        phase = np.arange(_SAMPLES) / _SAMPLES
        target = _stride_profile(params, phase)
        target[:, [1, 3, 5]] *= lateral_sign
        k = np.arange(1, params.harmonics + 1)
        # The least-squares truncated Fourier series on a uniform grid of one
        # period is the DFT's (the basis is orthogonal there): X_k = N/2 (a_k - i b_k).
        spectrum = np.fft.rfft(target, axis=0)[k] * (2.0 / _SAMPLES)
        self.series = FourierSeries(2 * np.pi * k / params.stride_s, np.ascontiguousarray(spectrum.real),
                                    np.ascontiguousarray(-spectrum.imag))
        # The ramp polynomial's derivatives as rows of coefficients (lowest first, zero-padded, which
        # Horner's rule adds exactly), built once; the last row (zero) stands for all higher ones.
        degree = _RAMP.degree()
        self._ramp_coef = np.zeros((degree + 2, degree + 1))
        for j in range(degree + 2):
            coef = _RAMP.deriv(j).coef
            self._ramp_coef[j, :len(coef)] = coef
        self.variation = gait_variation(params, duration_s, foot)  # (knots, 7); no rows: the periodic gait
        self._no_offset = np.zeros(6)
        self._start_offset: np.ndarray | None = None  # the start pose's offset from home (starting_at)

    def starting_at(self, pose: np.ndarray) -> GaitTrajectory:
        """This gait, started at rest from ``pose`` instead of home: the offset
        fades out with the rising ramp's complement, so the platform moves
        to the gait as the gait grows in, smooth to the jerk, and walks the
        very gait about home once the ramp is over (and ends at home)."""
        started = copy.copy(self)
        started._start_offset = np.asarray(pose, float) - self.home
        return started

    @classmethod
    def of_platform(cls, config: Config, index: int) -> GaitTrajectory:
        """The gait of platform ``index`` over the config's trial: the feet half
        a stride apart, the right foot's sideways quantities mirrored."""
        platform = config.platforms[index]
        return cls(config.gait, platform.home, phase_offset=0.5 * index,
                   lateral_sign=1.0 if platform.name == "left" else -1.0, duration_s=config.trial.duration_s,
                   foot=index)

    @staticmethod
    def _progress(x: float | np.ndarray, length: float) -> float | np.ndarray:
        """``x`` seconds into a ramp of ``length`` as the ramp polynomial's argument, 0..1 (a step for 0 s)."""
        if length > 0.0:
            return np.clip(x / length, 0.0, 1.0)
        return np.where(x > 0.0, 1.0, 0.0)

    def amplitude(self, t: float | np.ndarray) -> float | np.ndarray:
        """The gait's amplitude at ``t`` (a float or an array): 0 before the
        trial, rising to 1 over ``ramp_s``, falling back to 0 over the last
        ``ramp_s``, 0 from ``duration_s`` on."""
        ramp_s = self.params.ramp_s
        return _RAMP(self._progress(t, ramp_s)) * _RAMP(self._progress(self.duration_s - t, ramp_s))

    def warped_time(self, t: float | np.ndarray) -> float | np.ndarray:
        """The time the gait plays at ``t`` (a float or an array): ``t`` plus the
        varied strides' timing offset (the variation's first column, blended
        between strides as the kernels blend it); ``t`` itself for the periodic gait."""
        if not len(self.variation):
            return t
        times = np.atleast_1d(np.asarray(t, float))
        warped = np.empty_like(times)
        warped_times_into(self.variation, self._ramp_coef, self.params.stride_s, times, warped)
        return float(warped[0]) if np.ndim(t) == 0 else warped

    def kernel_args(self) -> tuple:
        """The compiled evaluations' arguments: series, phase shift, home, start offset, ramp, trial, variation."""
        offset, series = self._start_offset, self.series
        return (series.omega, series.cos, series.sin, self.phase_offset * self.params.stride_s, self.home,
                self._no_offset if offset is None else offset, offset is not None, self._ramp_coef, self.params.ramp_s,
                self.duration_s, self.variation)

    def derivatives(self, t: float, order: int = 3) -> np.ndarray:
        """Rows: the pose and its time derivatives up to ``order``.

        The pose is home + amplitude(t) * (stride profile - its mean): home is
        the mean pose of the gait, and the trial starts and ends there at rest;
        started elsewhere, (1 - fade(t)) * (start - home) is added, fade being
        the rising ramp alone (over the whole trial if that is shorter). One
        compiled call (:func:`derivatives_into`). A varied gait's up to the jerk.
        """
        if order > 3 and len(self.variation):
            raise ValueError(f"a varied gait's derivatives go up to the jerk (order 3), not {order}")
        out = np.empty((order + 1, 6))
        derivatives_into(*self.kernel_args(), float(t), out)
        return out

    def first_outside(self, low: np.ndarray, high: np.ndarray, period_s: float) -> tuple[float, int, float] | None:
        """Where the gait first leaves the box ``low`` < pose - home < ``high``
        (6,), sampled every ``period_s`` over the trial: (time, axis, offset),
        or None when it never does."""
        times = np.arange(0.0, self.duration_s + period_s / 2, period_s)
        offsets = self.poses(times) - self.home
        outside = (offsets < low) | (offsets > high)
        if not outside.any():
            return None
        k, axis = np.argwhere(outside)[0]
        return float(times[k]), int(axis), float(offsets[k, axis])

    def poses(self, times: np.ndarray) -> np.ndarray:
        """The desired pose at each of ``times`` (n, 6), as row 0 of
        :meth:`derivatives` gives it, in one compiled pass over the times
        (:func:`poses_into`)."""
        times = np.ascontiguousarray(times, dtype=float)
        out = np.empty((len(times), 6))
        poses_into(*self.kernel_args(), times, out)
        return out


@njit(cache=True)
def _horner(coef, x):
    """numpy's polyval of ``coef`` (lowest first) at ``x``, in its order of operations."""
    value = coef[-1]
    for i in range(len(coef) - 2, -1, -1):
        value = coef[i] + value * x
    return value


@njit(cache=True)
def _progress(x, length):
    """:meth:`GaitTrajectory._progress` of a scalar."""
    if length > 0.0:
        return min(max(x / length, 0.0), 1.0)
    return 1.0 if x > 0.0 else 0.0


@njit(cache=True)
def _ramp_into(ramp_coef, x, sign, length, out):
    """The ramp (degree 7, smooth to the jerk) of ``length`` seconds, ``x``
    seconds in, and its time derivatives 0..len(out)-1 (``ramp_coef`` rows:
    the ramp polynomial's derivatives); ``sign`` is dx/dt: +1 rising, -1 falling."""
    s = _progress(x, length)
    out[:] = 0.0
    if s == 0.0 or s == 1.0:
        out[0] = s  # off the ramp, or at an end, where it is flat to the jerk
        return
    rate = sign / length
    for j in range(len(out)):
        out[j] = _horner(ramp_coef[min(j, len(ramp_coef) - 1)], s) * rate ** float(j)  # pow, as Python's float **


@njit(cache=True)
def _leibniz_into(a, b, out):
    """Rows 0..n of the time derivatives of a product, from the factors' rows
    (``a`` of a scalar, (n+1,); ``b`` and ``out`` (n+1, m)), summed in the
    order of the binomial expansion."""
    for j in range(len(a)):
        for col in range(b.shape[1]):
            acc = 0.0
            for i in range(j + 1):
                acc += _binomial(j, i) * a[i] * b[j - i, col]
            out[j, col] = acc


@njit(cache=True)
def _binomial(n, k):
    value = 1.0
    for i in range(k):
        value = value * (n - i) / (i + 1)  # exact in floats for the small n of a jerk-order Leibniz sum
    return value


@njit(cache=True)
def _variation_into(variation, ramp_coef, stride, t, out):
    """The variation's columns at ``t`` and their time derivatives 0..len(out)-1
    (``out`` (rows, 7)): knot k's values blended into knot k+1's over
    [k T, (k+1) T] by the ramp polynomial (smooth to the jerk at the knots),
    held at the first and the last knot's values outside the table."""
    out[:] = 0.0
    knots = variation.shape[0]
    k = int(np.floor(t / stride))
    if k < 0 or k >= knots - 1:
        out[0] = variation[0 if k < 0 else knots - 1]
        return
    s = t / stride - k
    for j in range(out.shape[0]):
        weight = _horner(ramp_coef[min(j, len(ramp_coef) - 1)], s) / stride ** float(j)
        for c in range(7):
            out[j, c] = (variation[k, c] if j == 0 else 0.0) + weight * (variation[k + 1, c] - variation[k, c])


@njit(cache=True)
def warped_times_into(variation, ramp_coef, stride, times, out):
    """Each of ``times`` plus the varied strides' timing offset there, into ``out``:
    the warp :func:`_varied_into` plays the series at (its shift aside)."""
    v = np.empty((1, 7))
    for i in range(times.shape[0]):
        _variation_into(variation, ramp_coef, stride, times[i], v)
        out[i] = times[i] + v[0, 0]


@njit(cache=True)
def _varied_into(omega, cos_coef, sin_coef, variation, ramp_coef, t, shift, g):
    """The varied stride's offsets from home at ``t`` and their time derivatives
    up to the jerk (``g`` (rows <= 4, 6)): the series at the warped time
    tau = t + delta(t) + shift (Faa di Bruno's chain rule), times each axis's
    amplitude factor (Leibniz)."""
    rows = g.shape[0]
    stride = 2.0 * np.pi / omega[0]
    v = np.empty((rows, 7))
    _variation_into(variation, ramp_coef, stride, t, v)
    f = np.empty((rows, 6))
    _fourier_into(omega, cos_coef, sin_coef, t + v[0, 0] + shift, f)  # the series' derivatives in tau
    w1 = 1.0 + (v[1, 0] if rows > 1 else 0.0)  # d tau / dt and its next two derivatives
    w2 = v[2, 0] if rows > 2 else 0.0
    w3 = v[3, 0] if rows > 3 else 0.0
    h = np.empty((rows, 6))
    for axis in range(6):
        h[0, axis] = f[0, axis]
        if rows > 1:
            h[1, axis] = f[1, axis] * w1
        if rows > 2:
            h[2, axis] = f[2, axis] * w1 * w1 + f[1, axis] * w2
        if rows > 3:
            h[3, axis] = f[3, axis] * w1 * w1 * w1 + 3.0 * f[2, axis] * w1 * w2 + f[1, axis] * w3
    for j in range(rows):
        for axis in range(6):
            acc = 0.0
            for i in range(j + 1):
                acc += _binomial(j, i) * v[i, 1 + axis] * h[j - i, axis]
            g[j, axis] = acc


@njit(cache=True)
def derivatives_into(omega, cos_coef, sin_coef, shift, home, offset, has_offset, ramp_coef, ramp_s, duration,
                      variation, t, out):
    """:meth:`GaitTrajectory.derivatives` into ``out`` (order+1, 6): the
    Fourier series at ``t + shift`` (a ``variation`` of rows: the varied stride
    of :func:`_varied_into`) times the product of the rising and the falling
    ramp (Leibniz), plus home, plus the faded start offset."""
    rows = out.shape[0]
    g = np.empty((rows, 6))
    if variation.shape[0]:
        _varied_into(omega, cos_coef, sin_coef, variation, ramp_coef, t, shift, g)
    else:
        _fourier_into(omega, cos_coef, sin_coef, t + shift, g)
    if ramp_s < t < duration - ramp_s:
        out[:] = g  # the amplitude is 1 with zero derivatives: the Leibniz sum is g itself
        for axis in range(6):
            out[0, axis] += home[axis]
        return
    rise, fall = np.empty((rows, 1)), np.empty((rows, 1))
    _ramp_into(ramp_coef, t, 1.0, ramp_s, rise[:, 0])
    _ramp_into(ramp_coef, duration - t, -1.0, ramp_s, fall[:, 0])
    amplitude = np.empty((rows, 1))
    _leibniz_into(rise[:, 0], fall, amplitude)
    _leibniz_into(amplitude[:, 0], g, out)
    for axis in range(6):
        out[0, axis] += home[axis]
    if has_offset:
        fade = np.empty(rows)
        _ramp_into(ramp_coef, t, 1.0, min(ramp_s, duration), fade)
        for axis in range(6):
            out[0, axis] += (1.0 - fade[0]) * offset[axis]
            for j in range(1, rows):
                out[j, axis] -= fade[j] * offset[axis]


@njit(cache=True)
def poses_into(omega, cos_coef, sin_coef, shift, home, offset, has_offset, ramp_coef, ramp_s, duration, variation,
               times, out):
    """:meth:`GaitTrajectory.poses` into ``out`` (n, 6): the series at each of
    ``times`` (warped and scaled by a ``variation`` of rows, as
    :func:`_varied_into`) plus home; unless every time lies between the ramps,
    scaled about home by the amplitude, plus the faded start offset (in numpy's
    order of operations)."""
    n = len(times)
    shifted = np.empty(n)
    varied = variation.shape[0] > 0
    factors = np.empty((n if varied else 0, 7))
    for i in range(n):
        shifted[i] = times[i] + shift
        if varied:
            _variation_into(variation, ramp_coef, 2.0 * np.pi / omega[0], times[i], factors[i:i + 1])
            shifted[i] += factors[i, 0]
    _fourier_poses_into(omega, cos_coef, sin_coef, shifted, out)
    if varied:
        for i in range(n):
            for axis in range(6):
                out[i, axis] *= factors[i, 1 + axis]
    within = n > 0
    for i in range(n):
        for axis in range(6):
            out[i, axis] += home[axis]
        within = within and ramp_s < times[i] < duration - ramp_s
    if within:
        return  # between the ramps: amplitude 1, the start offset faded out
    ramp = ramp_coef[0]
    fade_length = min(ramp_s, duration)
    for i in range(n):
        amplitude = _horner(ramp, _progress(times[i], ramp_s)) * _horner(ramp, _progress(duration - times[i], ramp_s))
        fade = _horner(ramp, _progress(times[i], fade_length))
        for axis in range(6):
            out[i, axis] = (out[i, axis] - home[axis]) * amplitude + home[axis]
            if has_offset:
                out[i, axis] += (1.0 - fade) * offset[axis]

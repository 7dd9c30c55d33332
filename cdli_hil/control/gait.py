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
"""

from __future__ import annotations

import copy
from math import comb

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
                 duration_s: float):
        self.params = params
        self.home = np.asarray(home, float)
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
        self._cos = np.ascontiguousarray(spectrum.real)
        self._sin = np.ascontiguousarray(-spectrum.imag)
        self._omega = 2 * np.pi * k / params.stride_s
        # The ramp's derivatives, built once; the last one (zero) stands for all higher ones.
        self._ramp_derivatives = [_RAMP.deriv(j) for j in range(_RAMP.degree() + 2)]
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
                   lateral_sign=1.0 if platform.name == "left" else -1.0, duration_s=config.trial.duration_s)

    def _periodic(self, t: float, order: int) -> np.ndarray:
        """Zero-mean Fourier series and its derivatives 0..order, shape (order+1, 6)."""
        out = np.empty((order + 1, 6))
        _fourier_into(self._omega, self._cos, self._sin, t + self.phase_offset * self.params.stride_s, out)
        return out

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

    def _ramp(self, x: float, sign: float, order: int, length: float) -> np.ndarray:
        """The ramp (degree 7, smooth to the jerk) of ``length`` seconds, ``x``
        seconds in, and its derivatives in time; ``sign`` is dx/dt: +1 rising, -1 falling."""
        s = float(self._progress(x, length))
        if s in (0.0, 1.0):
            return np.eye(order + 1)[0] * s  # off the ramp, or at an end, where it is flat to the jerk
        last = len(self._ramp_derivatives) - 1
        rate = sign / length
        return np.array([self._ramp_derivatives[min(j, last)](s) * rate**j for j in range(order + 1)])

    def derivatives(self, t: float, order: int = 3) -> np.ndarray:
        """Rows: the pose and its time derivatives up to ``order``.

        The pose is home + amplitude(t) * (stride profile - its mean): home is
        the mean pose of the gait, and the trial starts and ends there at rest;
        started elsewhere, (1 - fade(t)) * (start - home) is added, fade being
        the rising ramp alone (over the whole trial if that is shorter).
        """
        g = self._periodic(t, order)
        ramp_s = self.params.ramp_s
        if ramp_s < t < self.duration_s - ramp_s:
            g[0] += self.home  # the amplitude is 1 with zero derivatives: the Leibniz sum below is g itself
            return g
        rise = self._ramp(t, 1.0, order, ramp_s)
        out = _leibniz(_leibniz(rise, self._ramp(self.duration_s - t, -1.0, order, ramp_s)), g)
        out[0] += self.home
        if self._start_offset is not None:
            fade = self._ramp(t, 1.0, order, min(ramp_s, self.duration_s))
            out[0] += (1.0 - fade[0]) * self._start_offset
            for j in range(1, order + 1):
                out[j] -= fade[j] * self._start_offset
        return out


    def poses(self, times: np.ndarray) -> np.ndarray:
        """The desired pose at each of ``times`` (n, 6), as row 0 of
        :meth:`derivatives` gives it, in one compiled pass over the times."""
        times = np.ascontiguousarray(times, dtype=float)
        out = np.empty((len(times), 6))
        _fourier_poses_into(self._omega, self._cos, self._sin, times + self.phase_offset * self.params.stride_s, out)
        out += self.home
        ramp_s = self.params.ramp_s
        if ramp_s < times.min() and times.max() < self.duration_s - ramp_s:
            return out  # between the ramps: amplitude 1, the start offset faded out
        out -= self.home
        out *= np.asarray(self.amplitude(times))[:, None]
        out += self.home
        if self._start_offset is not None:
            fade = _RAMP(self._progress(times, min(self.params.ramp_s, self.duration_s)))
            out += (1.0 - fade)[:, None] * self._start_offset
        return out


def _leibniz(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rows 0..n of the time derivatives of a product, from the factors' rows
    (``a`` of a scalar, (n+1,); ``b`` of a scalar or a vector, (n+1,) or (n+1, m))."""
    out = np.zeros(b.shape)
    for j in range(len(a)):
        for i in range(j + 1):
            out[j] += comb(j, i) * a[i] * b[j - i]
    return out

"""Normal-gait foot trajectory and foot wrench for a walker held in place.

On a locomotion interface the walker stays put: in stance the platform carries
the foot backwards at walking speed, in swing it brings it forward again, lifted
and pitched. The target profile of one stride is built from published normal-gait
parameters (cadence, speed, stance share; see ``config/cdli.toml``), then replaced
by its truncated Fourier series so that position, velocity, acceleration and jerk
are smooth, periodic and exact. A amplitude ramp, smooth up to the jerk, starts the trial from the
home pose at rest.

The foot wrench is the reaction of the vertical double-hump ground-reaction force
(peaks near 1.15 body weight), the antero-posterior braking/propulsion force and
a small medio-lateral force, applied at a centre of pressure that rolls from heel
to toe, expressed in the platform (sensor) frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np
from numba import njit
from numpy.polynomial import Polynomial

from ..kinematics.geometry import cross3

GRAVITY = 9.81
_SAMPLES = 2000  # grid of one stride for the Fourier fit
_RAMP = Polynomial([0, 0, 0, 0, 35, -84, 70, -20])  # 0 -> 1 with zero derivatives up to jerk at both ends


@dataclass(frozen=True)
class GaitParams:
    """Normal-gait parameters (``[walker]`` of the config): the walker, the
    stride's timing and shape, and the ground-reaction force profile in body
    weights."""

    walker_mass_kg: float
    cadence_steps_per_min: float
    speed_m_s: float
    stance_fraction: float
    swing_height_m: float
    heel_strike_pitch_rad: float
    toe_off_pitch_rad: float
    lateral_sway_m: float
    harmonics: int
    ramp_s: float
    vertical_peak_bw: float
    vertical_valley_bw: float
    anteroposterior_peak_bw: float
    mediolateral_peak_bw: float
    cop_heel_m: float
    cop_toe_m: float
    sole_height_m: float

    @property
    def stride_s(self) -> float:
        return 120.0 / self.cadence_steps_per_min

    @property
    def stance_excursion_m(self) -> float:
        """Distance the platform carries the foot backwards during stance."""
        return self.speed_m_s * self.stance_fraction * self.stride_s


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


class GaitTrajectory:
    """Desired platform pose and its derivatives for one foot.

    ``phase_offset`` is the fraction of a stride by which this foot leads (0 for
    one foot, 0.5 for the other); ``lateral_sign`` mirrors sideways quantities.
    """

    def __init__(self, params: GaitParams, home: np.ndarray, phase_offset: float, lateral_sign: float):
        self.params = params
        self.home = np.asarray(home, float)
        self.phase_offset = phase_offset
        self.lateral_sign = lateral_sign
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

    def _periodic(self, t: float, order: int) -> np.ndarray:
        """Zero-mean Fourier series and its derivatives 0..order, shape (order+1, 6)."""
        out = np.empty((order + 1, 6))
        _fourier_into(self._omega, self._cos, self._sin, t + self.phase_offset * self.params.stride_s, out)
        return out

    def _ramp(self, t: float, order: int) -> np.ndarray:
        """0 -> 1 amplitude ramp over ``ramp_s`` (degree 7, smooth to the jerk) and its derivatives."""
        T = self.params.ramp_s
        if t >= T:
            return np.eye(order + 1)[0]
        if t <= 0.0:
            return np.zeros(order + 1)
        s = t / T
        last = len(self._ramp_derivatives) - 1
        return np.array([self._ramp_derivatives[min(j, last)](s) / T**j for j in range(order + 1)])

    def derivatives(self, t: float, order: int = 3) -> np.ndarray:
        """Rows: the pose and its time derivatives up to ``order``.

        The pose is home + ramp(t) * (stride profile - its mean): home is the
        mean pose of the gait and the trial starts there at rest.
        """
        g = self._periodic(t, order)
        if t >= self.params.ramp_s:
            g[0] += self.home  # the ramp is 1 with zero derivatives: the Leibniz sum below is g itself
            return g
        b = self._ramp(t, order)
        out = np.zeros((order + 1, 6))
        for j in range(order + 1):
            for i in range(j + 1):
                out[j] += comb(j, i) * b[i] * g[j - i]  # Leibniz rule
        out[0] += self.home
        return out

    def stance_phase(self, t: float) -> float | None:
        """Progress through stance in [0, 1), or None in swing."""
        phase = (t / self.params.stride_s + self.phase_offset) % 1.0
        if phase < self.params.stance_fraction:
            return phase / self.params.stance_fraction
        return None

    def foot_wrench(self, t: float, rotation: np.ndarray) -> np.ndarray:
        """Wrench of the foot on the platform in the platform frame ``[f, m]``.

        ``rotation`` is the platform's orientation, used to express the
        world-frame ground reaction in the platform frame.
        """
        p = self.params
        s = self.stance_phase(t)
        if s is None:
            return np.zeros(6)
        ramp = self._ramp(t, 0)[0]
        grf, cop_x = self._ground_reaction(s)
        force = rotation.T @ (-ramp * np.array(grf))
        cop = np.array([cop_x, 0.0, p.sole_height_m])
        return np.concatenate((force, cross3(cop, force)))

    def foot_load(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The foot's load at many ``times`` (n,) at once, as a simulated
        platform takes it: the force on the platform in the world frame and its
        point of application, the centre of pressure, in the platform frame;
        (n, 3) each, no force in swing. :meth:`foot_wrench` is this load
        expressed in the platform frame (which needs the platform's rotation)."""
        p = self.params
        phase = (times / p.stride_s + self.phase_offset) % 1.0
        stance = phase < p.stance_fraction
        grf, cop_x = self._ground_reaction(np.where(stance, phase / p.stance_fraction, 0.0))
        ramp = _RAMP(np.clip(times / p.ramp_s, 0.0, 1.0))  # as _ramp: 0 before the trial, 1 after the ramp
        force = np.where(stance[:, None], -ramp[:, None] * np.stack(grf, axis=-1), 0.0)
        return force, np.stack((cop_x, np.zeros_like(cop_x), np.full_like(cop_x, p.sole_height_m)), axis=-1)

    def _ground_reaction(self, s: float | np.ndarray) -> tuple[tuple, float | np.ndarray]:
        """The ground reaction's components at full amplitude (world frame) and
        the centre of pressure's x (platform frame) at stance progress ``s``
        (a float or an array)."""
        p = self.params
        bw = p.walker_mass_kg * GRAVITY
        # Double hump a1 sin(pi s) + a3 sin(3 pi s): peak near s=0.25, valley at s=0.5.
        a3 = (np.sqrt(2) * p.vertical_peak_bw - p.vertical_valley_bw) / 2
        a1 = p.vertical_valley_bw + a3
        grf = (
            bw * (-p.anteroposterior_peak_bw * np.sin(2 * np.pi * s)),
            bw * (-self.lateral_sign * p.mediolateral_peak_bw * np.sin(np.pi * s)),
            bw * (a1 * np.sin(np.pi * s) + a3 * np.sin(3 * np.pi * s)),
        )
        return grf, p.cop_heel_m + (p.cop_toe_m - p.cop_heel_m) * s

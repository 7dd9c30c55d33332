"""The prototype's physics as compiled kernels (numba): many steps of both
platforms and their 16 winches in one call, on plain arrays mutated in place.

One step (semi-implicit Euler, ``dt``):

* winch tension loop: ``t'' = wn^2 (command - t) - 2 zeta wn t'``, the command
  being the setpoint ``latency`` steps ago (the current one until that many
  steps have passed); only pretensioned winches that are neither braked nor
  stuck follow it (the others hold their tension, at zero rate); tensions are
  saturated to [0, max] (the rate zeroed where they were), a broken cable
  carries none;
* a braked drum holds its locked length: the cable is a spring-damper,
  ``k (length - locked) + c (lengthening speed)``, pulling only;
* each platform: cable wrench ``W t``, gravity, the walker's foot load (a
  world-frame force at the centre of pressure, fixed in the platform frame);
  Newton for the centre, Euler with the gyroscopic term ``omega x (I_w omega)``
  for the rotation (``I_w = R I R^T``); velocities first, then position and
  ``R <- exp([omega dt]x) R``.

No fastmath: the sums run in source order, so a run repeats to the bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from cdli_hil.kinematics.geometry import geometry_into, rodrigues_into


@njit(cache=True)
def cable_lengths_into(position, rotation, anchors, attachments, lengths):
    """True cable lengths (2, 8) of both platforms, into ``lengths``."""
    w = np.empty((6, anchors.shape[1]))
    for p in range(anchors.shape[0]):
        geometry_into(position[p], rotation[p], anchors[p], attachments[p], lengths[p], w)


@njit(cache=True)
def _mat_vec(m, v, out):
    """``out = m @ v`` for a 3 x 3 ``m``."""
    for a in range(3):
        out[a] = m[a, 0] * v[0] + m[a, 1] * v[1] + m[a, 2] * v[2]


@njit(cache=True)
def _mat_t_vec(m, v, out):
    """``out = m.T @ v`` for a 3 x 3 ``m``."""
    for a in range(3):
        out[a] = m[0, a] * v[0] + m[1, a] * v[1] + m[2, a] * v[2]


@njit(cache=True)
def foot_wrench_into(rotation, force, cop, wrench):
    """The foot load of both platforms as the sensors read it, platform frame
    ``[f, m]`` (2, 6): ``f = R^T force``, ``m = cop x f``."""
    for p in range(rotation.shape[0]):
        f = wrench[p, :3]
        _mat_t_vec(rotation[p], force[p], f)
        c = cop[p]
        wrench[p, 3] = c[1] * f[2] - c[2] * f[1]
        wrench[p, 4] = c[2] * f[0] - c[0] * f[2]
        wrench[p, 5] = c[0] * f[1] - c[1] * f[0]


@njit(cache=True)
def sensors_into(position, rotation, anchors, attachments, force, cop, draws, noise, full_scale, resolution,
                 lengths, wrench, saturated):
    """What the sensors of both platforms read, into the given arrays: the
    encoders' cable lengths (2, 8), the true ones quantised to ``resolution``;
    the wrench sensors' reading (2, 6), the foot load (:func:`foot_wrench_into`)
    plus ``draws * noise`` (standard normal draws, per axis standard deviations),
    clipped to ``full_scale`` and ``saturated`` (2,) where it reached it."""
    cable_lengths_into(position, rotation, anchors, attachments, lengths)
    for p in range(lengths.shape[0]):
        for i in range(lengths.shape[1]):
            lengths[p, i] = np.rint(lengths[p, i] / resolution) * resolution
    foot_wrench_into(rotation, force, cop, wrench)
    for p in range(wrench.shape[0]):
        saturated[p] = False
        for a in range(6):
            reading = wrench[p, a] + draws[p, a] * noise[a]
            saturated[p] |= abs(reading) >= full_scale[a]
            wrench[p, a] = min(max(reading, -full_scale[a]), full_scale[a])


@njit(cache=True)
def _winch_step(step, dt, wn, zeta, max_tension, tension, tension_rate, setpoint, driven, broken, in_flight):
    """The winch loops of one step (before the braked drums' springs)."""
    delay = in_flight.shape[0]
    slot = step % delay if delay > 0 else 0
    for p in range(tension.shape[0]):
        for i in range(tension.shape[1]):
            command = setpoint[p, i]
            if delay > 0:
                if step >= delay:
                    command = in_flight[slot, p, i]
                in_flight[slot, p, i] = setpoint[p, i]
            if driven[p, i]:
                accel = wn * wn * (command - tension[p, i]) - 2.0 * zeta * wn * tension_rate[p, i]
                tension_rate[p, i] += accel * dt
                tension[p, i] += tension_rate[p, i] * dt
            else:
                tension_rate[p, i] = 0.0
            if tension[p, i] < 0.0 or tension[p, i] > max_tension:
                tension[p, i] = min(max(tension[p, i], 0.0), max_tension)
                tension_rate[p, i] = 0.0
            if broken[p, i]:
                tension[p, i] = 0.0


@njit(cache=True)
def integrate(steps, first, dt, wn, zeta, max_tension, stiffness, damping, mass, gravity, inertia, inertia_inv,
              anchors, attachments, load_force, load_cop,
              position, velocity, rotation, omega,
              tension, tension_rate, setpoint, pretensioned, brake, stuck, broken, locked_length, in_flight):
    """Integrate ``steps`` physics steps from global step number ``first``.

    ``load_force``/``load_cop`` (steps, 2, 3): the walker's load at each step.
    ``in_flight`` (latency steps, 2, 8): the setpoints on their way to the
    drives, a ring buffer indexed by step number. Platform and winch arrays are updated in place.
    """
    n_platforms, n_cables = tension.shape
    driven = pretensioned & ~brake & ~stuck
    lengths = np.empty(n_cables)
    w = np.empty((6, n_cables))
    wrench, cop = np.empty(6), np.empty(3)
    momentum, torque, alpha, body, body_out = np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    rot_step, rot_new = np.empty((3, 3)), np.empty((3, 3))
    for s in range(steps):
        _winch_step(first + s, dt, wn, zeta, max_tension, tension, tension_rate, setpoint, driven, broken, in_flight)
        for p in range(n_platforms):
            pos, vel, rot, om = position[p], velocity[p], rotation[p], omega[p]
            geometry_into(pos, rot, anchors[p], attachments[p], lengths, w)
            for i in range(n_cables):
                if brake[p, i]:
                    speed = -(w[0, i] * vel[0] + w[1, i] * vel[1] + w[2, i] * vel[2]
                              + w[3, i] * om[0] + w[4, i] * om[1] + w[5, i] * om[2])
                    tension[p, i] = max(stiffness * (lengths[i] - locked_length[p, i]) + damping * speed, 0.0)
            for a in range(6):
                wrench[a] = 0.0
                for i in range(n_cables):
                    wrench[a] += w[a, i] * tension[p, i]
            f = load_force[s, p]
            _mat_vec(rot, load_cop[s, p], cop)  # the centre of pressure in world axes
            wrench[0] += f[0]
            wrench[1] += f[1]
            wrench[2] += f[2] - mass * gravity
            wrench[3] += cop[1] * f[2] - cop[2] * f[1]
            wrench[4] += cop[2] * f[0] - cop[0] * f[2]
            wrench[5] += cop[0] * f[1] - cop[1] * f[0]
            # World axes: I_w alpha = moment - omega x (I_w omega), I_w = R I R^T.
            _mat_t_vec(rot, om, body)
            _mat_vec(inertia, body, body_out)
            _mat_vec(rot, body_out, momentum)
            torque[0] = wrench[3] - (om[1] * momentum[2] - om[2] * momentum[1])
            torque[1] = wrench[4] - (om[2] * momentum[0] - om[0] * momentum[2])
            torque[2] = wrench[5] - (om[0] * momentum[1] - om[1] * momentum[0])
            _mat_t_vec(rot, torque, body)
            _mat_vec(inertia_inv, body, body_out)
            _mat_vec(rot, body_out, alpha)
            for a in range(3):
                vel[a] += wrench[a] / mass * dt
                pos[a] += vel[a] * dt
                om[a] += alpha[a] * dt
            rodrigues_into(om[0] * dt, om[1] * dt, om[2] * dt, rot_step)
            for a in range(3):
                for b in range(3):
                    rot_new[a, b] = rot_step[a, 0] * rot[0, b] + rot_step[a, 1] * rot[1, b] + rot_step[a, 2] * rot[2, b]
            rot[:, :] = rot_new

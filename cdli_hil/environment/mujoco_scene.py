"""The virtual environment in MuJoCo: a treadmill's floor, a ball to kick, a step,
and the two feet the platforms carry.

The scene lives in the floor's frame, the virtual world the walker walks
through: the floor is a static plane (MuJoCo allows planes on static bodies
only) and the step a static box on it, while the interface's frame moves
forward through that world at the belt speed. A point at ``x`` in the frame is
at ``x + s`` in the scene, ``s`` the belt's travel since the reset: the floor
moving backward under the frame at the belt speed is the frame moving forward
over the floor, and a foot held still in the frame slides forward over it, so
friction pulls it backward, as a belt does. Objects are reported in the frame.

The feet are kinematic: each a free body so heavy (``FOOT_MASS_KG``) that no
contact force changes its motion within a cycle (1 kN changes its speed by
10 um/s over 10 ms), given each cycle the pose that, moving at the platform's
velocity, reaches the platform's pose at the cycle's time. So a platform's pose
is imposed, and MuJoCo's soft contacts answer it with forces: the environment
is an impedance (pose in, wrench out), as Fig. 1's loop wants it.

Contact law. MuJoCo's soft constraint at a contact of penetration ``r`` and
normal velocity ``v`` gives, with impedance ``d`` (solimp) and MuJoCo's
diagonal approximation ``A`` of the contact's inverse mass, the force
``d / ((1 - d) A) (k d r + b v)`` when the regulariser ``R = (1 - d) / d A``
outweighs the coupling between contacts (a small ``d``: ``SOLIMP_IMPEDANCE``).
Its "direct" reference (negative solref: ``k = -solref0 / d^2``, ``b = -solref1 / d``)
set to ``-(1 - d) A`` times the configured stiffness and damping makes each
contact point a spring-damper of exactly those: a flat sole on the plane
touches at its four corners, so it stands on four springs (the coupling through
the foot's mass takes about ``4 d / (1 - d)``, 0.4 %, off them). Friction is
MuJoCo's elliptic cone: Coulomb's ``mu N`` while sliding; sticking, it is
viscous (MuJoCo's friction has no spring), the contact's damping resisting the
slip, so a tangential load on a foot held still creeps at load over damping.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from ..config import ContactLaw, EnvironmentConfig
from ..kinematics.geometry import cross3
from . import EnvironmentAnswer, VirtualEnvironment

__all__ = ["FOOT_MASS_KG", "SIDES", "SOLIMP_IMPEDANCE", "MujocoEnvironment", "scene_xml"]

FOOT_MASS_KG = 1.0e6  # kinematic: contact forces do not move it
FOOT_GYRATION_M = 1.0  # its radius of gyration: MuJoCo's contact mass approximation ignores rotation, so keep it small
SOLIMP_IMPEDANCE = 1.0e-3  # d: the regulariser outweighs the coupling, each contact point its own spring (see above)
SIDES = ("left", "right")  # the feet, in platform order


def _v(values) -> str:
    return " ".join(f"{float(x)!r}" for x in np.ravel(values))


def scene_xml(config: EnvironmentConfig, timestep_s: float) -> str:
    """The MJCF scene: the floor, the enabled objects, the feet and the contact
    pairs (each with the law of the surface it touches; the ball's with the ball's)."""
    floor_z = config.floor.height_m
    foot = config.foot
    geoms = [f'<geom name="floor" type="plane" size="0 0 1" pos="0 0 {floor_z!r}"/>']
    bodies = []
    pairs = [(f"foot_{side}", "floor", config.floor.contact) for side in SIDES]
    if config.step.enabled:
        size = config.step.size_m
        geoms.append(f'<geom name="step" type="box" size="{_v(size / 2)}" '
                     f'pos="{_v(config.step.position_m)} {_v(floor_z + size[2] / 2)}"/>')
        pairs += [(f"foot_{side}", "step", config.step.contact) for side in SIDES]
    for side in SIDES:
        inertia = FOOT_MASS_KG * FOOT_GYRATION_M**2
        bodies.append(f'<body name="foot_{side}" gravcomp="1"><freejoint name="foot_{side}"/>'
                      f'<inertial pos="0 0 0" mass="{FOOT_MASS_KG!r}" diaginertia="{_v([inertia] * 3)}"/>'
                      f'<geom name="foot_{side}" type="box" size="{_v(foot.size_m / 2)}" '
                      f'pos="{_v(foot.sole_m + [0.0, 0.0, foot.size_m[2] / 2])}"/></body>')
    ball = config.ball
    if ball.enabled:
        sag = ball.mass_kg * 9.81 / ball.contact.stiffness_n_m  # at rest on its one contact point
        bodies.append(f'<body name="ball" pos="{_v(ball.position_m)} {_v(floor_z + ball.radius_m - sag)}">'
                      f'<freejoint name="ball"/><geom name="ball" type="sphere" size="{ball.radius_m!r}" '
                      f'mass="{ball.mass_kg!r}" shellinertia="true"/></body>')  # a football: a shell
        pairs += [(name, "ball", ball.contact) for name in (*(f"foot_{side}" for side in SIDES), "floor")]
        if config.step.enabled:
            pairs.append(("step", "ball", ball.contact))
    # Only the pairs collide (contype 0): the feet never touch each other, nor the step the floor.
    contact = "".join(f'<pair name="{a}-{b}" geom1="{a}" geom2="{b}" condim="3" friction="{law.friction!r} '
                      f'{law.friction!r} 0.005 0.0001 0.0001" solimp="{SOLIMP_IMPEDANCE!r} {SOLIMP_IMPEDANCE!r} 0.001 0.5 2"/>'
                      for a, b, law in pairs)
    return (f'<mujoco model="cdli-environment"><compiler angle="radian"/>'
            f'<option timestep="{timestep_s!r}" integrator="implicitfast" cone="elliptic"/>'
            f'<default><geom contype="0" conaffinity="0"/></default>'
            f'<worldbody>{"".join(geoms)}{"".join(bodies)}</worldbody><contact>{contact}</contact></mujoco>')


def _cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (n, 3) arrays (np.cross costs tens of us on small arrays)."""
    return np.stack((a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), axis=1)


def _body_rate(r: np.ndarray, r_dot: np.ndarray) -> np.ndarray:
    """Body-axes angular velocity of the rotation vector ``r`` moving at ``r_dot``:
    the right Jacobian of SO(3), ``R(r)^T J_left(r)`` (geometry.angular_velocity_map),
    ``r_dot - a r x r_dot + b r x (r x r_dot)``, in scalars (it runs twice a cycle)."""
    angle_sq = float(r @ r)
    if angle_sq < 1e-12:
        a, b = 0.5, 1.0 / 6.0  # the Taylor limits of (1 - cos t) / t^2 and (t - sin t) / t^3
    else:
        angle = math.sqrt(angle_sq)
        a, b = (1.0 - math.cos(angle)) / angle_sq, (angle - math.sin(angle)) / (angle_sq * angle)
    cross = cross3(r, r_dot)
    return r_dot - a * cross + b * cross3(r, cross)


def _direct_solref(law: ContactLaw, inverse_mass: float) -> list[float]:
    """MuJoCo's direct solref that makes a contact of inverse mass ``inverse_mass``
    (MuJoCo's approximation: the two bodies' body_invweight0) the spring-damper ``law``."""
    scale = (1.0 - SOLIMP_IMPEDANCE) * inverse_mass
    return [-law.stiffness_n_m * scale, -law.damping_n_s_m * scale]


class MujocoEnvironment(VirtualEnvironment):
    """:class:`VirtualEnvironment` in MuJoCo (single-threaded: the same inputs give
    bit-identical answers). ``period_s`` is the control period, divided into
    substeps of at most ``config.timestep_s``."""

    def __init__(self, config: EnvironmentConfig, period_s: float):
        self.config = config
        self.substeps = max(1, math.ceil(period_s / config.timestep_s - 1e-9))
        self.timestep_s = period_s / self.substeps
        self.model = mujoco.MjModel.from_xml_string(scene_xml(config, self.timestep_s))
        m = self.model
        laws = {"floor": config.floor.contact, "step": config.step.contact, "ball": config.ball.contact}
        for i in range(m.npair):  # a pair named "<geom>-<surface>" takes its surface's law
            inverse_mass = sum(m.body_invweight0[m.geom_bodyid[g], 0] for g in (m.pair_geom1[i], m.pair_geom2[i]))
            surface = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_PAIR, i).rpartition("-")[2]
            m.pair_solref[i] = _direct_solref(laws[surface], inverse_mass)
        self.data = mujoco.MjData(m)
        joint = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"foot_{side}") for side in SIDES]
        self._foot_qpos = [int(m.jnt_qposadr[j]) for j in joint]
        self._foot_qvel = [int(m.jnt_dofadr[j]) for j in joint]
        self._foot_geom = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"foot_{side}") for side in SIDES])
        self._foot_body = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"foot_{side}") for side in SIDES]
        ball = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "ball")
        self._ball = (int(m.jnt_qposadr[ball]), int(m.jnt_dofadr[ball])) if ball >= 0 else None
        self._force = np.zeros(6)
        self._quat = np.zeros(4)
        self.belt_m = 0.0  # the belt's travel since the reset: the scene's x is the frame's plus this

    def reset(self, poses: np.ndarray) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.belt_m = 0.0
        self._place(np.asarray(poses, float), np.zeros((2, 6)), 0.0, 0.0)
        mujoco.mj_forward(self.model, self.data)

    def step(self, t: float, poses: np.ndarray, velocities: np.ndarray, belt_speed_m_s: float) -> EnvironmentAnswer:
        m, d = self.model, self.data
        steps = round((t - d.time) / self.timestep_s)
        if steps < 0:
            raise ValueError(f"the environment is at t = {d.time} s: it cannot step back to {t} s")
        span = steps * self.timestep_s
        self._place(np.asarray(poses, float), np.asarray(velocities, float), span, belt_speed_m_s)
        if steps:
            mujoco.mj_step(m, d, nstep=steps)
        self.belt_m += belt_speed_m_s * span
        mujoco.mj_forward(m, d)  # the contacts and their forces at t, the feet at the poses given
        return self._answer(belt_speed_m_s)

    def _place(self, poses: np.ndarray, velocities: np.ndarray, span: float, belt: float) -> None:
        """Each foot where, moving at its platform's velocity (the frame's, plus the
        belt's in the scene) for ``span`` seconds, it reaches its platform's pose."""
        d = self.data
        for i, (qpos, qvel) in enumerate(zip(self._foot_qpos, self._foot_qvel)):
            pose, rate = poses[i], velocities[i]
            linear = rate[:3] + [belt, 0.0, 0.0]
            angular = _body_rate(pose[3:], rate[3:])  # a free joint's angular velocity is in the body's axes
            d.qpos[qpos:qpos + 3] = pose[:3] + [self.belt_m + belt * span, 0.0, 0.0] - linear * span
            angle = math.sqrt(float(pose[3:] @ pose[3:]))
            mujoco.mju_axisAngle2Quat(self._quat, pose[3:] / angle if angle > 0 else np.array([1.0, 0.0, 0.0]), angle)
            mujoco.mju_quatIntegrate(self._quat, angular, -span)  # back along the rotation it makes meanwhile
            d.qpos[qpos + 3:qpos + 7] = self._quat
            d.qvel[qvel:qvel + 3] = linear
            d.qvel[qvel + 3:qvel + 6] = angular

    def _answer(self, belt: float) -> EnvironmentAnswer:
        m, d = self.model, self.data
        wrench = np.zeros((2, 6))
        in_contact = np.zeros(2, bool)
        contacts = d.contact  # one view of all of them: indexing it contact by contact costs tens of us each
        geoms = contacts.geom
        for i, foot in enumerate(self._foot_geom):
            touching = np.flatnonzero((geoms == foot).any(axis=1))
            if not touching.size:
                continue
            in_contact[i] = True
            local = np.empty((touching.size, 6))  # force, torque in each contact's frame (condim 3: no torque)
            for row, k in enumerate(touching):
                mujoco.mj_contactForce(m, d, int(k), local[row])
            # contact frame (rows: normal, tangents) to scene axes; the force acts on geom2
            sign = np.where(geoms[touching, 1] == foot, 1.0, -1.0)[:, None]
            force = sign * np.einsum("ki,kij->kj", local[:, :3], contacts.frame[touching].reshape(-1, 3, 3))
            arm = contacts.pos[touching] - d.xpos[self._foot_body[i]]
            wrench[i, :3] = force.sum(axis=0)
            wrench[i, 3:] = _cross_rows(arm, force).sum(axis=0)
        objects = {"belt_m": self.belt_m}
        if self._ball is not None:
            qpos, qvel = self._ball
            x, y, z = d.qpos[qpos:qpos + 3]
            vx, vy, vz = d.qvel[qvel:qvel + 3]
            objects.update(ball_x=float(x - self.belt_m), ball_y=float(y), ball_z=float(z),
                           ball_vx=float(vx - belt), ball_vy=float(vy), ball_vz=float(vz))
        if self.config.step.enabled:
            objects["step_x"] = float(self.config.step.position_m[0] - self.belt_m)
        return EnvironmentAnswer(wrench, in_contact, objects)

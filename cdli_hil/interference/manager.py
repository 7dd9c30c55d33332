"""Cable interference management in the cycle (sections III and IV; Fig. 1's
interference, WCW and IETA boxes, Fig. 3's selection).

Each cycle, from both platforms' DKP poses and estimates:

1. minimal distances of all 120 cable pairs (eqs 1-5) and their meaning
   (:class:`~cdli_hil.interference.distances.InterferenceMonitor`): new contacts, ended
   ones, a-posteriori crossings (eq. 3) and UID, the last two safety faults;
2. a new contact releases the cable chosen by Fig. 3, chosen beforehand when
   IETA predicted the contact;
3. IETA for the pairs closer than eps_r (eqs 6-11): below the horizon, the
   cable to release is selected at the pose predicted for the contact (eq. 14);
   the end of each interference in progress is predicted the same way (eq. 6);
4. a release is committed when the predicted contact is nearer than the time
   the cable's ramp needs at the release ramp rate (gentler than the maximum
   tension variation, so that the other cables can take over its load), plus the commit
   margin (the predictor's error and the winch's settling): from then on the
   cable's setpoint decreases monotonically to the minimum tension, reached a
   margin before the contact predicted anew each cycle, and the cable is
   released at the contact. A commitment lapses only when the pair clearly
   separates (``release_lapse_m`` beyond its distance at the commit, or beyond
   eps_r);
5. the OTD bounds of the cycle. With IETA, every cable's change per step stays
   within the maximum tension variation, a committed cable follows its ramp,
   and a released cable stays at the minimum. Neither ever gives way:
   equilibrium does (the elastic slack of the OTD), logged; a ramp only pauses,
   never rising, while the slack exceeds ``ramp_pause_slack_n`` (the platform
   would go out of control). Without IETA a released cable drops to the minimum
   at once, as in the paper's Fig. 6.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import factorial

import numpy as np
from numba import njit

from ..config import CABLES_PER_PLATFORM, Config, cable_label
from ..kinematics.geometry import TaylorFit, attachment_derivatives_into, rodrigues_into, wrench_matrix_at
from ..kinematics.workspace import closed_form_feasible, wrench_set_feasible
from ..kinematics.wrap import wrap_into
from .distances import (
    RELEASED,
    SUPPORT,
    CablePairs,
    InterferenceMonitor,
    cables_into,
    pair_check,
    pair_distances_into,
    pairs_into,
)
from .ieta import INVERSE_FACTORIALS, coplanar_steps_into, distance_steps_into
from .selection import Candidate, Case, select_release

METHODS = ("distance", "quartic", "sextic", "model")
PAPER_METHODS = 3  # the first three are the paper's, on the estimator's derivatives
_MODEL = METHODS.index("model")
_COPLANAR_ORDERS = np.array([2, 3])  # Taylor order n of eq. (11) for "quartic" and "sextic", degree 2n
_NO_CONTACTS = (np.zeros(0, dtype=np.int64), np.zeros(0))  # pairs and sides of no interference in progress


@dataclass(frozen=True)
class PlatformView:
    """One platform's sensing stage, as the management sees it."""

    pose: np.ndarray  # (6,) DKP pose
    estimate: np.ndarray  # (4, 6) pose and derivatives
    future: np.ndarray  # (S+1, 6) the poses the rigid-body model predicts, Config.model_stride steps apart
    wrench: np.ndarray  # (6,) commanded cable wrench
    wrench_matrix: np.ndarray  # (6, 8) at the DKP pose
    previous: np.ndarray  # (8,) last setpoints
    slack: float  # the last OTD's equilibrium slack (N): a ramp pauses above ``ramp_pause_slack_n``


@dataclass(frozen=True)
class Event:
    """An interference event: ``kind`` is "commit" (a release committed on a
    prediction), "recommit" (its cable changed: Fig. 3 again at a renewed
    prediction), "lapse" (the pair separated before touching), "begin" (the
    contact: the cable is released) or "end"."""

    kind: str
    pair: str  # e.g. "L2-L6"
    cable: str  # the released cable
    steps: float  # commit: steps to the contact predicted; begin: the last prediction's steps left (NaN: none)


@dataclass(frozen=True)
class ManagementResult:
    """What the interference management gives one cycle: the OTD bounds, the
    cable states S (Fig. 7), the IETA predictions logged, the events, and a
    fault (UID, or an a-posteriori crossing of eq. 3) that asks for the safe
    state."""

    lower: np.ndarray  # (2, 8) OTD bounds of this cycle
    upper: np.ndarray  # with the ramps of committed releases
    states: np.ndarray  # (16,) S per cable
    ieta: np.ndarray  # (2, 4) per platform: steps to the contact of its closest pair within eps_r, per method (NaN: none)
    end_steps: np.ndarray  # (2,) per platform: predicted steps until its interference ends (NaN: none)
    step_limited: np.ndarray  # (2,) bool: the step limit kept a cable above its ramp or its release
    ramped: np.ndarray  # (2,) bool: a committed release's ramp bounds one of the platform's cables
    events: tuple[Event, ...]
    fault: str | None  # UID or a-posteriori interference: request the safe state
    fault_kind: str | None  # "uid" or "a_posteriori"


@dataclass(frozen=True)
class Commitment:
    """A release committed on an IETA prediction: ``steps`` to the contact as
    last predicted in ``cycle``; ``distance`` the pair's |L_md| at the commit."""

    cable: int
    steps: float
    cycle: int
    distance: float

    def steps_left(self, cycle: int) -> float:
        return self.steps - (cycle - self.cycle)


@njit(cache=True)
def _distance_coefficients(anchors, g, first, second, sides, eps_e, extrapolate, fit):
    """Eq. (6)'s Taylor coefficients for k pairs (k, len(fit)): L_md and its
    first derivatives, fitted to the distance of the cables extrapolated from
    their vectors' derivatives ``g`` (cables, n+1, 3) at the fit's instants, then
    shifted so that the root is the contact at eps_e (side 0: approaching, the
    sign of L_md now) or the cables clearing by eps_e on ``side`` (+-1)."""
    k, nodes = len(first), extrapolate.shape[0]
    p1, p2 = np.empty((k * nodes, 3)), np.empty((k * nodes, 3))
    f1, f2 = np.empty((k * nodes, 3)), np.empty((k * nodes, 3))
    for pair in range(k):
        i, j = first[pair], second[pair]
        for s in range(nodes):
            row = pair * nodes + s
            for a in range(3):
                v1, v2 = 0.0, 0.0
                for order in range(extrapolate.shape[1]):  # the fit's orders: g's first rows
                    v1 += extrapolate[s, order] * g[i, order, a]
                    v2 += extrapolate[s, order] * g[j, order, a]
                p1[row, a], p2[row, a] = anchors[i, a], anchors[j, a]
                f1[row, a], f2[row, a] = anchors[i, a] + v1, anchors[j, a] + v2
    distances = np.empty((3, k * nodes))
    pair_distances_into(p1, f1, p2, f2, distances)
    out = np.zeros((k, fit.shape[0]))
    for pair in range(k):
        for j in range(fit.shape[0]):
            for s in range(nodes):
                out[pair, j] += fit[j, s] * distances[2, pair * nodes + s]
        if sides[pair] == 0.0:
            out[pair, 0] -= np.sign(out[pair, 0]) * eps_e
        else:
            for j in range(fit.shape[0]):
                out[pair, j] *= sides[pair]
            out[pair, 0] -= eps_e
    return out


@njit(cache=True)
def _ieta_cycle(estimates, attachments, anchors, pose_extrapolate, pose_fit, first, second, pair_platform, near, l_md,
                chosen, all_methods, ending, ending_sides, eps_e, distance_extrapolate, distance_fit, fe, coplanar_orders):
    """IETA of one cycle in one call. The cables' vector derivatives g (eq. 9)
    from the platforms' estimates; for the pairs ``near`` the steps to the
    contact at eps_e (len(near), 3) by eq. (6) and eq. (11) with the
    ``coplanar_orders``: the ``chosen`` method on every pair, and all three on
    each platform's closest pair of its own cables (or on every pair with
    ``all_methods``), NaN elsewhere and where none is predicted; those closest
    pairs' rows (platforms, 3); and per platform the steps until the first of
    its interferences ``ending`` (pairs, with the side of L_md before the
    contact) ends, by eq. (6)."""
    platforms, rows, m = estimates.shape[0], estimates.shape[1], attachments.shape[1]
    points = np.empty((platforms, rows, m, 3))
    attachment_derivatives_into(estimates, attachments, pose_extrapolate, pose_fit, points)
    g = np.empty((platforms * m, rows, 3))
    for p in range(platforms):
        for j in range(rows):
            for c in range(m):
                for a in range(3):
                    g[p * m + c, j, a] = points[p, j, c, a] - anchors[p * m + c, a] if j == 0 else points[p, j, c, a]

    count = len(near)
    closest = _closest_rows(near, l_md, pair_platform, platforms)
    logged = closest[closest >= 0]
    every = np.arange(count)
    method_rows = [every if all_methods or method == chosen else logged for method in range(3)]
    steps = np.full((count, 3), np.nan)

    d_rows = method_rows[0]
    k, ends_at = len(d_rows) + len(ending), len(d_rows)
    pairs, sides = np.empty(k, dtype=np.int64), np.zeros(k)
    pairs[:ends_at] = near[d_rows]
    pairs[ends_at:], sides[ends_at:] = ending, ending_sides
    distance = np.full(k, np.nan)
    if k:
        coef = _distance_coefficients(anchors, g, first[pairs], second[pairs], sides, eps_e, distance_extrapolate,
                                      distance_fit)
        distance_steps_into(coef, INVERSE_FACTORIALS[:coef.shape[1]], fe, distance)
    for i in range(ends_at):
        steps[d_rows[i], 0] = distance[i]
    ends = np.full(platforms, np.nan)
    for i in range(len(ending)):
        value, p = distance[ends_at + i], pair_platform[ending[i]]
        if np.isfinite(value) and not value >= ends[p]:  # NaN compares false: the first finite value is taken
            ends[p] = value

    q_rows, s_rows = method_rows[1], method_rows[2]
    nq, total = len(q_rows), len(q_rows) + len(s_rows)
    if total:
        pairs = np.empty(total, dtype=np.int64)
        pairs[:nq], pairs[nq:] = near[q_rows], near[s_rows]
        orders = np.empty(total, dtype=np.int64)
        orders[:nq], orders[nq:] = min(coplanar_orders[0], rows - 1), min(coplanar_orders[1], rows - 1)
        i, j = first[pairs], second[pairs]
        coplanar = np.full(total, np.nan)
        coplanar_steps_into(anchors[j] - anchors[i], g[i], g[j], orders, INVERSE_FACTORIALS[:rows], eps_e, fe, coplanar)
        for r in range(nq):
            steps[q_rows[r], 1] = coplanar[r]
        for r in range(total - nq):
            steps[s_rows[r], 2] = coplanar[nq + r]
    logged_steps = np.full((platforms, 3), np.nan)
    for p in range(platforms):
        if closest[p] >= 0:
            logged_steps[p] = steps[closest[p]]
    return steps, logged_steps, ends


@njit(cache=True)
def _closest_rows(near, l_md, pair_platform, platforms):
    """Per platform the row of ``near`` of its closest pair of its own cables
    (least |L_md|, the first of equals), -1 for none."""
    closest = np.full(platforms, -1)
    for r in range(len(near)):
        p = pair_platform[near[r]]
        if p >= 0 and (closest[p] < 0 or abs(l_md[near[r]]) < abs(l_md[near[closest[p]]])):
            closest[p] = r
    return closest


@njit(cache=True)
def _ieta_of_cycle(estimates, future, attachments, anchors, pose_extrapolate, pose_fit, first, second, pair_platform,
                   near, l_md, chosen, ending, ending_sides, eps_e, distance_extrapolate, distance_fit, fe,
                   coplanar_orders, stride):
    """The cycle's IETA in one call: :func:`_ieta_cycle` (the paper's methods:
    the ``chosen`` one on every pair of ``near``, all three on each platform's
    closest pair) and :func:`_model_steps` on the pairs that need the model
    (every pair when it is the ``chosen`` method, else the closest ones, for
    the log). Returns the chosen method's steps per pair of ``near``, the
    logged steps (platforms, 4) in the order of METHODS and the steps until
    each platform's first interference ``ending`` ends."""
    platforms = estimates.shape[0]
    steps, logged, ends = _ieta_cycle(estimates, attachments, anchors, pose_extrapolate, pose_fit, first, second,
                                      pair_platform, near, l_md, chosen if chosen < PAPER_METHODS else -1, False, ending,
                                      ending_sides, eps_e, distance_extrapolate, distance_fit, fe, coplanar_orders)
    closest = _closest_rows(near, l_md, pair_platform, platforms)
    rows = np.arange(len(near)) if chosen == _MODEL else closest[closest >= 0]
    model = _model_steps(future, attachments, anchors, first[near[rows]], second[near[rows]], eps_e, stride)
    ieta = np.full((platforms, 4), np.nan)
    found = 0
    for p in range(platforms):
        ieta[p, :3] = logged[p]
        if closest[p] >= 0:
            ieta[p, 3] = model[closest[p]] if chosen == _MODEL else model[found]
            found += 1
    return (model if chosen == _MODEL else steps[:, chosen].copy()), ieta, ends


@njit(cache=True)
def _model_steps(future, attachments, anchors, first, second, eps_e, stride):
    """Eqs (1)-(5) along the poses the model predicts, ``future`` (P, S+1, 6),
    ``stride`` control steps apart: for each pair (``first``, ``second``) the
    steps until |L_md| first comes within eps_e on the side it has now (or
    changes sign), both feet of the perpendicular on the cables; linear
    between the samples, NaN if not within the horizon."""
    horizon, k = future.shape[1], len(first)
    out = np.full(k, np.nan)
    if k == 0:
        return out
    poses = np.empty((future.shape[0], future.shape[2]))
    points, directions, lengths = np.empty((len(anchors), 3)), np.empty((len(anchors), 3)), np.empty(len(anchors))
    needed = np.zeros(len(anchors), np.bool_)  # the pairs' cables: the others' geometry is not used
    needed[first], needed[second] = True, True
    l_md, inside = np.empty(k), np.empty(k, np.bool_)
    before, side = np.empty(k), np.empty(k)
    pending = k  # the pairs still without a contact: once none is left, the later steps change nothing
    for j in range(horizon):
        poses[:, :] = future[:, j]
        cables_into(poses, attachments, anchors, needed, points, directions, lengths)
        pairs_into(anchors, directions, lengths, first, second, l_md, inside)
        for q in range(k):
            if j == 0:
                side[q] = 1.0 if l_md[q] >= 0.0 else -1.0
            elif out[q] != out[q]:
                now = side[q] * l_md[q]
                if now <= eps_e and inside[q]:
                    out[q] = stride * (j - 1 + (before[q] - eps_e) / (before[q] - now) if before[q] > eps_e
                                       else j - 1.0)
                    pending -= 1
            before[q] = side[q] * l_md[q]
        if pending == 0:
            break
    return out


@njit(cache=True)
def _bounds_with_ramps(previous, released, ramped_cables, steps_left, slacks, margin_steps, pause, t_min, t_max,
                       step):
    """Section IV's bounds per platform and cable: within ``step`` of the
    ``previous`` setpoints and the tension limits, a released cable at the
    minimum, a ramped one (``ramped_cables``, stacked indices, the commitments
    in order, with their ``steps_left`` to the contact) at most at its ramp; per
    platform whether the step limit kept a cable above its ramp or its
    release, and whether a ramp runs. The ramp is linear to the minimum
    ``margin_steps`` before the predicted contact, never above the last
    setpoint: a monotone decrease; held where it is while the platform's
    ``slacks`` (equilibrium given way) exceed ``pause``: beyond that the
    platform's control, not the ramp, would be lost."""
    platforms, cables = previous.shape
    ramp = np.full((platforms, cables), np.inf)
    ramped = np.zeros(platforms, np.bool_)
    for k in range(len(ramped_cables)):
        p, c = ramped_cables[k] // cables, ramped_cables[k] % cables
        prev = previous[p, c]
        steps = max(steps_left[k] - margin_steps, 1.0)
        ramp[p, c] = prev if slacks[p] > pause else prev - (prev - t_min) / steps
        ramped[p] = True
    lower, upper = np.empty_like(previous), np.empty_like(previous)
    limited = np.zeros(platforms, np.bool_)
    for p in range(platforms):
        for c in range(cables):
            low = max(t_min, previous[p, c] - step)
            wanted = min(t_min if released[p, c] else min(t_max, previous[p, c] + step), ramp[p, c])
            limited[p] |= wanted < low - 1e-9
            lower[p, c], upper[p, c] = low, max(wanted, low)
    return lower, upper, limited, ramped


@njit(cache=True)
def _wrapped_into(pose, attachments, anchors, released, support, first_released, sides, eps_e, w):
    """W at ``pose`` (given in ``w``, changed in place) with each released
    cable in contact (``released`` on ``support``, the platform's cable
    indices; whether the released one is its pair's first; the sign of L_md
    before the contact) pulling along its real direction: from its attachment
    point to the interference point on its straight support (section III-A,
    :func:`~cdli_hil.kinematics.wrap.wrap_into`). The products and norms are
    BLAS's (``@``, ``np.dot``), as numpy's: the same bits as numpy's formula."""
    rot_t = np.empty((3, 3))
    rodrigues_into(pose[3], pose[4], pose[5], rot_t)
    r = attachments @ np.ascontiguousarray(rot_t.T)
    points = r + pose[:3]
    side, point = np.empty(3), np.empty(3)
    for k in range(len(released)):
        i, j = released[k], support[k]
        first, second = (i, j) if first_released[k] else (j, i)
        n_first, n_second = points[first] - anchors[first], points[second] - anchors[second]
        n_first, n_second = n_first / np.sqrt(np.dot(n_first, n_first)), n_second / np.sqrt(np.dot(n_second, n_second))
        # L_md's direction n_c2 x n_c1 turns continuously through a crossing; its sign before the contact
        # says on which side of the support the released cable came.
        side[0] = (n_second[1] * n_first[2] - n_second[2] * n_first[1]) * sides[k]
        side[1] = (n_second[2] * n_first[0] - n_second[0] * n_first[2]) * sides[k]
        side[2] = (n_second[0] * n_first[1] - n_second[1] * n_first[0]) * sides[k]
        if first_released[k]:
            side = -side
        wrap_into(anchors[i], points[i], anchors[j], points[j], eps_e, side, point)
        u = point - points[i]
        u = u / np.sqrt(np.dot(u, u))
        w[:3, i] = u
        w[3, i] = r[i, 1] * u[2] - r[i, 2] * u[1]
        w[4, i] = r[i, 2] * u[0] - r[i, 0] * u[2]
        w[5, i] = r[i, 0] * u[1] - r[i, 1] * u[0]


@njit(cache=True)
def _release_feasible(wrench_matrix, wrench, released, margin_wrenches, t_min, t_max):
    """Fig. 3 step 1 in closed form (:func:`~cdli_hil.kinematics.workspace.closed_form_feasible`):
    1 or 0, or -1 where only an LP can tell (rank-deficient, or 8 active cables)."""
    active = np.flatnonzero(~released)
    if not 6 <= len(active) <= 7:
        return -1
    w = np.empty((6, len(active)))
    target = wrench.copy()
    for i in range(wrench_matrix.shape[1]):
        if released[i]:
            target -= wrench_matrix[:, i] * t_min  # released cables still pull with the minimum
    for k in range(len(active)):
        w[:, k] = wrench_matrix[:, active[k]]
    targets = np.empty(margin_wrenches.shape)
    for r in range(len(targets)):
        targets[r] = target + margin_wrenches[r]
    return closed_form_feasible(w, targets, t_min, t_max)


class InterferenceManager:
    """Cable interference management of both platforms, once per cycle
    (sections III-IV; Fig. 1's interference, WCW and IETA stages): see the
    module's steps 1-4.

    Owns the 120 cable pairs, the :class:`InterferenceMonitor` (contacts in
    progress and the cable states S, eqs 1-5), the releases committed on IETA
    predictions (``committed``) and the Taylor fits of eqs (6) and (9). Computes
    IETA by eq. (6) and eq. (11) on the estimator's derivatives, and by eq. (11)
    with n = 3 on the rigid-body model's ("model"), the poses predicted for a
    contact (eq. 14) at which Fig. 3 chooses the cable to release, and the
    tension bounds that the OTD of each platform then meets.
    """

    def __init__(self, config: Config, estimate_order: int):
        self.config = config
        self.attachments = np.array([p.attachments for p in config.platforms])
        self.anchors = np.vstack([p.anchors for p in config.platforms])
        platform_of = np.repeat(np.arange(len(config.platforms)), CABLES_PER_PLATFORM)
        self.pairs = CablePairs.build(self.anchors, platform_of)
        self.platform_of = platform_of
        first, second = self.pairs.first, self.pairs.second
        self.anchor_first, self.anchor_second = self.anchors[first], self.anchors[second]
        # The platform of a pair of its own cables, -1 for a pair across platforms.
        self.pair_platform = np.where(platform_of[first] == platform_of[second], platform_of[first], -1)
        # The platforms of each pair's two cables: the predicted matrices Fig. 3 needs for it.
        self.pair_cables_platforms = [tuple(sorted({int(platform_of[i]), int(platform_of[j])}))
                                      for i, j in zip(first, second)]
        self.pose_fit = TaylorFit.build(estimate_order)  # the estimate's derivatives -> attachment points' (eq. 9)
        self.distance_fit = TaylorFit.build(2)  # L_md over +-2 ms -> its first two derivatives (eq. 6)
        self.chosen = METHODS.index(config.interference.ieta_method)
        self.monitor = InterferenceMonitor(self.pairs, len(self.anchors), config.interference.eps_e_m,
                                           config.interference.eps_r_m)
        self.committed: dict[int, Commitment] = {}  # pair -> release committed on a prediction
        self._wraps = (-1, [])  # the contacts' arguments of _wrapped_into, per platform, at a monitor version
        self.step = config.interference.max_tension_rate_n_s * config.control.period_s
        self.fe = config.control.rate_hz
        self.stride = config.model_stride  # control steps between the model's predicted poses
        self.margin_steps = config.interference.commit_margin_s * self.fe
        self.ramp_step = config.interference.release_ramp_rate_n_s * config.control.period_s
        i = config.interference
        margin = np.r_[i.release_margin_force_n, [i.release_margin_moment_nm] * 3]
        self.margin_wrenches = np.vstack((np.diag(margin), -np.diag(margin)))  # Fig. 3 step 1's 12 offsets
        self._factorials = np.array([factorial(k) for k in range(estimate_order + 1)], dtype=float)

    def pair_name(self, pair: int) -> str:
        """The name of pair index ``pair`` in the events and the log, e.g. "L2-L6"."""
        return f"{cable_label(self.pairs.first[pair])}-{cable_label(self.pairs.second[pair])}"

    def warm_up(self) -> None:
        """Compile the kernels that run only near an interference, or load them
        from numba's cache, before the first cycle: IETA (eqs 6 and 11, the model's; the cycle's
        call and each method's), Fig. 3's step 1 and the wrapped W, once each on the first pair
        at the home poses, so that the first approach or contact of two cables does not wait
        for them. Changes no state."""
        homes = np.array([p.home for p in self.config.platforms])
        estimates = np.zeros((len(homes), len(self._factorials), homes.shape[1]))
        estimates[:, 0] = homes
        future = np.repeat(homes[:, None], self.config.model_samples + 1, axis=1)
        self.ieta_all_methods(np.zeros(1, dtype=np.int64), estimates, future)
        self._ieta(np.zeros(1, dtype=np.int64), np.zeros(len(self.pairs)), estimates, future)
        left = self.config.platforms[0]
        home_matrix = wrench_matrix_at(left.home, left.anchors, left.attachments)
        self.keeps_workspace(0, home_matrix, np.zeros(homes.shape[1]), self.monitor.states)
        one = np.zeros(1, dtype=np.int64)  # L1 folded over L2, on a copy of W
        _wrapped_into(np.ascontiguousarray(left.home, dtype=float), self.attachments[0],
                      self.anchors[:CABLES_PER_PLATFORM], one, one + 1, np.ones(1, np.bool_), np.ones(1),
                      self.config.interference.eps_e_m, home_matrix)

    def wrapped(self, platform: int, pose: np.ndarray, wrench_matrix: np.ndarray) -> np.ndarray:
        """W at ``pose`` with each of the platform's released cables in contact
        pulling along its real direction: from its attachment point to the
        interference point on its straight support (section III-A,
        :mod:`~cdli_hil.kinematics.wrap`; the contact at eps_e between axes), by
        :func:`_wrapped_into`."""
        if self._wraps[0] != self.monitor.version:
            self._wraps = (self.monitor.version, [self._platform_contacts(p) for p in range(len(self.config.platforms))])
        contacts = self._wraps[1][platform]
        if contacts is None:
            return wrench_matrix
        w = np.array(wrench_matrix, dtype=float)
        _wrapped_into(np.ascontiguousarray(pose, dtype=float), self.attachments[platform],
                      self.anchors[platform * CABLES_PER_PLATFORM:(platform + 1) * CABLES_PER_PLATFORM], *contacts,
                      self.config.interference.eps_e_m, w)
        return w

    def _platform_contacts(self, platform: int):
        """The arguments of :func:`_wrapped_into` for ``platform``'s contacts
        between its own cables, None for none: released and support cables
        (the platform's indices), whether the released one is its pair's first,
        the sides."""
        contacts = [c for c in self.monitor.contacts.values()
                    if self.platform_of[c.released] == platform == self.platform_of[c.support]]
        if not contacts:
            return None
        return (np.array([c.released % CABLES_PER_PLATFORM for c in contacts], dtype=np.int64),
                np.array([c.support % CABLES_PER_PLATFORM for c in contacts], dtype=np.int64),
                np.array([self.pairs.first[c.pair] == c.released for c in contacts]),
                np.array([c.side for c in contacts], dtype=float))

    # -- Fig. 3 --------------------------------------------------------------------
    def keeps_workspace(self, cable: int, wrench_matrix: np.ndarray, wrench: np.ndarray, states: np.ndarray) -> bool:
        """Step 1: with ``cable`` released too, can the platform still balance its
        wrench changed by the control margin along each axis, both ways? The
        feasible wrenches form a convex set, so the whole cross-polytope of these
        12 wrenches is then available to the controller. Released cables still
        pull with the minimum tension."""
        if states[cable] == SUPPORT:
            return False
        p = self.platform_of[cable]
        t = self.config.tension
        released = states[p * CABLES_PER_PLATFORM:(p + 1) * CABLES_PER_PLATFORM] == RELEASED
        released[cable % CABLES_PER_PLATFORM] = True
        verdict = _release_feasible(np.ascontiguousarray(wrench_matrix), np.ascontiguousarray(wrench), released,
                                    self.margin_wrenches, t.min_n, t.max_n)
        if verdict >= 0:
            return bool(verdict)
        target = wrench - wrench_matrix[:, released].sum(axis=1) * t.min_n  # rank-deficient or 8 active: the LP
        return wrench_set_feasible(wrench_matrix, target + self.margin_wrenches, t.min_n, t.max_n, ~released)

    def _select(self, pair: int, matrices, wrenches, states: np.ndarray, tensions: np.ndarray) -> int | None:
        first, second = int(self.pairs.first[pair]), int(self.pairs.second[pair])
        for cable in (first, second):
            if states[cable] == RELEASED:
                return cable  # already released: it slides on this cable too
        candidates = []
        for cable in (first, second):
            p = self.platform_of[cable]
            candidates.append(Candidate(
                cable=cable,
                keeps_workspace=self.keeps_workspace(cable, matrices[p], wrenches[p], states),
                released_on_platform=int(np.sum(states[p * CABLES_PER_PLATFORM:(p + 1) * CABLES_PER_PLATFORM] == RELEASED)),
                tension_n=float(tensions[cable]),
            ))
        selection = select_release(*candidates)
        return None if selection.case == Case.UID else selection.released

    # -- IETA ----------------------------------------------------------------------
    def _ieta_steps(self, pairs: np.ndarray, l_md: np.ndarray, estimates: np.ndarray, chosen: int, all_methods: bool,
                    ending: tuple[np.ndarray, np.ndarray] = _NO_CONTACTS):
        """:func:`_ieta_cycle` on this rig: ``estimates`` (P, n+1, 6) the
        platforms'; ``chosen`` one of the paper's methods, or -1 for none but
        on the logged pairs."""
        i = self.config.interference
        return _ieta_cycle(estimates, self.attachments, self.anchors, self.pose_fit.extrapolate, self.pose_fit.fit,
                           self.pairs.first, self.pairs.second, self.pair_platform, pairs, l_md, chosen,
                           all_methods, *ending, i.eps_e_m, self.distance_fit.extrapolate, self.distance_fit.fit,
                           self.fe, _COPLANAR_ORDERS)

    def ieta_all_methods(self, pairs: np.ndarray, estimates: np.ndarray, future: np.ndarray | None = None) -> np.ndarray:
        """Steps to the contact at eps_e of each of ``pairs`` by every method,
        (len(pairs), 4) in the order of METHODS (NaN: none predicted): eq. (6),
        and eq. (11) with n = 2 and n = 3, on the cables extrapolated from the
        platforms' ``estimates`` (P, n+1, 6) by eq. (9); and the model's, along
        its predicted poses ``future`` (P, S+1, 6; NaN without them). The cycle
        runs the configured method on every pair within eps_r and all of them
        only on the logged ones; this is all of them on any pairs, to compare or
        time them."""
        pairs, l_md = np.asarray(pairs, dtype=np.int64), np.zeros(len(self.pairs))
        steps = np.full((len(pairs), len(METHODS)), np.nan)
        steps[:, :PAPER_METHODS] = self._ieta_steps(pairs, l_md, np.ascontiguousarray(estimates, dtype=float), -1,
                                                    True)[0]
        if future is not None:
            steps[:, _MODEL] = self._model_steps(pairs, future)
        return steps

    def _model_steps(self, pairs: np.ndarray, future: np.ndarray) -> np.ndarray:
        return _model_steps(np.ascontiguousarray(future, dtype=float), self.attachments, self.anchors,
                            self.pairs.first[pairs], self.pairs.second[pairs], self.config.interference.eps_e_m,
                            self.stride)

    def _ieta(self, near: np.ndarray, l_md: np.ndarray, estimates: np.ndarray, future: np.ndarray):
        """IETA of the cycle: the configured method's steps to the contact for
        every pair of ``near`` (they drive the releases); per platform, every
        method for its closest pair of its own cables, (platforms, 4) NaN where
        none (the log, for the comparison of section V); and per platform the
        steps until the first of its interferences ends (eq. 6). One compiled
        call (:func:`_ieta_of_cycle`)."""
        ending = _NO_CONTACTS
        if self.monitor.contacts:
            contacts = [c for c in self.monitor.contacts.values() if self.pair_platform[c.pair] >= 0]
            ending = (np.array([c.pair for c in contacts], dtype=np.int64), np.array([c.side for c in contacts], float))
        i = self.config.interference
        return _ieta_of_cycle(estimates, future, self.attachments, self.anchors, self.pose_fit.extrapolate,
                              self.pose_fit.fit, self.pairs.first, self.pairs.second, self.pair_platform, near, l_md,
                              self.chosen, *ending, i.eps_e_m, self.distance_fit.extrapolate, self.distance_fit.fit,
                              self.fe, _COPLANAR_ORDERS, self.stride)

    # -- one cycle -------------------------------------------------------------------
    def update(self, cycle: int, views: list[PlatformView]) -> ManagementResult:
        cfg = self.config
        l_md, inside = pair_check(np.array([v.pose for v in views]), self.attachments, self.anchors,
                                  self.pairs.first, self.pairs.second)
        obs = self.monitor.observe(l_md, inside)
        events, fault, kind = [], None, None
        if obs.a_posteriori:
            kind = "a_posteriori"
            fault = f"cables crossed without a release: {', '.join(self.pair_name(p) for p in obs.a_posteriori)}"
        elif obs.uid:
            kind = "uid"
            fault = f"unstable interference domain: {', '.join(self.pair_name(p) for p in obs.uid)}"
        for contact in obs.ended:
            events.append(Event("end", self.pair_name(contact.pair), cable_label(contact.released), np.nan))
        matrices = [v.wrench_matrix for v in views]
        wrenches = [v.wrench for v in views]
        tensions = np.concatenate([v.previous for v in views])
        for pair in obs.touching:
            states = self.monitor.states
            committed = self.committed.pop(pair, None)
            cable = committed.cable if committed is not None else None
            if cable is None or not self.keeps_workspace(cable, matrices[self.platform_of[cable]],
                                                          wrenches[self.platform_of[cable]], states):
                cable = self._select(pair, matrices, wrenches, states, tensions)
            if cable is None:
                kind, fault = "uid", f"unstable interference domain (Fig. 3 case 4): {self.pair_name(pair)}"
                continue
            self.monitor.begin(cycle, pair, cable)
            events.append(Event("begin", self.pair_name(pair), cable_label(cable),
                                np.nan if committed is None else committed.steps_left(cycle)))
        states = self.monitor.states

        n = len(views)
        near = obs.near
        if obs.touching:  # the contacts begun this cycle are no longer IETA's
            near = np.array([p for p in near.tolist() if p not in self.monitor.contacts], dtype=np.int64)
        ieta, ends = np.full((n, len(METHODS)), np.nan), np.full(n, np.nan)
        if len(near) or self.monitor.contacts:
            steps, ieta, ends = self._ieta(near, l_md, np.array([v.estimate for v in views]),
                                           np.array([v.future for v in views]))
            if cfg.interference.ieta_enabled:
                soon = steps < cfg.horizon_steps
                events += self._commit(cycle, near[soon], steps[soon], np.abs(l_md[near[soon]]), views, states,
                                       tensions)
        events += self._lapse(near, l_md)
        lower, upper, limited, ramped = self._bounds(cycle, views, states)
        return ManagementResult(lower, upper, states, ieta, ends, limited, ramped, tuple(events), fault, kind)

    def _commit(self, cycle: int, pairs: np.ndarray, steps: np.ndarray, distances: np.ndarray, views,
                states: np.ndarray, tensions: np.ndarray) -> list[Event]:
        """Releases committed on this cycle's predictions (below the horizon).
        A pair not yet committed is committed when its predicted contact is
        nearer than its cable's ramp needs at the release ramp rate (the cable
        chosen by Fig. 3 at the predicted pose), plus the margin. A committed one takes the
        renewed prediction and keeps its cable while releasing it still keeps
        the workspace at the newly predicted pose; else Fig. 3 again."""
        events = []
        for pair, to_contact, distance in zip(pairs.tolist(), steps.tolist(), distances.tolist()):
            held = self.committed.get(pair)
            if held is None and to_contact > max(self._ramp_need(tensions, int(self.pairs.first[pair])),
                                                 self._ramp_need(tensions, int(self.pairs.second[pair]))):
                continue  # not yet due, whichever cable Fig. 3 would choose: no need to choose it
            predicted = self._predicted_matrices(to_contact, views, self.pair_cables_platforms[pair])
            if held is not None:
                p = self.platform_of[held.cable]
                if self.keeps_workspace(held.cable, predicted[p], views[p].wrench, states):
                    self.committed[pair] = Commitment(held.cable, to_contact, cycle, held.distance)
                    continue
            cable = self._select(pair, predicted, [v.wrench for v in views], states, tensions)
            if cable is None:
                continue
            if held is not None:
                self.committed[pair] = Commitment(cable, to_contact, cycle, held.distance)
                events.append(Event("recommit", self.pair_name(pair), cable_label(cable), to_contact))
            elif to_contact <= self._ramp_need(tensions, cable):
                self.committed[pair] = Commitment(cable, to_contact, cycle, distance)
                events.append(Event("commit", self.pair_name(pair), cable_label(cable), to_contact))
        return events

    def _ramp_need(self, tensions: np.ndarray, cable: int) -> float:
        """The steps ``cable``'s ramp needs from its last setpoint to the minimum, plus the commit margin."""
        return (tensions[cable] - self.config.tension.min_n) / self.ramp_step + self.margin_steps

    def _lapse(self, near: np.ndarray, l_md: np.ndarray) -> list[Event]:
        """Commitments whose pair clearly separated before touching: beyond
        eps_r, or ``release_lapse_m`` farther apart than at the commit."""
        events = []
        still_near = set(near.tolist())
        lapse = self.config.interference.release_lapse_m
        for pair, held in list(self.committed.items()):
            if pair not in still_near or abs(l_md[pair]) > held.distance + lapse:
                del self.committed[pair]
                events.append(Event("lapse", self.pair_name(pair), cable_label(held.cable), np.nan))
        return events

    def _predicted_matrices(self, steps: float, views, platforms: tuple[int, ...]) -> list[np.ndarray | None]:
        """The wrench matrices of ``platforms`` (the others None: Fig. 3 looks
        only at the pair's) at the poses predicted ``steps`` ahead, where
        Fig. 3 judges a release: eq. (14) on the estimate, or the model's
        predicted poses (linear between its samples)."""
        matrices: list[np.ndarray | None] = [None] * len(views)
        if self.chosen == _MODEL:
            samples = steps / self.stride
            whole = min(int(samples), len(views[0].future) - 2)
            frac = samples - whole
        else:
            t_hat = steps / self.fe
            powers = t_hat ** np.arange(len(self._factorials)) / self._factorials  # Taylor weights t^k / k!
        for p in platforms:
            v, platform = views[p], self.config.platforms[p]
            pose = ((1.0 - frac) * v.future[whole] + frac * v.future[whole + 1] if self.chosen == _MODEL
                    else powers @ v.estimate)
            matrices[p] = wrench_matrix_at(pose, platform.anchors, platform.attachments)
        return matrices

    def _bounds(self, cycle: int, views, states):
        """Lower and upper bounds, with the committed releases' ramps; per
        platform whether the step limit kept a cable above its ramp or its
        release, and whether a ramp runs."""
        t = self.config.tension
        n = len(views)
        released = (states == RELEASED).reshape(n, CABLES_PER_PLATFORM)
        previous = np.array([v.previous for v in views])
        if not self.config.interference.ieta_enabled:
            upper = np.where(released, t.min_n, t.max_n)
            return np.full((n, CABLES_PER_PLATFORM), t.min_n), upper, np.zeros(n, bool), np.zeros(n, bool)
        held = self.committed.values()
        return _bounds_with_ramps(previous, released, np.array([h.cable for h in held], dtype=np.int64),
                                  np.array([h.steps_left(cycle) for h in held], dtype=float),
                                  np.array([v.slack for v in views], dtype=float), self.margin_steps,
                                  self.config.interference.ramp_pause_slack_n, t.min_n, t.max_n, self.step)

"""Cable interference management in the cycle (sections III and IV; Fig. 1's
interference, WCW and IETA boxes, Fig. 3's selection).

Each cycle, from both platforms' DKP poses and estimates:

1. minimal distances of all 120 cable pairs (eqs 1-5) and their meaning
   (:class:`~cdli_hil.interference.InterferenceMonitor`): new contacts, ended
   ones, a-posteriori crossings (eq. 3) and UID, the last two safety faults;
2. a new contact releases the cable chosen by Fig. 3, chosen beforehand when
   IETA predicted the contact;
3. IETA for the pairs closer than eps_r (eqs 6-11): below the horizon, the
   cable to release is selected at the pose predicted for the contact (eq. 14);
   the end of each interference in progress is predicted the same way (eq. 6);
4. the OTD bounds of the cycle. With IETA, every cable's change per step stays
   within the maximum tension variation, a cable about to be released ramps down
   monotonically to the minimum tension by the predicted time, and a released
   cable stays at the minimum. The order in which they give way: a release ramp
   yields first, when it would cost equilibrium (the controller re-solves
   without it); the step limit is never broken, so equilibrium gives way next
   (the elastic slack of the OTD). Both are logged. Without IETA a released
   cable drops to the minimum at once, as in the paper's Fig. 6.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import factorial

import numpy as np

from .config import Config
from .ieta import ieta_coplanar, ieta_distance
from .interference import RELEASED, SUPPORT, CablePairs, InterferenceMonitor, inside_segments, pair_distances
from .kinematics import attachment_derivatives, attachment_points, cable_vectors, wrench_matrix
from .selection import Candidate, Case, select_release
from .workspace import wrench_set_feasible

CABLES = 8
METHODS = ("distance", "quartic", "sextic")


@dataclass(frozen=True)
class PlatformView:
    """One platform's sensing stage, as the management sees it."""

    pose: np.ndarray  # (6,) DKP pose
    estimate: np.ndarray  # (4, 6) pose and derivatives
    wrench: np.ndarray  # (6,) commanded cable wrench
    wrench_matrix: np.ndarray  # (6, 8) at the DKP pose
    previous: np.ndarray  # (8,) last setpoints


@dataclass(frozen=True)
class Event:
    """An interference event: ``kind`` is "predict", "begin" or "end"."""

    kind: str
    pair: str  # e.g. "L2-L6"
    cable: str  # the released cable
    steps: float  # predict: steps to the contact; begin: steps predicted for it (NaN: not predicted)


@dataclass(frozen=True)
class ManagementResult:
    lower: np.ndarray  # (2, 8) OTD bounds of this cycle
    upper: np.ndarray  # with the ramps of predicted releases
    upper_without_ramps: np.ndarray  # for when a ramp must yield to equilibrium
    states: np.ndarray  # (16,) S per cable
    ieta: np.ndarray  # (2, 3) per platform: steps to the contact of its closest pair within eps_r, per method (NaN: none)
    end_steps: np.ndarray  # (2,) per platform: predicted steps until its interference ends (NaN: none)
    step_limited: np.ndarray  # (2,) bool: the step limit overrode a release ramp
    events: tuple[Event, ...]
    fault: str | None  # UID or a-posteriori interference: request the safe state
    fault_kind: str | None  # "uid" or "a_posteriori"


@dataclass(frozen=True)
class Pending:
    """A release prepared on an IETA prediction: ``steps`` to the contact as
    predicted in ``cycle``."""

    cable: int
    steps: float
    cycle: int

    def steps_left(self, cycle: int) -> float:
        return self.steps - (cycle - self.cycle)


def _label(cable: int) -> str:
    return f"{'LR'[cable // CABLES]}{cable % CABLES + 1}"


class InterferenceManager:
    def __init__(self, config: Config):
        self.config = config
        self.attachments = [p.attachments for p in config.platforms]
        self.anchors = np.vstack([p.anchors for p in config.platforms])
        platform_of = np.repeat(np.arange(len(config.platforms)), CABLES)
        self.pairs = CablePairs.build(self.anchors, platform_of)
        self.platform_of = platform_of
        self.monitor = InterferenceMonitor(self.pairs, len(self.anchors), config.interference.eps_e_m)
        self.pending: dict[int, Pending] = {}  # pair -> release prepared on a prediction
        self.step = config.interference.max_tension_rate_n_s * config.control.period_s
        self.fe = config.control.rate_hz
        i = config.interference
        self.margin = np.array([i.release_margin_force_n] * 3 + [i.release_margin_moment_nm] * 3)

    def _pair_name(self, pair: int) -> str:
        return f"{_label(self.pairs.first[pair])}-{_label(self.pairs.second[pair])}"

    # -- Fig. 3 --------------------------------------------------------------------
    def _keeps_workspace(self, cable: int, wrench_matrix: np.ndarray, wrench: np.ndarray, states: np.ndarray) -> bool:
        """Step 1: with ``cable`` released too, can the platform still balance its
        wrench changed by the control margin along each axis, both ways? The
        feasible wrenches form a convex set, so the whole cross-polytope of these
        12 wrenches is then available to the controller. Released cables still
        pull with the minimum tension."""
        if states[cable] == SUPPORT:
            return False
        p = self.platform_of[cable]
        t = self.config.tension
        released = states[p * CABLES:(p + 1) * CABLES] == RELEASED
        released[cable % CABLES] = True
        target = wrench - wrench_matrix[:, released].sum(axis=1) * t.min_n
        targets = target + np.vstack((np.diag(self.margin), -np.diag(self.margin)))
        return wrench_set_feasible(wrench_matrix, targets, t.min_n, t.max_n, ~released)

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
                keeps_workspace=self._keeps_workspace(cable, matrices[p], wrenches[p], states),
                released_on_platform=int(np.sum(states[p * CABLES:(p + 1) * CABLES] == RELEASED)),
                tension_n=float(tensions[cable]),
            ))
        selection = select_release(*candidates)
        return None if selection.case == Case.UID else selection.released

    # -- IETA ----------------------------------------------------------------------
    def _cable_derivatives(self, pair: int, derivs: list[np.ndarray]) -> list[np.ndarray]:
        """Rows j: the j-th time derivative of each cable vector P_pf - P_m (eq. 9)."""
        g = []
        for cable in (int(self.pairs.first[pair]), int(self.pairs.second[pair])):
            d = derivs[self.platform_of[cable]][:, cable % CABLES].copy()
            d[0] -= self.anchors[cable]  # the anchor is fixed
            g.append(d)
        return g

    def _distance_derivatives(self, pair: int, g: list[np.ndarray]) -> np.ndarray:
        """L_md and its first two time derivatives along the extrapolated cables
        (eq. 6's inputs), from a fit over +-2 ms."""
        pm1, pm2 = self.anchors[self.pairs.first[pair]], self.anchors[self.pairs.second[pair]]
        taus = 1e-3 * np.arange(-2, 3)
        powers = taus[:, None] ** np.arange(3)
        facts = np.array([1.0, 1.0, 2.0])
        v1 = (powers / facts) @ g[0][:3]
        v2 = (powers / facts) @ g[1][:3]
        p1, p2 = np.broadcast_to(pm1, v1.shape), np.broadcast_to(pm2, v2.shape)
        l_md = pair_distances(p1, p1 + v1, p2, p2 + v2)[2]
        return np.linalg.lstsq(powers, l_md, rcond=None)[0] * facts

    def _predictions(self, pair: int, derivs: list[np.ndarray]) -> np.ndarray:
        """Steps to the contact (|L_md| = eps_e) by each of the three methods,
        NaN where none: eq. (6) on L_md - eps_e, eq. (11) with n = 2 and n = 3."""
        g = self._cable_derivatives(pair, derivs)
        pm1, pm2 = self.anchors[self.pairs.first[pair]], self.anchors[self.pairs.second[pair]]
        eps_e = self.config.interference.eps_e_m
        coef = self._distance_derivatives(pair, g)
        coef[0] -= np.sign(coef[0]) * eps_e
        values = (
            ieta_distance(coef, self.fe),
            ieta_coplanar(pm1, g[0][:3], pm2, g[1][:3], self.fe, contact_distance=eps_e),
            ieta_coplanar(pm1, g[0], pm2, g[1], self.fe, contact_distance=eps_e),
        )
        return np.array([np.nan if v is None else v for v in values])

    def _end_prediction(self, pair: int, derivs: list[np.ndarray]) -> float:
        """Steps until an interference ends, predicted the same way (eq. 6):
        the cables clear by eps_e on the side they came from."""
        contact = self.monitor.contacts[pair]
        coef = contact.side * self._distance_derivatives(pair, self._cable_derivatives(pair, derivs))
        coef[0] -= self.config.interference.eps_e_m
        steps = ieta_distance(coef, self.fe)
        return np.nan if steps is None else steps

    # -- one cycle -------------------------------------------------------------------
    def update(self, cycle: int, views: list[PlatformView]) -> ManagementResult:
        cfg = self.config
        points = np.vstack([attachment_points(v.pose, att) for v, att in zip(views, self.attachments)])
        lengths = np.linalg.norm(points - self.anchors, axis=1)
        i, j = self.pairs.first, self.pairs.second
        l_c1, l_c2, l_md = pair_distances(self.anchors[i], points[i], self.anchors[j], points[j])
        inside = inside_segments(l_c1, l_c2, lengths[i], lengths[j])
        obs = self.monitor.observe(l_md, inside)
        events, fault, kind = [], None, None
        if obs.a_posteriori:
            kind = "a_posteriori"
            fault = f"cables crossed without a release: {', '.join(self._pair_name(p) for p in obs.a_posteriori)}"
        elif obs.uid:
            kind = "uid"
            fault = f"unstable interference domain: {', '.join(self._pair_name(p) for p in obs.uid)}"
        for contact in obs.ended:
            events.append(Event("end", self._pair_name(contact.pair), _label(contact.released), np.nan))
        matrices = [v.wrench_matrix for v in views]
        wrenches = [v.wrench for v in views]
        tensions = np.concatenate([v.previous for v in views])
        for pair in obs.touching:
            states = self.monitor.states
            predicted = self.pending.pop(pair, None)
            cable = predicted.cable if predicted is not None else self._select(pair, matrices, wrenches, states, tensions)
            if cable is None:
                kind, fault = "uid", f"unstable interference domain (Fig. 3 case 4): {self._pair_name(pair)}"
                continue
            self.monitor.begin(cycle, pair, cable)
            events.append(Event("begin", self._pair_name(pair), _label(cable), np.nan if predicted is None else predicted.steps))
        states = self.monitor.states

        ieta = np.full((len(views), 3), np.nan)
        near = np.flatnonzero(inside & (np.abs(l_md) < cfg.interference.eps_r_m))
        near = [p for p in near if p not in self.monitor.contacts]
        need_derivs = bool(near) or bool(self.monitor.contacts)
        derivs = [attachment_derivatives(v.estimate, att) for v, att in zip(views, self.attachments)] if need_derivs else []
        ends = np.full(len(views), np.nan)
        for pair in self.monitor.contacts:
            p = self.platform_of[i[pair]]
            if self.platform_of[j[pair]] == p:
                steps = self._end_prediction(pair, derivs)
                if np.isfinite(steps) and not steps >= ends[p]:
                    ends[p] = steps
        chosen = METHODS.index(cfg.interference.ieta_method)
        closest = {}
        for pair in near:
            values = self._predictions(pair, derivs)
            p = self.platform_of[i[pair]]
            if self.platform_of[j[pair]] == p and (p not in closest or abs(l_md[pair]) < abs(l_md[closest[p]])):
                closest[p] = pair
                ieta[p] = values
            steps = values[chosen]
            if cfg.interference.ieta_enabled and np.isfinite(steps) and steps < cfg.interference.horizon_steps:
                if pair not in self.pending:
                    cable = self._select_at(pair, steps, views, states, tensions)
                    if cable is not None:
                        self.pending[pair] = Pending(cable, steps, cycle)
                        events.append(Event("predict", self._pair_name(pair), _label(cable), steps))
                else:
                    self.pending[pair] = Pending(self.pending[pair].cable, steps, cycle)
        horizon = cfg.interference.horizon_steps
        for pair in list(self.pending):
            # A prediction that lapses for a cycle still stands, ageing, until the
            # pair moves beyond eps_r or the predicted contact is a horizon overdue.
            if pair not in near or self.pending[pair].steps_left(cycle) < -horizon:
                del self.pending[pair]

        lower, upper, plain, limited = self._bounds(cycle, views, states)
        return ManagementResult(lower, upper, plain, states, ieta, ends, limited, tuple(events), fault, kind)

    def _select_at(self, pair: int, steps: float, views, states, tensions) -> int | None:
        """Fig. 3 at the poses predicted for the contact (eq. 14)."""
        t_hat = steps / self.fe
        matrices = []
        for v, platform in zip(views, self.config.platforms):
            pose = sum(v.estimate[k] * t_hat**k / factorial(k) for k in range(len(v.estimate)))
            r, _, units = cable_vectors(pose, platform.anchors, platform.attachments)
            matrices.append(wrench_matrix(r, units))
        return self._select(pair, matrices, [v.wrench for v in views], states, tensions)

    def _bounds(self, cycle: int, views, states):
        """Lower bounds, upper bounds with the release ramps, upper bounds
        without them (for when a ramp must yield to equilibrium), and whether
        the step limit overrode a ramp or a release."""
        t = self.config.tension
        n = len(views)
        lower = np.full((n, CABLES), t.min_n)
        upper = np.full((n, CABLES), t.max_n)
        limited = np.zeros(n, bool)
        released = (states == RELEASED).reshape(n, CABLES)
        if not self.config.interference.ieta_enabled:
            upper[released] = t.min_n
            return lower, upper, upper.copy(), limited
        ramp = np.full((n, CABLES), np.inf)
        for pending in self.pending.values():
            p, c = divmod(pending.cable, CABLES)
            prev = views[p].previous[c]
            # Linear to the minimum at the predicted contact: monotone decrease.
            ramp[p, c] = prev - (prev - t.min_n) / max(pending.steps_left(cycle), 1.0)
        plain = upper.copy()
        for p, v in enumerate(views):
            lower[p] = np.maximum(t.min_n, v.previous - self.step)
            step_up = np.minimum(t.max_n, v.previous + self.step)
            wanted_plain = np.where(released[p], t.min_n, step_up)
            wanted = np.minimum(wanted_plain, ramp[p])
            limited[p] = bool(np.any(wanted < lower[p] - 1e-9))
            plain[p] = np.maximum(wanted_plain, lower[p])
            upper[p] = np.maximum(wanted, lower[p])
        return lower, upper, plain, limited

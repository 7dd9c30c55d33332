"""Selection of the cable to release (the paper's Fig. 3, steps 1-5, cases 1-4).

Step 1 tests, for each candidate, whether the platform stays in its workspace at
the pose predicted for the interference (eq. 14) with that cable released: with
it released too, the platform can still balance its wrench changed by the
control margin along each axis, both ways (:meth:`ReleaseSelection.keeps_workspace`,
the caller giving W at the predicted pose). Step 2 sorts the outcome into four cases:

- case 1, either release keeps the platform in its workspace: steps 3 and 5
  prefer the platform with fewer released cables, step 4 then the cable with
  the lower tension;
- case 2 or 3, only the first or only the second candidate does: release it;
- case 4, neither does: the Unstable Interference Domain (UID), a request for
  the safe state.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numba import njit

from ..config import CABLES_PER_PLATFORM, Config
from ..kinematics.workspace import closed_form_feasible, wrench_set_feasible
from .distances import RELEASED, SUPPORT


class Case(IntEnum):
    """Fig. 3's cases: which of the two releases keep the workspace."""

    BOTH_FEASIBLE = 1
    FIRST_ONLY = 2
    SECOND_ONLY = 3
    UID = 4


@dataclass(frozen=True)
class Candidate:
    """A cable that may be released."""

    cable: int  # index in the stacked list of both platforms' cables
    keeps_workspace: bool  # step 1 verdict with this cable released
    released_on_platform: int  # cables already released on its platform
    tension_n: float


@dataclass(frozen=True)
class Selection:
    """Fig. 3's outcome for one pair: the case and the cable to release."""

    case: Case
    released: int | None  # the cable to release; None in case 4


def select_release(first: Candidate, second: Candidate) -> Selection:
    """Fig. 3 for one interfering pair of free cables."""
    if first.keeps_workspace and second.keeps_workspace:
        chosen = min((first, second), key=lambda c: (c.released_on_platform, c.tension_n))
        return Selection(Case.BOTH_FEASIBLE, chosen.cable)
    if first.keeps_workspace:
        return Selection(Case.FIRST_ONLY, first.cable)
    if second.keeps_workspace:
        return Selection(Case.SECOND_ONLY, second.cable)
    return Selection(Case.UID, None)


@njit(cache=True)
def _release_feasible(wrench_matrix, wrench, released, margin_wrenches, t_min, t_max):
    """Step 1 in closed form (:func:`~cdli_hil.kinematics.workspace.closed_form_feasible`):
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


@dataclass(frozen=True)
class ReleaseSelection:
    """Fig. 3 on the rig's stacked cables: step 1 with the configured control
    margin, then :func:`select_release`."""

    platform_of: np.ndarray  # (cables,) the platform of each stacked cable
    margin_wrenches: np.ndarray  # (12, 6): the control margin along each axis, both ways
    t_min: float
    t_max: float

    @classmethod
    def of(cls, config: Config) -> ReleaseSelection:
        i = config.interference
        margin = np.r_[i.release_margin_force_n, [i.release_margin_moment_nm] * 3]
        return cls(np.repeat(np.arange(len(config.platforms)), CABLES_PER_PLATFORM),
                   np.vstack((np.diag(margin), -np.diag(margin))), config.tension.min_n, config.tension.max_n)

    def keeps_workspace(self, cable: int, wrench_matrix: np.ndarray, wrench: np.ndarray, states: np.ndarray) -> bool:
        """Step 1: with ``cable`` released too (the cable states S ``states``),
        can its platform, with W ``wrench_matrix``, still balance its ``wrench``
        changed by the control margin along each axis, both ways? The feasible
        wrenches form a convex set, so the whole cross-polytope of these 12
        wrenches is then available to the controller. Released cables still pull
        with the minimum tension; a support cable is never released."""
        if states[cable] == SUPPORT:
            return False
        p = self.platform_of[cable]
        released = states[p * CABLES_PER_PLATFORM:(p + 1) * CABLES_PER_PLATFORM] == RELEASED
        released[cable % CABLES_PER_PLATFORM] = True
        verdict = _release_feasible(np.ascontiguousarray(wrench_matrix), np.ascontiguousarray(wrench), released,
                                    self.margin_wrenches, self.t_min, self.t_max)
        if verdict >= 0:
            return bool(verdict)
        target = wrench - wrench_matrix[:, released].sum(axis=1) * self.t_min  # rank-deficient or 8 active: the LP
        return wrench_set_feasible(wrench_matrix, target + self.margin_wrenches, self.t_min, self.t_max, ~released)

    def select(self, first: int, second: int, matrices, wrenches, states: np.ndarray,
               tensions: np.ndarray, measured=None) -> int | None:
        """The cable of the pair (``first``, ``second``) to release, None in
        case 4 (UID); one already released is released on this contact too
        (it slides on this cable as well). ``matrices`` and ``wrenches`` per
        platform (W at the predicted pose, the commanded wrench), ``tensions``
        the last setpoints per stacked cable. ``measured``, per platform: W at
        the measured pose, where step 1 must hold too for a release whose ramp
        begins now, before the contact. Step 1 at the predicted pose pairs that
        pose with the present wrench, not the one the platform will need at the
        contact (the walker's load rises towards the contact on a heavy walker's
        stance): where no cable keeps the workspace at both poses, Fig. 3
        chooses among those that keep it at the measured pose, the present
        wrench's own, and the commitment stays judged there every cycle and at
        the contact."""
        for cable in (first, second):
            if states[cable] == RELEASED:
                return cable
        pair = (first, second)
        platforms = [self.platform_of[c] for c in pair]
        keeps = [self.keeps_workspace(c, matrices[p], wrenches[p], states) for c, p in zip(pair, platforms)]
        if measured is not None:
            now = [self.keeps_workspace(c, measured[p], wrenches[p], states) for c, p in zip(pair, platforms)]
            both = [k and n for k, n in zip(keeps, now)]
            keeps = both if any(both) else now
        candidates = [Candidate(
            cable=cable,
            keeps_workspace=keep,
            released_on_platform=int(np.sum(states[p * CABLES_PER_PLATFORM:(p + 1) * CABLES_PER_PLATFORM] == RELEASED)),
            tension_n=float(tensions[cable]),
        ) for cable, keep, p in zip(pair, keeps, platforms)]
        selection = select_release(*candidates)
        return None if selection.case == Case.UID else selection.released

"""Cable interference management in the cycle (sections III and IV; Fig. 1's
interference, WCW and IETA boxes, Fig. 3's selection): the commitment of
releases, composed of the rooms that hold each concept.

Each cycle, from both platforms' DKP poses and estimates:

1. minimal distances of all 120 cable pairs (eqs 1-5) and their meaning
   (:class:`~cdli_hil.interference.distances.InterferenceMonitor`): new contacts, ended
   ones, a-posteriori crossings (eq. 3) and UID, the last two safety faults;
2. a new contact releases the cable chosen by Fig. 3
   (:class:`~cdli_hil.interference.selection.ReleaseSelection`), chosen beforehand when
   IETA predicted the contact;
3. IETA for the pairs closer than eps_r (:mod:`~cdli_hil.interference.predictors`):
   below the horizon, the cable to release is selected at the pose predicted
   for the contact (eq. 14, or the model's); the end of each interference in
   progress is predicted by eq. (6);
4. a release is committed when the predicted contact is nearer than the time
   the cable's ramp needs at the release ramp rate, plus the commit margin
   (:meth:`~cdli_hil.interference.ramps.ReleaseRamps.need`), never beyond the
   horizon, and only on a confirmed prediction: the cycle before predicted
   the pair's contact within the commit margin of the same instant (a pair
   standing a fraction of a millimetre outside eps_e gets contacts from the
   noise of the estimator's derivatives that come and go from cycle to cycle:
   one such prediction alone is not taken). Fig. 3 chooses the cable at the
   pose predicted for the contact, and its step 1 must hold at the measured
   pose too, where the ramp begins. From then on the cable's setpoint
   decreases monotonically to the minimum tension, reached a margin before
   the contact predicted anew each cycle, and the cable is released at the
   contact. A commitment is safe when wrong: it lapses, and its cable ramps
   back up at the release ramp rate, at most to its setpoint at the commit
   (:mod:`~cdli_hil.interference.ramps`),

   - in the cycle Fig. 3's step 1 fails at the measured pose (judged every
     cycle: the release would now leave the workspace);
   - when its contact is overdue: not come by its deadline, the predicted
     contact plus the commit margin. A confirmed renewed prediction moves the
     deadline, never beyond the longer of the horizon plus the margin and the
     ramp's need at the commit (its ramp's time to the minimum at the release
     ramp rate, plus the margin): whatever its predictor says, no commitment
     outlives that bound untouched;
   - when the pair clearly separates (``release_lapse_m`` beyond its distance
     at the commit, or beyond eps_r);

   as does the first cable when Fig. 3 recommits the other;
5. the OTD bounds of the cycle (:mod:`~cdli_hil.interference.ramps`): the step
   limit, the committed ramps, the released cables at the minimum;
6. W of each platform as its OTD uses it: each released cable in contact along
   its real direction, to its interference point
   (:func:`~cdli_hil.kinematics.wrap.wrapped_into`); and the length each
   released cable's drum pays out folded over its support at the DKP poses
   (:func:`folded_lengths`), against which the watchdog judges its encoder,
   which DKP leaves out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..config import CABLES_PER_PLATFORM, Config, cable_label
from ..kinematics.geometry import wrench_matrix_at
from ..kinematics.wrap import wrap_into, wrapped_into
from .distances import RELEASED, InterferenceMonitor, cables_into, pair_check
from .predictors import METHODS, Cables, IetaStage
from .ramps import ReleaseRamps
from .selection import ReleaseSelection

__all__ = ["METHODS", "Commitment", "Event", "InterferenceManager", "ManagementResult", "PlatformView"]

_NO_CONTACTS = (np.zeros(0, dtype=np.int64), np.zeros(0))  # pairs and sides of no interference in progress
_UNBOUND_N = 1e-6  # a setpoint this far below its bound was not held back by it (the OTD's round-off is far below)


@njit(cache=True)
def folded_lengths(poses, attachments, anchors, released, support, sides, touching):
    """The length of each released cable in contact (stacked indices
    ``released`` on ``support``; ``sides`` the sign of L_md before each
    contact) folded over its straight support at the platforms' ``poses``
    (P, 6), with ``attachments`` (P, m, 3) and ``anchors`` (P m, 3): the
    fold model of section III-A (:func:`~cdli_hil.kinematics.wrap.wrap_into`,
    the released cable from the side ``side * n_released x n_support``, as
    :func:`~cdli_hil.kinematics.wrap.wrapped_column_into` takes it), at the
    touching distance ``touching``; the straight length where the cable does
    not reach the support."""
    n = len(anchors)
    points, directions, lengths = np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
    needed = np.zeros(n, np.bool_)
    needed[released], needed[support] = True, True
    cables_into(poses, attachments, anchors, needed, points, directions, lengths)
    out, side, point = np.empty(len(released)), np.empty(3), np.empty(3)
    for k in range(len(released)):
        i, j = released[k], support[k]
        side[0] = (directions[i, 1] * directions[j, 2] - directions[i, 2] * directions[j, 1]) * sides[k]
        side[1] = (directions[i, 2] * directions[j, 0] - directions[i, 0] * directions[j, 2]) * sides[k]
        side[2] = (directions[i, 0] * directions[j, 1] - directions[i, 1] * directions[j, 0]) * sides[k]
        out[k] = wrap_into(anchors[i], points[i], anchors[j], points[j], touching, side, point)[0]
    return out


@dataclass(frozen=True)
class PlatformView:
    """One platform's sensing stage, as the management sees it."""

    pose: np.ndarray  # (6,) DKP pose
    estimate: np.ndarray  # (4, 6) pose and derivatives
    future: np.ndarray  # (S+1, 6) the poses the rigid-body model predicts, Config.model_stride steps apart
    wrench: np.ndarray  # (6,) the cable wrench Fig. 3's step 1 judges a release at (the commanded one in prescribed mode)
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
    """What the interference management gives one cycle: the OTD bounds and W
    of each platform, the cable states S (Fig. 7), the IETA predictions logged,
    the events, and a fault (UID, or an a-posteriori crossing of eq. 3) that
    asks for the safe state."""

    lower: np.ndarray  # (2, 8) OTD bounds of this cycle
    upper: np.ndarray  # with the ramps of committed releases
    wrapped: tuple[np.ndarray, ...]  # per platform (6, 8): W at the DKP pose, released cables along their real direction
    states: np.ndarray  # (16,) S per cable
    released: np.ndarray  # (2, 8) bool: the cables released (the next cycle's DKP leaves them out)
    folded: np.ndarray  # (2, 8) m: each released cable's length folded over its support at the DKP poses, NaN elsewhere
    ieta: np.ndarray  # (2, 4) per platform: steps to the contact of its closest pair within eps_r, per method (NaN: none)
    end_steps: np.ndarray  # (2,) per platform: predicted steps until its interference ends (NaN: none)
    step_limited: np.ndarray  # (2,) bool: the step limit kept a cable above its ramp or its release
    ramped: np.ndarray  # (2,) bool: a release's ramp (down, or back untouched) bounds one of the platform's cables
    events: tuple[Event, ...]
    fault: str | None  # UID or a-posteriori interference: request the safe state
    fault_kind: str | None  # "uid" or "a_posteriori"


@dataclass(frozen=True)
class Commitment:
    """A release committed on an IETA prediction: ``steps`` to the contact as
    last predicted in ``cycle``; ``distance`` the pair's |L_md| at the commit;
    ``due`` the cycle by which the contact must come, else the commitment
    lapses (the module's step 4), and ``latest`` the last ``due`` may become
    (the commit plus the horizon and the margin, or the ramp's need if longer);
    ``start_n`` the cable's setpoint at the commit, to which it ramps back if
    the commitment ends untouched."""

    cable: int
    steps: float
    cycle: int
    distance: float
    due: float
    latest: float
    start_n: float

    def steps_left(self, cycle: int) -> float:
        return self.steps - (cycle - self.cycle)


class InterferenceManager:
    """Cable interference management of both platforms, once per cycle
    (sections III-IV; Fig. 1's interference, WCW and IETA stages): see the
    module's steps 1-6.

    Owns the 120 cable pairs, the :class:`InterferenceMonitor` (contacts in
    progress and the cable states S, eqs 1-5), the releases committed on
    IETA predictions (``committed``) and the cables ramping back from one that
    ended untouched (``returning``); IETA is ``ieta``
    (:class:`~cdli_hil.interference.predictors.IetaStage`), Fig. 3 ``selection``,
    the bounds ``ramps``.
    """

    def __init__(self, config: Config, estimate_order: int):
        self.config = config
        cables = Cables.of(config)
        self.attachments, self.anchors, self.pairs = cables.attachments, cables.anchors, cables.pairs
        self.platform_of, self.pair_platform = cables.platform_of, cables.pair_platform
        # The platforms of each pair's two cables: the predicted matrices Fig. 3 needs for it.
        self.pair_cables_platforms = [tuple(sorted({int(self.platform_of[i]), int(self.platform_of[j])}))
                                      for i, j in zip(self.pairs.first, self.pairs.second)]
        self.ieta = IetaStage(config, cables, estimate_order)
        self.selection = ReleaseSelection.of(config)
        self.ramps = ReleaseRamps.of(config)
        self.monitor = InterferenceMonitor(self.pairs, len(self.anchors), config.interference.eps_e_m,
                                           config.interference.eps_r_m)
        self.committed: dict[int, Commitment] = {}  # pair -> release committed on a prediction
        # cable ramping back untouched -> (its setpoint at the commit, its upper bound of the last cycle: NaN, none yet)
        self.returning: dict[int, tuple[float, float]] = {}
        self._predicted: dict[int, float] = {}  # pair -> the cycle of its contact as the last cycle predicted it
        self._wraps = (-1, [])  # the contacts' arguments of wrapped_into, per platform, at a monitor version

    def pair_name(self, pair: int) -> str:
        """The name of pair index ``pair`` in the events and the log, e.g. "L2-L6"."""
        return f"{cable_label(self.pairs.first[pair])}-{cable_label(self.pairs.second[pair])}"

    def warm_up(self) -> None:
        """Compile the kernels that run only near an interference, or load them
        from numba's cache, before the first cycle: IETA (every predictor, and
        eq. 6 on an ending), Fig. 3's step 1, the wrapped W and the folded
        lengths, once each on the first pair at the home poses, so that the
        first approach or contact of two cables does not wait for them.
        Changes no state."""
        homes = np.array([p.home for p in self.config.platforms])
        estimates = np.zeros((len(homes), self.ieta.estimate_order + 1, homes.shape[1]))
        estimates[:, 0] = homes
        future = np.repeat(homes[:, None], self.config.model_samples + 1, axis=1)
        one = np.zeros(1, dtype=np.int64)  # the first pair, of the left platform's own cables
        self.ieta.cycle(one, np.zeros(len(self.pairs)), estimates, future, (one, np.ones(1)))
        left = self.config.platforms[0]
        home_matrix = wrench_matrix_at(left.home, left.anchors, left.attachments)
        self.selection.keeps_workspace(0, home_matrix, np.zeros(homes.shape[1]), self.monitor.states)
        wrapped_into(np.ascontiguousarray(left.home, dtype=float), self.attachments[0],  # L1 folded over L2, on a copy
                     self.anchors[:CABLES_PER_PLATFORM], one, one + 1, np.ones(1), self.config.interference.eps_e_m,
                     home_matrix)
        folded_lengths(homes, self.attachments, self.anchors, one, one + 1, np.ones(1), self.config.interference.eps_e_m)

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
            if cable is None or not self.selection.keeps_workspace(cable, matrices[self.platform_of[cable]],
                                                                    wrenches[self.platform_of[cable]], states):
                cable = self.selection.select(int(self.pairs.first[pair]), int(self.pairs.second[pair]), matrices,
                                              wrenches, states, tensions)
            if cable is None:
                kind, fault = "uid", f"unstable interference domain (Fig. 3 case 4): {self.pair_name(pair)}"
                continue
            self.monitor.begin(cycle, pair, cable)
            events.append(Event("begin", self.pair_name(pair), cable_label(cable),
                                np.nan if committed is None else committed.steps_left(cycle)))
        states = self.monitor.states

        n = len(views)
        self.ieta.observe(np.array([v.estimate for v in views]))  # a predictor that learns sees every cycle
        near = obs.near
        if obs.touching:  # the contacts begun this cycle are no longer IETA's
            near = np.array([p for p in near.tolist() if p not in self.monitor.contacts], dtype=np.int64)
        ieta, ends = np.full((n, len(METHODS)), np.nan), np.full(n, np.nan)
        if len(near) or self.monitor.contacts:
            steps, ieta, ends = self.ieta.cycle(near, l_md, np.array([v.estimate for v in views]),
                                                np.array([v.future for v in views]), self._ending())
            if cfg.interference.ieta_enabled:
                soon = steps < cfg.horizon_steps
                confirmed = self._confirmed(cycle, near, steps)[soon]
                events += self._commit(cycle, near[soon], steps[soon], confirmed, np.abs(l_md[near[soon]]), views,
                                       states, tensions)
        else:
            self._predicted = {}
        events += self._lapse(cycle, near, l_md, views, states)
        released = (states == RELEASED).reshape(n, CABLES_PER_PLATFORM)
        held = self.committed.values()
        lower, upper, limited, ramped = self.ramps.bounds(
            np.array([v.previous for v in views]), released, np.array([h.cable for h in held], dtype=np.int64),
            np.array([h.steps_left(cycle) for h in held], dtype=float), self._returning(tensions, states),
            np.array([v.slack for v in views], dtype=float))
        for cable, (start, _) in self.returning.items():  # the bound each returning cable was given: the next cycle's test
            self.returning[cable] = start, float(upper.flat[cable])
        wrapped = tuple(self._wrapped(p, v.pose, v.wrench_matrix) for p, v in enumerate(views))
        return ManagementResult(lower, upper, wrapped, states, released, self._folded(views), ieta, ends, limited,
                                ramped, tuple(events), fault, kind)

    def _folded(self, views) -> np.ndarray:
        """(P, 8) each released cable's length folded over its support at
        the DKP poses (:func:`folded_lengths`, touching at eps_e as W takes
        it; over two supports the longer fold), NaN for the cables not released."""
        out = np.full((len(views), CABLES_PER_PLATFORM), np.nan)
        contacts = list(self.monitor.contacts.values())
        if contacts:
            released = np.array([c.released for c in contacts], dtype=np.int64)
            lengths = folded_lengths(np.array([v.pose for v in views]), self.attachments, self.anchors, released,
                                     np.array([c.support for c in contacts], dtype=np.int64),
                                     np.array([c.side for c in contacts]), self.config.interference.eps_e_m)
            np.fmax.at(out.reshape(-1), released, lengths)  # resting on two supports: the longer fold
        return out

    def _ending(self) -> tuple[np.ndarray, np.ndarray]:
        """The interferences in progress between a platform's own cables, whose
        end IETA predicts: their pairs and the sides of L_md before the contact."""
        contacts = [c for c in self.monitor.contacts.values() if self.pair_platform[c.pair] >= 0]
        if not contacts:
            return _NO_CONTACTS
        return np.array([c.pair for c in contacts], dtype=np.int64), np.array([c.side for c in contacts], float)

    def _confirmed(self, cycle: int, near: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """Per pair of ``near``: does its prediction of ``steps`` confirm the
        last cycle's, the same contact within the commit margin? Then this
        cycle's predictions (the cycle of each contact) replace the last."""
        margin = self.ramps.margin_steps
        contacts = cycle + steps
        last = np.array([self._predicted.get(pair, np.nan) for pair in near.tolist()])
        self._predicted = {pair: at for pair, at in zip(near.tolist(), contacts.tolist()) if np.isfinite(at)}
        return np.abs(contacts - last) <= margin  # NaN on either side: not confirmed

    def _commit(self, cycle: int, pairs: np.ndarray, steps: np.ndarray, confirmed: np.ndarray, distances: np.ndarray,
                views, states: np.ndarray, tensions: np.ndarray) -> list[Event]:
        """Releases committed on this cycle's predictions (below the horizon).
        A pair not yet committed is committed on a ``confirmed`` prediction
        when its predicted contact is nearer than its cable's ramp needs at
        the release ramp rate (the cable chosen by Fig. 3 at the predicted
        pose, its step 1 holding at the measured pose too), plus the margin.
        A committed one takes the renewed prediction, its deadline moved by a
        confirmed one (never beyond the commitment's ``latest``), and keeps its
        cable while releasing it still keeps the workspace at the newly
        predicted pose; else Fig. 3 again, and the first cable returns."""
        events = []
        need, margin = self.ramps.need, self.ramps.margin_steps
        measured = [v.wrench_matrix for v in views]
        for pair, to_contact, sure, distance in zip(pairs.tolist(), steps.tolist(), confirmed.tolist(),
                                                    distances.tolist()):
            held = self.committed.get(pair)
            first, second = int(self.pairs.first[pair]), int(self.pairs.second[pair])
            if held is None and (not sure or to_contact > max(need(tensions[first]), need(tensions[second]))):
                continue  # not yet due, whichever cable Fig. 3 would choose, or unconfirmed: no need to choose it
            predicted = self._predicted_matrices(to_contact, views, self.pair_cables_platforms[pair])
            if held is not None:
                due = min(cycle + to_contact + margin, held.latest) if sure else held.due
                p = self.platform_of[held.cable]
                if self.selection.keeps_workspace(held.cable, predicted[p], views[p].wrench, states):
                    self.committed[pair] = Commitment(held.cable, to_contact, cycle, held.distance, due, held.latest,
                                                      held.start_n)
                    continue
            cable = self.selection.select(first, second, predicted, [v.wrench for v in views], states, tensions,
                                          measured)
            if cable is None:
                continue
            if held is not None:
                if cable != held.cable:
                    self.returning[held.cable] = held.start_n, np.nan
                self.committed[pair] = Commitment(cable, to_contact, cycle, held.distance, due, held.latest,
                                                  float(tensions[cable]))
                events.append(Event("recommit", self.pair_name(pair), cable_label(cable), to_contact))
            elif to_contact <= need(tensions[cable]):
                latest = cycle + max(self.config.horizon_steps + margin, need(tensions[cable]))
                self.committed[pair] = Commitment(cable, to_contact, cycle, distance, cycle + to_contact + margin, latest,
                                                  float(tensions[cable]))
                self.returning.pop(cable, None)
                events.append(Event("commit", self.pair_name(pair), cable_label(cable), to_contact))
        return events

    def _lapse(self, cycle: int, near: np.ndarray, l_md: np.ndarray, views, states: np.ndarray) -> list[Event]:
        """Commitments that lapse untouched (the module's step 4): Fig. 3's
        step 1 failing at the measured pose, the contact overdue, or the pair
        clearly separated (beyond eps_r, or ``release_lapse_m`` farther apart
        than at the commit). Each lapsed cable ramps back; the event's steps
        are those left to the contact last predicted (negative: overdue)."""
        events = []
        still_near = set(near.tolist())
        lapse = self.config.interference.release_lapse_m
        for pair, held in list(self.committed.items()):
            p = self.platform_of[held.cable]
            if (pair not in still_near or abs(l_md[pair]) > held.distance + lapse or cycle > held.due
                    or not self.selection.keeps_workspace(held.cable, views[p].wrench_matrix, views[p].wrench, states)):
                del self.committed[pair]
                self.returning[held.cable] = held.start_n, np.nan
                events.append(Event("lapse", self.pair_name(pair), cable_label(held.cable), held.steps_left(cycle)))
        return events

    def _returning(self, tensions: np.ndarray, states: np.ndarray) -> np.ndarray:
        """The cables still ramping back (stacked indices): done are those
        committed again or released, those back at their setpoint of the
        commit, and those whose last setpoint the OTD left below the bound it
        was given (no longer held back)."""
        committed = {h.cable for h in self.committed.values()}
        for cable, (start, bound) in list(self.returning.items()):
            if (cable in committed or states[cable] == RELEASED or tensions[cable] >= start - _UNBOUND_N
                    or tensions[cable] < bound - _UNBOUND_N):
                del self.returning[cable]
        return np.array(list(self.returning), dtype=np.int64)

    def _predicted_matrices(self, steps: float, views, platforms: tuple[int, ...]) -> list[np.ndarray | None]:
        """The wrench matrices of ``platforms`` (the others None: Fig. 3 looks
        only at the pair's) at the poses the chosen predictor predicts
        ``steps`` ahead, where Fig. 3 judges a release."""
        matrices: list[np.ndarray | None] = [None] * len(views)
        for p in platforms:
            v, platform = views[p], self.config.platforms[p]
            pose = self.ieta.chosen.pose(v.estimate, v.future, steps)
            matrices[p] = wrench_matrix_at(pose, platform.anchors, platform.attachments)
        return matrices

    def _wrapped(self, platform: int, pose: np.ndarray, wrench_matrix: np.ndarray) -> np.ndarray:
        """W at ``pose`` with each of the platform's released cables in contact
        pulling along its real direction (:func:`~cdli_hil.kinematics.wrap.wrapped_into`;
        the contact at eps_e between axes): ``wrench_matrix`` itself where none is."""
        if self._wraps[0] != self.monitor.version:
            self._wraps = (self.monitor.version, [self._platform_contacts(p) for p in range(len(self.config.platforms))])
        contacts = self._wraps[1][platform]
        if contacts is None:
            return wrench_matrix
        w = np.array(wrench_matrix, dtype=float)
        wrapped_into(np.ascontiguousarray(pose, dtype=float), self.attachments[platform],
                     self.anchors[platform * CABLES_PER_PLATFORM:(platform + 1) * CABLES_PER_PLATFORM], *contacts,
                     self.config.interference.eps_e_m, w)
        return w

    def _platform_contacts(self, platform: int):
        """The arguments of :func:`~cdli_hil.kinematics.wrap.wrapped_into` for
        ``platform``'s contacts between its own cables, None for none: released
        and support cables (the platform's indices) and the sides."""
        contacts = [c for c in self.monitor.contacts.values()
                    if self.platform_of[c.released] == platform == self.platform_of[c.support]]
        if not contacts:
            return None
        return (np.array([c.released % CABLES_PER_PLATFORM for c in contacts], dtype=np.int64),
                np.array([c.support % CABLES_PER_PLATFORM for c in contacts], dtype=np.int64),
                np.array([c.side for c in contacts], dtype=float))

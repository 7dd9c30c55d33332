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
   (:meth:`~cdli_hil.interference.ramps.ReleaseRamps.need`): from then on the
   cable's setpoint decreases monotonically to the minimum tension, reached a
   margin before the contact predicted anew each cycle, and the cable is
   released at the contact. A commitment lapses only when the pair clearly
   separates (``release_lapse_m`` beyond its distance at the commit, or beyond
   eps_r);
5. the OTD bounds of the cycle (:mod:`~cdli_hil.interference.ramps`): the step
   limit, the committed ramps, the released cables at the minimum;
6. W of each platform as its OTD uses it: each released cable in contact along
   its real direction, to its interference point
   (:func:`~cdli_hil.kinematics.wrap.wrapped_into`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import CABLES_PER_PLATFORM, Config, cable_label
from ..kinematics.geometry import wrench_matrix_at
from ..kinematics.wrap import wrapped_into
from .distances import RELEASED, InterferenceMonitor, pair_check
from .predictors import METHODS, Cables, IetaStage
from .ramps import ReleaseRamps
from .selection import ReleaseSelection

__all__ = ["METHODS", "Commitment", "Event", "InterferenceManager", "ManagementResult", "PlatformView"]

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
    """What the interference management gives one cycle: the OTD bounds and W
    of each platform, the cable states S (Fig. 7), the IETA predictions logged,
    the events, and a fault (UID, or an a-posteriori crossing of eq. 3) that
    asks for the safe state."""

    lower: np.ndarray  # (2, 8) OTD bounds of this cycle
    upper: np.ndarray  # with the ramps of committed releases
    wrapped: tuple[np.ndarray, ...]  # per platform (6, 8): W at the DKP pose, released cables along their real direction
    states: np.ndarray  # (16,) S per cable
    released: np.ndarray  # (2, 8) bool: the cables released (the next cycle's DKP leaves them out)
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


class InterferenceManager:
    """Cable interference management of both platforms, once per cycle
    (sections III-IV; Fig. 1's interference, WCW and IETA stages): see the
    module's steps 1-6.

    Owns the 120 cable pairs, the :class:`InterferenceMonitor` (contacts in
    progress and the cable states S, eqs 1-5) and the releases committed on
    IETA predictions (``committed``); IETA is ``ieta``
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
        self._wraps = (-1, [])  # the contacts' arguments of wrapped_into, per platform, at a monitor version

    def pair_name(self, pair: int) -> str:
        """The name of pair index ``pair`` in the events and the log, e.g. "L2-L6"."""
        return f"{cable_label(self.pairs.first[pair])}-{cable_label(self.pairs.second[pair])}"

    def warm_up(self) -> None:
        """Compile the kernels that run only near an interference, or load them
        from numba's cache, before the first cycle: IETA (every predictor, and
        eq. 6 on an ending), Fig. 3's step 1 and the wrapped W, once each on the
        first pair at the home poses, so that the first approach or contact of
        two cables does not wait for them. Changes no state."""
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
        near = obs.near
        if obs.touching:  # the contacts begun this cycle are no longer IETA's
            near = np.array([p for p in near.tolist() if p not in self.monitor.contacts], dtype=np.int64)
        ieta, ends = np.full((n, len(METHODS)), np.nan), np.full(n, np.nan)
        if len(near) or self.monitor.contacts:
            steps, ieta, ends = self.ieta.cycle(near, l_md, np.array([v.estimate for v in views]),
                                                np.array([v.future for v in views]), self._ending())
            if cfg.interference.ieta_enabled:
                soon = steps < cfg.horizon_steps
                events += self._commit(cycle, near[soon], steps[soon], np.abs(l_md[near[soon]]), views, states,
                                       tensions)
        events += self._lapse(near, l_md)
        released = (states == RELEASED).reshape(n, CABLES_PER_PLATFORM)
        held = self.committed.values()
        lower, upper, limited, ramped = self.ramps.bounds(
            np.array([v.previous for v in views]), released, np.array([h.cable for h in held], dtype=np.int64),
            np.array([h.steps_left(cycle) for h in held], dtype=float), np.array([v.slack for v in views], dtype=float))
        wrapped = tuple(self._wrapped(p, v.pose, v.wrench_matrix) for p, v in enumerate(views))
        return ManagementResult(lower, upper, wrapped, states, released, ieta, ends, limited, ramped, tuple(events),
                                fault, kind)

    def _ending(self) -> tuple[np.ndarray, np.ndarray]:
        """The interferences in progress between a platform's own cables, whose
        end IETA predicts: their pairs and the sides of L_md before the contact."""
        contacts = [c for c in self.monitor.contacts.values() if self.pair_platform[c.pair] >= 0]
        if not contacts:
            return _NO_CONTACTS
        return np.array([c.pair for c in contacts], dtype=np.int64), np.array([c.side for c in contacts], float)

    def _commit(self, cycle: int, pairs: np.ndarray, steps: np.ndarray, distances: np.ndarray, views,
                states: np.ndarray, tensions: np.ndarray) -> list[Event]:
        """Releases committed on this cycle's predictions (below the horizon).
        A pair not yet committed is committed when its predicted contact is
        nearer than its cable's ramp needs at the release ramp rate (the cable
        chosen by Fig. 3 at the predicted pose), plus the margin. A committed one takes the
        renewed prediction and keeps its cable while releasing it still keeps
        the workspace at the newly predicted pose; else Fig. 3 again."""
        events = []
        need = self.ramps.need
        for pair, to_contact, distance in zip(pairs.tolist(), steps.tolist(), distances.tolist()):
            held = self.committed.get(pair)
            first, second = int(self.pairs.first[pair]), int(self.pairs.second[pair])
            if held is None and to_contact > max(need(tensions[first]), need(tensions[second])):
                continue  # not yet due, whichever cable Fig. 3 would choose: no need to choose it
            predicted = self._predicted_matrices(to_contact, views, self.pair_cables_platforms[pair])
            if held is not None:
                p = self.platform_of[held.cable]
                if self.selection.keeps_workspace(held.cable, predicted[p], views[p].wrench, states):
                    self.committed[pair] = Commitment(held.cable, to_contact, cycle, held.distance)
                    continue
            cable = self.selection.select(first, second, predicted, [v.wrench for v in views], states, tensions)
            if cable is None:
                continue
            if held is not None:
                self.committed[pair] = Commitment(cable, to_contact, cycle, held.distance)
                events.append(Event("recommit", self.pair_name(pair), cable_label(cable), to_contact))
            elif to_contact <= need(tensions[cable]):
                self.committed[pair] = Commitment(cable, to_contact, cycle, distance)
                events.append(Event("commit", self.pair_name(pair), cable_label(cable), to_contact))
        return events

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

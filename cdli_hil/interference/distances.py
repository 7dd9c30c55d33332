"""Minimal distance between cables (the paper's eqs 1, 2 and conditions 4, 5).

Cables are straight segments from a frame anchor P_m to a platform point P_pf.
The common perpendicular of two cables meets cable i at P_ci = P_mi + L_ci n_ci;
L_md is its signed length along n_md = unit(n_c2 x n_c1), so its sign tells on
which side of each other the cables pass and flips when they cross (eq. 3).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations, product

import numpy as np
from numba import njit

from ..kinematics.geometry import rodrigues_into
from ..kinematics.wrap import cable_gap

__all__ = [
    "CablePairs", "Contact", "FREE", "InterferenceMonitor", "Observation", "RELEASED", "SUPPORT",
    "common_perpendicular", "inside_segments", "pair_check", "pair_distances",
    "pair_distances_into",
]


def common_perpendicular(
    pm1: np.ndarray, pf1: np.ndarray, pm2: np.ndarray, pf2: np.ndarray
) -> tuple[float, float, float]:
    """Solve eq. (2) for ``(L_c1, L_c2, L_md)`` so that
    ``pm1 + L_c1 n_c1 + L_md n_md == pm2 + L_c2 n_c2``.

    For parallel cables the perpendicular is not unique: the one through pm1 is
    returned (L_c1 = 0) with L_md >= 0.
    """
    l_c1, l_c2, l_md = pair_distances(
        np.asarray(pm1, float)[None], np.asarray(pf1, float)[None],
        np.asarray(pm2, float)[None], np.asarray(pf2, float)[None],
    )
    return float(l_c1[0]), float(l_c2[0]), float(l_md[0])


def pair_distances(
    pm1: np.ndarray, pf1: np.ndarray, pm2: np.ndarray, pf2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eqs (1)-(2) over P cable pairs; inputs are (P, 3) arrays."""
    pm1, pf1, pm2, pf2 = (np.ascontiguousarray(a, dtype=float) for a in (pm1, pf1, pm2, pf2))
    out = np.empty((3, len(pm1)))
    pair_distances_into(pm1, pf1, pm2, pf2, out)
    return out[0], out[1], out[2]


@njit(cache=True)
def pair_distances_into(pm1, pf1, pm2, pf2, out):
    """:func:`pair_distances` as one compiled loop over the pairs (a cycle
    checks 120 of them): ``out`` rows L_c1, L_c2, L_md, by the common
    perpendicular :func:`~cdli_hil.kinematics.wrap.cable_gap` on each pair's
    anchors and unit directions (pair p's cables rows p and k + p)."""
    k = len(pm1)
    anchors, directions = np.empty((2 * k, 3)), np.empty((2 * k, 3))
    for p in range(k):
        _cable_into(pm1[p], pf1[p], p, anchors, directions)
        _cable_into(pm2[p], pf2[p], k + p, anchors, directions)
    for p in range(k):
        out[0, p], out[1, p], out[2, p] = cable_gap(anchors, directions, p, k + p)


@njit(cache=True)
def _cable_into(pm, pf, row, anchors, directions):
    """The cable from ``pm`` to ``pf``: its anchor and unit direction n_c into ``row``."""
    a0, a1, a2 = pf[0] - pm[0], pf[1] - pm[1], pf[2] - pm[2]
    norm = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    anchors[row, 0], anchors[row, 1], anchors[row, 2] = pm[0], pm[1], pm[2]
    directions[row, 0], directions[row, 1], directions[row, 2] = a0 / norm, a1 / norm, a2 / norm


def pair_check(poses: np.ndarray, attachments: np.ndarray, anchors: np.ndarray, first: np.ndarray,
               second: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cycle's check of the pairs (``first``, ``second``) of the stacked
    cables of P platforms at ``poses`` (P, 6), with ``attachments`` (P, m, 3)
    and ``anchors`` (P m, 3): L_md (eq. 2) and condition (4), both feet of the
    perpendicular on the cables, in one compiled pass."""
    l_md, inside = np.empty(len(first)), np.empty(len(first), dtype=np.bool_)
    pair_check_into(np.ascontiguousarray(poses, dtype=float), attachments, anchors, first, second, l_md, inside)
    return l_md, inside


@njit(cache=True)
def pair_check_into(poses, attachments, anchors, first, second, l_md, inside):
    points, directions, lengths = np.empty((len(anchors), 3)), np.empty((len(anchors), 3)), np.empty(len(anchors))
    cables_into(poses, attachments, anchors, np.ones(len(anchors), np.bool_), points, directions, lengths)
    pairs_into(anchors, directions, lengths, first, second, l_md, inside)


@njit(cache=True)
def cables_into(poses, attachments, anchors, needed, points, directions, lengths):
    """The ``needed`` stacked cables of P platforms at ``poses``: attachment
    points, unit directions from the anchors and lengths, into the given
    arrays (each cable's once, for all its pairs; the others left as they are)."""
    m = attachments.shape[1]
    rot = np.empty((3, 3))
    for p in range(len(poses)):
        if not needed[p * m:(p + 1) * m].any():
            continue
        rodrigues_into(poses[p, 3], poses[p, 4], poses[p, 5], rot)
        for i in range(m):
            c = p * m + i
            if not needed[c]:
                continue
            for a in range(3):
                points[c, a] = poses[p, a] + rot[a, 0] * attachments[p, i, 0] + rot[a, 1] * attachments[p, i, 1] \
                    + rot[a, 2] * attachments[p, i, 2]
            v0, v1, v2 = points[c, 0] - anchors[c, 0], points[c, 1] - anchors[c, 1], points[c, 2] - anchors[c, 2]
            lengths[c] = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
            directions[c, 0], directions[c, 1], directions[c, 2] = v0 / lengths[c], v1 / lengths[c], v2 / lengths[c]


@njit(cache=True)
def pairs_into(anchors, directions, lengths, first, second, l_md, inside):
    """L_md (eq. 2) and condition (4) of the pairs (``first``, ``second``) of
    the cables of :func:`cables_into`: the common perpendicular
    (:func:`~cdli_hil.kinematics.wrap.cable_gap`) on each cable's direction,
    indexed, without array views."""
    for q in range(len(first)):
        i, j = first[q], second[q]
        l_c1, l_c2, l_md[q] = cable_gap(anchors, directions, i, j)
        inside[q] = 0.0 < l_c1 < lengths[i] and 0.0 < l_c2 < lengths[j]


@dataclass(frozen=True)
class CablePairs:
    """Index pairs into a stacked list of cables (both platforms, 16 cables).

    ``within`` holds 28 pairs per platform, ``across`` the 64 pairs between the
    two platforms; pairs that share an anchor are left out, because their
    minimal distance is identically zero (attachment points are distinct by
    construction of the platforms).
    """

    first: np.ndarray
    second: np.ndarray
    across: np.ndarray  # bool per pair

    @classmethod
    def build(cls, anchors: np.ndarray, platform_of: np.ndarray) -> CablePairs:
        """``anchors`` (n, 3) for n stacked cables, ``platform_of`` (n,) int."""
        first, second, across = [], [], []
        groups = [np.flatnonzero(platform_of == p) for p in np.unique(platform_of)]
        candidates = [pair for g in groups for pair in combinations(g, 2)]
        for g1, g2 in combinations(groups, 2):
            candidates.extend(product(g1, g2))
        for i, j in candidates:
            if np.allclose(anchors[i], anchors[j]):
                continue
            first.append(i)
            second.append(j)
            across.append(platform_of[i] != platform_of[j])
        return cls(np.array(first), np.array(second), np.array(across, bool))

    def __len__(self) -> int:
        return len(self.first)


def inside_segments(l_c1: np.ndarray, l_c2: np.ndarray, len1: np.ndarray, len2: np.ndarray) -> np.ndarray:
    """Condition (4): both feet of the perpendicular lie on the cables."""
    return (l_c1 > 0.0) & (l_c1 < len1) & (l_c2 > 0.0) & (l_c2 < len2)


FREE, RELEASED, SUPPORT = 0, 1, 2  # the cable states S of the paper's Fig. 7


@dataclass(frozen=True)
class Contact:
    """An interference in progress: ``released`` slides on ``support``."""

    pair: int
    released: int
    support: int
    begin_cycle: int
    side: float  # sign of L_md before the cables touched


@dataclass(frozen=True)
class Observation:
    """What one cycle's distances mean for the interferences.

    ``touching``: pairs that came within eps_e on their segments (eqs 4, 5) and
    are not yet an interference: each needs a cable selected and :meth:`begin`.
    ``ended``: contacts whose cables separated again on their original side or
    whose meeting point left a segment. ``a_posteriori``: pairs whose L_md
    changed sign since the last cycle without a release (eq. 3), a safety fault.
    ``uid``: new contacts between two released or two support cables (UID).
    ``near``: pairs closer than eps_r on their segments and not in an
    interference (before this cycle's new ones begin): IETA's candidates.
    """

    touching: tuple[int, ...]
    ended: tuple[Contact, ...]
    a_posteriori: tuple[int, ...]
    uid: tuple[int, ...]
    near: np.ndarray


class InterferenceMonitor:
    """Tracks L_md of every pair from cycle to cycle and the contacts in progress;
    the cable states S are derived from the contacts."""

    def __init__(self, pairs: CablePairs, cables: int, eps_e: float, eps_r: float):
        self.pairs = pairs
        self.cables = cables
        self.eps_e = eps_e
        self.eps_r = eps_r
        self.contacts: dict[int, Contact] = {}
        self.version = 0  # counts the changes of ``contacts``: what depends on them is derived anew
        self._states = np.full(cables, FREE)
        self._in_contact = np.zeros(0, dtype=np.int64)  # the pairs of ``contacts``, derived with the states
        self._previous = np.full(len(pairs), np.nan)  # L_md of the last cycle; NaN before the first: no crossing

    @property
    def states(self) -> np.ndarray:
        """S per cable: 0 free, 1 released, 2 support (released wins if both).
        Derived when the contacts change, shared until they change again: read only."""
        return self._states

    def _changed(self) -> None:
        s = np.full(self.cables, FREE)
        for c in self.contacts.values():
            s[c.support] = SUPPORT
        for c in self.contacts.values():
            s[c.released] = RELEASED
        self._states = s
        self._in_contact = np.array(list(self.contacts), dtype=np.int64)
        self.version += 1

    def observe(self, l_md: np.ndarray, inside: np.ndarray) -> Observation:
        ended = []
        for pair, contact in list(self.contacts.items()):
            if not inside[pair] or contact.side * l_md[pair] > self.eps_e:
                ended.append(self.contacts.pop(pair))
        if ended:
            self._changed()
        crossed, touching, near = _classify(l_md, inside, self._previous, self._in_contact,
                                            self.eps_e, self.eps_r)
        touching = touching.tolist()
        uid = []
        if touching:
            states = self.states
            uid = [p for p in touching if states[self.pairs.first[p]] == states[self.pairs.second[p]] != FREE]
        return Observation(tuple(p for p in touching if p not in uid), tuple(ended), tuple(crossed.tolist()), tuple(uid),
                           near)

    def begin(self, cycle: int, pair: int, released: int) -> Contact:
        """Start an interference on ``pair`` (just observed touching) with
        ``released`` sliding on the other cable."""
        first, second = int(self.pairs.first[pair]), int(self.pairs.second[pair])
        if released not in (first, second):
            raise ValueError(f"cable {released} is not in pair {pair} ({first}, {second})")
        side = float(np.sign(self._previous[pair])) or 1.0
        contact = Contact(pair, released, second if released == first else first, cycle, side)
        self.contacts[pair] = contact
        self._changed()
        return contact


@njit(cache=True)
def _classify(l_md, inside, previous, in_contact, eps_e, eps_r):
    """Among the pairs inside their segments and not in an interference
    (``in_contact``): those whose L_md changed sign since ``previous`` (eq. 3),
    those within eps_e that did not (eq. 5), and those within eps_r. Then
    ``previous`` becomes ``l_md``."""
    n = len(l_md)
    excluded = ~inside
    excluded[in_contact] = True
    crossed, touching, near = np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int64)
    n_crossed = n_touching = n_near = 0
    for p in range(n):
        if not excluded[p]:
            if previous[p] * l_md[p] <= 0.0:
                crossed[n_crossed] = p
                n_crossed += 1
            elif abs(l_md[p]) <= eps_e:
                touching[n_touching] = p
                n_touching += 1
            if abs(l_md[p]) < eps_r:
                near[n_near] = p
                n_near += 1
        previous[p] = l_md[p]
    return crossed[:n_crossed], touching[:n_touching], near[:n_near]

"""Selection of the cable to release (the paper's Fig. 3, steps 1-5, cases 1-4).

Step 1 tests, for each candidate, whether the platform stays in its workspace at
the pose predicted for the interference (eq. 14) with that cable released; the
caller supplies that verdict. Step 2 sorts the outcome into four cases:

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

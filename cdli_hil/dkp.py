"""Kept where users import it from: see :mod:`cdli_hil.kinematics.dkp`."""

from .kinematics.dkp import *  # noqa: F401,F403
from .kinematics.dkp import __all__  # noqa: F401

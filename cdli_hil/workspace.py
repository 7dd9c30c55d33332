"""Kept where users import it from: see :mod:`cdli_hil.kinematics.workspace`."""

from .kinematics.workspace import *  # noqa: F401,F403
from .kinematics.workspace import __all__  # noqa: F401

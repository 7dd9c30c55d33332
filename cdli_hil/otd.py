"""Kept where users import it from: see :mod:`cdli_hil.control.otd`."""

from .control.otd import *  # noqa: F401,F403
from .control.otd import __all__  # noqa: F401

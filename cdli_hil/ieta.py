"""Kept where users import it from: see :mod:`cdli_hil.interference.ieta`."""

from .interference.ieta import *  # noqa: F401,F403
from .interference.ieta import __all__  # noqa: F401

"""Kinematics of one platform: cable geometry and the wrench matrix (``geometry``),
the direct kinematic problem (``dkp``), the wrench-closure workspace (``workspace``).

``cdli_hil.kinematics`` itself offers the geometry, as it did as a module.
"""

from .geometry import *  # noqa: F401,F403
from .geometry import __all__  # noqa: F401

"""Cable-cable interference: distances and the monitor of cable states
(``distances``, eqs 1-5), IETA (``ieta``, eqs 6-11, and its predictors in the cycle,
``predictors``), the cable selection of Fig. 3 (``selection``), the OTD bounds with
the release ramps (``ramps``) and one cycle of interference management (``manager``).

``cdli_hil.interference`` itself offers the distances, as it did as a module.
"""

from .distances import *  # noqa: F401,F403
from .distances import __all__  # noqa: F401

"""``python -m cdli_hil.cli``: the ``cdli-hil`` command."""

import sys

from . import main

sys.exit(main())

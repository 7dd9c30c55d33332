"""``python -m cdli_hil``: the ``cdli-hil`` command."""

import sys

from .cli import main

sys.exit(main())

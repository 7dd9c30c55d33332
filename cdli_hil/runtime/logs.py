"""The stack's own log records (loggers ``cdli_hil`` and ``firmware_sim``) on
stderr, as the programs' other lines: ``cdli-hil: warning: ...`` always, and with
``-v`` (INFO) or ``-vv`` (DEBUG) the progress messages, each naming its logger.
"""

from __future__ import annotations

import logging
import sys

LOGGERS = ("cdli_hil", "firmware_sim")
LEVELS = (logging.WARNING, logging.INFO, logging.DEBUG)  # by the number of -v


class _Stderr(logging.StreamHandler):
    """stderr as it is at each record, as logging's own last resort writes to
    (a redirection since, a test's capture), not the one at set-up."""

    def __init__(self):
        logging.Handler.__init__(self)

    @property
    def stream(self):
        return sys.stderr


class _Lines(logging.Formatter):
    """One line a record, never a traceback (a record's exception is named in its message)."""

    def __init__(self, prog: str):
        super().__init__()
        self.prog = prog

    def format(self, record: logging.LogRecord) -> str:
        if record.levelno >= logging.WARNING:
            return f"{self.prog}: {record.levelname.lower()}: {record.getMessage()}"
        return f"{self.prog}: {record.name}: {record.getMessage()}"


def log_to_stderr(prog: str, verbosity: int = 0) -> None:
    """Send the stack's records at the level ``verbosity`` (the count of -v)
    asks for to stderr. Called again (a second command in one process, the
    tests), it replaces the handler it added before."""
    for name in LOGGERS:
        logger = logging.getLogger(name)
        for old in [h for h in logger.handlers if isinstance(h.formatter, _Lines)]:
            logger.removeHandler(old)
        handler = _Stderr()
        handler.setFormatter(_Lines(prog))
        logger.addHandler(handler)
        logger.setLevel(LEVELS[min(verbosity, len(LEVELS) - 1)])

"""The exit codes of every ``cdli-hil`` command, defined once.

Scripts around the rig branch on them (a safe stop is not an error, a replay's
divergence is neither), so each number means one outcome on every command.
It lives below the command line because the trial and the replay, not only
the ``cli`` modules, decide which one a run ends with.
"""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    OK = 0
    ERROR = 1  # a bad command line, config, DBC, bus, file or log; a check that found a fault
    SAFE_STATE = 2  # the rig went to its safe state, is latched in it, or a reset was refused
    DIVERGED = 3  # replay: the controller sent other frames than the recorded one
    INTERRUPTED = 130  # 128 + SIGINT, the shell's convention
    TERMINATED = 143  # 128 + SIGTERM

"""``cdli-hil config``: the configuration as the stack reads it, every key with
its value and the file that set it (through ``include``), defaults marked."""

from __future__ import annotations

import json

import numpy as np

from ..config import resolved_keys
from .common import ExitCode, add_config

ALIGN_WITHIN = 60  # the files line up in a column after values up to this long (the geometry's arrays run past it)


def add_parser(sub):
    p = sub.add_parser("config", help="every key of the configuration as read, and the file that set it",
                       epilog=f"exit status: {ExitCode.OK:d} a valid configuration, {ExitCode.ERROR:d} not "
                              "(the one line names the file and the key)")
    add_config(p)
    return p


def _toml(value) -> str:
    """A validated value as a TOML value: JSON's numbers, booleans, strings and
    arrays read the same in TOML."""
    return json.dumps(value.tolist() if isinstance(value, np.ndarray) else value)


def handle(args) -> ExitCode:
    config, source, keys = resolved_keys(args.config)
    lines = [(f"{k.key} = {_toml(k.value)}", ("default" if k.origin is None else str(k.origin))
              + (f" ({k.note})" if k.note else "")) for k in keys]
    width = max(len(text) for text, _ in lines if len(text) <= ALIGN_WITHIN)
    print(f"# {config.path}" + "".join(f", including {f}" for f in source.files[1:]))
    for text, where in lines:
        print(f"{text:<{width}}  # {where}")
    return ExitCode.OK

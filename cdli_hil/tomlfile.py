"""Reading and checking a TOML file, for every file the stack reads: the
configuration (``config.py``), the fault scenarios and the campaign specs.

Every failure is one :class:`ConfigError`, ``file: [key] reason``: a file that
is missing, a directory, not UTF-8 or not TOML (key ``-``), an unknown key, a
value of the wrong kind or out of its range. The one reader and the one set of
checks, so each file's errors read alike and none escapes as a traceback.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


class ConfigError(ValueError):
    """A configuration problem: ``file: [key] reason``."""

    def __init__(self, path: Path | str, key: str, reason: str):
        super().__init__(f"{path}: [{key}] {reason}")
        self.path, self.key, self.reason = str(path), key, reason


def read_toml(path: Path, what: str = "config file", missing: str = "file not found") -> dict[str, Any]:
    """The file's TOML; every way it cannot be read is one ConfigError
    (``what`` the file is, ``missing`` the reason when there is none)."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(path, "-", missing) from None
    except IsADirectoryError:
        raise ConfigError(path, "-", f"is a directory, not a {what}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(path, "-", f"not UTF-8 text (byte {exc.start}): not a TOML file") from None
    except OSError as exc:
        raise ConfigError(path, "-", f"cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "-", f"malformed TOML: {exc}") from None


@dataclass(frozen=True)
class Key:
    """What one key may hold: its kind (``number``, ``integer``, ``flag``,
    ``name`` (a non-empty string), ``text`` (any string), ``choice``,
    ``array``), its range (``low`` inclusive, or exclusive with ``above``),
    shape or choices, and a default (None: required)."""

    kind: str
    low: float | None = None
    high: float | None = None
    above: bool = False
    shape: tuple[int, ...] = ()
    choices: tuple[str, ...] = ()
    default: Any = None
    optional: bool = False  # absent: the default
    unit: str = ""

    def allowed(self) -> str:
        """The range in words, as the error messages quote it."""
        def num(x: float) -> str:
            return str(int(x)) if float(x).is_integer() else f"{x:g}"

        unit = f" {self.unit}" if self.unit else ""
        if self.low is not None and self.high is not None and not self.above:
            return f"within {num(self.low)}..{num(self.high)}{unit}"
        parts = [f"{'>' if self.above else '>='} {num(self.low)}{unit}"] if self.low is not None else []
        parts += [f"<= {num(self.high)}{unit}"] if self.high is not None else []
        return " and ".join(parts)


def check(path: Path, key: str, spec: Key, value: Any) -> Any:
    """``value`` of the dotted ``key`` (None: absent) checked against ``spec``:
    a float, int, bool, str or array; raises :class:`ConfigError`."""
    def error(reason: str) -> ConfigError:
        return ConfigError(path, key, reason)

    if value is None:
        if not spec.optional:
            raise error("missing")
        return spec.default
    if spec.kind == "flag":
        if not isinstance(value, bool):
            raise error(f"must be true or false, got {value!r}")
        return value
    if spec.kind == "name":
        if not isinstance(value, str) or not value:
            raise error(f"must be a name in quotes, got {value!r}")
        return value
    if spec.kind == "text":
        if not isinstance(value, str):
            raise error(f"must be a string in quotes, got {value!r}")
        return value
    if spec.kind == "choice":
        if value not in spec.choices:
            raise error(f"must be one of {', '.join(spec.choices)}, got {value!r}")
        return value
    if spec.kind == "array":
        return _array(value, spec.shape, error)
    if isinstance(value, bool) or not isinstance(value, int if spec.kind == "integer" else (int, float)):
        raise error(f"must be {'an integer' if spec.kind == 'integer' else 'a number'}, got {value!r}")
    if isinstance(value, float) and not np.isfinite(value):
        raise error(", ".join(["must be finite", *filter(None, [spec.allowed()])]) + f", got {value}")
    if (spec.low is not None and (value <= spec.low if spec.above else value < spec.low)) or \
            (spec.high is not None and value > spec.high):
        raise error(f"must be {spec.allowed()}, got {value}")
    return value if spec.kind == "integer" else float(value)


def _array(value: Any, shape: tuple[int, ...], error: Callable[[str], ConfigError]) -> np.ndarray:
    def numbers(v) -> bool:
        if isinstance(v, list):
            return all(map(numbers, v))
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    if not isinstance(value, list) or not numbers(value):
        raise error(f"must be an array of numbers of shape {shape}")
    try:
        arr = np.array(value, dtype=float)
    except ValueError:  # rows of different lengths
        raise error(f"must have shape {shape}, got rows of different lengths") from None
    if arr.shape != shape:
        raise error(f"must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise error("must be finite")
    return arr


def check_keys(path: Path, table: dict[str, Any], known: Iterable[str], prefix: str = "") -> None:
    """Every key of ``table`` (the one at dotted ``prefix``) is one of ``known``;
    else a ConfigError naming the first that is not."""
    known = tuple(known)
    for key, value in table.items():
        if key not in known:
            kind = "table" if isinstance(value, dict) else "key"
            raise ConfigError(path, f"{prefix}{key}", f"unknown {kind} (known here: {', '.join(known)})")

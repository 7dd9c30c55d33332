"""Fixtures shared by the test modules: the default configuration, its left
platform, its codec, and copies of the configuration file with some keys changed.

Every test has its own state folder (``state_dir``: where the rigs' latches are kept).
The configuration and the codec are built once per session. The config
dataclasses are frozen but hold numpy arrays, which are not: the session ends
by checking that no test wrote into the shared configuration.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from cdli_hil.config import DEFAULT_CONFIG, Config, PlatformConfig, load_config
from cdli_hil.drivers.codec import FrameCodec
from cdli_hil.safety.latch import STATE_DIR_ENV


def _assert_same(a, b, where: str = "config") -> None:
    if dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            _assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, tuple):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{where}[{i}]")
    else:
        np.testing.assert_array_equal(a, b, err_msg=f"a test changed the shared {where} in place")


@pytest.fixture(autouse=True)
def state_dir(tmp_path_factory, monkeypatch) -> Path:
    """Each test's own state folder (the rigs' latches), its subprocesses' too:
    a test's trip never latches the user's rig, nor another test's."""
    path = tmp_path_factory.mktemp("state")
    monkeypatch.setenv(STATE_DIR_ENV, str(path))
    return path


@pytest.fixture(scope="session")
def config() -> Config:
    """The default configuration (``config/cdli.toml``)."""
    shared = load_config()
    yield shared
    _assert_same(shared, load_config())


@pytest.fixture(scope="session")
def left(config: Config) -> PlatformConfig:
    """The default configuration's left platform (cables L1-L8)."""
    return config.platforms[0]


@pytest.fixture(scope="session")
def codec(config: Config) -> FrameCodec:
    """The codec of the default configuration's DBC."""
    return FrameCodec(config.dbc_path)


@pytest.fixture
def config_file(tmp_path: Path) -> Callable[..., Path]:
    """``config_file(key=value, ...)`` writes the default configuration file to
    ``tmp_path`` with each ``key = ...`` line of the controller's tables (the key
    must occur once there, or be given as ``table.key``; the simulator's
    ``[simulator.*]`` are not the controller's) set to ``value``, the DBC referenced where it is, and returns
    the new file's path."""

    def write(**replacements: str) -> Path:
        text = DEFAULT_CONFIG.read_text().replace('dbc = "cdli.dbc"', f'dbc = "{DEFAULT_CONFIG.parent / "cdli.dbc"}"')
        # Split at every table header: the simulator's tables keep their keys, and a
        # key given as "table.key" is set in that table only.
        parts = re.split(r"^(?=\[)", text, flags=re.M)
        for dotted, value in replacements.items():
            table, _, key = dotted.rpartition(".")
            n = 0
            for i, part in enumerate(parts):
                if not part.startswith("[simulator") and (not table or part.startswith(f"[{table}]")):
                    parts[i], found = re.subn(rf"^{key} = .*$", f"{key} = {value}", part, flags=re.M)
                    n += found
            assert n == 1, f"{dotted} occurs {n} times in {DEFAULT_CONFIG}'s controller tables"
        text = "".join(parts)
        path = tmp_path / "cdli.toml"
        path.write_text(text)
        return path

    return write

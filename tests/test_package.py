"""The package as pip installs it from a wheel (not this checkout): the default
configuration, the DBCs, the scenarios and the campaign specs come with it, so
``cdli-hil simulate`` runs from any directory; the extras are declared.

The wheel is installed with ``--no-deps`` into a venv that sees this
interpreter's site-packages, so nothing is downloaded for its dependencies;
the package itself comes from the wheel (checked by where it is imported from).
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import zipfile
from email.parser import Parser
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
NOT_SOURCES = shutil.ignore_patterns(".git", ".cache", "runs", "build", "*.egg-info", "__pycache__", ".pytest_cache",
                                     ".hypothesis")


def _without_build_isolation() -> list[str]:
    """pip's flag to build with this interpreter's setuptools, where it can make
    a wheel itself (setuptools >= 70.1, or with the wheel package): nothing is
    downloaded; else pip's isolated build fetches a setuptools."""
    try:
        import setuptools.command.bdist_wheel  # noqa: F401
    except ImportError:
        if importlib.util.find_spec("wheel") is None:
            return []
    return ["--no-build-isolation"]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel of a copy of this checkout (a build leaves build/ and egg-info behind)."""
    base = tmp_path_factory.mktemp("package")
    src = base / "src"
    shutil.copytree(ROOT, src, symlinks=True, ignore=NOT_SOURCES)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", *_without_build_isolation(), "-q",
                    "-w", str(base / "wheel"), str(src)], check=True, capture_output=True, text=True)
    [built] = (base / "wheel").glob("cdli_hil-*.whl")
    return built


def test_the_wheel_carries_config_as_package_data_and_declares_the_extras(wheel):
    with zipfile.ZipFile(wheel) as whl:
        names = set(whl.namelist())
        [metadata] = [n for n in names if n.endswith(".dist-info/METADATA")]
        meta = Parser().parsestr(whl.read(metadata).decode())
    shipped = {f"cdli_hil/defaults/{p.relative_to(ROOT / 'config').as_posix()}" for p in (ROOT / "config").rglob("*")
               if p.is_file()}
    assert shipped and shipped <= names
    requires = meta.get_all("Requires-Dist")
    assert not [r for r in requires if r.startswith("dask") and "extra ==" not in r]  # the core install has no Dask
    assert 'dask[distributed]>=2024.1; extra == "dask"' in requires
    assert any(r.startswith("python-can[multicast]") and 'extra == "multicast"' in r for r in requires)
    assert any(r.startswith("ruff") and 'extra == "dev"' in r for r in requires)
    for wanted in ("dask[distributed]", "python-can[multicast]", "ruff"):  # the suite runs the Dask, udp_multicast, ruff tests
        assert any(r.startswith(wanted) and 'extra == "test"' in r for r in requires), wanted


def test_simulate_runs_from_another_directory_off_the_installed_wheel(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    python = venv / "bin" / "python"
    subprocess.run([str(python), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)], check=True,
                   capture_output=True, text=True)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    # Not this checkout: no PYTHONPATH. The compiled kernels are not what this tests, and a new install
    # location compiles them afresh (minutes on a loaded machine): they run as Python here.
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"NUMBA_DISABLE_JIT": "1"}
    where = subprocess.run([str(python), "-c", "import cdli_hil.config as c; print(c.CONFIG_DIR)"], cwd=elsewhere,
                           env=env, capture_output=True, text=True, check=True).stdout.strip()
    assert Path(where).is_relative_to(venv) and Path(where, "cdli.toml").is_file(), where
    proc = subprocess.run([str(venv / "bin" / "cdli-hil"), "simulate", "--duration", "1", "--quiet", "--out", "run"],
                          cwd=elsewhere, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((elsewhere / "run" / "summary.json").read_text())
    assert summary["cycles"] == 100 and summary["safety_state"] == "ok"
    assert Path(summary["config_source"]) == Path(where, "cdli.toml")

"""The package's layers, read from its import statements, and its style.

Each layer imports only from the layers below it (peers on one level not from
each other); ``cdli_hil`` never imports ``firmware_sim`` (the simulator must be
replaceable by the real firmware); nothing inside the package imports the
re-exports kept at the old module paths for users. The order is the one
docs/architecture.md gives.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "cdli_hil"

# Bottom to top; names on one level are peers.
LAYERS = [
    ("kinematics", "plugins", "tomlfile"),
    ("config",),
    ("control", "interference", "environment"),
    ("cycle",),
    ("drivers",),
    ("safety",),
    ("runtime",),
    ("harness",),
    ("cli",),
]
REEXPORTS = ("dkp", "otd", "workspace", "ieta")  # old module paths, kept for users
LEVEL = {name: level for level, names in enumerate(LAYERS) for name in names}


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(source: str, module: str, is_package: bool) -> set[str]:
    """Absolute names of the modules ``source`` (module ``module``) imports."""
    package = module if is_package else module.rpartition(".")[0]
    names = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                names.add(node.module)
                continue
            base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
            target = ".".join(base + ([node.module] if node.module else []))
            # ``from . import x`` may import a submodule x.
            names.update([target] if node.module else [f"{target}.{a.name}" for a in node.names])
    return names


def _part(module: str) -> str | None:
    """The layer name of a module of the package (None outside it)."""
    parts = module.split(".")
    if parts[0] != "cdli_hil":
        return None
    return parts[1] if len(parts) > 1 else ""


def _violations(source: str, module: str, is_package: bool = False) -> list[str]:
    own = _part(module)
    found = []
    for name in sorted(_imports(source, module, is_package)):
        target = _part(name)
        if name == "firmware_sim" or name.startswith("firmware_sim."):
            found.append(f"imports {name}: the controller meets the simulator only on the bus")
        elif target is None or target == own:
            continue
        elif target in REEXPORTS:
            found.append(f"imports {name}: inside the package, import the module itself")
        elif own in LEVEL and not (target in LEVEL and LEVEL[target] < LEVEL[own]):
            found.append(f"({own}, layer {LEVEL[own]}) imports {name} ({target}, layer {LEVEL.get(target)})")
    return found


SOURCES = sorted(PACKAGE.rglob("*.py"))


def test_every_module_belongs_to_a_layer():
    for path in SOURCES:
        part = _part(_module(path))
        assert part in LEVEL or part in REEXPORTS or part in ("", "__main__"), f"{path}: in no layer"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_a_layer_imports_only_from_the_layers_below_and_never_the_simulator(path):
    assert _violations(path.read_text(), _module(path), path.name == "__init__.py") == [], path


def test_the_layer_check_sees_a_violation():
    """The check itself: upward, peer, re-export and simulator imports are caught."""
    probe = ("from ..runtime.trial import run_trial\nfrom ..interference import distances\n"
             "from ..kinematics.geometry import cross3\nfrom cdli_hil.otd import TensionDistributor\n"
             "import firmware_sim.node\n")
    found = _violations(probe, "cdli_hil.control.probe")
    assert len(found) == 4
    for name in ("cdli_hil.runtime.trial", "cdli_hil.interference", "cdli_hil.otd", "firmware_sim.node"):
        assert sum(name in f for f in found) == 1, name


def test_the_code_is_clean_under_the_projects_ruff_settings():
    """pyproject.toml's [tool.ruff]: pycodestyle, pyflakes, import order, bugbear, pyupgrade."""
    proc = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--output-format", "concise", str(ROOT)],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr

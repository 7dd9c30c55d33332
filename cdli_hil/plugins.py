"""What is installed: the stack's own version, and its plug-ins (what an
installed package registers under the stack's entry-point groups, found by
group and name, with one error when it is not there).

A rig implementation (``cdli_hil.rig``: ``[rig] driver`` in the config, see
:mod:`cdli_hil.cycle.rig`) and a firmware backend (``cdli_hil.firmware``: the
simulator ``simulate`` runs against) are each a factory a package names in
its ``pyproject.toml``; a firmware backend may also name, under the same name in
``cdli_hil.firmware_config``, the checker of its own tables of a config file
(``path -> anything``, raising ``ConfigError``), which the stack never reads::

    [project.entry-points."cdli_hil.rig"]
    mylab = "mylab.rig:open_rig"
"""

from __future__ import annotations

from importlib.metadata import EntryPoint, PackageNotFoundError, entry_points, version

__all__ = ["FIRMWARE", "FIRMWARE_CONFIG", "GROUPS", "RIG", "PluginError", "entry_point", "installed_version"]

RIG = "cdli_hil.rig"
FIRMWARE = "cdli_hil.firmware"
FIRMWARE_CONFIG = "cdli_hil.firmware_config"
GROUPS = {RIG: "rig driver", FIRMWARE: "firmware backend", FIRMWARE_CONFIG: "firmware config checker"}


class PluginError(LookupError):
    """No entry point of that name in the group; one line naming the group, the name and what is installed."""


def entry_point(group: str, name: str) -> EntryPoint:
    """The entry point ``name`` of ``group`` (one of :data:`GROUPS`), not loaded:
    a config names its rig driver before anything of the driver is imported."""
    found = entry_points(group=group, name=name)
    if not found:
        installed = ", ".join(sorted(e.name for e in entry_points(group=group))) or "none"
        raise PluginError(f"no {GROUPS[group]} '{name}' installed (entry-point group {group}; installed: {installed})")
    return next(iter(found))


def installed_version() -> str | None:
    """The installed distribution's version (pip and pipx install its metadata
    with it); None for a checkout that was never installed."""
    try:
        return version("cdli-hil")
    except PackageNotFoundError:
        return None

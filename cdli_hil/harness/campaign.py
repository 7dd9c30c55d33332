"""``cdli-hil campaign``: many trials, the product of a spec's axes, on a process pool or a Dask cluster.

A spec (``config/campaigns/*.toml``) names a base configuration and the axes
whose product is the set of trials::

    config = "../cdli.toml"        # base configuration, relative to the spec
    timeout_s = 300.0              # a trial still running after this is stopped, recorded as timed out
    retries = 1                    # runs more of a trial that crashed or timed out
    duration_s = 1.0               # optional: every trial's length (default: the scenario's, else the config's)
    [axes]
    scenarios = "all"              # or names of config/scenarios/, paths (relative to the spec), "none"
    seeds = [20260101, 20260102]   # firmware.seed
    ieta = [true, false]           # interference.ieta_enabled; also rate_hz, walker_mass_kg,
                                   # cadence_steps_per_min, speed_m_s, or any config key: walker.swing_height_m
    "simulator.walker.mass_kg" = [60.0, 90.0]   # or a key of the simulator's own tables (its walker)
    [draws]                        # optional: ``count`` points drawn at random, crossed with the axes
    count = 100
    seed = 27                      # numpy's default_rng: the same spec draws the same points
    walker_mass_kg = [50.0, 100.0] # an axis's key: uniform within [low, high] (an integer key: an integer)

Each drawn point is a column ``draw`` (its index) and the values drawn, the same
for every value of the axes: a draw of walkers scored once per IETA method.

A key of the simulator's tables is the simulator's alone: the stack writes it
into each trial's config unread, and the simulator's checker (the firmware
backend's entry in ``cdli_hil.firmware_config``) checks every trial's config
before any trial runs.

Each trial is a run folder exactly as ``simulate`` writes it, written by
``python -m cdli_hil simulate`` in a process of its own (a crash or a hang takes
only that trial with it) from a ``config.toml`` the campaign derives from the
base; beside it ``trial.json`` records the parameters' digest, the command, its
exit code and why it ended. The folder's name carries the digest, so a second
campaign skips the trials already complete: ``summary.json`` present and the
trial ended by itself (normally or in the safe state).

The trials are tasks of one ``concurrent.futures`` executor: a local process
pool, or a ``dask.distributed`` client's (``--scheduler``), whose workers must
share this machine's files (the run folders) and import this checkout.
"""

from __future__ import annotations

import collections
import concurrent.futures
import copy
import csv
import hashlib
import itertools
import json
import multiprocessing
import os
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import tomli_w
from tqdm import tqdm

from ..config import CONFIG_DIR, DEFAULT_CONFIG, SCHEMA, SIMULATOR_TABLE, load_config, read_source
from ..plugins import FIRMWARE_CONFIG, PluginError, entry_point
from ..runtime.exitcode import ExitCode
from ..runtime.runfolder import RunFolder, commit_before
from ..tomlfile import ConfigError, Key, check, check_keys, read_toml
from .scenarios import SCENARIO_DIR, Scenario, load_scenario

CAMPAIGN_DIR = CONFIG_DIR / "campaigns"
PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # the checkout whose cdli_hil a trial's process runs
NO_SCENARIO = "none"
ALL_SCENARIOS = "all"
# Axis shortcuts: the spec's key, the table's column, the config key it sets.
SHORTCUTS = {
    "seeds": ("seed", "firmware.seed"),
    "rate_hz": ("rate_hz", "control.rate_hz"),
    "ieta": ("ieta", "interference.ieta_enabled"),
    "ieta_method": ("ieta_method", "interference.ieta_method"),
    **{name: (name, f"walker.{name}") for name in ("walker_mass_kg", "cadence_steps_per_min", "speed_m_s")},
}
DEFAULT_TIMEOUT_S = 300.0
UNLOADED = 2.0  # a touch's released cable is unloaded at most this many times the minimum tension (the paper's aim)
DRAW = "draw"  # the column of a drawn point's index
DRAW_DIGITS = 4  # a drawn number's decimals: the trial's config reads as its table does
DRAWS = {"count": Key("integer", low=1), "seed": Key("integer", low=0)}  # [draws]' own keys but the drawn ones
# The spec's keys but its axes.
SPEC = {"description": Key("text", default="", optional=True),
        "config": Key("name", default=str(DEFAULT_CONFIG), optional=True),
        "timeout_s": Key("number", low=0.01, default=DEFAULT_TIMEOUT_S, optional=True, unit="s"),
        "retries": Key("integer", low=0, default=1, optional=True),
        "duration_s": Key("number", low=0.01, optional=True, unit="s")}  # absent: the scenario's, else the config's
TERM_GRACE_S = 10.0  # after SIGTERM, how long a timed-out trial gets to brake and close its logs
SCHEDULER_TIMEOUT_S = 10.0
MANIFEST = "trial.json"
OUTPUT = "output.txt"  # the trial process's stdout and stderr
DONE, FAILED, TIMEOUT, CRASHED = "done", "failed", "timeout", "crashed"
RETRIED = (TIMEOUT, CRASHED)  # the trial did not end by itself: worth another run


class CampaignError(Exception):
    """A campaign that cannot start (no scheduler): one line, exit code 1."""


@dataclass(frozen=True)
class Trial:
    """One point of the product: its parameters (column -> value), the folder
    named by their digest, the derived configuration and the scenario."""

    name: str
    params: dict
    digest: str
    folder: Path
    scenario: Scenario | None
    duration_s: float


@dataclass(frozen=True)
class Campaign:
    """A loaded spec: its file, the axes (column -> values, in order) and the trials of their product."""

    path: Path
    description: str
    timeout_s: float
    retries: int
    axes: dict[str, list]
    trials: tuple[Trial, ...]
    draws: int = 0  # the points drawn ([draws] count), each crossed with the axes


# --- the spec -------------------------------------------------------------------------------------------------------


def _flat(table: dict, prefix: str = "") -> dict[str, object]:
    """``{"walker": {"speed_m_s": v}}`` -> ``{"walker.speed_m_s": v}`` (TOML's dotted keys nest)."""
    flat = {}
    for key, value in table.items():
        if isinstance(value, dict):
            flat.update(_flat(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _axis_key(dotted: str) -> Key | None:
    """What the config key ``dotted`` may hold (its :data:`~cdli_hil.config.SCHEMA` entry); None: no such key."""
    table, _, key = dotted.rpartition(".")
    return SCHEMA.get(table, {}).get(key)


def _simulator_checker(spec: Path, key: str):
    """The checker of the simulator's own tables (the trials' firmware backend, ``sim``)."""
    try:
        return entry_point(FIRMWARE_CONFIG, "sim").load()
    except PluginError as exc:
        raise ConfigError(spec, key, f"cannot be checked before the trials run: {exc}") from None


def _set(raw: dict, dotted: str, value) -> None:
    *tables, key = dotted.split(".")
    for name in tables:
        raw = raw.setdefault(name, {})  # an optional table the base config leaves out
    raw[key] = value


def _scenarios(spec: Path, values) -> list[Scenario | None]:
    key = "axes.scenarios"
    if values == ALL_SCENARIOS:
        values = sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
    if not isinstance(values, list) or not values or not all(isinstance(v, str) for v in values):
        raise ConfigError(spec, key, f'must be "{ALL_SCENARIOS}" or a non-empty array of scenario names or paths')
    found = []
    for value in values:
        if value == NO_SCENARIO:
            found.append(None)
            continue
        where = spec.parent / value if Path(value).suffix else value
        try:
            found.append(load_scenario(where))
        except ConfigError as exc:
            raise ConfigError(spec, key, f"{value!r}: {exc}") from None
    return found


def _draws(spec: Path, raw) -> list[dict[str, tuple[str, object]]]:
    """The points of ``[draws]``: per point, column -> (config key, value),
    each key uniform within its [low, high] (an integer key's an integer) from
    the seeded generator, key by key in the spec's order; [{}] without draws."""
    if raw is None:
        return [{}]
    if not isinstance(raw, dict):
        raise ConfigError(spec, "draws", "must be a table")
    own = {key: check(spec, f"draws.{key}", takes, raw.get(key)) for key, takes in DRAWS.items()}
    rng = np.random.default_rng(own["seed"])
    columns = {}
    for key, bounds in _flat({k: v for k, v in raw.items() if k not in DRAWS}).items():
        column, dotted = SHORTCUTS.get(key, (key, key))
        takes = _axis_key(dotted)
        if takes is None or takes.kind not in ("number", "integer"):
            raise ConfigError(spec, f"draws.{key}", "must be a numeric key of the config (walker_mass_kg, "
                                                     "cadence_steps_per_min, speed_m_s, walker.seed ...)")
        if (not isinstance(bounds, list) or len(bounds) != 2 or not all(isinstance(b, int | float) for b in bounds)
                or bounds[0] > bounds[1]):
            raise ConfigError(spec, f"draws.{key}", f"must be [low, high], low <= high, got {bounds!r}")
        for bound in bounds:
            check(spec, f"draws.{key}", takes, bound)
        if takes.kind == "integer":
            values = rng.integers(int(bounds[0]), int(bounds[1]), own["count"], endpoint=True).tolist()
        else:
            values = np.round(rng.uniform(bounds[0], bounds[1], own["count"]), DRAW_DIGITS).tolist()
        columns[column] = (dotted, values)
    return [{column: (dotted, values[i]) for column, (dotted, values) in columns.items()} for i in range(own["count"])]


def load_campaign(path: Path | str, out: Path) -> Campaign:
    """Read and check a spec, derive and check every trial's configuration
    (written into its folder under ``out``); raises :class:`ConfigError` naming
    the spec and its key."""
    path = Path(path)
    if not path.suffix and not path.exists():
        path = CAMPAIGN_DIR / f"{path}.toml"
    raw = read_toml(path, "campaign spec", missing="no such campaign spec")
    check_keys(path, raw, (*SPEC, "axes", "draws"))
    spec = {key: check(path, key, takes, raw.get(key)) for key, takes in SPEC.items()}
    base_path = (path.parent / spec["config"]).resolve()
    if not base_path.is_file():
        raise ConfigError(path, "config", f"{base_path} not found")
    base = load_config(base_path)  # a bad base config is named by its own file and key
    source = read_source(base_path)  # with the file it includes, if any: the derived config stands alone
    base_text = "".join(f.read_text() for f in source.files)
    base_raw = source.raw

    axes_raw = raw.get("axes", {})
    if not isinstance(axes_raw, dict):
        raise ConfigError(path, "axes", "must be a table")
    scenarios: list[Scenario | None] = [None]
    simulator_check = None  # the simulator's checker, once an axis sets a key of its tables
    columns: dict[str, tuple[str, list]] = {}  # column -> (config key, values)
    spec_keys: dict[str, str] = {}  # config key -> the spec's key that sets it
    for key, values in _flat({k: v for k, v in axes_raw.items() if k != "scenarios"}).items():
        column, dotted = SHORTCUTS.get(key, (key, key))
        simulators = dotted.startswith(f"{SIMULATOR_TABLE}.")
        takes = _axis_key(dotted)
        if takes is None and not simulators:
            raise ConfigError(path, f"axes.{key}", "unknown axis (shortcuts: scenarios, " + ", ".join(SHORTCUTS)
                                                   + "; or a key of the config, such as walker.swing_height_m, "
                                                   + f"or of the simulator's tables, such as {SIMULATOR_TABLE}.walker.mass_kg)")
        if not isinstance(values, list) or not values:
            raise ConfigError(path, f"axes.{key}", f"must be a non-empty array, got {values!r}")
        for value in values if takes is not None else ():
            check(path, f"axes.{key}", takes, value)  # the config's own check of the key, named by the spec's key
        if simulators:
            simulator_check = _simulator_checker(path, f"axes.{key}")
        columns[column] = (dotted, values)
        spec_keys[dotted] = f"axes.{key}"
    if "scenarios" in axes_raw:
        scenarios = _scenarios(path, axes_raw["scenarios"])
    draws = _draws(path, raw.get("draws"))
    for column, (dotted, _) in draws[0].items():
        if column in columns:
            raise ConfigError(path, f"draws.{column}", "is an axis too: draw it or list it, not both")
        spec_keys[dotted] = f"draws.{column}"

    base_raw["bus"]["dbc"] = str(base.dbc_path)  # the derived config lives in the run folder, not beside the DBC
    base_digest = hashlib.sha256(base_text.encode()).hexdigest()
    trials, checked = [], set()
    for scenario, (index, drawn), *point in itertools.product(scenarios, enumerate(draws),
                                                               *(values for _, values in columns.values())):
        params = {"scenario": NO_SCENARIO if scenario is None else scenario.name,
                  **({DRAW: index} | {c: v for c, (_, v) in drawn.items()} if drawn else {}), **dict(zip(columns, point))}
        trial_raw = copy.deepcopy(base_raw)
        for dotted, value in [*drawn.values(), *((d, v) for (d, _), v in zip(columns.values(), point))]:
            _set(trial_raw, dotted, value)
        text = tomli_w.dumps(trial_raw)  # floats by repr: the derived config holds exactly the base's numbers
        duration = spec["duration_s"] or (scenario.duration_s if scenario is not None else base.trial.duration_s)
        digest = hashlib.sha256(json.dumps({
            "base": base_digest, "params": params, "duration_s": duration,
            "scenario": None if scenario is None else hashlib.sha256(scenario.path.read_bytes()).hexdigest(),
        }, sort_keys=True).encode()).hexdigest()
        name = f"{params['scenario']}-{digest[:12]}"
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "config.toml").write_text(text)
        if text not in checked:  # configs differing in the scenario alone are checked once
            try:
                load_config(folder / "config.toml")
                if simulator_check is not None:
                    simulator_check(folder / "config.toml")
            except ConfigError as exc:
                raise ConfigError(path, spec_keys.get(exc.key, f"axes ({exc.key})"), f"trial {params}: {exc.reason}") from None
            checked.add(text)
        trials.append(Trial(name, params, digest, folder, scenario, duration))
    axes = {"scenario": [t.name if t else NO_SCENARIO for t in scenarios]} | {c: v for c, (_, v) in columns.items()}
    return Campaign(path, spec["description"], spec["timeout_s"], spec["retries"], axes, tuple(trials),
                    len(draws) if draws[0] else 0)


# --- one trial, in a process of its own ----------------------------------------------------------------------------


def trial_command(trial: Trial) -> list[str]:
    """The plain ``simulate`` that writes the trial's run folder, replacing the
    run of an earlier attempt or campaign there (the trial's config.toml and trial.json stay)."""
    command = [sys.executable, "-m", "cdli_hil", "simulate", "--config", str(trial.folder / "config.toml"),
               "--out", str(trial.folder), "--duration", repr(trial.duration_s), "--quiet", "--overwrite"]
    return command + (["--scenario", str(trial.scenario.path)] if trial.scenario is not None else [])


def _last_line(text: str) -> str:
    """The command's own one-line failure (``cdli-hil: ...``), else the last line
    (warnings printed at exit follow the failure)."""
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    own = [line.removeprefix("cdli-hil: ") for line in lines if line.startswith("cdli-hil: ")]
    return (own or lines or [""])[-1]


def _attempt(trial: Trial, timeout_s: float) -> dict:
    """Run the trial's process once: its exit code, status and reason."""
    for stale in ("summary.json", "trip.json", MANIFEST):
        (trial.folder / stale).unlink(missing_ok=True)
    # The trial runs this checkout's package, whatever the interpreter has installed.
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(PACKAGE_ROOT), os.environ.get("PYTHONPATH")])))
    start = time.monotonic()
    proc = subprocess.Popen(trial_command(trial), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            cwd=PACKAGE_ROOT)
    timed_out = False
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        timed_out = True
        proc.terminate()  # SIGTERM: the trial's safe stop brakes the rig and closes its logs
        try:
            out, err = proc.communicate(timeout=TERM_GRACE_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
    wall_s = time.monotonic() - start
    (trial.folder / OUTPUT).write_text(out + err)
    code = proc.returncode
    if timed_out:
        status, reason = TIMEOUT, f"still running after {timeout_s:g} s: stopped"
    elif code < 0:
        status, reason = CRASHED, f"killed by {signal.Signals(-code).name}: {_last_line(err)}".rstrip(": ")
    elif code in (ExitCode.OK, ExitCode.SAFE_STATE):
        status, reason = DONE, ""
    else:
        status, reason = FAILED, _last_line(err) or f"exit code {code}"
    return {"exit_code": code, "status": status, "reason": reason, "wall_s": wall_s}


def run_campaign_trial(trial: Trial, timeout_s: float, retries: int) -> dict:
    """The executor's task: run ``trial`` (again after a crash or a timeout, up
    to ``retries`` more times), record it in ``trial.json``; its table row."""
    for attempt in range(1, retries + 2):
        record = _attempt(trial, timeout_s) | {"attempts": attempt}
        if record["status"] not in RETRIED:
            break
    manifest = {"digest": trial.digest, "params": trial.params, "duration_s": trial.duration_s,
                "command": trial_command(trial), **record}
    (trial.folder / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    return trial_row(trial)


def is_complete(trial: Trial) -> bool:
    """The trial ran to its own end with these very parameters."""
    try:
        manifest = json.loads((trial.folder / MANIFEST).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return False
    return manifest.get("digest") == trial.digest and manifest.get("status") == DONE and (trial.folder / "summary.json").exists()


# --- the table ------------------------------------------------------------------------------------------------------


def _minimum_tension(folder: Path) -> float | None:
    """The minimum tension (N) of the run in ``folder``: its trial's config, else the
    configuration the run wrote; None: neither there."""
    for name in ("config.toml", "resolved_config.toml"):
        try:
            return float(tomllib.loads((folder / name).read_text())["tension"]["min_n"])
        except (FileNotFoundError, KeyError, tomllib.TOMLDecodeError):
            continue
    return None


def trial_row(trial: Trial, resumed: bool = False) -> dict:
    """The table's row of a trial, from its folder (``trial.json``, ``summary.json``, the logs)."""
    manifest = json.loads((trial.folder / MANIFEST).read_text())
    row = {"trial": trial.name, **trial.params, "duration_s": trial.duration_s, "status": manifest["status"],
           "exit_code": manifest["exit_code"], "reason": manifest["reason"], "attempts": manifest["attempts"],
           "wall_s": manifest["wall_s"], "resumed": resumed}
    run = RunFolder(trial.folder)
    try:
        s = run.summary
    except (FileNotFoundError, json.JSONDecodeError):
        return row
    sc = trial.scenario
    verdict = None if sc is None else sc.judge(s)  # the judgement of ``cdli-hil faults``
    found = run.touches  # physical: the simulator's truth (None: the rig reports no contacts)
    tensions = [t.tension_at_touch_n for t in found or () if np.isfinite(t.tension_at_touch_n)]
    tracking = {name: p["tracking_error_mm"] for name, p in s["platforms"].items()}
    minimum = _minimum_tension(trial.folder)
    errors = []  # the chosen predictor's steps to the contact at the commit less the continuous touch time's
    for touch in found or ():
        commit = commit_before(touch, run.events)
        if commit is not None:
            errors.append(int(commit["cycle"]) + float(commit["steps"]) - touch.at)
    slack = [p["equilibrium_slack_n"]["max"] for p in s["platforms"].values() if "equilibrium_slack_n" in p]
    row.update({
        "reason": row["reason"] or (s["trip"] or ""),
        "safety_state": s["safety_state"], "trip_cycle": s["trip_cycle"], "trip": s["trip"],
        "expected": None if sc is None else sc.expected,
        "onset_cycle": None if verdict is None else verdict.onset_cycle,
        "detected_after_cycles": None if verdict is None else verdict.detected_after_cycles,
        "brakes_after_cycles": None if verdict is None else verdict.brakes_after_cycles,
        "passed": None if verdict is None else verdict.passed,
        **{f"tracking_rms_mm_{name}": t["rms"] for name, t in tracking.items()},
        "tracking_max_mm": max((t["max"] for t in tracking.values() if t["max"] is not None), default=None),
        "max_setpoint_step_n": s["max_tension_step_n"],
        "touches": None if found is None else len(found), "touch_tension_max_n": max(tensions, default=None),
        "touches_unloaded": None if found is None or minimum is None else sum(t <= UNLOADED * minimum for t in tensions),
        "touches_committed": None if found is None else len(errors),
        "commit_error_max_steps": max(map(abs, errors), default=None),
        "commit_error_median_steps": float(np.median(np.abs(errors))) if errors else None,
        "eq_slack_max_n": max((v for v in slack if v is not None), default=None),
        "touch_tensions": [asdict(t) for t in found or ()],
        **haptic_columns(s["platforms"]),
        "sim_speed_x_realtime": s["sim_speed_x_realtime"], "cycles": s["cycles"], "log_sha256": s["log_sha256"],
    })
    return row


def haptic_columns(platforms: dict) -> dict:
    """A trial's haptic figures per platform (``swing_force_max_n_left`` ...,
    ``summary.json``'s :mod:`~cdli_hil.runtime.scoring`) and the targets it
    missed (``"foot_offset_max/left ..."``; "" none, None: none judged)."""
    row = {}
    platforms = {name: p for name, p in platforms.items() if "targets" in p}  # a summary from before the scoring: none
    for name, p in platforms.items():
        force, offset, felt = p["interaction_force_n"], p["foot_offset_mm"], p["release_felt_n"]
        row |= {f"swing_force_rms_n_{name}": force["swing_rms"], f"swing_force_max_n_{name}": force["swing_max"],
                f"foot_offset_rms_mm_{name}": offset["rms"], f"foot_offset_max_mm_{name}": offset["max"],
                f"walker_drift_m_{name}": p["walker_drift_m"], f"release_felt_max_n_{name}": felt["max"],
                f"releases_scored_{name}": felt["count"]}
    judged = [(f"{target}/{name}", t["met"]) for name, p in platforms.items() for target, t in p["targets"].items()
              if t["met"] is not None]
    return row | {"targets_missed": " ".join(n for n, met in judged if not met) if judged else None}


# --- the executors and the run ----------------------------------------------------------------------------------------


@contextmanager
def open_executor(workers: int, scheduler: str | None, retries: int) -> Iterator[concurrent.futures.Executor]:
    """A local process pool of ``workers``, or the ``concurrent.futures``
    executor of a Dask client at ``scheduler`` (each task retried ``retries``
    times if its worker is lost)."""
    if scheduler is None:
        # spawn: a worker forked from this process would inherit tqdm's and the
        # executor's threads mid-flight.
        pool = concurrent.futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
        try:
            yield pool
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        return
    try:
        from distributed import Client
    except ImportError:  # an optional dependency: the extra names it
        raise CampaignError(f"--scheduler {scheduler}: needs dask.distributed, which is not installed: "
                            "pip install 'cdli-hil[dask]'") from None
    try:
        client = Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT_S}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise CampaignError(f"--scheduler {scheduler}: no Dask scheduler answered within {SCHEDULER_TIMEOUT_S:g} s "
                            f"({type(exc).__name__}: {exc})") from None
    try:
        yield client.get_executor(retries=retries, pure=False)
    finally:
        client.close()


def _lost(trial: Trial, exc: BaseException) -> dict:
    """The row of a trial whose task itself failed (its worker died, or could not import the task)."""
    return {"trial": trial.name, **trial.params, "duration_s": trial.duration_s, "status": CRASHED, "exit_code": None,
            "reason": f"task failed: {type(exc).__name__}: {exc}".splitlines()[0], "attempts": None, "wall_s": None,
            "resumed": False}


def run_campaign(campaign: Campaign, out: Path, workers: int, scheduler: str | None = None,
                 show_progress: bool = True) -> list[dict]:
    """Run the trials not yet complete, each a task of the executor; every
    trial's row, in the spec's order. Writes ``campaign.csv``, ``campaign.json`` and ``campaign.png``."""
    rows: dict[str, dict] = {t.name: trial_row(t, resumed=True) for t in campaign.trials if is_complete(t)}
    todo = [t for t in campaign.trials if t.name not in rows]
    with tqdm(total=len(campaign.trials), initial=len(rows), unit="trial", desc="campaign", disable=not show_progress) as bar:
        if todo:
            with open_executor(workers, scheduler, campaign.retries) as executor:
                futures = {executor.submit(run_campaign_trial, t, campaign.timeout_s, campaign.retries): t for t in todo}
                for future in concurrent.futures.as_completed(futures):
                    trial = futures[future]
                    try:
                        rows[trial.name] = future.result()
                    except Exception as exc:  # the task, not the trial, failed: record it, keep the others
                        rows[trial.name] = _lost(trial, exc)
                    bar.set_postfix_str(f"{trial.name}: {rows[trial.name]['status']}")
                    bar.update(1)
    ordered = [rows[t.name] for t in campaign.trials]
    write_table(campaign, out, ordered)
    plot_campaign(campaign, out / "campaign.png", ordered)
    return ordered


def release_axes(campaign: Campaign) -> list[str]:
    """The axes :func:`release_summary` is taken by: those of more than one value, but the scenarios and
    seeds (none such: every axis but those, each a table of one row, the trials pooled)."""
    axes = [a for a in campaign.axes if a not in ("scenario", "seed")]
    return [a for a in axes if len(campaign.axes[a]) > 1] or axes


def write_table(campaign: Campaign, out: Path, rows: list[dict]) -> None:
    """``campaign.json`` (every field, the touches as a list, and :func:`release_summary`
    by each of :func:`release_axes`) and ``campaign.csv`` (one line per trial)."""
    (out / "campaign.json").write_text(json.dumps({
        "spec": str(campaign.path), "description": campaign.description, "axes": campaign.axes,
        "draws": campaign.draws, "releases": {a: release_summary(rows, a) for a in release_axes(campaign)}, "trials": rows,
    }, indent=2) + "\n")
    columns = list(dict.fromkeys(key for row in rows for key in row))
    with open(out / "campaign.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        for row in rows:
            flat = dict(row)
            if "touch_tensions" in row:  # released cable@touch's cycle:its tension N, per touch
                flat["touch_tensions"] = " ".join(f"{t['released']}@{t['at']:.1f}:{t['tension_at_touch_n']:.1f}"
                                                  for t in row["touch_tensions"])
            writer.writerow({k: "" if v is None else v for k, v in flat.items()})


def _mean(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def _fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _worst_platform(row: dict, figure: str) -> float | None:
    """The larger of a trial's two platforms' ``figure`` (None: neither has it)."""
    return max((v for k, v in row.items() if k.startswith(figure + "_") and v is not None), default=None)


def _missed(group: list[dict]) -> str:
    """How many trials of ``group`` missed a target, "-" where none was judged."""
    judged = [r["targets_missed"] for r in group if r.get("targets_missed") is not None]
    return str(sum(bool(m) for m in judged)) if judged else "-"


def format_campaign(campaign: Campaign, rows: list[dict]) -> str:
    """Per axis, per value: how the trials ended and their figures (means over the
    trials that have them; the haptic ones each trial's worse platform), and how
    many trials missed one of issue 26's targets."""
    shown = {axis: values for axis, values in campaign.axes.items() if len(values) > 1} or campaign.axes
    lines = []
    header = (f"{'':<34}{'trials':>7}{'ok':>5}{'safe':>6}{'failed':>8}{'detect':>8}{'brake':>7}{'track mm':>10}"
              f"{'step N':>8}{'touch N':>9}{'swing N':>9}{'offset mm':>11}{'drift m':>9}{'felt N':>8}{'missed':>8}"
              f"{'speed x':>9}")
    for axis, values in shown.items():
        lines += [f"by {axis}:", header]
        for value in values:
            group = [r for r in rows if r.get(axis) == value]
            tracking = [max((v for k, v in r.items() if k.startswith("tracking_rms_mm_") and v is not None), default=None)
                        for r in group]
            lines.append(
                f"  {str(value)[:32]:<32}{len(group):>7}"
                f"{sum(r['exit_code'] == ExitCode.OK for r in group):>5}"
                f"{sum(r['exit_code'] == ExitCode.SAFE_STATE for r in group):>6}"
                f"{sum(r['status'] != DONE for r in group):>8}"
                f"{_fmt(_mean(r.get('detected_after_cycles') for r in group), '.1f'):>8}"
                f"{_fmt(_mean(r.get('brakes_after_cycles') for r in group), '.1f'):>7}"
                f"{_fmt(_mean(tracking), '.3f'):>10}{_fmt(_mean(r.get('max_setpoint_step_n') for r in group), '.1f'):>8}"
                f"{_fmt(_mean(r.get('touch_tension_max_n') for r in group), '.1f'):>9}"
                f"{_fmt(_mean(_worst_platform(r, 'swing_force_max_n') for r in group), '.1f'):>9}"
                f"{_fmt(_mean(_worst_platform(r, 'foot_offset_max_mm') for r in group), '.1f'):>11}"
                f"{_fmt(_mean(_worst_platform(r, 'walker_drift_m') for r in group), '.3f'):>9}"
                f"{_fmt(_mean(_worst_platform(r, 'release_felt_max_n') for r in group), '.1f'):>8}"
                f"{_missed(group):>8}"
                f"{_fmt(_mean(r.get('sim_speed_x_realtime') for r in group), '.2f'):>9}")
    if any(r.get("touches") for r in rows):
        for axis in release_axes(campaign):
            lines += [f"releases by {axis} (touches: the simulator's; unloaded: at most {UNLOADED:g} x the minimum "
                      "tension; error: the commit's predicted contact less the touch):",
                      format_releases(release_summary(rows, axis), axis)]
    failed = [r for r in rows if r["status"] != DONE]
    lines.append(f"{len(rows)} trials: {len(rows) - len(failed)} ran to their end "
                 f"({sum(r['resumed'] for r in rows)} from an earlier run), {len(failed)} did not")
    lines += [f"  {r['trial']}: {r['status']} (exit code {r['exit_code']}): {r['reason']}" for r in failed]
    return "\n".join(lines)


def release_summary(rows: list[dict], axis: str) -> list[dict]:
    """Per value of ``axis`` (the IETA method, say): its trials, those refused
    (failed before the rig moved: a prescribed gait that leaves the safe box
    is refused by the controller, say; the reasons are in the list of failed
    trials), the trips (ended in the safe state, or not run to their end; by
    safety state), the physical touches
    and the share unloaded (the released cable at most ``UNLOADED`` x the
    minimum tension at the touch), the largest felt change at a release and
    equilibrium slack over its trials, and the chosen predictor's error at the
    commit against the continuous touch time (median, largest), over the touches
    committed."""
    out = []
    for value in dict.fromkeys(r.get(axis) for r in rows):
        group = [r for r in rows if r.get(axis) == value]
        touches = sum(r.get("touches") or 0 for r in group)
        unloaded = sum(r.get("touches_unloaded") or 0 for r in group)
        medians = [r["commit_error_median_steps"] for r in group if r.get("commit_error_median_steps") is not None]
        refused = [r for r in group if r["status"] == FAILED]
        tripped = [r for r in group if r["status"] not in (DONE, FAILED) or r.get("exit_code") == ExitCode.SAFE_STATE]
        out.append({
            axis: value, "trials": len(group), "refused": len(refused), "trips": len(tripped),
            "trip_kinds": dict(sorted(collections.Counter(r.get("safety_state") or r["status"] for r in tripped).items())),
            "touches": touches, "unloaded": unloaded, "unloaded_share": unloaded / touches if touches else None,
            "committed": sum(r.get("touches_committed") or 0 for r in group),
            "felt_max_n": max((v for r in group if (v := _worst_platform(r, "release_felt_max_n")) is not None),
                              default=None),
            "slack_max_n": max((r["eq_slack_max_n"] for r in group if r.get("eq_slack_max_n") is not None), default=None),
            "error_median_steps": float(np.median(medians)) if medians else None,
            "error_max_steps": max((r["commit_error_max_steps"] for r in group
                                    if r.get("commit_error_max_steps") is not None), default=None),
        })
    return out


def format_releases(summary: list[dict], axis: str, markdown: bool = False) -> str:
    """:func:`release_summary` as a text table (or a Markdown one, for the README)."""
    heads = [axis, "trials", "trips", "touches", "unloaded", "felt N", "slack N", "error steps (median, max)"]
    body = [[str(s[axis]), f"{s['trials']} ({s['refused']} refused)" if s["refused"] else str(s["trials"]),
             " ".join([str(s["trips"]), *(f"{k}:{n}" for k, n in s["trip_kinds"].items())]), str(s["touches"]),
             "-" if s["unloaded_share"] is None else f"{s['unloaded']} ({100 * s['unloaded_share']:.1f} %)",
             _fmt(s["felt_max_n"], ".1f"), _fmt(s["slack_max_n"], ".1f"),
             f"{_fmt(s['error_median_steps'], '.2f')}, {_fmt(s['error_max_steps'], '.2f')} of {s['committed']}"]
            for s in summary]
    if markdown:
        return "\n".join(["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
                         + ["| " + " | ".join(row) + " |" for row in body])
    widths = [max(len(r[i]) for r in [heads, *body]) + 2 for i in range(len(heads))]
    return "\n".join("".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))
                     for r in [heads, *body])


def plot_campaign(campaign: Campaign, path: Path, rows: list[dict]) -> None:
    """Detection delay per fault scenario; the released cable's tension at each
    touch per walker (every axis but scenario and seed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_detect, ax_touch) = plt.subplots(1, 2, figsize=(14, 5.5), gridspec_kw={"width_ratios": [3, 2]})
    faulted = [v for v in campaign.axes["scenario"] if v != NO_SCENARIO]
    for x, scenario in enumerate(faulted):
        group = [r for r in rows if r["scenario"] == scenario and r.get("detected_after_cycles") is not None]
        ax_detect.scatter(np.full(len(group), x) + np.linspace(-0.15, 0.15, len(group)),
                          [r["detected_after_cycles"] for r in group], color="C0", s=18)
    ax_detect.set_xticks(range(len(faulted)), faulted, rotation=70, ha="right", fontsize=7)
    ax_detect.set_ylabel("detected after onset [cycles]")
    ax_detect.set_title("Detection delay per fault scenario (bridged faults: no point)")
    ax_detect.grid(alpha=0.3)

    walker_axes = [a for a in campaign.axes if a not in ("scenario", "seed")]
    groups: dict[str, list[float]] = {}
    for r in rows:
        label = ", ".join(f"{a}={r[a]}" for a in walker_axes) or "all trials"
        groups.setdefault(label, []).extend(t["tension_at_touch_n"] for t in r.get("touch_tensions", []))
    for x, tensions in enumerate(groups.values()):
        ax_touch.scatter(np.full(len(tensions), x), tensions, color="C1", s=14, alpha=0.6)
    ax_touch.set_xticks(range(len(groups)), list(groups), rotation=30, ha="right", fontsize=7)
    ax_touch.set_ylabel("released cable's tension at touch [N]")
    ax_touch.set_title("Released-cable tension at each touch")
    ax_touch.grid(alpha=0.3)
    fig.suptitle(f"Campaign {campaign.path.stem}: {len(rows)} trials")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def campaign_exit_code(rows: list[dict]) -> ExitCode:
    """OK when every trial ran to its own end (a safe state is a fault scenario's end), ERROR otherwise."""
    return ExitCode.OK if all(r["status"] == DONE for r in rows) else ExitCode.ERROR

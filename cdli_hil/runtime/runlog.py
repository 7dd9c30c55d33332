"""The run folder written: per-cycle log, summary and plots (read back: :mod:`.runfolder`).

``cycles.csv`` is written and flushed row by row by the log writer
(:mod:`cdli_hil.cycle.logwriter`): a crash loses at most the rows it had
waiting (``run``'s; ``simulate``'s writes each row in its cycle) and the cycle
in progress. Columns whose names start with ``wall_`` hold wall-clock timings;
every other column is a deterministic function of config and seed, and
``log_sha256`` hashes exactly those, so two lock-step runs can be compared.

The ``contact_<side>_*`` columns are the simulator's truth of each platform's
deepest cable-cable contact (``SIM_CONTACT``; NaN from a rig that reports
none): the released and the support cable (0 for none; a support 9-16 is
cable 1-8 of the other platform: a contact between both), depth (mm), the
released cable's tension (N), the time since its cables touched (s), and
``loaded`` (1 while the released cable pulls more than twice the minimal
tension: a contact that rubs under load). The controller never sees them;
``summary.json`` counts the touches :mod:`.runfolder` reads from them.

The ``foot_<side>_*`` columns are the simulator's truth of the walker's foot on
each platform (``SIM_FOOT``; NaN from a rig that reports none): its sole
centre's pose (frame axes), ``stance`` (1 while it bears weight on its
platform) and ``walker_x``, the walker's pelvis along x (its drift), the fields
of :data:`~cdli_hil.cycle.data.FOOT_FIELDS`. Truth for scoring, like the contacts.
The ``fts_<side>_*`` columns are what each wrench sensor measured (sensor frame),
a control input: what the walker felt, scored against that truth (:mod:`.scoring`).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import re
from collections import Counter
from pathlib import Path

import numpy as np
import orjson

from ..config import CABLES_PER_PLATFORM, PLATFORM_NAMES, SIDES
from ..cycle.data import CONTACT_FIELDS, FOOT_FIELDS, POSE_AXES, REJECTIONS, CycleInputs, CycleUpdate
from ..cycle.logwriter import LogWriter
from ..interference.manager import METHODS
from .runfolder import contact_summary, load_events, load_log
from .scoring import TARGETS, haptic_summary

CABLES = range(1, CABLES_PER_PLATFORM + 1)  # cable numbers, from 1
WRENCH = ("fx", "fy", "fz", "mx", "my", "mz")
CONTACT = ("released", "support", "depth_mm", "tension_n", "age_s", "loaded")  # CONTACT_FIELDS as logged, and the flag
_RELEASED, _DEPTH, _TENSION = (CONTACT_FIELDS.index(f) for f in ("released", "depth_m", "tension_n"))


# orjson writes a float's shortest round-trip digits, as ``repr`` does (both
# correctly rounded: Ryu's, David Gay's), ~15 times faster, but spells some
# otherwise: NaN and infinities as null, exponents bare ("1e-7", "1e16": repr
# "1e-07", "1e+16"), and 1e-5 <= |x| < 1e-4 positional ("0.00001": repr "1e-05").
# Each pattern starts with a literal, which re finds by a fast search: one
# pattern of both, or starting with a class, is tried at every byte (slower than str).
_EXPONENT = re.compile(rb"e(-?)(\d+)")
_FIFTH_DECIMAL = re.compile(rb",(-?)0\.0000([1-9])(\d*)")  # a value whose first digit is in the fifth decimal


def _repr_exponent(m: re.Match) -> bytes:
    return b"e" + (m[1] or b"+") + m[2].rjust(2, b"0")


def _repr_fifth_decimal(m: re.Match) -> bytes:
    return b"," + m[1] + m[2] + (b"." + m[3] if m[3] else b"") + b"e-05"


def format_row(row: list[float | int]) -> bytes:
    """``",".join(map(str, row))`` of Python floats and ints, encoded: the very
    bytes, from orjson's float formatting respelled as ``repr`` spells it (a
    row with an infinity, which orjson cannot tell from NaN, or a value orjson
    does not take, a numpy scalar, by ``str`` itself). Not for bools (orjson: "true")."""
    if math.inf in row or -math.inf in row:
        return ",".join(map(str, row)).encode()
    try:
        text = orjson.dumps(row)
    except TypeError:
        return ",".join(map(str, row)).encode()
    text = _EXPONENT.sub(_repr_exponent, text.replace(b"null", b"nan"))
    text = b"," + text[1:-1]  # each value after a comma, for the pattern
    if b",0.0000" in text or b",-0.0000" in text:
        text = _FIFTH_DECIMAL.sub(_repr_fifth_decimal, text)
    return text[1:]


def _columns() -> list[str]:
    cols = ["cycle", "t"]
    for s in SIDES:
        cols += [f"true_{s}_{a}" for a in POSE_AXES] + [f"est_{s}_{a}" for a in POSE_AXES] + [f"des_{s}_{a}" for a in POSE_AXES]
        cols += [f"dkp_iter_{s}", f"dkp_res_{s}", f"otd_iter_{s}", f"wres_{s}"]
        cols += [f"wrench_{s}_{a}" for a in WRENCH]
        cols += [f"sp_{s}{i}" for i in CABLES] + [f"meas_{s}{i}" for i in CABLES]
        cols += [f"state_{s}{i}" for i in CABLES] + [f"slack_{s}", f"step_limited_{s}", f"eq_yielded_{s}"]
        cols += [f"ieta_{m}_{s}" for m in METHODS] + [f"ieta_end_{s}"]
        cols += [f"contact_{s}_{c}" for c in CONTACT]
        cols += [f"foot_{s}_{f}" for f in FOOT_FIELDS]
        cols += [f"fts_{s}_{a}" for a in WRENCH]
    cols += ["missing", "rejected", "safety", "wall_cycle_us", "wall_update_us", "wall_late_us"]
    return cols


# Columns whose values are ints (NaN where the cycle had none): the ring holds
# floats, and an int is written as str writes an int ("3", not "3.0").
_INT_COLUMNS = re.compile(r"cycle|dkp_iter_.|otd_iter_.|state_.\d+|step_limited_.|eq_yielded_.|contact_._loaded|"
                          r"missing|rejected|safety")


class _Platform:
    """One platform's columns in a row: a slice for each group, in :func:`_columns`' order."""

    def __init__(self, index: dict[str, int], s: str):
        def run(first: str, n: int) -> slice:
            return slice(index[first], index[first] + n)
        n = CABLES_PER_PLATFORM
        self.true, self.est, self.des = (run(f"{g}_{s}_x", 6) for g in ("true", "est", "des"))
        self.solved = run(f"dkp_iter_{s}", 4)
        self.wrench, self.sp, self.meas = run(f"wrench_{s}_fx", 6), run(f"sp_{s}1", n), run(f"meas_{s}1", n)
        self.state = run(f"state_{s}1", n)
        self.managed = run(f"slack_{s}", 3)  # slack, step_limited, eq_yielded
        self.ieta = run(f"ieta_{METHODS[0]}_{s}", len(METHODS) + 1)  # and ieta_end
        self.contact = run(f"contact_{s}_{CONTACT[0]}", len(CONTACT))
        self.foot = run(f"foot_{s}_{FOOT_FIELDS[0]}", len(FOOT_FIELDS))
        self.fts = run(f"fts_{s}_fx", 6)
        self.computed = slice(self.est.start, self.sp.stop)  # the controller's: NaN in a cycle without an update
        self.managed_all = slice(self.state.start, self.ieta.stop)


class CycleLog:
    """Writer of ``cycles.csv`` and of ``events.csv`` (interference events).

    A cycle's row is filled into a ring of rows allocated at the start (one per
    job the ``writer`` lets wait) and formatted and written by the writer
    (:class:`~cdli_hil.cycle.logwriter.LogWriter`: by its thread in ``run``, at
    once in ``simulate``), the bytes ``format_row`` gives of the row as Python ints
    and floats."""

    def __init__(self, path: Path, loaded_contact_n: float, writer: LogWriter | None = None):
        """``loaded_contact_n``: above this tension a released cable in contact is loaded
        (twice ``[tension] min_n``); ``writer`` the log writer (default: one writing at once)."""
        self.path = path
        self.loaded_contact_n = loaded_contact_n
        self.columns = _columns()
        self.writer = LogWriter(threaded=False) if writer is None else writer
        self.cycles_heard = 0  # cycles in which the rig reported at least one cable length
        # Per message, the cycles it was missing in and its rejected frames by kind: the
        # log's columns count them per cycle, summary.json names them (frame_report).
        self._missing: Counter[str] = Counter()
        self._rejections: Counter[tuple[str, str]] = Counter()
        index = {name: i for i, name in enumerate(self.columns)}
        self._platforms = [_Platform(index, s) for s in SIDES]
        self._ints = [i for i, name in enumerate(self.columns) if _INT_COLUMNS.fullmatch(name)]
        # A slot is free again once its job is done: no more slots than jobs may wait.
        self._ring = np.zeros((self.writer.depth if self.writer.threaded else 1, len(self.columns)))
        self._next = 0
        self._file = open(path, "wb")
        self._file.write((",".join(self.columns) + "\n").encode())
        self._file.flush()
        self._events = open(path.with_name("events.csv"), "w", newline="")
        self._events.write("cycle,kind,pair,cable,steps\n")

    def record(self, t: float, inputs: CycleInputs, update: CycleUpdate | None,
               safety_code: int, wall_cycle_us: float, wall_update_us: float, wall_late_us: float) -> None:
        """Fill the cycle's row into the ring and hand it to the writer."""
        slot = self._next
        self._next = (slot + 1) % len(self._ring)
        row = self._ring[slot]
        row[0], row[1] = inputs.cycle, t
        self.cycles_heard += bool(inputs.lengths_fresh.any())
        for p, c in enumerate(self._platforms):
            row[c.true] = inputs.true_poses[p]
            if update is None:
                row[c.computed] = np.nan
                row[c.managed_all] = np.nan
            else:
                rec, managed = update.platforms[p], update.management
                row[c.est], row[c.des] = rec.estimate[0], rec.desired[0]
                row[c.solved] = (rec.dkp.iterations, rec.dkp.residual_rms_m, rec.otd.iterations, rec.otd.residual)
                row[c.wrench], row[c.sp] = rec.wrench, rec.setpoints
                row[c.state] = managed.states[CABLES_PER_PLATFORM * p:CABLES_PER_PLATFORM * (p + 1)]
                row[c.managed] = (rec.otd.slack, managed.step_limited[p], rec.equilibrium_yielded)
                row[c.ieta.start:c.ieta.stop - 1] = managed.ieta[p]
                row[c.ieta.stop - 1] = managed.end_steps[p]
            row[c.meas] = inputs.tensions[p]
            self._contact(inputs.contacts[p], row[c.contact])
            row[c.foot] = inputs.feet[p]
            row[c.fts] = inputs.foot_wrench[p]
        row[-6:] = (len(inputs.missing), inputs.rejected, safety_code, wall_cycle_us, wall_update_us, wall_late_us)
        if inputs.missing:
            self._missing.update(inputs.missing)
        if inputs.rejections:
            self._rejections.update(inputs.rejections)
        events = None
        if update is not None and update.management.events:
            events = "".join(f"{inputs.cycle},{e.kind},{e.pair},{e.cable},{e.steps!r}\n"
                             for e in update.management.events)
        self.writer.submit(self._write, slot, events)

    def _write(self, slot: int, events: str | None) -> None:
        """The writer's job: the row in ``slot`` (and the cycle's events) to the files."""
        values = self._ring[slot].tolist()
        for i in self._ints:
            v = values[i]
            if v == v:  # not NaN
                values[i] = int(v)
        self._file.write(format_row(values) + b"\n")
        self._file.flush()
        if events is not None:
            self._events.write(events)
            self._events.flush()

    def frame_report(self) -> dict:
        """``summary.json``'s frames by message: the cycles each was missing in, its
        rejected frames by kind (:data:`~cdli_hil.cycle.data.REJECTIONS`), the
        worst first, and the rejected frames of all messages by kind."""
        rejected: dict[str, Counter[str]] = {}
        for (message, kind), count in self._rejections.items():
            rejected.setdefault(message, Counter())[kind] = count
        worst = sorted(rejected, key=lambda m: (-rejected[m].total(), m))
        return {
            "frames_missing_by_message": dict(sorted(self._missing.items(), key=lambda item: (-item[1], item[0]))),
            "frames_rejected_by_kind": {kind: sum(c[kind] for c in rejected.values()) for kind in REJECTIONS},
            "frames_rejected_by_message": {m: {kind: rejected[m][kind] for kind in REJECTIONS if rejected[m][kind]}
                                           for m in worst},
        }

    def _contact(self, contact: np.ndarray, out: np.ndarray) -> None:
        """A platform's contact columns into ``out``: its fields (depth in mm) and the loaded flag."""
        out[:-1] = contact
        out[_DEPTH] *= 1000.0
        if np.isnan(contact[_RELEASED]):
            out[-1] = np.nan
        else:
            out[-1] = contact[_RELEASED] > 0 and contact[_TENSION] > self.loaded_contact_n

    def close(self) -> None:
        """Close the files (the writer's jobs for them done first: :meth:`LogWriter.close`)."""
        self._file.close()
        self._events.close()


def log_sha256(path: Path) -> str:
    """SHA-256 of the per-cycle log without its wall-clock columns."""
    digest = hashlib.sha256()
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        keep = [i for i, name in enumerate(header) if not name.startswith("wall_")]
        for row in [header, *reader]:
            digest.update((",".join(row[i] for i in keep) + "\n").encode())
    return digest.hexdigest()


def _stats(values: np.ndarray) -> dict[str, float]:
    values = values[np.isfinite(values)]
    if len(values) == 0:
        return {"rms": None, "max": None}
    return {"rms": float(np.sqrt(np.mean(values**2))), "max": float(np.max(np.abs(values)))}


def _finite_max(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return float(values.max()) if len(values) else None


def _finite_min(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return float(values.min()) if len(values) else None


def _percentiles(values: np.ndarray) -> dict[str, float | None]:
    keys = (("p50", 50), ("p99", 99), ("max", 100))
    return {k: float(np.percentile(values, q)) if len(values) else None for k, q in keys}


def summarise(path: Path, rate_hz: float, safety_state: str, extra: dict | None = None,
              sole_height_m: float | None = None) -> dict:
    """Build ``summary.json`` content from the per-cycle log and the events beside
    it; each platform's haptic figures from the simulator's truth (:mod:`.scoring`:
    the foot's offset needs the platform's ``sole_height_m``, ``[walker]``'s)."""
    log = load_log(path)
    events_path = path.with_name("events.csv")
    events = load_events(events_path) if events_path.exists() else None
    platforms = {}
    setpoints, measured = [], []
    for s, name in zip(SIDES, PLATFORM_NAMES):
        true = np.column_stack([log[f"true_{s}_{a}"] for a in POSE_AXES[:3]])
        des = np.column_stack([log[f"des_{s}_{a}"] for a in POSE_AXES[:3]])
        err_mm = 1000.0 * np.linalg.norm(true - des, axis=1)
        platforms[name] = {
            "tracking_error_mm": _stats(err_mm),
            "wrench_residual_n": _stats(log[f"wres_{s}"]),
            "dkp_iterations_max": _finite_max(log[f"dkp_iter_{s}"]),
            **contact_summary(log, s, 1.0 / rate_hz),
            **haptic_summary(log, events, s, 1.0 / rate_hz, sole_height_m),
        }
        setpoints.append(np.column_stack([log[f"sp_{s}{i}"] for i in CABLES]))
        measured.append(np.column_stack([log[f"meas_{s}{i}"] for i in CABLES]))
    sp = np.hstack(setpoints)
    valid = np.all(np.isfinite(sp), axis=1)
    sp = sp[valid]
    steps = np.abs(np.diff(sp, axis=0)) if len(sp) > 1 else np.zeros((1, len(SIDES) * CABLES_PER_PLATFORM))
    summary = {
        "cycles": int(len(log["cycle"])),
        "rate_hz": rate_hz,
        "platforms": platforms,
        "tension_n": {"min": float(sp.min()) if len(sp) else None, "max": float(sp.max()) if len(sp) else None},
        "measured_tension_n": {"min": _finite_min(np.hstack(measured)), "max": _finite_max(np.hstack(measured))},
        "max_tension_step_n": float(steps.max()),
        "safety_state": safety_state,
        "frames_missing": int(log["missing"].sum()),
        "frames_rejected": int(log["rejected"].sum()),
        "cycle_time_us": _percentiles(log["wall_cycle_us"]),
        "wakeup_lateness_us": _percentiles(log["wall_late_us"]),
        "update_time_us": _percentiles(log["wall_update_us"]),
        "log_sha256": log_sha256(path),
    }
    if extra:
        summary.update(extra)
    return summary


def _figure(value: float | None, spec: str, unit: str = "") -> str:
    """A summary figure formatted, or "n/a" where the run had none to give."""
    return "n/a" if value is None else f"{value:{spec}}{unit}"


def _figures(stats: dict[str, float | None], spec: str, unit: str) -> str:
    """``rms 1 N, max 2 N`` or ``p50 .., p99 .., max ..``: each figure of ``stats``, "n/a" where missing."""
    return ", ".join(f"{k} {_figure(v, spec, unit)}" for k, v in stats.items())


def format_summary(summary: dict) -> str:
    """The summary as the table ``simulate`` and ``run`` print. Any figure may be
    missing: no true pose without the simulator's SIM_TRUTH frames (real
    firmware sends none), no setpoint when the run tripped before its first
    write or heard nothing."""
    lines = [f"{'cycles':<28}{summary['cycles']} at {summary['rate_hz']:g} Hz ({summary['mode']})"]
    for name, p in summary["platforms"].items():
        te, wr = p["tracking_error_mm"], p["wrench_residual_n"]
        if te["rms"] is None:
            lines.append(f"{name + ' tracking error':<28}n/a (no true pose: only the simulator's SIM_TRUTH frames carry it)")
        else:
            lines.append(f"{name + ' tracking error':<28}rms {te['rms']:.3f} mm, max {te['max']:.3f} mm")
        lines.append(f"{name + ' wrench residual':<28}{_figures(wr, '.2e', ' N')}")
        if p.get("contacts") is not None:  # only the simulator's SIM_CONTACT frames carry them
            lines.append(f"{name + ' cable contacts':<28}{p['contacts']}, {p['contact_s']:.3f} s in contact, "
                         f"{p['loaded_contact_s']:.3f} s loaded, deepest {_figure(p['max_depth_mm'], '.3f', ' mm')}")
        lines += _haptic_lines(name, p)
    tn = summary["tension_n"]
    if tn["min"] is None:
        lines.append(f"{'tension setpoints':<28}none sent")
    else:
        lines.append(f"{'tension setpoints':<28}{tn['min']:.1f} .. {tn['max']:.1f} N, "
                     f"largest step {summary['max_tension_step_n']:.1f} N")
    ct = summary["cycle_time_us"]
    lines.append(f"{'cycle time':<28}{_figures(ct, '.0f', ' us')}")
    if summary["mode"] == "lock-step":
        lines.append(f"{'simulation speed':<28}{_figure(summary['sim_speed_x_realtime'], '.1f', ' x real time')}")
    else:
        lines.append(f"{'wake-up lateness':<28}{_figures(summary['wakeup_lateness_us'], '.0f', ' us')}")
    overruns = summary.get("overruns") or 0
    lines.append(f"{'overruns':<28}" + (f"{overruns} cycle(s) skipped" if overruns else "none"))
    lines += _frame_lines(summary)
    lines.append(f"{'safety state':<28}{summary['safety_state']}" + (f" ({summary['trip']})" if summary["trip"] else ""))
    lines.append(f"{'log sha256':<28}{summary['log_sha256'][:16]}...")
    return "\n".join(lines)


NO_TRUTH = "n/a (no truth: only the simulator's SIM_FOOT frames carry it)"


def _haptic_lines(name: str, platform: dict) -> list[str]:
    """The platform's haptic figures (:mod:`.scoring`), a missed target marked
    with its limit; "n/a" without the truth."""
    missed = {t.figure: [] for t in TARGETS}
    for t in TARGETS:
        judged = platform["targets"][t.name]
        if judged["met"] is False:
            missed[t.figure].append(f"{t.part + ' ' if t.part else ''}> {t.limit:g} {t.unit}")
    mark = {figure: f"  MISSED ({', '.join(m)})" if m else "" for figure, m in missed.items()}
    force, offset, drift, felt = (platform[k] for k in ("interaction_force_n", "foot_offset_mm", "walker_drift_m",
                                                       "release_felt_n"))
    rows = [("swing force", None if force["swing_rms"] is None else _figures(
                {"rms": force["swing_rms"], "max": force["swing_max"]}, ".1f", " N"), "interaction_force_n"),
            ("foot offset", None if offset["rms"] is None else _figures(offset, ".1f", " mm"), "foot_offset_mm"),
            ("walker drift", _figure(drift, ".3f", " m") if drift is not None else None, "walker_drift_m"),
            ("release felt", None if felt["count"] is None else
             (f"max {felt['max']:.1f} N over {felt['count']} release(s)" if felt["count"] else "no release scored")
             + (f", {felt['skipped']} at a step on or off (not scored)" if felt["skipped"] else ""), "release_felt_n")]
    return [f"{name + ' ' + label:<28}" + (NO_TRUTH if text is None else text + mark[figure])
            for label, text, figure in rows]


WORST_SHOWN = 3  # messages named per line of the printed table


def _worst(counts: dict[str, int]) -> str:
    """``40: WINCH_L6_FB 20, WINCH_R1_FB 20``: the total and the worst messages, or "none"."""
    shown = [f"{m} {n}" for m, n in sorted(counts.items(), key=lambda item: (-item[1], item[0])) if n]
    if not shown:
        return "none"
    more = f", and {len(shown) - WORST_SHOWN} more" if len(shown) > WORST_SHOWN else ""
    return f"{sum(counts.values())}: {', '.join(shown[:WORST_SHOWN])}{more}"


def _frame_lines(summary: dict) -> list[str]:
    """The table's frames missing, late and otherwise rejected, by message; a
    summary from a rig that names no rejections gives their count alone."""
    by_message = summary["frames_rejected_by_message"]
    late = {m: kinds.get("late", 0) for m, kinds in by_message.items()}
    other = {f"{m} {kind}": n for m, kinds in by_message.items() for kind, n in kinds.items() if kind != "late"}
    named = sum(summary["frames_rejected_by_kind"].values())
    lines = [f"{'frames missing':<28}{_worst(summary['frames_missing_by_message'])}",
             f"{'frames late':<28}{_worst(late)}",
             f"{'frames rejected (not late)':<28}{_worst(other)}"]
    if summary["frames_rejected"] > named:
        lines.append(f"{'frames rejected, unnamed':<28}{summary['frames_rejected'] - named} (the rig names no message)")
    return lines


def write_summary(out: Path, summary: dict) -> None:
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")


def plot_run(out: Path, log_path: Path) -> list[Path]:
    """Tensions per cable and tracking error, as PNG files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = load_log(log_path)
    t = log["t"]
    paths = []
    fig, axes = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for ax, s, name in zip(axes, SIDES, PLATFORM_NAMES):
        for i in CABLES:
            ax.plot(t, log[f"sp_{s}{i}"], lw=1, label=f"cable {i}")
        ax.set_ylabel(f"{name} setpoint [N]")
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=CABLES_PER_PLATFORM, fontsize=7, loc="upper center")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Cable tension setpoints (OTD)")
    fig.tight_layout()
    paths.append(out / "tensions.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(10, 4))
    for s, name in zip(SIDES, PLATFORM_NAMES):
        true = np.column_stack([log[f"true_{s}_{a}"] for a in POSE_AXES[:3]])
        des = np.column_stack([log[f"des_{s}_{a}"] for a in POSE_AXES[:3]])
        ax.plot(t, 1000 * np.linalg.norm(true - des, axis=1), lw=1, label=name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("|p - p_d| [mm]")
    ax.set_title("Tracking error (true platform position vs desired gait)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    paths.append(out / "tracking.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths

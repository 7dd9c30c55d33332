"""``cdli-hil experiment ieta``: the paper's section V on the default trial,
scored against the simulator's physics.

Runs the trial twice, IETA off (a cable is released at contact, Fig. 6) and on
(committed releases ramp down, Fig. 8). Every physical touch of two cables
comes from the simulator's contact truth (``contact_<side>_*``: which cable
wraps over which, the time since they touched; :mod:`cdli_hil.runtime.runfolder`
reads them), never from the controller's own model. Per touch:

- the released cable's measured tension at the touch (the purpose: at most twice
  the minimum) and the time it then spent loaded in contact;
- the ramp's lead: from the release's commit to the touch, in steps, and whether
  its setpoint rose in between;
- each IETA method's prediction (all of them logged, whatever ``[interference]
  log_predictors`` says) against the continuous touch time: its error at
  the commit (NaN: no prediction there, listed as missed; at or beyond the
  horizon: out of it), and the largest error over the cycles from the commit on;
- the largest one-step tension change around it, with IETA and without;
- the change of the foot's force the walker felt at the release (the paper: the
  user must not feel an interference), with IETA and without
  (:func:`cdli_hil.runtime.scoring.felt_change`; None without the simulator's
  truth of the foot).

Commitments that lapsed without a touch (grazes) are listed apart. Figures like
the paper's Figs 5-8, one of the released cable's tension around each touch, and
``ieta_report.json``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from ..config import SIDES, Config
from ..interference.distances import RELEASED
from ..interference.manager import METHODS
from ..runtime.runfolder import RunFolder, Touch
from ..runtime.scoring import felt_at_releases, release_cycles
from .simulate import simulate

WINDOW = 10  # cycles around a touch searched for its tension steps
FIG9_SPAN = (-25, 10)  # cycles around the touch in the tension figure


def _commit(touch: Touch, events: list[dict]) -> int | None:
    """The cycle the release of the touch's pair was committed in, before the
    touch and not ended or lapsed since (None: not committed before the touch)."""
    commits = [int(e["cycle"]) for e in events if e["kind"] == "commit" and e["pair"] == touch.pair
               and int(e["cycle"]) <= touch.first and not any(x["kind"] in ("end", "lapse") and x["pair"] == touch.pair
                                                              and int(e["cycle"]) <= int(x["cycle"]) < touch.first
                                                              for x in events)]
    return min(commits) if commits else None


def _found(run: RunFolder) -> list[Touch]:
    found = run.touches
    if found is None:
        raise ValueError(f"{run.path / 'cycles.csv'}: no contact_<side>_* columns: the rig reports no contacts")
    return found


def _scored(touch: Touch, run: RunFolder) -> dict:
    commit = _commit(touch, run.events)
    setpoints = run.log[f"sp_{touch.released}"]
    return {**asdict(touch), "loaded_contact_s": touch.loaded_cycles * run.period_s, "commit": commit,
            "setpoint_rose": commit is not None and bool(np.any(np.diff(setpoints[commit:touch.first + 1]) > 1e-9))}


def scored_touches(out: Path) -> list[dict]:
    """The physical touches of run folder ``out`` (:class:`~cdli_hil.runtime.runfolder.Touch`'s
    fields), each with the time its released cable was loaded in contact, the
    cycle its release was committed in (None: not before the touch) and whether
    its setpoint rose between the commit and the touch."""
    run = RunFolder(out)
    return [_scored(t, run) for t in _found(run)]


def _largest_step(log: dict, side: str, first: int, last: int) -> float:
    sp = np.column_stack([log[f"sp_{side}{i}"] for i in range(1, 9)])
    lo, hi = max(first - WINDOW, 1), min(last + WINDOW, len(sp) - 1)
    return float(np.nanmax(np.abs(np.diff(sp[lo - 1:hi + 1], axis=0)))) if hi > lo else float("nan")


def felt_at_touch(run: RunFolder, touch: Touch) -> float | None:
    """The felt change at the release of the touch's pair nearest the touch (within
    WINDOW cycles); None: no such release, or it was not scored (no truth of the
    foot, a step on or off within its span)."""
    begins = [k for k in release_cycles([e for e in run.events if e["pair"] == touch.pair], touch.side)
              if abs(k - touch.at) <= WINDOW]
    if not begins:
        return None
    felt = felt_at_releases(run.log, touch.side, [min(begins, key=lambda k: abs(k - touch.at))], run.period_s)
    return None if felt is None or not np.isfinite(felt[0]) else felt[0]


def _prediction(log: dict, touch: Touch, commit: int | None, horizon: int) -> dict[str, dict]:
    """Each method's error (predicted minus true steps to the touch) at the
    commit, and the largest over the cycles from the commit to the touch or to
    the controller's own contact (at eps_e: from then on the pair is no longer
    IETA's), whichever is first."""
    out = {}
    first = commit if commit is not None else max(int(touch.at) - horizon, 0)
    released = np.flatnonzero(log[f"state_{touch.released}"][first:] == RELEASED)
    last = min(int(np.ceil(touch.at)), first + int(released[0]) if len(released) else len(log["t"]))
    for m in METHODS:
        predicted = log[f"ieta_{m}_{touch.side}"]
        errors, missed, beyond = [], 0, 0
        for k in range(first, last):
            if not np.isfinite(predicted[k]):
                missed += 1
            elif predicted[k] >= horizon:
                beyond += 1
            else:
                errors.append(predicted[k] - (touch.at - k))
        at_commit = None
        if commit is not None and np.isfinite(predicted[commit]) and predicted[commit] < horizon:
            at_commit = float(predicted[commit] - (touch.at - commit))
        out[m] = {"error_at_commit_steps": at_commit, "largest_error_steps": float(np.max(np.abs(errors))) if errors else None,
                  "missed_cycles": missed, "out_of_horizon_cycles": beyond}
    return out


def run_ieta_experiment(config: Config, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    runs = {}
    for name, enabled in (("ieta_off", False), ("ieta_on", True)):
        # every predictor logged, whatever log_predictors says: the experiment compares them
        cfg = replace(config, interference=replace(config.interference, ieta_enabled=enabled, log_predictors="all"))
        runs[name] = simulate(cfg, out / name, show_progress=False, overwrite=True)  # the experiment's own folders
    folders = {name: RunFolder(out / name) for name in runs}
    logs = {name: folder.log for name, folder in folders.items()}
    found = {name: _found(folder) for name, folder in folders.items()}
    horizon, events = config.horizon_steps, folders["ieta_on"].events
    rows = []
    for touch in found["ieta_on"]:
        twins = [t for t in found["ieta_off"] if t.pair == touch.pair]
        twin = min(twins, key=lambda t: abs(t.at - touch.at)) if twins else None
        scored = _scored(touch, folders["ieta_on"])
        commit = scored["commit"]
        rows.append({
            **scored,
            "lead_steps": None if commit is None else touch.at - commit,
            "max_step_with_ieta_n": _largest_step(logs["ieta_on"], touch.side, int(touch.at), touch.until),
            "max_step_without_ieta_n": None if twin is None else _largest_step(logs["ieta_off"], twin.side,
                                                                               int(twin.at), twin.until),
            "tension_at_touch_without_ieta_n": None if twin is None else twin.tension_at_touch_n,
            "felt_change_n": felt_at_touch(folders["ieta_on"], touch),
            "felt_change_without_ieta_n": None if twin is None else felt_at_touch(folders["ieta_off"], twin),
            "prediction": _prediction(logs["ieta_on"], touch, commit, horizon),
        })
    on, chosen = logs["ieta_on"], config.interference.ieta_method
    at_commit = [abs(r["prediction"][chosen]["error_at_commit_steps"]) for r in rows
                 if r["prediction"][chosen]["error_at_commit_steps"] is not None]
    report = {
        "config": str(config.path),
        "max_tension_step_allowed_n": config.interference.max_tension_rate_n_s * config.control.period_s,
        "loaded_above_n": 2 * config.tension.min_n,
        "chosen_method": chosen,
        "commit_margin_steps": config.interference.commit_margin_s * config.control.rate_hz,
        "chosen_largest_error_at_commit_steps": max(at_commit) if at_commit else None,
        "runs": {name: {"safety_state": r.summary["safety_state"], "max_tension_step_n": r.summary["max_tension_step_n"],
                        "touches": len(found[name]),
                        "loaded_touches": sum(t.tension_at_touch_n > 2 * config.tension.min_n for t in found[name]),
                        "max_tension_at_touch_n": max((t.tension_at_touch_n for t in found[name]), default=None),
                        "loaded_contact_s": sum(t.loaded_cycles for t in found[name]) * folders[name].period_s,
                        "trip": r.summary["trip"]} for name, r in runs.items()},
        "wrench_residual_with_ieta_n": {s: float(np.nanmax(on[f"wres_{s}"])) for s in SIDES},
        "cycles_step_limit_won": {s: int(np.nansum(on[f"step_limited_{s}"])) for s in SIDES},
        "cycles_equilibrium_yielded": {s: int(np.nansum(on[f"eq_yielded_{s}"])) for s in SIDES},
        "touches": rows,
        "grazes": [{"cycle": int(e["cycle"]), "pair": e["pair"], "cable": e["cable"]}
                   for e in events if e["kind"] == "lapse"],
    }
    (out / "ieta_report.json").write_text(json.dumps(report, indent=2) + "\n")
    _figures(out, logs, found, events, config)
    return report


def _figures(out: Path, logs: dict, found: dict, events: list[dict], config: Config) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    on, off = logs["ieta_on"], logs["ieta_off"]
    horizon, labels = config.horizon_steps, ("quadratic (6)", "quartic (11)", "sextic (11)", "model")

    # Fig. 5: every touch, every method, from before the commit to the touch, the horizon drawn.
    touched = found["ieta_on"]
    cols = 4
    rows = max(1, -(-len(touched) // cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.6 * rows), squeeze=False)
    for ax, touch in zip(axes.ravel(), touched):
        commit = _commit(touch, events)
        first = (commit if commit is not None else int(touch.at) - horizon) - 5
        k = np.arange(max(first, 0), int(np.ceil(touch.at)))
        for m, label in zip(METHODS, labels):
            ax.plot(k, on[f"ieta_{m}_{touch.side}"][k], marker=".", lw=1, label=label)
        ax.plot(k, touch.at - k, "k--", lw=1, label="true (simulator)")
        ax.axhline(horizon, color="grey", lw=0.8, ls=":", label="horizon")
        if commit is not None:
            ax.axvline(commit, color="tab:green", lw=0.8, label="commit")
        begins = [int(e["cycle"]) for e in events if e["kind"] == "begin" and e["pair"] == touch.pair
                  and abs(int(e["cycle"]) - touch.at) < 3]
        for b in begins:
            ax.axvline(b, color="tab:red", lw=0.8, label="begin")
        ax.set_yscale("symlog", linthresh=horizon)
        ax.set_title(f"{touch.pair} touch at {touch.at:.1f}", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(touched):]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=6)
    fig.supxlabel("cycle")
    fig.supylabel("steps to the contact")
    fig.suptitle("IETA per method against the simulator's touch (cf. the paper's Fig. 5)")
    fig.tight_layout()
    fig.savefig(out / "fig5_ieta.png", dpi=100)
    plt.close(fig)

    # Figs 6 and 8: both platforms, the touches marked, and a zoom on the first release.
    for log, name, title, run in ((off, "fig6_tensions_without_ieta.png", "without IETA (cf. Fig. 6)", "ieta_off"),
                                  (on, "fig8_tensions_with_ieta.png", "with IETA (cf. Fig. 8)", "ieta_on")):
        fig, axes = plt.subplots(3, 1, figsize=(11, 9))
        for ax, side in zip(axes[:2], SIDES):
            for i in range(1, 9):
                ax.plot(log["t"], log[f"sp_{side}{i}"], lw=1, label=f"cable {i}")
            for touch in found[run]:
                if touch.side == side:
                    ax.axvline(touch.at / config.control.rate_hz, color="k", lw=0.5, alpha=0.4)
            ax.set_ylabel(f"platform {side} setpoint [N]")
            ax.grid(alpha=0.3)
        axes[0].legend(ncol=8, fontsize=7)
        first = next((t for t in found[run]), None)
        if first is not None:
            k = np.arange(max(int(first.at) - 25, 0), min(int(first.at) + 15, len(log["t"])))
            for i in range(1, 9):
                axes[2].plot(log["t"][k], log[f"sp_{first.side}{i}"][k], marker=".", lw=1)
            axes[2].axvline(first.at / config.control.rate_hz, color="k", lw=0.8)
            axes[2].set_title(f"zoom: the release of {first.released} at its touch with {first.pair}", fontsize=9)
            axes[2].set_ylabel("setpoint [N]")
            axes[2].grid(alpha=0.3)
        axes[-1].set_xlabel("time [s] (vertical lines: the simulator's touches)")
        fig.suptitle(f"Cable tensions {title}")
        fig.tight_layout()
        fig.savefig(out / name, dpi=100)
        plt.close(fig)

    fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for ax, side in zip(axes, SIDES):
        for i in range(1, 9):
            ax.step(on["t"], on[f"state_{side}{i}"] + 0.04 * (i - 4.5), where="post", lw=1, label=f"cable {i}")
        ax.set_yticks([0, 1, 2], ["free", "released", "support"])
        ax.set_ylabel(f"platform {side}")
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=8, fontsize=7)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Cable states S (cf. Fig. 7)")
    fig.tight_layout()
    fig.savefig(out / "fig7_states.png", dpi=100)
    plt.close(fig)

    # The released cable's measured tension and setpoint around each touch.
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, (run, title) in zip(axes, (("ieta_off", "without IETA"), ("ieta_on", "with IETA"))):
        log = logs[run]
        for touch in found[run]:
            k = np.arange(max(int(touch.at) + FIG9_SPAN[0], 0), min(int(touch.at) + FIG9_SPAN[1], len(log["t"])))
            line, = ax.plot(k - touch.at, log[f"meas_{touch.released}"][k], lw=1)
            ax.plot(k - touch.at, log[f"sp_{touch.released}"][k], lw=0.8, ls=":", color=line.get_color())
        ax.axvline(0.0, color="k", lw=0.8)
        ax.axhline(2 * config.tension.min_n, color="tab:red", lw=0.8, ls="--", label="twice the minimum")
        ax.set_title(f"{title}: {len(found[run])} touches", fontsize=9)
        ax.set_xlabel("cycles from the touch")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("released cable: measured (solid), setpoint (dotted) [N]")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig9_release_tension.png", dpi=100)
    plt.close(fig)


def _felt_text(felt: float | None) -> str:
    return "-" if felt is None else f"{felt:.1f}"


def format_report(report: dict) -> str:
    lines = [f"{'run':<10}{'safety':<28}{'touches':>8}{'loaded':>8}{'max at touch N':>16}{'max step N':>12}"]
    for name, r in report["runs"].items():
        peak = "-" if r["max_tension_at_touch_n"] is None else f"{r['max_tension_at_touch_n']:.1f}"
        lines.append(f"{name:<10}{r['safety_state']:<28}{r['touches']:>8}{r['loaded_touches']:>8}{peak:>16}"
                     f"{r['max_tension_step_n']:>12.1f}")
    largest = report["chosen_largest_error_at_commit_steps"]
    lines.append(f"loaded: above {report['loaded_above_n']:.0f} N at the touch; allowed step "
                 f"{report['max_tension_step_allowed_n']:.1f} N; chosen method {report['chosen_method']}: largest "
                 f"error at the commit {'-' if largest is None else f'{largest:.2f}'} steps, commit margin "
                 f"{report['commit_margin_steps']:.1f} steps; equilibrium yielded to ramps in "
                 f"{report['cycles_equilibrium_yielded']} cycles")
    lines.append(f"{'pair':<7}{'touch':>8}{'rel':>5}{'lead':>6}{'T on':>7}{'T off':>7}{'step on':>9}{'step off':>9}"
                 f"{'felt on':>9}{'felt off':>9}" + "".join(f"{'err ' + m[:5]:>11}" for m in METHODS))
    for e in report["touches"]:
        lead = "-" if e["lead_steps"] is None else f"{e['lead_steps']:.1f}"
        off = "-" if e["tension_at_touch_without_ieta_n"] is None else f"{e['tension_at_touch_without_ieta_n']:.0f}"
        step_off = "-" if e["max_step_without_ieta_n"] is None else f"{e['max_step_without_ieta_n']:.0f}"
        errs = "".join(f"{'-' if v['error_at_commit_steps'] is None else format(v['error_at_commit_steps'], '+.2f'):>11}"
                       for v in e["prediction"].values())
        lines.append(f"{e['pair']:<7}{e['at']:>8.1f}{e['released']:>5}{lead:>6}{e['tension_at_touch_n']:>7.0f}{off:>7}"
                     f"{e['max_step_with_ieta_n']:>9.0f}{step_off:>9}{_felt_text(e['felt_change_n']):>9}"
                     f"{_felt_text(e['felt_change_without_ieta_n']):>9}{errs}")
    if report["grazes"]:
        lines.append("commitments that lapsed without a touch: "
                     + ", ".join(f"{g['pair']} at {g['cycle']}" for g in report["grazes"]))
    return "\n".join(lines)

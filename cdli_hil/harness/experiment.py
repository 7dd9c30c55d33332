"""``cdli-hil experiment ieta``: the paper's section V on the default trial.

Runs the trial twice, IETA off (a cable is released at contact, Fig. 6) and on
(predicted releases ramp down, Fig. 8), and compares, per interference event:
the largest one-step tension change, each predictor's error (quadratic eq. 6,
quartic and sextic eq. 11) against the contact that then happened, and the error
of the predicted end of the interference (eq. 6), over the prediction horizon.
Figures like the paper's Figs 5-8 and ``ieta_report.json``.
"""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..config import SIDES, Config
from ..interference.manager import METHODS
from ..runtime.runlog import load_log
from .simulate import simulate

WINDOW = 10  # cycles around an event searched for its tension steps


def _events(path: Path) -> list[dict]:
    """Interference events (begin to end) from ``events.csv``."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    open_events: dict[str, dict] = {}
    done = []
    for row in rows:
        cycle = int(row["cycle"])
        if row["kind"] == "begin":
            open_events[row["pair"]] = {"pair": row["pair"], "released": row["cable"], "begin": cycle, "end": None}
        elif row["kind"] == "end" and row["pair"] in open_events:
            event = open_events.pop(row["pair"])
            event["end"] = cycle
            done.append(event)
    done.extend(open_events.values())
    return sorted(done, key=lambda e: e["begin"])


def _platform(pair: str) -> str:
    return pair[0]


def _largest_step(log: dict, side: str, first: int, last: int) -> float:
    sp = np.column_stack([log[f"sp_{side}{i}"] for i in range(1, 9)])
    lo, hi = max(first - WINDOW, 1), min(last + WINDOW, len(sp) - 1)
    return float(np.nanmax(np.abs(np.diff(sp[lo - 1:hi + 1], axis=0)))) if hi > lo else float("nan")


def _prediction_errors(log: dict, side: str, begin: int, horizon: int) -> dict[str, float | None]:
    """Largest |predicted - actual| steps to the contact over the cycles before
    it where a method predicted the contact within the horizon."""
    out = {}
    for m in METHODS:
        errors = []
        for k in range(max(begin - horizon, 0), begin):
            predicted = log[f"ieta_{m}_{side}"][k]
            if np.isfinite(predicted) and predicted < horizon:
                errors.append(abs(predicted - (begin - k)))
        out[m] = float(max(errors)) if errors else None
    return out


def _end_prediction_error(log: dict, side: str, end: int | None, horizon: int) -> float | None:
    """The same for the end of the interference (eq. 6)."""
    if end is None:
        return None
    errors = [abs(log[f"ieta_end_{side}"][k] - (end - k)) for k in range(max(end - horizon, 0), end)
              if np.isfinite(log[f"ieta_end_{side}"][k]) and log[f"ieta_end_{side}"][k] < horizon]
    return float(max(errors)) if errors else None


def run_ieta_experiment(config: Config, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    runs = {}
    for name, enabled in (("ieta_off", False), ("ieta_on", True)):
        cfg = replace(config, interference=replace(config.interference, ieta_enabled=enabled))
        runs[name] = simulate(cfg, out / name, show_progress=False)
    logs = {name: load_log(out / name / "cycles.csv") for name in runs}
    events = {name: _events(out / name / "events.csv") for name in runs}
    horizon = config.interference.horizon_steps
    rows = []
    for event in events["ieta_on"]:
        side = _platform(event["pair"])
        end = event["end"] if event["end"] is not None else event["begin"]
        twins = [e for e in events["ieta_off"] if e["pair"] == event["pair"]]
        twin = min(twins, key=lambda e: abs(e["begin"] - event["begin"])) if twins else None
        rows.append({
            **event,
            "max_step_without_ieta_n": None if twin is None else _largest_step(
                logs["ieta_off"], side, twin["begin"], twin["end"] or twin["begin"]),
            "max_step_with_ieta_n": _largest_step(logs["ieta_on"], side, event["begin"], end),
            "prediction_error_steps": _prediction_errors(logs["ieta_on"], side, event["begin"], horizon),
            "end_prediction_error_steps": _end_prediction_error(logs["ieta_on"], side, event["end"], horizon),
        })
    max_step = config.interference.max_tension_rate_n_s * config.control.period_s
    on = logs["ieta_on"]
    report = {
        "config": str(config.path),
        "max_tension_step_allowed_n": max_step,
        "runs": {name: {"safety_state": r.summary["safety_state"], "max_tension_step_n": r.summary["max_tension_step_n"],
                        "events": len(events[name]), "trip": r.summary["trip"]} for name, r in runs.items()},
        "wrench_residual_with_ieta_n": {s: float(np.nanmax(on[f"wres_{s}"])) for s in SIDES},
        "cycles_step_limit_won": {s: int(np.nansum(on[f"step_limited_{s}"])) for s in SIDES},
        "cycles_equilibrium_yielded": {s: int(np.nansum(on[f"eq_yielded_{s}"])) for s in SIDES},
        "events": rows,
    }
    (out / "ieta_report.json").write_text(json.dumps(report, indent=2) + "\n")
    _figures(out, logs, events)
    return report


def _figures(out: Path, logs: dict, events: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = events["ieta_on"][0] if events["ieta_on"] else None
    side = _platform(first["pair"]) if first else "L"
    on, off = logs["ieta_on"], logs["ieta_off"]
    t = on["t"]

    fig, axes = plt.subplots(max(1, min(3, len(events["ieta_on"]))), 1, figsize=(9, 7), squeeze=False)
    for ax, event in zip(axes[:, 0], events["ieta_on"][:3]):
        s = _platform(event["pair"])
        k = np.arange(max(event["begin"] - 15, 0), event["begin"] + 1)
        for m, label in zip(METHODS, ("quadratic (6)", "quartic (11)", "sextic (11)")):
            ax.plot(k, on[f"ieta_{m}_{s}"][k], marker=".", label=label)
        ax.plot(k, event["begin"] - k, "k--", lw=1, label="actual")
        ax.set_ylim(0, 20)
        ax.set_ylabel(f"IETA [steps] {event['pair']}")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[-1, 0].set_xlabel("cycle")
    fig.suptitle("IETA to the contact per step (cf. the paper's Fig. 5)")
    fig.tight_layout()
    fig.savefig(out / "fig5_ieta.png", dpi=110)
    plt.close(fig)

    for log, name, title in ((off, "fig6_tensions_without_ieta.png", "without IETA (cf. Fig. 6)"),
                             (on, "fig8_tensions_with_ieta.png", "with IETA (cf. Fig. 8)")):
        fig, ax = plt.subplots(figsize=(10, 4))
        for i in range(1, 9):
            ax.plot(log["t"], log[f"sp_{side}{i}"], lw=1, label=f"cable {i}")
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"platform {side} setpoint [N]")
        ax.set_title(f"Cable tensions {title}")
        ax.grid(alpha=0.3)
        ax.legend(ncol=8, fontsize=7)
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(10, 3.5))
    for i in range(1, 9):
        ax.step(t, on[f"state_{side}{i}"] + 0.04 * (i - 4.5), where="post", lw=1, label=f"cable {i}")
    ax.set_yticks([0, 1, 2], ["free", "released", "support"])
    ax.set_xlabel("time [s]")
    ax.set_title(f"Cable states S, platform {side} (cf. Fig. 7)")
    ax.grid(alpha=0.3)
    ax.legend(ncol=8, fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig7_states.png", dpi=110)
    plt.close(fig)


def format_report(report: dict) -> str:
    lines = [f"{'run':<10}{'safety':<28}{'events':>7}{'max step N':>12}"]
    for name, r in report["runs"].items():
        lines.append(f"{name:<10}{r['safety_state']:<28}{r['events']:>7}{r['max_tension_step_n']:>12.1f}")
    lines.append(f"allowed step with IETA: {report['max_tension_step_allowed_n']:.1f} N; "
                 f"wrench residual with IETA: L {report['wrench_residual_with_ieta_n']['L']:.2f} N, "
                 f"R {report['wrench_residual_with_ieta_n']['R']:.2f} N; step limit won in "
                 f"{report['cycles_step_limit_won']} cycles; equilibrium yielded to ramps in "
                 f"{report['cycles_equilibrium_yielded']} cycles")
    lines.append(f"{'pair':<7}{'begin':>6}{'end':>6}{'rel':>5}{'step off':>10}{'step on':>9}"
                 + "".join(f"{'err ' + m[:5]:>12}" for m in METHODS) + f"{'err end':>9}")
    for e in report["events"]:
        off = "-" if e["max_step_without_ieta_n"] is None else f"{e['max_step_without_ieta_n']:.1f}"
        errs = "".join(f"{'-' if v is None else f'{v:.2f}':>12}" for v in e["prediction_error_steps"].values())
        end_err = e["end_prediction_error_steps"]
        errs += f"{'-' if end_err is None else f'{end_err:.2f}':>9}"
        lines.append(f"{e['pair']:<7}{e['begin']:>6}{e['end'] if e['end'] is not None else '-':>6}{e['released']:>5}"
                     f"{off:>10}{e['max_step_with_ieta_n']:>9.1f}{errs}")
    return "\n".join(lines)

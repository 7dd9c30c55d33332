"""``cdli-hil workspace``: check a geometry along the default gait of both feet.

For every sampled instant of the trial it evaluates the desired poses of both
platforms and reports the wrench-closure margin (:mod:`workspace`) and, for all
120 cable pairs (28 per platform, 64 across), the minimal distance L_md where the
common perpendicular falls on both cables (eqs 1, 2, 4), the sign changes of L_md
(crossings, eq. 3) and the number of separate interference events
(|L_md| <= eps_e, eq. 5).
"""

from __future__ import annotations

import numpy as np

from ..config import CABLES_PER_PLATFORM, Config, cable_label
from ..control.gait import GaitTrajectory
from ..interference.distances import CablePairs, inside_segments, pair_distances
from ..kinematics.geometry import cable_vectors, wrench_matrix
from ..kinematics.workspace import closure_margin


def workspace_report(config: Config, step_s: float = 0.01) -> dict:
    platforms = config.platforms
    trajectories = [GaitTrajectory.of_platform(config, i) for i in range(len(platforms))]
    anchors = np.vstack([p.anchors for p in platforms])
    pairs = CablePairs.build(anchors, np.repeat(np.arange(len(platforms)), CABLES_PER_PLATFORM))
    times = np.arange(0.0, config.trial.duration_s, step_s)
    eps_e = config.interference.eps_e_m
    margins = np.empty((len(times), len(platforms)))
    min_distance = np.full(len(pairs), np.inf)
    crossings = np.zeros(len(pairs), int)
    events = np.zeros(len(pairs), int)
    previous = None
    in_contact = np.zeros(len(pairs), bool)
    for k, t in enumerate(times):
        points, lengths = [], []
        for p, (platform, traj) in enumerate(zip(platforms, trajectories)):
            pose = traj.derivatives(t, order=0)[0]
            r, lens, units = cable_vectors(pose, platform.anchors, platform.attachments)
            margins[k, p] = closure_margin(wrench_matrix(r, units)).margin
            points.append(pose[:3] + r)
            lengths.append(lens)
        pf = np.vstack(points)
        lens = np.concatenate(lengths)
        i, j = pairs.first, pairs.second
        l_c1, l_c2, l_md = pair_distances(anchors[i], pf[i], anchors[j], pf[j])
        inside = inside_segments(l_c1, l_c2, lens[i], lens[j])
        min_distance = np.where(inside, np.minimum(min_distance, np.abs(l_md)), min_distance)
        if previous is not None:
            crossings += inside & (previous * l_md <= 0)
        contact = inside & (np.abs(l_md) <= eps_e)
        events += contact & ~in_contact
        in_contact = contact
        previous = l_md
    worst = np.argmin(margins, axis=0)
    report = {
        "config": str(config.path),
        "duration_s": config.trial.duration_s,
        "step_s": step_s,
        "eps_e_m": eps_e,
        "closure": {
            platform.name: {"min_margin": float(margins[worst[p], p]), "at_s": float(times[worst[p]]),
                            "mean_margin": float(margins[:, p].mean())}
            for p, platform in enumerate(platforms)
        },
        "closure_everywhere": bool(np.all(margins > 1e-6)),
        "pairs": [
            {"pair": f"{cable_label(a)}-{cable_label(b)}", "across": bool(across),
             "min_distance_mm": float(1000 * d) if np.isfinite(d) else None,
             "crossings": int(c), "interference_events": int(e)}
            for a, b, across, d, c, e in zip(pairs.first, pairs.second, pairs.across, min_distance, crossings, events)
        ],
    }
    report["pairs"].sort(key=lambda row: np.inf if row["min_distance_mm"] is None else row["min_distance_mm"])
    return report


def format_report(report: dict, top: int = 8) -> str:
    lines = [f"Workspace along the default gait ({report['duration_s']:g} s, step {report['step_s']:g} s)"]
    for name, c in report["closure"].items():
        lines.append(f"  {name:<6} wrench-closure margin: min {c['min_margin']:.4f} at {c['at_s']:.2f} s, "
                     f"mean {c['mean_margin']:.4f}")
    lines.append(f"  closure along the whole trajectory: {'yes' if report['closure_everywhere'] else 'NO'}")
    for title, across in (("within a platform", False), ("across the platforms", True)):
        rows = [r for r in report["pairs"] if r["across"] == across][:top]
        lines.append(f"  closest pairs {title}:")
        lines.append(f"    {'pair':<8}{'min |L_md| mm':>14}{'crossings':>11}{'events':>8}")
        for r in rows:
            d = "-" if r["min_distance_mm"] is None else f"{r['min_distance_mm']:.1f}"
            lines.append(f"    {r['pair']:<8}{d:>14}{r['crossings']:>11}{r['interference_events']:>8}")
    return "\n".join(lines)

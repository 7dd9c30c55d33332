"""What the walker feels, scored against the simulator's truth (issue 26's
"Scoring"): each platform's swing interaction force, foot offset, walker drift
and felt change at a release in summary.json, the targets they are held to, and
the printed table; on run folders whose foot and platform motion is known, every
figure is its known value; without the truth every figure is None and "n/a".
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cdli_hil.cycle.data import CycleInputs
from cdli_hil.harness.simulate import simulate
from cdli_hil.runtime.runlog import CycleLog, format_summary, load_log, summarise
from cdli_hil.runtime.scoring import TARGETS, felt_at_releases, felt_change

RATE_HZ = 100.0
CYCLES = 400
SOLE_M = 0.055
AXES = ("x", "y", "z", "rx", "ry", "rz")
# What a trial adds to summarise's figures, as far as the table and a campaign's row read it.
TRIAL = {"mode": "lock-step", "trip": None, "trip_cycle": None, "sim_speed_x_realtime": 1.0, "overruns": 0,
         "frames_missing_by_message": {}, "frames_rejected_by_message": {}, "frames_rejected_by_kind": {}}


def _inputs(k: int) -> CycleInputs:
    shape = (2, 8)
    return CycleInputs(cycle=k, lengths=np.ones(shape), lengths_fresh=np.ones(shape, bool), tensions=np.zeros(shape),
                       brakes=np.zeros(shape, bool), winch_faults=np.zeros(shape, bool), foot_wrench=np.zeros((2, 6)),
                       wrench_saturated=np.zeros(2, bool), true_poses=np.zeros((2, 6)), missing=(), rejected=0)


def _run_folder(folder, truth: dict[str, np.ndarray], events: list[tuple[int, str, str, str]]):
    """A run folder of CYCLES cycles as today's log writes it, with the ``truth``
    columns added (the simulator's SIM_FOOT and the sensor's wrench) and ``events``."""
    folder.mkdir(exist_ok=True)
    log = CycleLog(folder / "cycles.csv", loaded_contact_n=40.0)
    for k in range(CYCLES):
        log.record(k / RATE_HZ, _inputs(k), None, 0, 0.0, 0.0, 0.0)
    log.close()
    columns = load_log(folder / "cycles.csv") | truth
    with open(folder / "cycles.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        writer.writerows(np.column_stack(list(columns.values())).tolist())
    with open(folder / "events.csv", "w", newline="") as f:
        f.write("cycle,kind,pair,cable,steps\n" + "".join(f"{k},{kind},{pair},{cable},nan\n"
                                                          for k, kind, pair, cable in events))
    return folder / "cycles.csv"


def _walker(side: str, stance: np.ndarray, force: np.ndarray, platform: np.ndarray, foot: np.ndarray,
            walker_x: np.ndarray) -> dict[str, np.ndarray]:
    cols = {f"true_{side}_{a}": platform[:, i] for i, a in enumerate(AXES)}
    cols |= {f"foot_{side}_{a}": foot[:, i] for i, a in enumerate(AXES)}
    cols |= {f"foot_{side}_stance": stance, f"foot_{side}_walker_x": walker_x}
    wrench = np.hstack([force, np.zeros((len(force), 3))])
    return cols | {f"fts_{side}_{a}": wrench[:, i] for i, a in enumerate(("fx", "fy", "fz", "mx", "my", "mz"))}


def _line(table: str, label: str) -> str:
    return next(line for line in table.splitlines() if line.startswith(label + " "))[28:]


@pytest.fixture
def known(tmp_path):
    """The left foot: swing in cycles 0-99, 200-299 with a known force, stance
    (800 N borne, not counted) elsewhere; sitting on its tilted platform's sole
    in the first half, 10 mm above it along the platform's normal in the second;
    the pelvis going 0.2 m forward and coming back half-way. Releases: L2 in the
    middle of the stance at 150 (a 4 N transient on a cubic stance force), L6
    at 197 (the foot steps off at 200 within its span), R2 at 150 (the other platform's)."""
    k = np.arange(CYCLES)
    stance = ((k // 100) % 2 == 1).astype(float)
    force = np.zeros((CYCLES, 3))
    swing = stance == 0
    force[swing] = [3.0, 4.0, 0.0]  # 5 N
    force[250] = [0.0, 0.0, 12.0]  # the largest, in swing
    s = (k - 150.0) / 10.0
    force[stance == 1, 2] = (800.0 + 30.0 * s - 4.0 * s**2 + 0.5 * s**3)[stance == 1]  # the walker's own: smooth
    force[151, 0] += 4.0  # the release's transient, felt
    force[152, 0] += 2.0
    platform = np.tile([0.1, 0.15, 0.5, 0.2, -0.1, 0.3], (CYCLES, 1))
    platform[:, 0] += 0.001 * k  # moving: the sole moves with it
    sole = platform[:, :3] + Rotation.from_rotvec(platform[:, 3:]).apply([0.0, 0.0, SOLE_M])
    normal = Rotation.from_rotvec(platform[:, 3:]).apply([0.0, 0.0, 1.0])
    foot = np.hstack([sole + 0.010 * (k >= CYCLES // 2)[:, None] * normal, platform[:, 3:]])
    walker_x = 0.4 + np.where(k < 200, 0.2 * k / 200, 0.2 - 0.1 * (k - 200) / 200)
    truth = _walker("L", stance, force, platform, foot, walker_x)
    events = [(140, "commit", "L2-L6", "L2"), (150, "begin", "L2-L6", "L2"), (197, "begin", "L2-L6", "L6"),
              (150, "begin", "R2-R6", "R2"), (160, "end", "L2-L6", "L2")]
    path = _run_folder(tmp_path, truth, events)
    return summarise(path, RATE_HZ, "ok", TRIAL, sole_height_m=SOLE_M), force, swing


def test_each_figure_is_the_known_motions_value(known):
    summary, force, swing = known
    left = summary["platforms"]["left"]
    magnitude = np.linalg.norm(force[swing], axis=1)
    assert left["interaction_force_n"]["swing_rms"] == pytest.approx(math.sqrt(np.mean(magnitude**2)))
    assert left["interaction_force_n"]["swing_max"] == pytest.approx(12.0)  # the 800 N of stance not among them
    assert left["foot_offset_mm"]["max"] == pytest.approx(10.0)  # 10 mm above its sole, whatever the tilt
    assert left["foot_offset_mm"]["rms"] == pytest.approx(math.sqrt(0.5 * 10.0**2), abs=1e-9)  # on its sole: 0
    assert left["walker_drift_m"] == pytest.approx(0.2)
    # The cubic stance force is the walker's own: the felt change is the transient's peak alone; the
    # release at a step off is not scored, the right platform's release not the left's.
    assert left["release_felt_n"] == {"max": pytest.approx(4.0), "count": 1, "skipped": 1}


def test_the_targets_say_which_are_met(known):
    summary = known[0]
    judged = summary["platforms"]["left"]["targets"]
    assert [t.name for t in TARGETS] == list(judged)
    assert judged["swing_force_max"] == {"value": pytest.approx(12.0), "limit": 30.0, "unit": "N", "met": True}
    assert judged["walker_drift"]["met"] is True and judged["release_felt_max"]["met"] is True
    assert judged["foot_offset_max"]["met"] is True  # 10 mm: within 15
    assert summary["platforms"]["right"]["targets"]["swing_force_rms"]["met"] is None  # no truth of the right foot


def test_the_table_marks_a_missed_target(tmp_path):
    """A foot 20 mm off its sole and a pelvis 0.5 m away: both missed, the limits named."""
    k = np.arange(CYCLES)
    platform = np.tile([0.0, 0.15, 0.5, 0.0, 0.0, 0.0], (CYCLES, 1))
    foot = platform.copy()
    foot[:, 2] += SOLE_M + 0.020
    truth = _walker("L", np.zeros(CYCLES), np.zeros((CYCLES, 3)), platform, foot, 0.5 * k / CYCLES)
    table = format_summary(summarise(_run_folder(tmp_path, truth, []), RATE_HZ, "ok", TRIAL, sole_height_m=SOLE_M))
    assert _line(table, "left foot offset") == "rms 20.0 mm, max 20.0 mm  MISSED (max > 15 mm)"
    assert _line(table, "left walker drift").endswith("MISSED (> 0.3 m)")
    assert _line(table, "left swing force") == "rms 0.0 N, max 0.0 N"
    assert _line(table, "left release felt") == "no release scored"
    assert _line(table, "right swing force").startswith("n/a")


def test_a_transient_on_a_smooth_force_is_felt_at_its_peak():
    """The bridge takes the walker's own cubic force away, whatever its size: only the transient is felt."""
    k = np.arange(40.0)
    force = np.column_stack([np.zeros(40), 50.0 - 2.0 * k, 600.0 + 40.0 * k - 0.9 * k**2 + 0.01 * k**3])
    assert felt_change(force, 20, 1, 3, 4) == pytest.approx(0.0, abs=1e-6)
    force[21] += [3.0, 0.0, 4.0]
    assert felt_change(force, 20, 1, 3, 4) == pytest.approx(5.0)
    assert math.isnan(felt_change(force, 37, 1, 3, 4))  # its span runs off the log


def test_releases_are_scored_on_their_cycles_when_the_run_skipped_periods():
    """A real-time run that skipped cycles 30-39 logs fewer rows than cycles: a
    release after the gap is scored at its cycle (not at the row of that number),
    one whose span holds the gap is not, and one after the log's last row neither."""
    cycles = np.r_[0:30, 40:120].astype(float)
    step = np.where(cycles >= 80, 5.0, 0.0)  # a 5 N transient in cycle 80 only
    step[cycles > 80] = 0.0
    log = {"cycle": cycles, "fts_L_fx": step, "fts_L_fy": np.zeros(len(cycles)),
           "fts_L_fz": np.full(len(cycles), 600.0), "foot_L_stance": np.ones(len(cycles))}
    felt = felt_at_releases(log, "L", [80, 35, 200], 0.01)
    assert felt[0] == pytest.approx(5.0, abs=1e-6)
    assert math.isnan(felt[1]) and math.isnan(felt[2])


def test_without_the_truth_every_figure_is_none_and_the_table_says_n_a(tmp_path):
    """Today's log (no SIM_FOOT, no sensor columns), and a log whose truth columns are NaN throughout."""
    log = CycleLog(tmp_path / "cycles.csv", loaded_contact_n=40.0)
    for k in range(5):
        log.record(k / RATE_HZ, _inputs(k), None, 0, 0.0, 0.0, 0.0)
    log.close()
    nan = np.full(CYCLES, np.nan)
    absent = summarise(tmp_path / "cycles.csv", RATE_HZ, "ok", TRIAL, sole_height_m=SOLE_M)
    blank = summarise(_run_folder(tmp_path / "nan", _walker("L", nan, np.column_stack([nan] * 3), np.zeros((CYCLES, 6)),
                                                            np.column_stack([nan] * 6), nan),
                                  [(150, "begin", "L2-L6", "L2")]),
                      RATE_HZ, "ok", sole_height_m=SOLE_M)
    for summary in (absent, blank):
        for p in summary["platforms"].values():
            assert p["interaction_force_n"] == {"swing_rms": None, "swing_max": None}
            assert p["foot_offset_mm"] == {"rms": None, "max": None} and p["walker_drift_m"] is None
            assert p["release_felt_n"] == {"max": None, "count": None, "skipped": None}
            assert all(t["value"] is None and t["met"] is None for t in p["targets"].values())
    table = format_summary(absent)
    for label in ("swing force", "foot offset", "walker drift", "release felt"):
        assert _line(table, f"right {label}").startswith("n/a (no truth")


def test_a_simulated_trial_judges_every_target_it_has_a_figure_for(tmp_path, config):
    """The default trial runs and summarises; each target is judged exactly where its figure is."""
    summary = simulate(config.with_duration(0.2), tmp_path / "run", show_progress=False).summary
    for p in summary["platforms"].values():
        for judged in p["targets"].values():
            assert (judged["met"] is None) == (judged["value"] is None)


def test_a_campaign_row_carries_each_platforms_figures_and_the_targets_missed(known, tmp_path):
    """The trial's row (campaign.csv/json) and the per-axis table: the known run's figures, a miss named."""
    import json

    from cdli_hil.harness import campaign as cp

    summary = known[0]
    summary["platforms"]["left"]["targets"]["walker_drift"]["met"] = False  # as a run that wandered off
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    (tmp_path / cp.MANIFEST).write_text(json.dumps({"status": cp.DONE, "exit_code": 0, "reason": "", "attempts": 1,
                                                    "wall_s": 1.0}))
    trial = cp.Trial("none-0", {"scenario": "none", "seed": 1}, "0", tmp_path, None, CYCLES / RATE_HZ)
    row = cp.trial_row(trial)
    assert row["swing_force_max_n_left"] == pytest.approx(12.0) and row["swing_force_max_n_right"] is None
    assert row["foot_offset_max_mm_left"] == pytest.approx(10.0) and row["walker_drift_m_left"] == pytest.approx(0.2)
    assert row["release_felt_max_n_left"] == pytest.approx(4.0) and row["releases_scored_left"] == 1
    assert row["targets_missed"] == "walker_drift/left"
    campaign = cp.Campaign(tmp_path / "spec.toml", "", 1.0, 0, {"scenario": ["none"], "seed": [1]}, (trial,))
    line = cp.format_campaign(campaign, [row]).splitlines()[2]  # by scenario:, the header, the trials of "none"
    values = dict(zip(("swing N", "offset mm", "drift m", "felt N", "missed"), line.split()[-6:-1]))
    assert values == {"swing N": "12.0", "offset mm": "10.0", "drift m": "0.200", "felt N": "4.0", "missed": "1"}


def test_the_experiment_scores_the_felt_change_at_each_touchs_release(known, tmp_path):
    """A touch of L2-L6 beside the release at 150: its felt change; the other platform's pair, released
    at 150 too, has no truth of its foot; a pair never released, none."""
    import json

    from cdli_hil.harness.experiment import felt_at_touch
    from cdli_hil.runtime.runfolder import RunFolder, Touch

    (tmp_path / "summary.json").write_text(json.dumps(known[0]))
    run = RunFolder(tmp_path)

    def touch(side: str, pair: str) -> Touch:
        return Touch(side, pair, pair[:2], 151, 150.4, 155, 0.04, 20.0, 0, 1.0)

    assert felt_at_touch(run, touch("L", "L2-L6")) == pytest.approx(4.0)
    assert felt_at_touch(run, touch("R", "R2-R6")) is None and felt_at_touch(run, touch("L", "L1-L5")) is None

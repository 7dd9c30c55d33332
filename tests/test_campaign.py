"""``cdli-hil campaign``: small campaigns on the process pool and on a Dask
cluster bound to loopback; a trial that fails and one that hangs are recorded
and leave the others alone; a second run skips the trials already complete; a
trial's log is that of a plain ``simulate`` with the same config; a bad spec or
an unreachable scheduler is one line naming the file and the key."""

from __future__ import annotations

import csv
import json
import socket
import tomllib
from dataclasses import asdict
from pathlib import Path

import pytest
import tomli_w

from cdli_hil.cli import main
from cdli_hil.config import DEFAULT_CONFIG
from cdli_hil.harness import campaign as cp
from cdli_hil.harness.simulate import simulate
from cdli_hil.runtime.exitcode import ExitCode
from cdli_hil.runtime.runfolder import RunFolder

SEED = 20260101  # the base config's firmware.seed
FREEZE = """description = "Encoder of winch L3 freezes, early"
expected = "dkp_not_converged"
duration_s = 1.0
[[faults]]
kind = "encoder_freeze"
target = "WINCH_L3"
start_s = 0.5
"""
BROKEN = """description = "A scenario that is gone by the time its trial runs: the trial exits with an error"
expected = "ok"
[[faults]]
kind = "encoder_freeze"
target = "WINCH_L3"
start_s = 0.5
"""


def _spec(folder: Path, body: str) -> Path:
    (folder / "freeze_early.toml").write_text(FREEZE)
    (folder / "broken.toml").write_text(BROKEN)
    path = folder / "spec.toml"
    path.write_text(f'config = "{DEFAULT_CONFIG}"\n{body}')
    return path


@pytest.fixture(scope="module")
def plain_sha(config, tmp_path_factory) -> str:
    """``log_sha256`` of a plain 1 s ``simulate`` of the default config."""
    return simulate(config.with_duration(1.0), tmp_path_factory.mktemp("plain"), show_progress=False).summary["log_sha256"]


def test_a_campaign_on_the_process_pool_records_a_failure_and_resumes(tmp_path, plain_sha):
    spec = _spec(tmp_path, 'duration_s = 1.0\ntimeout_s = 300\n[axes]\n'
                           f'scenarios = ["none", "freeze_early.toml", "broken.toml"]\nseeds = [{SEED}]\n')
    out = tmp_path / "out"
    campaign = cp.load_campaign(spec, out)
    assert [t.params for t in campaign.trials] == [{"scenario": s, "seed": SEED} for s in ("none", "freeze_early", "broken")]
    (tmp_path / "broken.toml").unlink()  # the spec was checked with it; its trial fails on its own
    rows = {r["scenario"]: r for r in cp.run_campaign(campaign, out, workers=2, show_progress=False)}

    plain = rows["none"]
    assert (plain["status"], plain["exit_code"], plain["safety_state"]) == ("done", ExitCode.OK, "ok")
    assert plain["log_sha256"] == plain_sha  # the very log of a plain simulate
    # The simulator's physical touches, each its released cable's tension: those of the trial's own run folder.
    found = RunFolder(out / plain["trial"]).touches
    assert plain["touches"] == len(found) > 0 and plain["touch_tensions"] == [asdict(t) for t in found]
    assert plain["touch_tension_max_n"] == max(t.tension_at_touch_n for t in found)
    freeze = rows["freeze_early"]
    assert (freeze["status"], freeze["exit_code"], freeze["safety_state"]) == ("done", ExitCode.SAFE_STATE, "dkp_not_converged")
    assert freeze["onset_cycle"] == 50 and 0 <= freeze["detected_after_cycles"] <= 3 and freeze["passed"]
    broken = rows["broken"]
    assert (broken["status"], broken["exit_code"]) == ("failed", ExitCode.ERROR)
    assert "broken.toml" in broken["reason"]
    assert cp.campaign_exit_code(list(rows.values())) == ExitCode.ERROR

    with open(out / "campaign.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert [r["scenario"] for r in table] == ["none", "freeze_early", "broken"]
    assert json.loads((out / "campaign.json").read_text())["trials"][1]["trip_cycle"] == freeze["trip_cycle"]
    assert (out / "campaign.png").stat().st_size > 0
    text = cp.format_campaign(campaign, list(rows.values()))
    assert "by scenario:" in text and "broken-" in text and "failed (exit code 1)" in text

    done = {name: (out / rows[name]["trial"] / "summary.json").stat().st_mtime_ns for name in ("none", "freeze_early")}
    again = {r["scenario"]: r for r in cp.run_campaign(campaign, out, workers=2, show_progress=False)}
    assert [again[name]["resumed"] for name in ("none", "freeze_early", "broken")] == [True, True, False]
    assert {name: (out / again[name]["trial"] / "summary.json").stat().st_mtime_ns for name in done} == done
    assert again["freeze_early"]["trip_cycle"] == freeze["trip_cycle"] and again["broken"]["status"] == "failed"


def test_the_same_code_path_on_a_dask_cluster_on_loopback_and_a_trial_that_hangs(tmp_path, plain_sha):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        spec = _spec(tmp_path, f'duration_s = 1.0\n[axes]\nscenarios = ["none"]\nseeds = [{SEED}]\n')
        [row] = cp.run_campaign(cp.load_campaign(spec, tmp_path / "ok"), tmp_path / "ok", 1, address, show_progress=False)
        assert (row["status"], row["log_sha256"]) == ("done", plain_sha)

        # 600 s of simulation cannot end within 3 s: stopped, run once more, recorded.
        hang = tmp_path / "hang.toml"
        hang.write_text(f'config = "{DEFAULT_CONFIG}"\nduration_s = 600.0\ntimeout_s = 3.0\nretries = 1\n')
        [row] = cp.run_campaign(cp.load_campaign(hang, tmp_path / "hang"), tmp_path / "hang", 1, address, show_progress=False)
    assert (row["status"], row["attempts"]) == ("timeout", 2)
    assert row["exit_code"] != ExitCode.OK and "still running after 3 s" in row["reason"]


def test_the_derived_config_reads_back_to_the_base(tmp_path):
    raw = tomllib.loads(DEFAULT_CONFIG.read_text())
    assert tomllib.loads(tomli_w.dumps(raw)) == raw


def test_the_example_spec_is_the_fault_matrix_twice(tmp_path):
    campaign = cp.load_campaign("faults", tmp_path)
    assert campaign.path == cp.CAMPAIGN_DIR / "faults.toml"
    assert len(campaign.trials) == 2 * len(list(cp.SCENARIO_DIR.glob("*.toml")))
    assert len({t.folder for t in campaign.trials}) == len(campaign.trials)


def test_an_axis_of_the_simulators_walker_reaches_each_trials_config_unread_by_the_stack(tmp_path):
    """The simulator's own tables are set in each trial's config as the axis says
    (its checker, not the stack's, judging them), and the walker the simulator
    then reads is that trial's."""
    from firmware_sim.walker import load_simulator

    spec = _spec(tmp_path, '[axes]\nscenarios = ["none"]\n"simulator.walker.mass_kg" = [60.0, 95.0]\n')
    campaign = cp.load_campaign(spec, tmp_path / "out")
    assert [t.params["simulator.walker.mass_kg"] for t in campaign.trials] == [60.0, 95.0]
    assert [load_simulator(t.folder / "config.toml").free.mass_kg for t in campaign.trials] == [60.0, 95.0]


def test_a_seeded_draw_gives_the_same_walkers_to_every_value_of_the_axes(tmp_path):
    """[draws]: ``count`` walkers within the bounds, the same ones on every load
    of the spec and for every IETA method, each trial's config holding its
    walker; another seed, other walkers."""
    from cdli_hil.config import load_config

    body = ('[axes]\nieta_method = ["stride", "quartic"]\n"walker.variability" = [0.03]\n'
            '[draws]\ncount = 4\nseed = {seed}\nwalker_mass_kg = [50.0, 100.0]\nspeed_m_s = [0.8, 1.4]\n'
            '"walker.seed" = [0, 9]\n')
    campaign = cp.load_campaign(_spec(tmp_path, body.format(seed=4)), tmp_path / "a")
    again = cp.load_campaign(_spec(tmp_path, body.format(seed=4)), tmp_path / "b")
    other = cp.load_campaign(_spec(tmp_path, body.format(seed=5)), tmp_path / "c")
    assert [t.params for t in campaign.trials] == [t.params for t in again.trials]
    assert campaign.draws == 4 and len(campaign.trials) == 8
    walkers = {}
    for t in campaign.trials:
        p = t.params
        assert 50.0 <= p["walker_mass_kg"] <= 100.0 and 0.8 <= p["speed_m_s"] <= 1.4 and p["walker.seed"] in range(10)
        walkers.setdefault(p["draw"], set()).add((p["walker_mass_kg"], p["speed_m_s"], p["walker.seed"]))
        c = load_config(t.folder / "config.toml")
        assert (c.gait.walker_mass_kg, c.gait.speed_m_s, c.gait.seed, c.gait.variability, c.interference.ieta_method) \
            == (p["walker_mass_kg"], p["speed_m_s"], p["walker.seed"], 0.03, p["ieta_method"])
    assert sorted(walkers) == [0, 1, 2, 3] and all(len(w) == 1 for w in walkers.values())  # one walker, both methods
    assert len({t.folder for t in campaign.trials}) == 8
    assert [t.params["walker_mass_kg"] for t in other.trials] != [t.params["walker_mass_kg"] for t in campaign.trials]


def test_the_walkers_spec_draws_100_walkers_for_every_predictor(tmp_path):
    campaign = cp.load_campaign("walkers", tmp_path)
    assert campaign.draws >= 100 and set(campaign.axes["ieta_method"]) == set(cp.SCHEMA["interference"]["ieta_method"].choices)
    assert len(campaign.trials) == campaign.draws * len(campaign.axes["ieta_method"])
    masses = [t.params["walker_mass_kg"] for t in campaign.trials]
    cadences = [t.params["cadence_steps_per_min"] for t in campaign.trials]
    speeds = [t.params["speed_m_s"] for t in campaign.trials]
    assert 50 <= min(masses) < 55 and 95 < max(masses) <= 100 and 90 <= min(cadences) and max(cadences) <= 120
    assert 0.8 <= min(speeds) and max(speeds) <= 1.4


def test_the_releases_per_predictor_count_touches_trips_and_the_worst_figures():
    """Per IETA method: the touches pooled over its trials, the share unloaded, trips by
    safety state (a trial not run to its end is one; one refused before the rig moved is
    not, and is counted apart), the largest felt change and slack, the commit's error (the
    median of the trials' medians, the largest)."""
    def row(method, touches, unloaded, state="ok", felt=(1.0, 2.0), slack=1.0, errors=(0.5, 1.0), status=cp.DONE):
        return {"ieta_method": method, "status": status, "exit_code": ExitCode.OK if state == "ok" else ExitCode.SAFE_STATE,
                "safety_state": state, "touches": touches, "touches_unloaded": unloaded, "touches_committed": touches,
                "release_felt_max_n_left": felt[0], "release_felt_max_n_right": felt[1], "eq_slack_max_n": slack,
                "commit_error_median_steps": errors[0], "commit_error_max_steps": errors[1]}

    rows = [row("stride", 10, 10), row("stride", 8, 7, felt=(6.0, None), slack=3.0, errors=(1.5, 4.0)),
            row("quartic", 9, 5, state="uid", slack=21.0),
            {"ieta_method": "quartic", "status": cp.TIMEOUT, "exit_code": None},
            {"ieta_method": "stride", "status": cp.FAILED, "exit_code": ExitCode.ERROR}]
    stride, quartic = cp.release_summary(rows, "ieta_method")
    assert (stride["trials"], stride["refused"], stride["trips"], stride["touches"], stride["unloaded"]) == (3, 1, 0, 18, 17)
    assert stride["unloaded_share"] == pytest.approx(17 / 18) and stride["felt_max_n"] == 6.0
    assert (stride["slack_max_n"], stride["error_median_steps"], stride["error_max_steps"]) == (3.0, 1.0, 4.0)
    assert (quartic["trips"], quartic["trip_kinds"], quartic["touches"]) == (2, {"timeout": 1, "uid": 1}, 9)
    text = cp.format_releases([stride, quartic], "ieta_method")
    assert "17 (94.4 %)" in text and "2 timeout:1 uid:1" in text and "3 (1 refused)" in text
    assert quartic["refused"] == 0


@pytest.mark.parametrize("body, key, reason", [
    ('timeout = 3\n', "timeout", "unknown key"),
    ('[draws]\ncount = 3\nseed = 1\nwalker_mass_kg = [90.0, 50.0]\n', "draws.walker_mass_kg", "[low, high]"),
    ('[draws]\ncount = 3\nseed = 1\nwalker_mass_kg = [-5.0, 50.0]\n', "draws.walker_mass_kg", "must be"),
    ('[draws]\ncount = 3\nseed = 1\n"interference.ieta_method" = [0, 1]\n', "draws.interference.ieta_method",
     "numeric key"),
    ('[draws]\ncount = 0\nseed = 1\n', "draws.count", "must be >= 1"),
    ('[axes]\nspeed_m_s = [1.0]\n[draws]\ncount = 2\nseed = 1\nspeed_m_s = [0.8, 1.4]\n', "draws.speed_m_s",
     "is an axis too"),
    ('[axes]\nseeds = ["one"]\n', "axes.seeds", "must be an integer"),
    ('[axes]\nieta = [1]\n', "axes.ieta", "must be true or false"),
    ('[axes]\nwalker.no_such_key = [1.0]\n', "axes.walker.no_such_key", "unknown axis"),
    ('[axes]\nscenarios = ["no_such_scenario"]\n', "axes.scenarios", "no such scenario"),
    ('[axes]\nwalker_mass_kg = 70.0\n', "axes.walker_mass_kg", "non-empty array"),
    ('[axes]\nrate_hz = [5000.0]\n', "axes.rate_hz", "must be within 1..1000 Hz"),
    ('[axes]\n"simulator.walker.mass_kg" = [70.0, 500.0]\n', "axes.simulator.walker.mass_kg", "must be within"),
    ('[axes]\n"simulator.walker.no_such_key" = [1.0]\n', "axes.simulator.walker.no_such_key", "unknown key"),
])
def test_a_bad_spec_is_one_line_naming_file_and_key(tmp_path, capsys, body, key, reason):
    spec = _spec(tmp_path, body)
    assert main(["campaign", str(spec), "--out", str(tmp_path / "out"), "--quiet"]) == ExitCode.ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert f"{spec}: [{key}]" in err and reason in err, err


@pytest.mark.parametrize("content, key, word", [
    (None, "-", "is a directory"),
    (b'description = "caf\xe9"\n', "-", "not UTF-8"),
    (b"description = \n", "-", "malformed TOML"),
    (b"retries = -1\n", "retries", "must be >= 0"),
], ids=["directory", "encoding", "toml", "key"])
def test_a_spec_that_cannot_be_read_is_one_line(tmp_path, capsys, content, key, word):
    spec = tmp_path / "spec.toml"
    spec.mkdir() if content is None else spec.write_bytes(content)
    assert main(["campaign", str(spec), "--out", str(tmp_path / "out"), "--quiet"]) == ExitCode.ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert f"{spec}: [{key}]" in err and word in err, err


def test_an_unreachable_scheduler_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cp, "SCHEDULER_TIMEOUT_S", 1.0)
    with socket.socket() as s:  # a loopback port that nobody listens on
        s.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{s.getsockname()[1]}"
    spec = _spec(tmp_path, 'duration_s = 1.0\n')
    assert main(["campaign", str(spec), "--out", str(tmp_path / "out"), "--scheduler", address, "--quiet"]) == ExitCode.ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert f"--scheduler {address}: no Dask scheduler answered" in err, err

"""The scenario format: every fault the matrix needs is expressible, and a
scenario that names something unknown, has a value of the wrong type or a
parameter that does nothing is refused in one line naming its file and key."""

from __future__ import annotations

import pytest

from cdli_hil.cli import main
from cdli_hil.config import FD_CONFIG, ConfigError, load_config
from cdli_hil.harness.scenarios import all_scenarios, load_scenario
from cdli_hil.runtime.exitcode import ExitCode

HEAD = 'description = "a fault"\nexpected = "missing_frames"\nduration_s = 2.6\n'


def _scenario(tmp_path, faults: str, head: str = HEAD):
    path = tmp_path / "bad.toml"
    path.write_text(head + faults)
    return path


BAD = [
    ('[[faults]]\nkind = "node_dead"\ntarget = "WINCH_L9"\nstart_s = 2.0\n', "faults[0].target", "WINCH_L9"),
    ('[[faults]]\nkind = "encoder_melt"\ntarget = "WINCH_L1"\n', "faults[0].kind", "encoder_melt"),
    ('[[faults]]\nkind = "cable_break"\ntarget = "WINCH_L1"\nstart_s = "2.0"\n', "faults[0].start_s", "number"),
    ('[[faults]]\nkind = "encoder_freeze"\ntarget = "WINCH_L1"\nvalue = 0.01\n', "faults[0].value", "takes no value"),
    ('[[faults]]\nkind = "encoder_jump"\ntarget = "WINCH_L1"\nvalue = 0.0\n', "faults[0].value", "does nothing"),
    ('[[faults]]\nkind = "encoder_jump"\ntarget = "WINCH_L1"\n', "faults[0].value", "missing"),
    ('[[faults]]\nkind = "cable_break"\ntarget = "WINCH_L1"\nstart_s = 3.0\n', "faults[0].start_s", "never happens"),
    ('[[faults]]\nkind = "cable_break"\ntarget = "WINCH_L1"\nstart_s = 2.0\nend_s = 2.0\n', "faults[0].end_s", "> 2"),
    ('[[faults]]\nkind = "bus_off"\ntarget = "WINCH_L1"\n', "faults[0].target", "takes no target"),
    ('[[faults]]\nkind = "drop"\ntarget = "SYNC"\n', "faults[0].target", "SYNC"),
    ('[[faults]]\nkind = "babble"\nvalue = 2.5\n', "faults[0].value", "integer"),
    ('[[faults]]\nkind = "cable_break"\ntarget = "WINCH_L1"\nvaule = 1\n', "faults[0].vaule", "unknown key"),
    ('[[faults]]\nkind = "cable_break"\ntarget = "WINCH_L1"\n[[faults]]\nkind = "estop"\ntarget = "WINCH_L1"\n',
     "faults[1].target", "RIG"),
]


@pytest.mark.parametrize("faults, key, word", BAD, ids=[b[1] + ":" + b[2] for b in BAD])
def test_a_bad_fault_is_refused_naming_the_file_and_the_key(tmp_path, faults, key, word):
    path = _scenario(tmp_path, faults)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    message = str(info.value)
    assert str(path) in message and f"[{key}]" in message and word in message and "\n" not in message


@pytest.mark.parametrize("head, key", [
    (HEAD.replace("missing_frames", "everything_fine"), "expected"),
    (HEAD.replace("2.6", '"long"'), "duration_s"),
    (HEAD + "detect_within = 3\n", "detect_within"),
])
def test_a_bad_scenario_key_is_refused(tmp_path, head, key):
    path = _scenario(tmp_path, '[[faults]]\nkind = "cable_break"\ntarget = "WINCH_L1"\n', head)
    with pytest.raises(ConfigError, match=rf"\[{key}\]"):
        load_scenario(path)


def test_simulate_refuses_a_bad_scenario_in_one_line(tmp_path, capsys):
    path = _scenario(tmp_path, '[[faults]]\nkind = "node_dead"\ntarget = "WINCH_L9"\nstart_s = 2.0\n')
    code = main(["simulate", "--scenario", str(path), "--out", str(tmp_path / "run"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == ExitCode.ERROR and len(err) == 1 and "bad.toml" in err[0] and "faults[0].target" in err[0]
    assert not (tmp_path / "run" / "can.log").exists()  # refused before anything moved


def test_the_new_faults_are_expressible():
    """A NaN and a frozen wrench reading, a drifting tension reading, SYNC loss
    and a platform's eight encoders frozen at once, each in the matrix."""
    kinds = {(f["kind"], f["target"]) for s in all_scenarios() for f in s.faults}
    for fault in (("wrench_nan", "FTS_L"), ("wrench_freeze", "FTS_R"), ("tension_drift", "WINCH_L5"),
                  ("sync_loss", "RIG"), ("encoder_freeze", "WINCH_L")):
        assert fault in kinds


UNREADABLE = [  # (file name, its bytes (None: a folder), the key and a word the line names)
    ("folder.toml", None, "-", "is a directory"),
    ("latin1.toml", HEAD.encode().replace(b"a fault", b"caf\xe9"), "-", "not UTF-8"),
    ("bad.toml", b"description = \n", "-", "malformed TOML"),
    ("key.toml", (HEAD + 'detect_within = 3\n[[faults]]\nkind = "cable_break"\ntarget = "WINCH_L1"\n').encode(),
     "detect_within", "unknown key"),
]


@pytest.mark.parametrize("name, content, key, word", UNREADABLE, ids=[u[3] for u in UNREADABLE])
def test_a_scenario_file_that_cannot_be_read_is_one_line(tmp_path, capsys, name, content, key, word):
    path = tmp_path / name
    path.mkdir() if content is None else path.write_bytes(content)
    code = main(["simulate", "--scenario", str(path), "--out", str(tmp_path / "run"), "--quiet"])
    err = capsys.readouterr().err
    assert code == ExitCode.ERROR and err.count("\n") == 1 and "Traceback" not in err, err
    assert f"{path}: [{key}]" in err and word in err, err
    assert not (tmp_path / "run" / "can.log").exists()


# ------------------------------------------------------------ targets on another message set


def test_the_scenarios_targets_map_onto_the_can_fd_set():
    """cdli_fd.dbc has one node and one feedback frame per platform: a winch's
    node and message targets act on the node and frame that carry that winch."""
    fd = {s.name: s for s in all_scenarios(load_config(FD_CONFIG))}
    assert [f["target"] for f in fd["node_dead_L7"].faults] == ["WINCH_L"]
    assert fd["node_dead_L7"].mapped == ("faults[0] node_dead WINCH_L7 acts on node WINCH_L, which carries it "
                                         "in cdli_fd.dbc",)
    assert [f["target"] for f in fd["heartbeat_stop_L4"].faults] == ["WINCH_L"]
    assert [f["target"] for f in fd["bus_drop_once_L1_L2"].faults] == ["WINCH_L_FB", "WINCH_L_FB"]
    assert [f["target"] for f in fd["bus_corrupt_burst_FTS_R"].faults] == ["FTS_R"]
    # Winch and sensor faults act in the simulator, whatever the frames: as named.
    for name in ("encoder_freeze_L3", "cable_break_R6", "wrench_nan_L", "heartbeat_stop_FTS_L"):
        assert fd[name].mapped == () and fd[name].faults == load_scenario(name).faults
    classic = all_scenarios()
    assert not any(s.mapped for s in classic)  # the scenarios are written for cdli.dbc


def test_a_target_the_message_set_carries_nothing_of_is_refused(tmp_path):
    # cdli_fd.dbc's names on cdli.dbc: a platform's sensor frame is its two frames, a
    # platform's winches' node their eight nodes; its packed feedback frame has no counterpart.
    path = _scenario(tmp_path, '[[faults]]\nkind = "drop"\ntarget = "FTS_R"\nstart_s = 2.0\n'
                               '[[faults]]\nkind = "node_dead"\ntarget = "WINCH_L"\nstart_s = 2.0\n')
    scenario = load_scenario(path)
    assert [f["target"] for f in scenario.faults] == ["FTS_R_FORCE", "FTS_R_TORQUE", *(f"WINCH_L{i}" for i in range(1, 9))]
    path = _scenario(tmp_path, '[[faults]]\nkind = "drop"\ntarget = "WINCH_L_FB"\nstart_s = 2.0\n')
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "[faults[0].target]" in message and "no message of cdli.dbc carries signals WINCH_L_FB_*" in message
    assert "\n" not in message


def test_one_verdict_judges_a_trials_reaction():
    """``Scenario.judge``, the verdict of ``faults`` and ``campaign`` alike:
    the expected state, detected within the budget after the onset (never
    before it), every brake within its budget after the trip; a bridged fault
    passes only without a trip."""
    scenario = load_scenario("encoder_freeze_L3")  # dkp_not_converged, onset 2.0 s: cycle 200 at 100 Hz
    budget, brake = scenario.detect_within_cycles, scenario.brake_within_cycles

    def summary(state="dkp_not_converged", trip=200 + budget, braked=200 + budget + brake):
        return {"rate_hz": 100.0, "safety_state": state, "trip_cycle": trip, "brakes_engaged_cycle": braked}

    verdict = scenario.judge(summary())
    assert (verdict.onset_cycle, verdict.detected_after_cycles, verdict.brakes_after_cycles) == (200, budget, brake)
    assert verdict.passed
    for late in (summary(trip=201 + budget), summary(trip=199), summary(braked=201 + budget + brake),
                 summary(braked=None), summary(state="missing_frames")):
        assert not scenario.judge(late).passed, late
    bridged = load_scenario("bus_drop_once_L1")
    assert bridged.expected == "ok" and bridged.judge(summary("ok", None, None)).passed
    assert not bridged.judge(summary()).passed

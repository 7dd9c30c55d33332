"""The scenario format: every fault the matrix needs is expressible, and a
scenario that names something unknown, has a value of the wrong type or a
parameter that does nothing is refused in one line naming its file and key."""

from __future__ import annotations

import pytest

from cdli_hil.cli import main
from cdli_hil.config import ConfigError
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

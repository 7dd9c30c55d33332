"""The malformed-input battery (issue 15): no config, DBC, command line or latch
file makes a command print a traceback. Each case runs the real command line
(``cdli_hil.cli.main`` in-process, a few through ``python -m cdli_hil``) and
must exit with its documented code and exactly one line on stderr naming the
file and key (or option), before any bus is opened: no CAN log, so no SETPOINT.

tests/test_bad_inputs.py has the first cases (malformed TOML, tensions out of
order, no wrench closure, a DBC without SETPOINT_R8) through a subprocess each;
they are not repeated here.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from cdli_hil.cli import main
from cdli_hil.config import DEFAULT_CONFIG
from cdli_hil.drivers.bus import BusOptions
from cdli_hil.runtime.exitcode import ExitCode
from cdli_hil.safety.latch import Latch

ROOT = Path(__file__).resolve().parent.parent
DBC = (DEFAULT_CONFIG.parent / "cdli.dbc").read_text()


def _cli(argv: list[str], capsys) -> tuple[int, str, str]:
    """``main(argv)`` in-process: its exit code (argparse's SystemExit too), stdout and stderr."""
    try:
        code = main(argv)
    except SystemExit as stop:
        code = stop.code
    out, err = capsys.readouterr()
    return code, out, err


def _assert_one_line(code: int, err: str, expected: int, *words: str) -> None:
    assert code == expected, err
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1, err
    for word in words:
        assert word in err, (word, err)


def _simulate(config: Path, out: Path, *extra: str) -> list[str]:
    return ["simulate", "--config", str(config), "--out", str(out), "--quiet", "--duration", "0.05", *extra]


# ---------------------------------------------------------------- config keys

# (key in config/cdli.toml (table.key where the key is in several tables), new value, the dotted key
# the error must name, a word of the reason)
KEY_CASES = [
    ("rate_hz", "0.0", "control.rate_hz", "1..1000"),
    ("rate_hz", "-5.0", "control.rate_hz", "1..1000"),
    ("rate_hz", '"fast"', "control.rate_hz", "number"),
    ("rate_hz", "nan", "control.rate_hz", "finite"),
    ("rate_hz", "inf", "control.rate_hz", "finite"),
    ("deadline_fraction", "0.0", "control.deadline_fraction", "0.05..1"),
    ("lockstep_timeout_s", "0.0", "control.lockstep_timeout_s", "0.01..60"),
    ("min_n", "-1.0", "tension.min_n", ">= 0"),
    ("max_n", "0.0", "tension.max_n", "> 0"),
    ("reference_n", "5000.0", "tension.reference_n", "[min_n, max_n]"),
    ("body.mass_kg", "0.0", "body.mass_kg", ">= 0.1"),
    ("inertia_kg_m2", "[[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]", "body.inertia_kg_m2", "positive definite"),
    ("inertia_kg_m2", "[[1.0, 0.0], [0.0, 1.0]]", "body.inertia_kg_m2", "shape (3, 3)"),
    ("max_iterations", "0", "dkp.max_iterations", "1..10000"),
    ("max_iterations", "30.5", "dkp.max_iterations", "integer"),
    ("step_tolerance", "0.0", "dkp.step_tolerance", "> 0"),
    ("residual_limit_m", "-1e-4", "dkp.residual_limit_m", "> 0"),
    ("measurement_std_m", "0.0", "estimator.measurement_std_m", "> 0"),
    ("translation_natural_hz", "0.0", "impedance.translation_natural_hz", "> 0"),
    ("rotation_damping_ratio", "-0.8", "impedance.rotation_damping_ratio", "> 0"),
    ("eps_r_m", "0.0", "interference.eps_r_m", "> 0"),
    ("eps_r_m", "0.001", "interference.eps_r_m", "eps_e_m"),
    ("horizon_s", "0", "interference.horizon_s", "> 0"),
    ("ieta_enabled", "1", "interference.ieta_enabled", "true or false"),
    ("ieta_method", '"cubic"', "interference.ieta_method", "one of distance, quartic, sextic, model"),
    ("max_tension_rate_n_s", "0.0", "interference.max_tension_rate_n_s", "> 0"),
    ("solver", "3", "otd.solver", "one of daqp, osqp"),
    ("missing_frames_trip", "0", "safety.missing_frames_trip", ">= 1"),
    ("brake_confirm_cycles", "-1", "safety.brake_confirm_cycles", ">= 1"),
    ("heartbeat_timeout_s", "0.0", "safety.heartbeat_timeout_s", "> 0"),
    ("max_speed_m_s", "0.0", "safety.max_speed_m_s", "> 0"),
    ("safe_box_low", "[0.1, -0.1, -0.1, -0.4, -0.5, -0.4]", "safety.safe_box_low", "contain the home pose"),
    ("safe_box_high", "[0.5, 0.1, 0.2]", "safety.safe_box_high", "shape (6,)"),
    ("safe_box_high", "[0.5, 0.1, 0.2, 0.4, 0.5, true]", "safety.safe_box_high", "array of numbers"),
    ("physics_dt_s", "0.0", "firmware.physics_dt_s", "> 0"),
    ("physics_dt_s", "0.003", "firmware.physics_dt_s", "divide"),
    ("setpoint_timeout_s", "0.0", "firmware.setpoint_timeout_s", "> 0"),
    ("encoder_resolution_m", "0.0", "firmware.encoder_resolution_m", "> 0"),
    ("seed", "-1", "firmware.seed", "0.."),
    ("seed", '"x"', "firmware.seed", "integer"),
    ("cadence_steps_per_min", "0.0", "walker.cadence_steps_per_min", "> 0"),
    ("stance_fraction", "0.9", "walker.stance_fraction", "0.3..0.8"),
    ("harmonics", "0", "walker.harmonics", "1..1000"),
    ("duration_s", "0.0", "trial.duration_s", "> 0"),
    ("duration_s", "-1.0", "trial.duration_s", "> 0"),
    ("duration_s", "0.001", "trial.duration_s", "one control cycle"),
    ("bitrate", "0", "bus.bitrate", "10000..1000000"),
    ("load_limit", "0.0", "bus.load_limit", "0.01..1"),
    ("fd", '"yes"', "bus.fd", "true or false"),
    ("data_bitrate", "500000", "bus.data_bitrate", ">= bitrate"),
    ("dbc", "5", "bus.dbc", "name"),
    ("dbc", '"nope.dbc"', "bus.dbc", "not found"),
    ("driver", '""', "rig.driver", "name"),
]


@pytest.mark.parametrize("key, value, dotted, word", KEY_CASES, ids=[f"{c[0]}={c[1]}" for c in KEY_CASES])
def test_a_bad_config_value_is_one_line_naming_file_and_key(key, value, dotted, word, config_file, tmp_path, capsys):
    path = config_file(**{key: value})
    code, out, err = _cli(_simulate(path, tmp_path / "run"), capsys)
    _assert_one_line(code, err, ExitCode.ERROR, str(path), f"[{dotted}]", word)
    assert not (tmp_path / "run" / "can.log").exists()  # refused before the bus: nothing sent


def _edited(config_file, edit) -> Path:
    path = config_file()
    path.write_text(edit(path.read_text()))
    return path


# (what is done to the file's text, the dotted key named, a word of the reason)
TEXT_CASES = [
    ("unknown key", lambda t: t.replace("[control]\n", "[control]\nrate = 100.0\n"), "control.rate", "unknown key"),
    ("unknown table", lambda t: t + "\n[contrl]\nrate_hz = 100.0\n", "contrl", "unknown table"),
    ("unknown top-level key", lambda t: "foo = 1\n" + t, "foo", "unknown key"),
    ("unknown platform", lambda t: t + "\n[platform.middle]\nhome = [0.0, 0.0, 0.5, 0.0, 0.0, 0.0]\n",
     "platform.middle", "unknown table"),
    ("a table given as a value", lambda t: "trial = 10.0\n" + t.replace("[trial]\nduration_s = 10.0\n", ""),
     "trial", "must be a table"),
    ("a table inside a table of keys", lambda t: t + "\n[tension.extra]\nmin_n = 1.0\n", "tension.extra", "unknown table"),
    ("missing table", lambda t: t.replace("[trial]\nduration_s = 10.0\n", ""), "trial", "missing table"),
    ("missing key", lambda t: re.sub(r"(?m)^heartbeat_timeout_s = .*\n", "", t), "safety.heartbeat_timeout_s", "missing"),
    ("home of the wrong shape", lambda t: t.replace("home = [0.0, 0.15, 0.5, 0.0, 0.0, 0.0]", "home = [0.0, 0.15, 0.5]"),
     "platform.left.home", "shape (6,)"),
    ("ragged anchors", lambda t: t.replace("[ 1.506,  0.665,  2.238],", "[ 1.506,  0.665],", 1),
     "platform.left.anchors", "different lengths"),
    ("empty file", lambda t: "", "bus", "missing table"),
]


@pytest.mark.parametrize("edit, dotted, word", [c[1:] for c in TEXT_CASES], ids=[c[0] for c in TEXT_CASES])
def test_a_bad_config_layout_is_one_line_naming_file_and_key(edit, dotted, word, config_file, tmp_path, capsys):
    path = _edited(config_file, edit)
    code, out, err = _cli(_simulate(path, tmp_path / "run"), capsys)
    _assert_one_line(code, err, ExitCode.ERROR, str(path), f"[{dotted}]", word)
    assert not (tmp_path / "run").exists()


def test_config_files_that_cannot_be_read(tmp_path, capsys):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe[control]\x00\x81")
    for path, word in ((tmp_path, "is a directory"), (tmp_path / "absent.toml", "file not found"),
                       (binary, "not UTF-8")):
        code, out, err = _cli(_simulate(path, tmp_path / "run"), capsys)
        _assert_one_line(code, err, ExitCode.ERROR, f"{path}: [-]", word)
    for command in (["workspace"], ["bus-load"], ["check-bus", "-i", "virtual", "-c", "unused"]):
        code, out, err = _cli([*command, "--config", str(tmp_path)], capsys)
        _assert_one_line(code, err, ExitCode.ERROR, f"{tmp_path}: [-]", "is a directory")


# ------------------------------------------------------------------------ DBC

def _without_message(text: str, name: str) -> str:
    block = re.search(rf"^BO_ (\d+) {name}:.*?\n\n", text, flags=re.MULTILINE | re.DOTALL)
    return "\n".join(line for line in text.replace(block.group(0), "").splitlines()
                     if not re.search(rf"\b(BO_|SG_) {block.group(1)} ", line)) + "\n"


DBC_CASES = [
    ("a signal missing", re.sub(r"(?m)^ SG_ WINCH_L3_FB_Tension :.*\n", "", DBC), "WINCH_L3_FB_Tension"),
    ("a controller message missing", _without_message(DBC, "BRAKE_CMD_INV"), "BRAKE_CMD_INV"),
    ("empty", "", "cannot parse DBC"),
    ("not a DBC", "this is not a DBC\n", "cannot parse DBC"),
]


@pytest.mark.parametrize("text, word", [c[1:] for c in DBC_CASES], ids=[c[0] for c in DBC_CASES])
def test_a_bad_dbc_is_one_line_naming_the_dbc_and_what_it_lacks(text, word, config_file, tmp_path, capsys):
    dbc = tmp_path / "bad.dbc"
    dbc.write_text(text)
    path = config_file(dbc=f'"{dbc}"')
    code, out, err = _cli(_simulate(path, tmp_path / "run"), capsys)
    _assert_one_line(code, err, ExitCode.ERROR, str(dbc), word)
    assert not (tmp_path / "run" / "can.log").exists()


def test_a_dbc_that_is_not_text_or_not_a_file(config_file, tmp_path, capsys):
    dbc = tmp_path / "binary.dbc"
    dbc.write_bytes(b"\xff\xfe\x00BO_ \x81\x82")
    code, out, err = _cli(_simulate(config_file(dbc=f'"{dbc}"'), tmp_path / "run"), capsys)
    _assert_one_line(code, err, ExitCode.ERROR, str(dbc))
    (tmp_path / "folder.dbc").mkdir()
    path = config_file(dbc=f'"{tmp_path / "folder.dbc"}"')
    code, out, err = _cli(_simulate(path, tmp_path / "run"), capsys)
    _assert_one_line(code, err, ExitCode.ERROR, str(path), "[bus.dbc]", "not a file")


# ------------------------------------------------------- the bus and its load

FD_DBC = DEFAULT_CONFIG.parent / "cdli_fd.dbc"

# (command line, a word the line must hold): the CAN FD message set on a classic [bus]
FD_ON_CLASSIC = [["simulate"], ["run", "-i", "virtual", "-c", "unused"], ["check-bus", "-i", "virtual", "-c", "unused"]]


@pytest.mark.parametrize("argv", FD_ON_CLASSIC, ids=[a[0] for a in FD_ON_CLASSIC])
def test_the_fd_dbc_on_a_classic_bus_is_one_line_naming_the_key(argv, config_file, tmp_path, capsys):
    path = config_file(dbc=f'"{FD_DBC}"')  # fd = false
    extra = ["--out", str(tmp_path / "run"), "--quiet"] if argv[0] != "check-bus" else []
    code, out, err = _cli([*argv, "--config", str(path), *extra], capsys)
    _assert_one_line(code, err, ExitCode.ERROR, str(path), "[bus.fd]", "cdli_fd.dbc has CAN FD frames", "fd = true")
    assert not (tmp_path / "run" / "can.log").exists()


@pytest.mark.parametrize("argv", [["simulate"], ["run", "-i", "virtual", "-c", "unused", "--lockstep"]],
                         ids=["simulate", "run"])
def test_a_rate_the_classic_bus_cannot_carry_is_one_line_with_what_fits(argv, tmp_path, capsys):
    code, out, err = _cli([*argv, "--rate", "1000", "--out", str(tmp_path / "run"), "--quiet"], capsys)
    _assert_one_line(code, err, ExitCode.ERROR, str(DEFAULT_CONFIG), "[bus.load_limit]", "rig's frames 452.1% at 1000 Hz",
                     "limit of 70%", "up to 151 Hz", "--config config/cdli_fd.toml", "--ignore-bus-load")
    assert not (tmp_path / "run").exists()  # refused before anything was opened or written


def test_a_missing_included_config_is_one_line_naming_it(tmp_path, capsys):
    path = tmp_path / "fd.toml"
    path.write_text('include = "absent.toml"\n')
    code, out, err = _cli(_simulate(path, tmp_path / "run"), capsys)
    _assert_one_line(code, err, ExitCode.ERROR, f"{tmp_path / 'absent.toml'}: [-]", "file not found")


# ---------------------------------------------------------- the command line

def _file(tmp_path: Path) -> Path:
    (tmp_path / "a-file").write_text("")
    return tmp_path / "a-file"


# (command line, with {tmp} and {file} filled in, the option the error names, a word of the reason)
ARG_CASES = [
    ("simulate --duration inf", "--duration", "finite"),
    ("simulate --duration nan", "--duration", "finite"),
    ("simulate --duration -1", "--duration", "> 0"),
    ("simulate --duration 0", "--duration", "> 0"),
    ("simulate --duration ten", "--duration", "finite"),
    ("simulate --rate 0", "--rate", "1..1000"),
    ("simulate --rate 2000", "--rate", "1..1000"),
    ("simulate --rate nan", "--rate", "finite"),
    ("run --duration inf -i virtual -c unused", "--duration", "finite"),
    ("run --priority 100 -i virtual -c unused", "--priority", "1..99"),
    ("reset --seconds nan", "--seconds", "finite"),
    ("reset --seconds 0", "--seconds", "> 0"),
    ("reset --runs {file}", "--runs", "is gone"),
    ("check-bus --seconds -3", "--seconds", "> 0"),
    ("workspace --step 0", "--step", "> 0"),
    ("workspace --step inf", "--step", "finite"),
    ("workspace --top -1", "--top", ">= 0"),
    ("bench --cycles 0", "--cycles", ">= 1"),
    ("bench --soak-minutes nan", "--soak-minutes", "finite"),
    ("simulate --out {file}/run", "--out", "is a file"),
    ("simulate --out {file}", "--out", "not a folder"),
    ("run --out {file}/run -i virtual -c unused", "--out", "is a file"),
    ("faults --out {file}/x", "--out", "is a file"),
    ("experiment ieta --out {file}/x", "--out", "is a file"),
    ("replay {tmp}/can.log --out {file}/x", "--out", "is a file"),
    ("simulate --can-log run.xyz", "--can-log", ".xyz"),
    ("simulate --can-log sub/can.log", "--can-log", "not a path"),
    ("run --can-log noextension -i virtual -c unused", "--can-log", "suffix-less"),
    ("bus-load --rate 0", "--rate", "> 0"),
    ("simulate --no-such-option", "--no-such-option", "unrecognized"),
]


@pytest.mark.parametrize("line, option, word", ARG_CASES, ids=[c[0] for c in ARG_CASES])
def test_a_bad_argument_is_one_line_naming_the_option(line, option, word, tmp_path, capsys):
    argv = line.format(tmp=tmp_path, file=_file(tmp_path)).split()
    if argv[0] in ("simulate", "run") and "--out" not in argv:
        argv += ["--out", str(tmp_path / "run")]
    code, out, err = _cli([*argv, "--quiet"] if argv[0] in ("simulate", "run") else argv, capsys)
    _assert_one_line(code, err, ExitCode.ERROR, option, word)
    assert not out and not (tmp_path / "run").exists()


# -------------------------------------------------------------- latch files

LATCH_CASES = [
    ("empty", b"", "Expecting value"),
    ("truncated", b'{"run": "x", "reason"', "Expecting"),
    ("a list", b"[]", "not a JSON object but list"),
    ("null", b"null", "not a JSON object but NoneType"),
    ("a string", b'"latched"', "not a JSON object but str"),
    ("wrong-typed run", b'{"run": 1, "reason": "winch_fault", "since": "now", "detail": null}', "'run'"),
    ("no reason", b'{"run": "x", "since": "now", "detail": null}', "'reason'"),
    ("wrong-typed detail", b'{"run": "x", "reason": "winch_fault", "since": "now", "detail": 5}', "'detail'"),
    ("not UTF-8", b"\xff\xfe{\x00", "utf-8"),
]


def _latch_file(channel: str) -> Path:
    """Where the latch of the rig on the virtual ``channel`` is kept (the test's state folder), its folder made."""
    path = Latch.of_rig(BusOptions(interface="virtual", channel=channel)).path
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


@pytest.mark.parametrize("content, word", [c[1:] for c in LATCH_CASES], ids=[c[0] for c in LATCH_CASES])
def test_an_unreadable_latch_file_keeps_the_rig_latched(content, word, tmp_path, capsys):
    latch = _latch_file("unused")
    latch.write_bytes(content)
    code, out, err = _cli(["run", "--out", str(tmp_path / "run"), "--quiet", "-i", "virtual", "-c", "unused"], capsys)
    _assert_one_line(code, err, ExitCode.SAFE_STATE, str(latch), "treated as latched", "cdli-hil reset", word)
    assert not (tmp_path / "run").exists() and latch.read_bytes() == content


def test_a_latch_file_that_is_a_folder_keeps_the_rig_latched(tmp_path, capsys):
    latch = _latch_file("unused")
    latch.mkdir()
    code, out, err = _cli(["run", "--out", str(tmp_path / "run"), "--quiet", "-i", "virtual", "-c", "unused"], capsys)
    _assert_one_line(code, err, ExitCode.SAFE_STATE, str(latch), "treated as latched")


def test_a_reset_does_not_clear_an_unreadable_latch_while_the_rig_is_silent(config_file, tmp_path, capsys):
    latch = _latch_file(f"silent-{tmp_path.name}")
    latch.write_text("{")
    config = config_file(lockstep_timeout_s="0.02")
    code, out, err = _cli(["reset", "--config", str(config), "--seconds", "0.01",
                           "-i", "virtual", "-c", f"silent-{tmp_path.name}"], capsys)
    _assert_one_line(code, err, ExitCode.SAFE_STATE, "reset refused", "no complete set of frames")
    assert latch.read_text() == "{"


# ------------------------------------------------------------ as a program

SUBPROCESS_CASES = [
    ("unknown key", ["simulate", "--config", "{unknown}"], ExitCode.ERROR, "[control.rate]"),
    ("--duration inf", ["simulate", "--duration", "inf"], ExitCode.ERROR, "--duration"),
    ("--can-log suffix", ["simulate", "--can-log", "x.xyz"], ExitCode.ERROR, "--can-log"),
    ("corrupt latch", ["run", "-i", "virtual", "-c", "unused", "--out", "{tmp}/runs/run"], ExitCode.SAFE_STATE,
     "virtual+unused.json"),
    ("DBC missing a signal", ["simulate", "--config", "{dbc}"], ExitCode.ERROR, "WINCH_L3_FB_Tension"),
]


@pytest.mark.parametrize("argv, expected, word", [c[1:] for c in SUBPROCESS_CASES], ids=[c[0] for c in SUBPROCESS_CASES])
def test_no_traceback_reaches_the_terminal(argv, expected, word, config_file, tmp_path):
    unknown = _edited(config_file, lambda t: t.replace("[control]\n", "[control]\nrate = 100.0\n")).rename(tmp_path / "u.toml")
    (tmp_path / "bad.dbc").write_text(DBC_CASES[0][1])
    dbc = config_file(dbc=f'"{tmp_path / "bad.dbc"}"').rename(tmp_path / "dbc.toml")
    (tmp_path / "runs").mkdir()
    _latch_file("unused").write_text("")  # in the state folder the subprocess inherits
    argv = [a.format(tmp=tmp_path, unknown=unknown, dbc=dbc) for a in argv]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "runs" / "run")]
    proc = subprocess.run([sys.executable, "-m", "cdli_hil", *argv, "--quiet"], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    _assert_one_line(proc.returncode, proc.stderr, expected, word)
    assert "Traceback" not in proc.stdout and not (tmp_path / "runs" / "run" / "can.log").exists()


def test_the_simulated_firmware_takes_ignore_config(tmp_path):
    """The README gives both programs python-can's ``--ignore-config``; a bad
    config still stops the simulator in one line, after the option is accepted."""
    proc = subprocess.run([sys.executable, "-m", "firmware_sim", "--ignore-config", "-i", "virtual", "-c", "unused",
                           "--config", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and "unrecognized" not in proc.stderr
    assert len(proc.stderr.splitlines()) == 1 and f"{tmp_path}: [-]" in proc.stderr

"""The command line as a whole: every command answers ``--help`` through
``python -m cdli_hil``, exit codes come from one enum, the renamed ``simulate
--realtime`` names its new spelling, and a failure is one line, never a traceback."""

from __future__ import annotations

import ast
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import cdli_hil.drivers.busload
from cdli_hil.cli import main
from cdli_hil.runtime.exitcode import ExitCode

ROOT = Path(__file__).resolve().parent.parent
COMMANDS = ["simulate", "run", "reset", "check-bus", "workspace", "experiment", "faults", "bench", "replay", "bus-load",
            "campaign", "brake-test", "config"]


def _cdli_hil(*args: str, module: str = "cdli_hil") -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", module, *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def helps() -> dict[str, tuple[int, str, str]]:
    """``--help`` of the program, through both ``python -m`` modules, and of every
    command (the processes run side by side: each pays the package's import)."""
    procs = {"": _cdli_hil("--help"), "cli": _cdli_hil("--help", module="cdli_hil.cli")}
    procs.update({name: _cdli_hil(name, "--help") for name in COMMANDS})
    results = {}
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=120)
        results[name] = proc.returncode, out, err
    return results


def test_every_command_answers_help_through_python_m(helps):
    code, out, err = helps[""]
    assert code == ExitCode.OK and not err
    listed = re.search(r"\{([a-z,-]+)\}", out).group(1).split(",")
    assert listed == COMMANDS
    assert helps["cli"] == helps[""]
    for name in COMMANDS:
        code, out, err = helps[name]
        assert code == ExitCode.OK and not err, (name, err)
        assert out.startswith(f"usage: cdli-hil {name} "), (name, out)


def test_simulate_has_wall_clock_and_run_keeps_realtime(helps):
    assert "--wall-clock" in helps["simulate"][1] and "--realtime" not in helps["simulate"][1]
    assert "--realtime" in helps["run"][1] and "SCHED_FIFO" in helps["run"][1]


def test_simulate_realtime_is_refused_in_one_line_naming_wall_clock(tmp_path):
    proc = _cdli_hil("simulate", "--realtime", "--quiet", "--out", str(tmp_path / "run"))
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == ExitCode.ERROR
    assert not out and len(err.splitlines()) == 1 and "--wall-clock" in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()  # refused before anything ran


def _int_literals(node: ast.AST | None) -> list[int]:
    return [] if node is None else [c.value for c in ast.walk(node) if isinstance(c, ast.Constant) and type(c.value) is int]


def _exit_calls(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            name = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
            if name in ("exit", "_exit", "SystemExit"):
                yield node


@pytest.mark.parametrize("argv", [["simulate", "--no-such-option"], ["simulate", "--rate"], ["no-such-command"]])
def test_a_bad_command_line_is_bad_input_not_a_safe_stop(argv, capsys):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == ExitCode.ERROR != ExitCode.SAFE_STATE
    assert capsys.readouterr().err.splitlines()[-1].startswith("cdli-hil")


def test_exit_codes_are_the_enums_alone():
    """No integer literal is returned or exited with in the command modules, none
    returned by an ``exit_code`` in the harness, and no ``EXIT_*`` constant is left."""
    package = ROOT / "cdli_hil"
    for path in sorted((package / "cli").glob("*.py")):
        tree = ast.parse(path.read_text())
        returns = [n for n in ast.walk(tree) if isinstance(n, ast.Return)]
        for node in [*returns, *_exit_calls(tree)]:
            value = node.value if isinstance(node, ast.Return) else ast.Tuple(elts=node.args)
            assert not _int_literals(value), f"{path.name}:{node.lineno}: an exit code as a literal"
    for path in sorted((package / "harness").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef) and node.name == "exit_code":
                assert not _int_literals(node), f"{path.name}:{node.lineno}: an exit code as a literal"
    for path in sorted(package.rglob("*.py")):
        assert not re.search(r"\bEXIT_[A-Z_]+\b", path.read_text()), path
    assert [(c.name, c.value) for c in ExitCode] == [("OK", 0), ("ERROR", 1), ("SAFE_STATE", 2), ("DIVERGED", 3),
                                                     ("INTERRUPTED", 130), ("TERMINATED", 143)]
    assert (ExitCode.INTERRUPTED, ExitCode.TERMINATED) == (128 + signal.SIGINT, 128 + signal.SIGTERM)


def test_an_unwritable_file_is_one_line_naming_it(tmp_path, capsys):
    target = tmp_path / "absent" / "load.json"
    assert main(["bus-load", "--json", str(target)]) == ExitCode.ERROR
    err = capsys.readouterr().err
    assert err == f"cdli-hil: error: {target}: No such file or directory\n"


@pytest.mark.parametrize("raised, code, line", [
    (RuntimeError("injected"), ExitCode.ERROR, r"cdli-hil: error: RuntimeError: injected \(.*test_cli\.py:\d+\)"),
    (KeyboardInterrupt(), ExitCode.INTERRUPTED, r"cdli-hil: interrupted"),
])
def test_an_unforeseen_failure_is_one_line_with_its_place(monkeypatch, capsys, raised, code, line):
    def failing(results):
        raise raised

    monkeypatch.setattr(cdli_hil.drivers.busload, "format_bus_load", failing)
    assert main(["bus-load"]) == code
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and re.fullmatch(line, err.strip()), err

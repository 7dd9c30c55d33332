"""``cdli-hil config`` prints the configuration as read: every key of the
schema, its value, and the file that set it (through ``include``) or "default".
A config copied out of ``config/`` alone finds the package's DBC (and the file
it includes) with a warning; one naming a DBC the package has not says, in its
one line, how to point at one.
"""

from __future__ import annotations

import logging
import re
import shutil

import pytest

from cdli_hil.cli import main
from cdli_hil.config import CONFIG_DIR, DEFAULT_CONFIG, FD_CONFIG, SCHEMA, ConfigError, load_config, resolved_keys
from cdli_hil.runtime.exitcode import ExitCode

LINE = re.compile(r"^(?P<key>[\w.]+) = (?P<value>.*?)\s+# (?P<origin>.*)$")


def _listing(capsys, *argv: str) -> dict[str, tuple[str, str]]:
    assert main(["config", *argv]) == ExitCode.OK
    out = capsys.readouterr().out.splitlines()
    rows = {m["key"]: (m["value"], m["origin"]) for m in map(LINE.match, out[1:]) if m}
    assert len(rows) == len(out) - 1, out  # after the header, every line is a key
    return rows


def test_every_key_with_its_value_and_the_file_that_set_it(capsys, tmp_path):
    mine = tmp_path / "mine.toml"
    mine.write_text(f'include = "{FD_CONFIG}"\n[control]\nrate_hz = 250.0\n')
    rows = _listing(capsys, "--config", str(mine))
    assert set(rows) == {f"{table}.{key}" for table, keys in SCHEMA.items() for key in keys}
    assert rows["control.rate_hz"] == ("250.0", str(mine))
    assert rows["bus.fd"] == ("true", str(FD_CONFIG))  # the included file's
    assert rows["bus.dbc"] == (f'"{CONFIG_DIR / "cdli_fd.dbc"}"', str(FD_CONFIG))
    assert rows["walker.speed_m_s"][1] == str(DEFAULT_CONFIG)  # included by the included one


def test_a_key_no_file_sets_is_shown_with_its_default(capsys, config_file):
    path = config_file()
    path.write_text(re.sub(r"^(load_limit|data_bitrate) = .*$", "", path.read_text(), flags=re.M))
    rows = _listing(capsys, "--config", str(path))
    assert rows["bus.load_limit"] == ("0.7", "default")
    assert rows["bus.data_bitrate"] == ("1000000", "default (the bitrate)")  # absent: as the stack resolves it
    assert rows["bus.bitrate"] == ("1000000", str(path))


def test_the_values_are_the_ones_the_stack_uses(config):
    _, _, keys = resolved_keys(DEFAULT_CONFIG)
    values = {k.key: k.value for k in keys}
    assert values["control.rate_hz"] == config.control.rate_hz
    assert values["bus.dbc"] == str(config.dbc_path)
    assert (values["platform.left.anchors"] == config.platforms[0].anchors).all()


def test_an_invalid_config_is_one_line_naming_file_and_key(tmp_path, capsys, config_file):
    path = config_file(rate_hz="0.5")
    assert main(["config", "--config", str(path)]) == ExitCode.ERROR
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and str(path) in err[0] and "[control.rate_hz]" in err[0]


@pytest.mark.parametrize("name", ["cdli.toml", "cdli_fd.toml"])
def test_a_config_copied_elsewhere_alone_uses_the_packages_dbc_with_a_warning(tmp_path, caplog, capsys, name):
    copy = tmp_path / name
    shutil.copy(CONFIG_DIR / name, copy)  # cdli_fd.toml also includes "cdli.toml", beside it no more
    with caplog.at_level(logging.WARNING, logger="cdli_hil"):
        config = load_config(copy)
    assert config.path == copy and config.dbc_path == load_config(CONFIG_DIR / name).dbc_path
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any("[bus.dbc]" in w and "the package's" in w for w in warned), warned
    rows = _listing(capsys, "--config", str(copy))
    assert rows["bus.dbc"][1] == f"{copy} (not beside it: the package's {config.dbc_path.name})"


def test_a_dbc_the_package_has_not_is_refused_with_the_way_to_point_at_one(tmp_path):
    copy = tmp_path / "cdli.toml"
    copy.write_text(DEFAULT_CONFIG.read_text().replace('dbc = "cdli.dbc"', 'dbc = "lab.dbc"'))
    with pytest.raises(ConfigError) as exc:
        load_config(copy)
    assert exc.value.key == "bus.dbc" and str(tmp_path / "lab.dbc") in exc.value.reason
    assert f'include = "{DEFAULT_CONFIG}"' in exc.value.reason

"""docs/firmware-contract.md against the DBCs and the configuration.

Its frame tables, one per DBC, must list every message of that DBC (loaded by
cantools) and nothing else, with its ID, length, CAN FD format, period
(``GenMsgCycleTime``), sender and the E2E counter rule the stack applies; its
deadlines and limits must be the values the configuration and the DBC
binding hold; the frames the controller sends in one cycle, the DBC's count.
"""

from __future__ import annotations

import re
from pathlib import Path

import cantools
import pytest

from cdli_hil.config import DEFAULT_CONFIG, load_config
from cdli_hil.drivers.binding import DbcBinding
from cdli_hil.drivers.codec import FrameCodec

ROOT = Path(__file__).resolve().parent.parent
CONTRACT = ROOT / "docs" / "firmware-contract.md"
DBCS = ["config/cdli.dbc", "config/cdli_fd.dbc"]


def _rows(text: str) -> list[list[str]]:
    """The body rows of the first Markdown table in ``text``."""
    lines = [line for line in text.splitlines() if line.startswith("|")]
    return [[cell.strip() for cell in line.strip("|").split("|")] for line in lines[2:]]


def _section(heading: str) -> str:
    """The text under ``heading`` up to the next heading."""
    text = CONTRACT.read_text()
    start = text.index(heading + "\n") + len(heading)
    end = re.compile(r"^#", re.M).search(text, start)
    return text[start:end.start() if end else len(text)]


def _alive_rule(binding: DbcBinding, codec: FrameCodec, name: str) -> str:
    """How the stack counts a message's alive counter: cycle-driven frames carry the cycle."""
    if not codec[name].protected:
        return "none"
    cycle_driven = {m.name for m in (*binding.setpoints, *binding.feedback, *binding.wrench)} | {binding.control.sync.name}
    return "cycle k" if name in cycle_driven else "+1 per frame"


@pytest.mark.parametrize("dbc", DBCS)
def test_every_frame_of_the_dbc_is_documented_as_it_is(dbc):
    db = cantools.database.load_file(str(ROOT / dbc), strict=True)
    codec = FrameCodec(ROOT / dbc)
    binding = DbcBinding.build(codec)
    documented = {row[0]: row for row in _rows(_section(f"### `{dbc}`"))}
    assert sorted(documented) == sorted(m.name for m in db.messages)  # both ways
    for m in db.messages:
        expected = [m.name, f"0x{m.frame_id:03X}", str(m.length), "yes" if m.is_fd else "no", f"{m.cycle_time} ms",
                    m.senders[0], _alive_rule(binding, codec, m.name)]
        assert documented[m.name] == expected, m.name
        assert len(m.senders) == 1, m.name  # one sender per frame, as the table has it


def _resolve(source: str, config, binding: DbcBinding, db) -> float:
    """A ``From`` cell: a DBC message's attribute (``SYNC.cycle_time``), the
    DBC binding's (``binding.heartbeat_period_s``) or the configuration's."""
    head, *path = source.strip("`").split(".")
    value = db.get_message_by_name(head) if head in {m.name for m in db.messages} else \
        binding if head == "binding" else getattr(config, head)
    for name in path:
        value = getattr(value, name)
    return float(value)


def test_deadlines_and_limits_are_the_configuration_s_and_the_dbc_s():
    config = load_config(DEFAULT_CONFIG)
    codec = FrameCodec(config.dbc_path)
    binding = DbcBinding.build(codec, config)
    rows = _rows(_section("## Deadlines and limits"))
    assert len(rows) >= 10
    for rule, value, source in rows:
        assert float(value.split()[0]) == pytest.approx(_resolve(source, config, binding, codec.db)), rule


@pytest.mark.parametrize("dbc", DBCS)
def test_the_frames_the_controller_sends_in_one_cycle_are_the_dbc_s_count(dbc):
    """The worst cycle sends every frame of the controller's node: SYNC and the
    setpoints, the brake command and its copy in a release, the heartbeat."""
    codec = FrameCodec(ROOT / dbc)
    node = DbcBinding.build(codec).control.node
    stated = re.search(rf"\*\*(\d+)\*\*(?: frames)?\s+on\s+`{Path(dbc).name}`", CONTRACT.read_text())
    assert stated is not None
    assert int(stated.group(1)) == sum(m.senders == [node] for m in codec.db.messages)

"""Test and tool traffic stays on this machine: no file of the repository names
a multicast group that a kernel would send out on the network.

python-can's ``udp_multicast`` bus takes the group as its channel. The
two-process tests use IPv6 interface-local groups (ff11::/16), which the kernel
never puts on a wire; an IPv4 group (224-239.x.x.x) or an IPv6 group of wider
scope leaves through the network interface.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_OCTET = r"(?:25[0-5]|2[0-4]\d|1?\d?\d|\{[^{}\n]*\})"  # or an f-string field
IPV4_GROUP = re.compile(rf"(?<![\w.])(?:22[4-9]|23\d)(?:\.{_OCTET}){{3}}(?![\w.])")
IPV6_WIDER_GROUP = re.compile(r"(?i)(?<![\w:.])ff[0-9a-f][02-9a-f]:[0-9a-f:]*")  # scope nibble other than 1


def _repo_files() -> list[Path]:
    """The checkout's files (tracked, and new ones git does not ignore); without
    a git checkout, every file outside hidden and cache folders."""
    try:
        listed = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT,
                                capture_output=True, check=True).stdout.decode()
        return [ROOT / name for name in listed.split("\0") if name]
    except (OSError, subprocess.CalledProcessError):
        return [p for p in ROOT.rglob("*")
                if not any(part.startswith(".") or part == "__pycache__" for part in p.relative_to(ROOT).parts)]


def test_no_file_names_a_multicast_group_that_leaves_the_machine():
    found = []
    for path in _repo_files():
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError):
            continue  # a folder, a binary, a file deleted in the work tree
        for pattern in (IPV4_GROUP, IPV6_WIDER_GROUP):
            found += [f"{path.relative_to(ROOT)}:{text.count(chr(10), 0, m.start()) + 1}: {m.group()}"
                      for m in pattern.finditer(text)]
    assert not found, "multicast groups that leave this machine (use an interface-local ff11:: group):\n" + "\n".join(found)


def test_the_patterns_catch_the_forms_a_group_is_written_in():
    # Groups written in pieces, so that the scan above does not find them here.
    for literal in ("239" + ".74.163.2", "224" + ".0.0.1", 'f"239' + '.74.{pid % 250}.{n}"'):
        assert IPV4_GROUP.search(literal), literal
    for literal in ("ff" + "15:7079:7468:6f6e:6465:6d6f:6d63:6173", "ff" + "02::1", "FF" + "05::2"):
        assert IPV6_WIDER_GROUP.search(literal), literal
    for other in ("192.168.1.239", "10.239.1.2", "1.239.74.163", "version 2.39.7", "ff11::cd11:1"):
        assert not IPV4_GROUP.search(other) and not IPV6_WIDER_GROUP.search(other), other

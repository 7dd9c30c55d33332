"""One CPU for the threads of a lock-step simulation.

In lock-step the controller and the in-process simulator hand the interpreter
to each other several times a cycle, each waiting while the other runs. On
two CPUs every hand-over wakes a thread on the other CPU (in a virtual machine,
a halted virtual CPU) and moves the interpreter's working set between caches;
on one CPU it is a context switch with warm caches. Nothing runs in parallel
either way (one interpreter lock), so one CPU loses nothing and saves most of a
cycle's hand-over cost (docs/performance.md: 1.0-1.8 x faster on the development
machine, the more the faster it ran at the time).
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

PROCESSOR_FIELD = 39  # proc(5), /proc/<pid>/stat: the CPU the thread last ran on


def current_cpu() -> int | None:
    """The CPU the calling thread is running on (Linux), None where unknown."""
    try:
        stat = Path("/proc/thread-self/stat").read_text()
    except OSError:
        return None
    # The name (field 2, in parentheses) may hold spaces: split after it, from field 3 on.
    fields = stat[stat.rindex(")") + 2:].split()
    return int(fields[PROCESSOR_FIELD - 3])


def pinned_elsewhere() -> Counter[int]:
    """Per CPU, the threads of other processes pinned to it alone (Linux; kernel
    threads, pinned to every CPU alike, left out): such as another lock-step
    trial's, a campaign's other worker."""
    counts: Counter[int] = Counter()
    me = str(os.getpid())
    for status in Path("/proc").glob("[0-9]*/task/[0-9]*/status"):
        if status.parts[2] == me:
            continue
        try:
            fields = dict(line.split(":\t", 1) for line in status.read_text().splitlines() if ":\t" in line)
        except OSError:
            continue  # ended meanwhile
        if fields.get("Kthread", "0") != "0":
            continue
        allowed = fields.get("Cpus_allowed_list", "").strip()
        if allowed.isdigit():
            counts[int(allowed)] += 1
    return counts


@contextmanager
def one_cpu(enabled: bool = True) -> Iterator[int | None]:
    """Pin the calling thread, and so every thread it starts in the block (they
    inherit it), to one allowed CPU: the one it runs on now, unless another
    process has more threads pinned there than on another CPU (two trials at
    once take a CPU each); its own affinity is restored after.
    Yields the CPU, or None where nothing was pinned: disabled, a platform
    without affinity, or a single allowed CPU."""
    allowed = os.sched_getaffinity(0) if enabled and hasattr(os, "sched_setaffinity") else set()
    cpu = current_cpu() if len(allowed) > 1 else None
    if cpu not in allowed:
        yield None
        return
    taken = pinned_elsewhere()
    cpu = min(sorted(allowed), key=lambda c: (taken[c], c != cpu))
    os.sched_setaffinity(0, {cpu})
    try:
        yield cpu
    finally:
        os.sched_setaffinity(0, allowed)

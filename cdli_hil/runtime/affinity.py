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


@contextmanager
def one_cpu(enabled: bool = True) -> Iterator[int | None]:
    """Pin the calling thread, and so every thread it starts in the block (they
    inherit it), to the CPU it runs on now; its own affinity is restored after.
    Yields the CPU, or None where nothing was pinned: disabled, a platform
    without affinity, or a single allowed CPU."""
    allowed = os.sched_getaffinity(0) if enabled and hasattr(os, "sched_setaffinity") else set()
    cpu = current_cpu() if len(allowed) > 1 else None
    if cpu not in allowed:
        yield None
        return
    os.sched_setaffinity(0, {cpu})
    try:
        yield cpu
    finally:
        os.sched_setaffinity(0, allowed)

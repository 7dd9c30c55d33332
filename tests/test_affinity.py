"""A lock-step simulation runs its controller and simulator threads on one CPU
(cdli_hil.runtime.affinity): both threads pinned while it runs, the caller's
affinity as it was afterwards, the CPU named in the summary, a CPU another
process is pinned to left to it; ``any_cpu`` and the wall clock pin nothing."""

import os
import subprocess
import sys
import threading

import pytest

from cdli_hil.config import load_config
from cdli_hil.harness.simulate import simulate
from cdli_hil.runtime.affinity import current_cpu, one_cpu, pinned_elsewhere

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                                reason="needs CPU affinity and two CPUs allowed")


def test_one_cpu_pins_one_cpu_and_restores():
    before = os.sched_getaffinity(0)
    with one_cpu() as cpu:
        assert os.sched_getaffinity(0) == {cpu}
        assert current_cpu() == cpu
        started = threading.Thread(target=lambda: seen.append(os.sched_getaffinity(0)))
        seen: list[set] = []
        started.start()
        started.join()
        assert seen == [{cpu}]  # a thread started in the block inherits it
    assert os.sched_getaffinity(0) == before
    with one_cpu(enabled=False) as cpu:
        assert cpu is None and os.sched_getaffinity(0) == before


def test_a_cpu_another_process_is_pinned_to_is_left_to_it():
    """Two trials at once (a campaign's workers) take a CPU each: a process
    pinned to the CPU this one runs on makes it pick another."""
    cpu = current_cpu()
    other = subprocess.Popen([sys.executable, "-c", f"import os, time; os.sched_setaffinity(0, {{{cpu}}}); "
                              "print('pinned', flush=True); time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        assert other.stdout.readline().strip() == "pinned"
        assert pinned_elsewhere()[cpu] >= 1
        with one_cpu() as chosen:
            assert chosen != cpu and os.sched_getaffinity(0) == {chosen}
    finally:
        other.kill()
        other.wait()


def _affinities_during(tmp_path, **kwargs):
    """Each cycle's affinity of the controller's thread and of the simulator's."""
    seen = []

    def on_cycle(done):
        nodes = [t for t in threading.enumerate() if t.name == "firmware-sim"]
        seen.append((os.sched_getaffinity(0), os.sched_getaffinity(nodes[0].native_id)))

    config = load_config().with_duration(0.3)
    outcome = simulate(config, tmp_path, show_progress=False, on_cycle=on_cycle, **kwargs)
    assert outcome.summary["safety_state"] == "ok"
    return outcome.summary["cpu"], seen


def test_lockstep_threads_share_one_cpu(tmp_path):
    before = os.sched_getaffinity(0)
    cpu, seen = _affinities_during(tmp_path)
    assert cpu in before
    assert seen and all(both == ({cpu}, {cpu}) for both in seen)
    assert os.sched_getaffinity(0) == before


@pytest.mark.parametrize("kwargs", [{"any_cpu": True}, {"lockstep": False}], ids=["any_cpu", "wall_clock"])
def test_nothing_pinned_when_asked_or_on_the_wall_clock(tmp_path, kwargs):
    before = os.sched_getaffinity(0)
    cpu, seen = _affinities_during(tmp_path, **kwargs)
    assert cpu is None
    assert seen and all(both == (before, before) for both in seen)

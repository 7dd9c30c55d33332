"""No numba kernel is compiled or loaded from the cache inside a cycle: each
load takes milliseconds, and a real-time cycle that pays one overruns. In a
fresh interpreter (kernels a previous test loaded would hide a missed one),
a lock-step trial long enough for the estimator to settle and the cables to
touch and be released counts the kernels the dispatchers type after the first
cycle has begun."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

SCRIPT = """
import json
import sys
from pathlib import Path
import numba.core.dispatcher as dispatcher
import cdli_hil.runtime.scheduler as scheduler
from cdli_hil.config import load_config
from cdli_hil.harness.simulate import simulate

typed, cycling = [], []
original = dispatcher._DispatcherBase._compile_for_args
def counted(self, *args, **kwargs):
    if cycling:
        typed.append(self.py_func.__module__ + "." + self.py_func.__name__)
    return original(self, *args, **kwargs)
dispatcher._DispatcherBase._compile_for_args = counted
run = scheduler.Scheduler.run
def flagged(self, *args, **kwargs):
    cycling.append(True)
    return run(self, *args, **kwargs)
scheduler.Scheduler.run = flagged
outcome = simulate(load_config().with_duration(float(sys.argv[1])), Path(sys.argv[2]), show_progress=False)
contacts = sum(p["contacts"] for p in outcome.summary["platforms"].values())
print(json.dumps({"state": outcome.summary["safety_state"], "contacts": contacts, "typed": sorted(set(typed))}))
"""


@pytest.mark.parametrize("duration_s", [1.6])
def test_no_kernel_is_typed_inside_a_cycle(tmp_path, duration_s):
    done = subprocess.run([sys.executable, "-c", SCRIPT, str(duration_s), str(tmp_path / "run")], cwd=REPO,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert seen["state"] == "ok" and seen["contacts"] >= 2  # the estimator settled, cables touched
    assert seen["typed"] == [], f"kernels typed inside the cycles: {seen['typed']}"

"""Ctrl-C to the process group while workers run: one "interrupted" line, no worker's traceback.

A terminal sends SIGINT to every process of the foreground group: the CLI's parent and each
of `parallel.ordered_map`'s workers (and their fork server). The run is started here in a
group of its own, and the signal goes to that whole group, as a terminal's Ctrl-C does.
"""

import os
import signal
import subprocess
import sys
import time

import pytest

# A parent that maps a slow function over many items in 2 workers, and answers Ctrl-C as the
# CLI does (one line, exit 1).
SCRIPT = """
import sys, time
try:
    from toolchain.parallel import ordered_map
    ordered_map(time.sleep, [0.05] * 2000, 2, "sleep")
except KeyboardInterrupt:
    print("interrupted", file=sys.stderr)
    sys.exit(1)
"""


@pytest.mark.skipif(not hasattr(os, "killpg"), reason="process groups are POSIX")
# the later Ctrl-Cs (workers deep in their work) are slow: each waits seconds before it
@pytest.mark.parametrize("delay", [0.5, pytest.param(1.5, marks=pytest.mark.slow),
                                   pytest.param(3.0, marks=pytest.mark.slow)])
def test_ctrl_c_to_the_group_prints_one_line(delay):
    run = subprocess.Popen([sys.executable, "-c", SCRIPT], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, start_new_session=True, env={**os.environ, "TQDM_DISABLE": "1"})
    time.sleep(delay)
    os.killpg(run.pid, signal.SIGINT)
    try:
        _, err = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
    time.sleep(0.3)          # a worker that outlived the parent would write after it; its pipe is closed by now
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.strip().splitlines()[-1] == "interrupted", err
    assert run.returncode == 1

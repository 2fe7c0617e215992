"""The test helpers that nothing else exercises where Slurm is absent (tests/helpers.py)."""

from __future__ import annotations

import subprocess
import sys
import time

from helpers import stop


def test_stop_ends_processes_and_kills_one_that_ignores_sigterm():
    polite = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    stubborn = subprocess.Popen([sys.executable, "-c", "import signal, time\n"
                                 "signal.signal(signal.SIGTERM, signal.SIG_IGN)\nprint('ready', flush=True)\n"
                                 "time.sleep(60)"], stdout=subprocess.PIPE, text=True)  # fmt: skip
    assert stubborn.stdout.readline() == "ready\n"  # its handler is installed
    start = time.perf_counter()
    stop([polite, stubborn], timeout=1)
    assert polite.returncode == -15 and stubborn.returncode == -9
    assert time.perf_counter() - start < 10

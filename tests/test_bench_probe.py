"""``bench/probe.py``, the machine-speed probe ``bench/dag.py`` runs before and after a cold run."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"


@pytest.mark.slow
def test_probe_times_every_kernel_and_reports_a_speed():
    """The probe drives the rasterizer, PairLoss and LazyAdam through their public calls; a signature change there
    must not leave bench/dag.py unable to start (it runs the probe first)."""
    done = subprocess.run([sys.executable, str(BENCH / "probe.py"), "--json"], capture_output=True, text=True,
                          timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    sys.path.insert(0, str(BENCH))
    try:
        import probe
    finally:
        sys.path.remove(str(BENCH))
    assert set(result) == set(probe.PROBES) | {"speed"}
    assert all(result[name] > 0 for name in probe.PROBES)
    # the speed is the geometric mean of reference / measured over the kernels
    ratios = [probe.REFERENCE_MS[name] / result[name] for name in probe.PROBES]
    assert result["speed"] == pytest.approx(float(np.prod(ratios)) ** (1 / len(ratios)))

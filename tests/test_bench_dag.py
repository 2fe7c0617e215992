"""``bench/dag.py``'s side-by-side comparison of two revisions (``--against``)."""

import subprocess
import sys
from pathlib import Path

import pytest

from helpers import load_script

BENCH = Path(__file__).resolve().parents[1] / "bench"


def _bench_dag():
    return load_script('bench/dag.py')


def test_ab_runs_alternate_which_code_goes_first():
    dag = _bench_dag()
    assert dag.run_order(1) == [0, 1]
    assert dag.run_order(2) == [0, 1, 1, 0]
    assert dag.run_order(3) == [0, 1, 1, 0, 0, 1]


def _run(code, fit_cpu, wall, results=(50.0, 40.0)):
    rows = {"fit": [{"cpu": fit_cpu / 2}, {"cpu": fit_cpu / 2}], "group": [{"cpu": 10.0}]}
    return dict(code=code, jobs=rows, wall=wall, cpu=fit_cpu + 12.0, results=results)


def test_ab_comparison_puts_each_codes_runs_side_by_side():
    dag = _bench_dag()
    runs = [_run(0, 100.0, 60.0), _run(1, 80.0, 50.0), _run(1, 90.0, 55.0), _run(0, 110.0, 65.0)]
    printed = dag.comparison(("old", "new"), runs)
    fit = next(line for line in printed.splitlines() if line.startswith("fit"))
    assert "100.0 / 110.0" in fit and "80.0 / 90.0" in fit and fit.endswith(f"{170 / 210:.3f}")
    group = next(line for line in printed.splitlines() if line.startswith("group"))
    assert group.endswith("1.000")
    assert "runs in the order old, new, new, old" in printed
    assert f"ratio per pair of runs: {90 / 110:.3f}, {100 / 120:.3f}" in printed  # (80 + 10) / (100 + 10), ...
    assert "results: PointGS 50.00, baseline 40.00 mIoU in every run" in printed
    runs[2]["results"] = (49.0, 40.0)
    assert "results DIFFER" in dag.comparison(("old", "new"), runs)


def test_ab_checkout_runs_its_own_package(tmp_path):
    """The compared revision's jobs must import its own sources, not the editable install's (the working tree)."""
    dag = _bench_dag()
    if subprocess.run(["git", "-C", str(dag.REPO), "rev-parse", "HEAD"], capture_output=True).returncode != 0:
        pytest.skip("not a git checkout")
    code = dag.checkout("HEAD")
    try:
        where = subprocess.run([sys.executable, "-c", "import pointgs_stages; print(pointgs_stages.__file__)"],
                               capture_output=True, text=True, env=dag.code_env(code), check=True)  # fmt: skip
        assert Path(where.stdout.strip()).resolve().is_relative_to(code.resolve())
    finally:
        dag.remove_checkout(code)
    assert not code.exists() and not code.parent.exists()

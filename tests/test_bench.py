"""The bench scripts' shared helper (bench/_timing.py) and what every script offers: an exit code and ``--json``."""

from __future__ import annotations

import argparse
import ast
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(BENCH))

import _timing  # noqa: E402

SCRIPTS = sorted(path for path in BENCH.glob("*.py") if not path.name.startswith("_"))


def test_timed_counts_wall_and_process_cpu_apart():
    with _timing.timed() as sleeping:
        time.sleep(0.2)
    assert sleeping.wall >= 0.19 and sleeping.cpu < 0.1
    with _timing.timed() as busy:
        deadline = time.process_time() + 0.2
        while time.process_time() < deadline:
            pass
    assert busy.cpu >= 0.19 and busy.wall >= busy.cpu * 0.9


def test_best_of_keeps_the_fastest_call_and_the_last_result():
    pauses = iter([0.15, 0.02, 0.1])
    calls = []

    def pause():
        calls.append(next(pauses))
        time.sleep(calls[-1])
        return len(calls)

    best, result = _timing.best_of(3, pause)
    assert result == 3 and 0.02 <= best < 0.09


def test_table_aligns_titles_with_their_columns_and_marks_missing_values():
    columns = [_timing.Column("name", "operation", "<10"), _timing.Column("points", "points", ">9,"),
               _timing.Column("s", "seconds", ">8.2f")]  # fmt: skip
    text = _timing.table(columns, [{"name": "parse", "points": 1_000_000, "s": 0.351}, {"name": "x", "s": math.nan}])
    assert text.splitlines() == [
        "operation     points  seconds",
        "parse      1,000,000     0.35",
        "x                           -",
    ]


def test_emit_prints_json_or_the_table(capsys):
    result = {"rows": [{"wall_s": 1.5, "missing": math.nan}], "path": Path("/tmp/x")}
    assert _timing.emit(argparse.Namespace(json=True), result, "table") == 0
    assert json.loads(capsys.readouterr().out) == {"rows": [{"wall_s": 1.5, "missing": None}], "path": "/tmp/x"}
    assert _timing.emit(argparse.Namespace(json=False), result, lambda: "the table") == 0
    assert capsys.readouterr().out == "the table\n"


def test_progress_goes_to_stderr_when_stdout_holds_json(capsys):
    _timing.progress(argparse.Namespace(json=True), "running")
    _timing.progress(argparse.Namespace(json=False), "running too")
    captured = capsys.readouterr()
    assert captured.err == "running\n" and captured.out == "running too\n"


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda path: path.stem)
def test_every_bench_script_exits_with_mains_code_and_offers_json(script):
    tree = ast.parse(script.read_text())
    guard = next(node for node in tree.body if isinstance(node, ast.If) and "__main__" in ast.unparse(node.test))
    assert ast.unparse(guard.body[0]) == "sys.exit(main())", f"{script.name}: main's exit code is not the script's"
    main = next(node for node in tree.body if isinstance(node, ast.FunctionDef) and node.name == "main")
    assert ast.unparse(main.returns) == "int", f"{script.name}: main does not return an exit code"
    usage = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, timeout=120)
    assert usage.returncode == 0 and "--json" in usage.stdout, usage.stderr[-2000:]


@pytest.mark.slow
def test_a_bench_prints_one_json_object(tmp_path):
    done = subprocess.run([sys.executable, str(BENCH / "datasets.py"), "--workdir", str(tmp_path), "--json"],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout)
    rows = {row["operation"]: row for row in result["rows"]}
    assert rows["parse 1M-line x y z r g b file"]["points"] == 1_000_000
    assert rows["generate default synthetic dataset (3 rooms)"]["seconds"] > 0


def test_run_measured_reads_the_childs_cpu_and_memory_and_raises_on_failure():
    busy = "import numpy as np; a = np.ones(64 * 2**20 // 8); s = 0\nfor _ in range(2_000_000): s += 1"
    cpu, wall, rss = _timing.run_measured([sys.executable, "-c", busy])
    assert cpu > 0.05 and wall >= cpu * 0.5 and rss > 64  # the 64 MiB array is resident in the child
    with pytest.raises(RuntimeError, match="boom"):
        _timing.run_measured([sys.executable, "-c", "import sys; sys.exit('boom')"])


def test_dataset_jobs_stand_in_segments_cut_each_class_by_the_plan_grid():
    import dataset_jobs

    # one class over 5 m in x (three 2 m cells), a second class in the first cell only
    xyz = np.array([[0.1, 0, 0], [1.9, 0, 0], [2.3, 0, 0], [4.5, 0, 2], [0.5, 0.5, 1]], dtype=np.float32)
    labels = np.array([0, 0, 0, 0, 1])
    segments = dataset_jobs.fake_segments(xyz, labels)
    assert segments[0] == segments[1] != segments[2] != segments[3] != segments[0]
    assert segments[4] not in segments[:4] and len(np.unique(segments)) == 4


@pytest.mark.slow
def test_dataset_jobs_runs_every_dataset_level_job(tmp_path):
    done = subprocess.run([sys.executable, str(BENCH / "dataset_jobs.py"), "--rooms", "2", "--points", "3000",
                           "--keep", str(tmp_path), "--json"], capture_output=True, text=True, timeout=400)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout)
    jobs = {row["job"]: row for row in result["jobs"]}
    assert set(jobs) == {"group", "baseline", "evaluate", "evaluate_baseline", "metrics_table"}
    assert all(row["peak_rss_mb"] > 0 and row["cpu_s"] > 0 for row in jobs.values())
    assert jobs["group"]["prepare_s"] >= 0 and (tmp_path / "out" / "metrics.html").stat().st_size > 0

"""Sweep tables: rows gathered from miou.json files, repeats over seeds summarised as mean ± std."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from pointgs_stages.report import sweep
from pointgs_stages.errors import InputError


def _metrics(path, miou, oacc=70.0, macc=60.0, oracle=None):
    path.parent.mkdir(parents=True, exist_ok=True)
    content = {"miou": miou, "oacc": oacc, "macc": macc}
    if oracle is not None:
        content["oracle_grouping"] = {"miou": oracle}
    path.write_text(json.dumps(content))
    return path


def _read_tsv(path):
    with open(path) as fh:
        return list(csv.DictReader(fh, delimiter="\t"))


def test_seed_repeats_get_mean_and_std(tmp_path):
    mious = [40.0, 42.0, 47.0]
    metrics = [_metrics(tmp_path / f"s{i}/miou.json", m, oracle=60.0 + i) for i, m in enumerate(mious)]
    baseline = [_metrics(tmp_path / f"s{i}/baseline/miou.json", 30.0 + i) for i in range(3)]
    rows = [{"label": f"seed={i}", "values": {"fit.seed": i, "group.seed": i}, "setting": ""} for i in range(3)]
    config = sweep.SweepConfig(name="seeds", rows=rows)
    table, plot = tmp_path / "seeds.tsv", tmp_path / "seeds.png"
    sweep.run(config, 1, metrics=metrics, table=table, plot=plot, baseline=baseline)
    lines = _read_tsv(table)
    assert [line["label"] for line in lines] == ["seed=0", "seed=1", "seed=2", "mean ± std (n=3)"]
    assert all(line["repeat_of"] == "" for line in lines)  # one setting: a pure seed sweep
    summary = lines[-1]
    std = np.std(mious, ddof=1)
    assert summary["miou"] == f"{np.mean(mious):.2f} ± {std:.2f}" and std == pytest.approx(3.6056, abs=1e-4)
    assert summary["baseline_miou"] == "31.00 ± 1.00" and summary["oracle_miou"] == "61.00 ± 1.00"
    assert lines[0]["fit.seed"] == "0" and lines[0]["baseline_oacc"] == "70.00"
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_parameter_crossed_with_seeds_summarises_each_value(tmp_path):
    rows, metrics = [], []
    for gate in (0.3, 0.4):
        for seed in (0, 1):
            rows.append({"label": f"g={gate}, s={seed}", "values": {"cluster.scale_gate": gate, "cluster.seed": seed},
                         "setting": f"cluster.scale_gate={gate}"})  # fmt: skip
            metrics.append(_metrics(tmp_path / f"{gate}_{seed}/miou.json", 10 * gate + seed))
    table = tmp_path / "t.tsv"
    sweep.run(sweep.SweepConfig(name="g", rows=rows), 1, metrics=metrics, table=table, plot=tmp_path / "p.png")
    lines = _read_tsv(table)
    assert [line["repeat_of"] for line in lines[:4]] == ["cluster.scale_gate=0.3"] * 2 + ["cluster.scale_gate=0.4"] * 2
    assert lines[4]["label"] == "cluster.scale_gate=0.3 mean ± std (n=2)" and lines[4]["miou"] == "3.50 ± 0.71"
    assert lines[5]["miou"] == "4.50 ± 0.71"
    assert "oracle_miou" not in lines[0]  # no file had the oracle block


def test_rows_without_repeats_have_no_summary(tmp_path):
    rows = [{"label": str(v), "values": {"cluster.scale_gate": v}} for v in (0.2, 0.4)]
    metrics = [_metrics(tmp_path / f"{v}/miou.json", 30 + v) for v in (0.2, 0.4)]
    table = tmp_path / "t.tsv"
    sweep.run(sweep.SweepConfig(rows=rows), 1, metrics=metrics, table=table, plot=tmp_path / "p.png")
    assert [line["label"] for line in _read_tsv(table)] == ["0.2", "0.4"]


def test_mismatched_and_broken_files_name_the_file(tmp_path):
    rows = [{"label": "a", "values": {}}]
    with pytest.raises(InputError, match="2 metrics files for 1 rows"):
        sweep.gather_rows(sweep.SweepConfig(rows=rows), [tmp_path / "x", tmp_path / "y"])
    broken = tmp_path / "broken.json"
    broken.write_text('{"miou": 1}')
    with pytest.raises(InputError, match="broken.json.*lacks"):
        sweep.gather_rows(sweep.SweepConfig(rows=rows), [broken])


def test_seed_spread_puts_the_sweeps_side_by_side(tmp_path):
    tables = []
    for name, mious in (("seeds", [40.0, 44.0, 42.0]), ("seeds_group", [41.0, 41.5, 42.0])):
        rows = [{"label": f"seed={i}", "values": {"group.seed": i}, "setting": ""} for i in range(3)]
        metrics = [_metrics(tmp_path / name / f"{i}.json", m) for i, m in enumerate(mious)]
        table = tmp_path / f"{name}.tsv"
        sweep.run(sweep.SweepConfig(name=name, rows=rows), 1, metrics=metrics, table=table, plot=tmp_path / "p.png")
        tables.append(table)
    out = tmp_path / "spread.tsv"
    assert sweep.main(["spread", "--tables", *map(str, tables), "--spread", str(out),
                       "--config", json.dumps({"names": ["seeds", "seeds_group"]})]) == 0  # fmt: skip
    lines = _read_tsv(out)
    assert [(line["sweep"], line["miou"]) for line in lines] == [("seeds", "42.00 ± 2.00"), ("seeds_group", "41.50 ± 0.50")]
    # a table without a summary row (no repeats) is refused, naming the file
    plain = tmp_path / "plain.tsv"
    sweep.run(sweep.SweepConfig(rows=[{"label": "a", "values": {}}]), 1, metrics=[_metrics(tmp_path / "a.json", 1.0)],
              table=plain, plot=tmp_path / "q.png")  # fmt: skip
    with pytest.raises(InputError, match="plain.tsv: expected one 'mean ± std' row"):
        sweep.read_summary(plain)

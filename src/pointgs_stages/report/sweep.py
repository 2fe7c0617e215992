"""Tables and plots of metrics over parameter sweeps and ablations, with the spread over repeated seeds.

The workflow runs every row of a sweep (or ablation) as a variant directory that reuses all artifacts upstream of the
changed stage; this module only gathers the rows' ``miou.json`` files (and, when asked, the geometric baseline's)
into one TSV and one PNG.

Rows whose parameters differ only in ``*.seed`` keys are *repeats* of one setting (``row["setting"]``, the label of
the non-seed values; ``""`` for a pure seed sweep). Every setting with two or more repeats gets a summary row,
``mean ± std`` over its repeats (sample standard deviation, ``ddof=1``), in the table; the plot shows each setting's
mean with its std as an error bar and the single repeats as dots. One run of a clustering pipeline proves little:
compare settings by these rows.

``python -m pointgs_stages.report.sweep --metrics a/miou.json --metrics b/miou.json [--baseline a/baseline/miou.json ...]
--table sweep.tsv --plot sweep.png --config '{"name": "scale_gate", "rows": [{"label": "0.2", "values":
{"cluster.scale_gate": 0.2}, "setting": "0.2"}, ...]}'``
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import sys
import textwrap
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pointgs_stages.cli import exit_process, run_stage
from pointgs_stages.errors import InputError
from pointgs_stages.io.h5 import atomic_path

log = logging.getLogger(__name__)
METRICS = ("miou", "oacc", "macc")
#: Columns read from a miou.json: the metrics, then the oracle grouping's mIoU (evaluate's diagnostic bound).
ORACLE = "oracle_miou"
#: Every metric column a row may hold: PointGS's, then the baseline's (``baseline_`` prefixed).
METRIC_KEYS = tuple(prefix + name for prefix in ("", "baseline_") for name in METRICS + (ORACLE,))


@dataclass
class SweepConfig:
    """What the rows of a sweep table are.

    Attributes:
        name: the sweep's (or ablation's) name, used as the plot title.
        rows: one entry per ``--metrics`` file, in the same order: ``{"label": str, "values": {param: value},
            "setting": str}``; rows with the same ``setting`` are repeats (they differ only in seeds). Without
            ``setting`` a row is a setting of its own.
        description: free text shown under the title (e.g. which paper table it reproduces).
    """

    name: str = "sweep"
    rows: list[dict[str, Any]] = field(default_factory=list)
    description: str = ""


def read_metrics(path: Path, prefix: str = "") -> dict[str, float]:
    """mIoU/oAcc/mAcc (and the oracle grouping's mIoU where the file has it) of one ``miou.json``, keys prefixed."""
    try:
        metrics = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: unreadable metrics ({exc})") from exc
    if isinstance(metrics, dict) and metrics.get("labelled") is False:
        raise InputError(f"{path}: the data has no labels ('labelled': false), so no row has a metric to compare")
    missing = [m for m in METRICS if m not in metrics]
    if missing:
        raise InputError(f"{path}: metrics file lacks {missing}")
    out = {prefix + m: _number(metrics[m]) for m in METRICS}
    oracle = metrics.get("oracle_grouping") or {}
    out[prefix + ORACLE] = _number(oracle.get("miou"))
    return out


def _number(value: Any) -> float:
    return math.nan if value is None else float(value)


def gather_rows(
    config: SweepConfig, metrics_paths: list[Path], baseline_paths: list[Path] | None = None
) -> list[dict[str, Any]]:
    """Reads each row's metrics.

    Args:
        config: the sweep definition.
        metrics_paths: one PointGS ``miou.json`` per row. [R].
        baseline_paths: one baseline ``miou.json`` per row, or None. [R].

    Returns:
        One dict per row: label, setting, the swept values, mIoU/oAcc/mAcc and the oracle mIoU (``baseline_``
        prefixed columns too, with baselines).
    """
    if len(metrics_paths) != len(config.rows):
        raise InputError(f"sweep {config.name}: {len(metrics_paths)} metrics files for {len(config.rows)} rows")
    if baseline_paths and len(baseline_paths) != len(config.rows):
        raise InputError(f"sweep {config.name}: {len(baseline_paths)} baseline files for {len(config.rows)} rows")
    table = []
    for i, (row, path) in enumerate(zip(config.rows, metrics_paths)):
        entry = {"label": row["label"], "setting": row.get("setting", row["label"]), **row.get("values", {})}
        entry.update(read_metrics(path))
        if baseline_paths:
            entry.update(read_metrics(baseline_paths[i], "baseline_"))
        table.append(entry)
    return table


def metric_columns(rows: list[dict[str, Any]]) -> list[str]:
    """The metric columns present in the rows, in table order (oracle columns only where some row has a value)."""
    return [
        key for key in METRIC_KEYS
        if any(key in r for r in rows) and (not key.endswith(ORACLE) or any(np.isfinite(r.get(key, math.nan)) for r in rows))
    ]  # fmt: skip


def by_setting(rows: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """The rows of each setting (repeats share one), settings in first-appearance order."""
    settings: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        settings.setdefault(row["setting"], []).append(row)
    return settings


def mean_std(members: list[dict[str, Any]], key: str) -> tuple[float, float]:
    """Mean and sample std (ddof=1) of one column over rows, NaN cells left out; NaN std with fewer than 2 values."""
    values = np.array([m.get(key, math.nan) for m in members], np.float64)
    values = values[np.isfinite(values)]
    if not len(values):
        return math.nan, math.nan
    return float(values.mean()), float(values.std(ddof=1)) if len(values) >= 2 else math.nan


def spread(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean and sample std (ddof=1) over the repeats of each setting with at least two rows.

    Returns:
        One dict per such setting, in first-appearance order: ``setting``, ``n`` and per metric column
        ``(mean, std)``.
    """
    columns = metric_columns(rows)
    out = []
    for setting, members in by_setting(rows).items():
        if len(members) < 2:
            continue
        entry: dict[str, Any] = {"setting": setting, "n": len(members)}
        for key in columns:
            mean, std = mean_std(members, key)
            # a column with fewer than two values has no spread to report, and no mean of the repeats either
            entry[key] = (mean, std) if np.isfinite(std) else (math.nan, math.nan)
        out.append(entry)
    return out


def write_table(rows: list[dict[str, Any]], path: Path) -> None:
    """Writes rows as a TSV, atomically.

    Columns: label, repeat_of (the setting of rows that are repeats, else empty), every swept parameter, the metric
    columns. Each setting with repeats adds a row ``<setting> mean ± std (n=N)`` whose metric cells read
    ``mean ± std``.
    """
    metrics = metric_columns(rows)
    summaries = spread(rows)
    repeated = {s["setting"] for s in summaries}
    params = [k for k in rows[0] if k not in ("label", "setting") + METRIC_KEYS]
    columns = ["label", "repeat_of"] + params + metrics
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, columns, delimiter="\t", lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        cells = {k: v for k, v in row.items() if k in params or k == "label"}
        cells["repeat_of"] = row["setting"] if row["setting"] in repeated else ""
        cells.update({k: _cell(row.get(k, math.nan)) for k in metrics})
        writer.writerow(cells)
    for summary in summaries:
        label = f"{summary['setting']} mean ± std (n={summary['n']})".strip()
        cells = {"label": label, "repeat_of": summary["setting"]}
        cells.update({k: f"{_cell(summary[k][0])} ± {_cell(summary[k][1])}" for k in metrics})
        writer.writerow(cells)
    with atomic_path(path) as tmp:
        tmp.write_text(buffer.getvalue())


def _cell(value: float) -> str:
    return "nan" if not np.isfinite(value) else f"{value:.2f}"


def plot_rows(rows: list[dict[str, Any]], config: SweepConfig, path: Path) -> None:
    """Plots mIoU/oAcc/mAcc per setting: each setting's mean (a line over the value for a numeric one-parameter
    sweep, else grouped bars), its std over repeats as an error bar, and every repeat as a dot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    settings = by_setting(rows)
    names = list(settings)
    params = [k for k in rows[0] if "." in k and not k.endswith(".seed")]
    numeric = len(params) == 1 and all(isinstance(r[params[0]], (int, float)) for r in rows) and len(names) > 1
    series = [m for m in metric_columns(rows) if not m.endswith(ORACLE)]
    # a setting without repeats has no spread: no error bar (0)
    stats = {(name, m): mean_std(members, m) for name, members in settings.items() for m in series}
    stats = {key: (mean, 0.0 if math.isnan(std) else std) for key, (mean, std) in stats.items()}
    fig, ax = plt.subplots(figsize=(6.4 if len(series) <= 3 else 8.0, 4.0), dpi=120)
    if numeric:
        xs = {name: settings[name][0][params[0]] for name in names}
        order = sorted(names, key=lambda n: xs[n])
        for metric in series:
            line = ax.errorbar([xs[n] for n in order], [stats[(n, metric)][0] for n in order],
                               yerr=[stats[(n, metric)][1] for n in order], marker="o", capsize=3, label=metric)  # fmt: skip
            for name in order:
                ax.plot([xs[name]] * len(settings[name]), [r[metric] for r in settings[name]], ".",
                        color=line[0].get_color(), alpha=0.4)  # fmt: skip
        ax.set_xlabel(params[0])
    else:
        width = 0.8 / len(series)
        for j, metric in enumerate(series):
            offset = (j - (len(series) - 1) / 2) * width
            xs = [i + offset for i in range(len(names))]
            ax.bar(xs, [stats[(n, metric)][0] for n in names], width, yerr=[stats[(n, metric)][1] for n in names],
                   capsize=3, label=metric, hatch="//" if metric.startswith("baseline_") else None)  # fmt: skip
            for x, name in zip(xs, names):
                ax.plot([x] * len(settings[name]), [r[metric] for r in settings[name]], "k.", alpha=0.5, markersize=4)
        ticks = [n if n else f"{len(settings[n])} seeds" for n in names]
        ax.set_xticks(range(len(names)), ticks, rotation=20 if len(names) > 1 else 0, ha="right" if len(names) > 1 else "center", fontsize=8)  # fmt: skip
    repeats = max(len(m) for m in settings.values())
    note = f" (mean ± std over {repeats} seeds)" if repeats > 1 else ""
    ax.set_ylabel("%")
    description = "\n".join(textwrap.wrap(config.description, 90))
    ax.set_title(config.name + note + (f"\n{description}" if description else ""), fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2 if len(series) > 3 else 1)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def read_summary(path: Path) -> dict[str, str]:
    """The ``mean ± std`` row of a seed sweep's TSV (a sweep of one setting; InputError naming the file if none)."""
    try:
        with open(path) as fh:
            lines = list(csv.DictReader(fh, delimiter="\t"))
    except OSError as exc:
        raise InputError(f"{path}: unreadable sweep table ({exc})") from exc
    summaries = [line for line in lines if "mean ± std (n=" in line.get("label", "")]
    if len(summaries) != 1:
        raise InputError(f"{path}: expected one 'mean ± std' row (a sweep over seeds only), found {len(summaries)}")
    return summaries[0]


def write_spread(names: list[str], tables: list[Path], out: Path) -> list[dict[str, str]]:
    """One row per seed sweep (which stages' seeds vary) with its ``mean ± std`` cells: how much of the whole
    pipeline's spread each stage's seed causes. Columns: sweep, then the metric columns of the first table."""
    rows = []
    for name, path in zip(names, tables):
        summary = read_summary(path)
        rows.append({"sweep": name, **{k: v for k, v in summary.items() if k not in ("label", "repeat_of") and " ± " in (v or "")}})
    columns = ["sweep"] + [k for k in rows[0] if k != "sweep"]
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, columns, delimiter="\t", lineterminator="\n", extrasaction="ignore", restval="")
    writer.writeheader()
    writer.writerows(rows)
    with atomic_path(out) as tmp:
        tmp.write_text(buffer.getvalue())
    return rows


def run(
    config: SweepConfig, threads: int, metrics: list[Path], table: Path, plot: Path, baseline: list[Path] | None = None
) -> list[dict[str, Any]]:
    """Gathers the rows' metrics into a TSV table and a plot."""
    rows = gather_rows(config, metrics, baseline)
    write_table(rows, table)
    plot_rows(rows, config, plot)
    best = max(rows, key=lambda r: r["miou"])
    log.info("%s: %d rows, best mIoU %.2f at %s", config.name, len(rows), best["miou"], best["label"])
    for summary in spread(rows):
        log.info("%s%s: mIoU %.2f ± %.2f over %d repeats", config.name, f" {summary['setting']}" if summary["setting"]
                 else "", *summary["miou"], summary["n"])  # fmt: skip
    return rows


@dataclass
class SpreadConfig:
    """The seed-spread table.

    Attributes:
        names: the seed sweeps' names, one per ``--tables`` file, in the same order (``seeds``, ``seeds_fit``, ...).
    """

    names: list[str] = field(default_factory=list)


def run_spread(config: SpreadConfig, threads: int, tables: list[Path], spread: Path) -> list[dict[str, str]]:
    """Writes the decomposition of the spread over seeds: one ``mean ± std`` row per seed sweep."""
    if len(config.names) != len(tables):
        raise InputError(f"seed spread: {len(config.names)} names for {len(tables)} tables")
    rows = write_spread(config.names, tables, spread)
    for row in rows:
        log.info("%s: mIoU %s", row["sweep"], row.get("miou"))
    return rows


def main(argv=None) -> int:
    """``python -m pointgs_stages.report.sweep`` (a table) or ``python -m pointgs_stages.report.sweep spread`` (the seed spread)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["spread"]:
        return run_stage("sweep", run_spread, SpreadConfig, inputs=["tables"], outputs=["spread"], argv=argv[1:],
                         multi=["tables"])  # fmt: skip
    return run_stage("sweep", run, SweepConfig, inputs=["metrics"], outputs=["table", "plot"], argv=argv,
                     optional_inputs=["baseline"], multi=["metrics", "baseline"])  # fmt: skip


if __name__ == "__main__":
    exit_process(main())

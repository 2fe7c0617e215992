"""Tables and plots of metrics over parameter sweeps and ablations.

The workflow runs every row of a sweep (or ablation) as a variant directory that reuses all artifacts upstream of the
changed stage; this module only gathers the rows' ``miou.json`` files into one TSV and one PNG.

``python -m pointgs_stages.sweep --metrics a/miou.json --metrics b/miou.json --table sweep.tsv --plot sweep.png
--config '{"name": "scale_gate", "rows": [{"label": "0.2", "values": {"cluster.scale_gate": 0.2}}, ...]}'``
"""

from __future__ import annotations

import csv
import io
import json
import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pointgs_stages.cli import run_stage
from pointgs_stages.errors import InputError
from pointgs_stages.io.h5 import atomic_path

log = logging.getLogger(__name__)
METRICS = ("miou", "oacc", "macc")


@dataclass
class SweepConfig:
    """What the rows of a sweep table are.

    Attributes:
        name: the sweep's (or ablation's) name, used as the plot title.
        rows: one entry per ``--metrics`` file, in the same order: ``{"label": str, "values": {param: value}}``.
        description: free text shown under the title (e.g. which paper table it reproduces).
    """

    name: str = "sweep"
    rows: list[dict[str, Any]] = field(default_factory=list)
    description: str = ""


def gather_rows(config: SweepConfig, metrics_paths: list[Path]) -> list[dict[str, Any]]:
    """Reads each row's metrics.

    Args:
        config: the sweep definition.
        metrics_paths: one ``miou.json`` per row. [R].

    Returns:
        One dict per row: label, the swept values, mIoU/oAcc/mAcc.
    """
    if len(metrics_paths) != len(config.rows):
        raise InputError(f"sweep {config.name}: {len(metrics_paths)} metrics files for {len(config.rows)} rows")
    table = []
    for row, path in zip(config.rows, metrics_paths):
        try:
            metrics = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"{path}: unreadable metrics ({exc})") from exc
        missing = [m for m in METRICS if m not in metrics]
        if missing:
            raise InputError(f"{path}: metrics file lacks {missing}")
        table.append({"label": row["label"], **row.get("values", {}), **{m: float(metrics[m]) for m in METRICS}})
    return table


def write_table(rows: list[dict[str, Any]], path: Path) -> None:
    """Writes rows as a TSV (columns: label, every swept parameter, miou, oacc, macc), atomically."""
    columns = ["label"] + [k for k in rows[0] if k not in ("label",) + METRICS] + list(METRICS)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, columns, delimiter="\t", lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (f"{v:.2f}" if k in METRICS else v) for k, v in row.items()})
    with atomic_path(path) as tmp:
        tmp.write_text(buffer.getvalue())


def plot_rows(rows: list[dict[str, Any]], config: SweepConfig, path: Path) -> None:
    """Plots mIoU/oAcc/mAcc per row: a line over the value for a numeric one-parameter sweep, else grouped bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = [k for k in rows[0] if k not in ("label",) + METRICS]
    numeric = len(params) == 1 and all(isinstance(r[params[0]], (int, float)) for r in rows)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    if numeric:
        order = sorted(range(len(rows)), key=lambda i: rows[i][params[0]])
        xs = [rows[i][params[0]] for i in order]
        for metric in METRICS:
            ax.plot(xs, [rows[i][metric] for i in order], marker="o", label=metric)
        ax.set_xlabel(params[0])
    else:
        width = 0.8 / len(METRICS)
        for j, metric in enumerate(METRICS):
            ax.bar([i + (j - 1) * width for i in range(len(rows))], [r[metric] for r in rows], width, label=metric)
        ax.set_xticks(range(len(rows)), [r["label"] for r in rows], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("%")
    ax.set_title(config.name + (f"\n{config.description}" if config.description else ""), fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def run(config: SweepConfig, threads: int, metrics: list[Path], table: Path, plot: Path) -> None:
    """Gathers the rows' metrics into a TSV table and a plot."""
    rows = gather_rows(config, metrics)
    write_table(rows, table)
    plot_rows(rows, config, plot)
    best = max(rows, key=lambda r: r["miou"])
    log.info("%s: %d rows, best mIoU %.2f at %s", config.name, len(rows), best["miou"], best["label"])


def main(argv=None) -> int:
    return run_stage("sweep", run, SweepConfig, inputs=["metrics"], outputs=["table", "plot"], argv=argv,
                     multi=["metrics"])  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())

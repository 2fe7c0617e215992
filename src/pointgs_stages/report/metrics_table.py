"""Stage ``metrics_table``: the report's summary of one dataset, as an HTML page and a TSV.

Five tables: PointGS against the geometric baseline (mIoU, oAcc, mAcc, number of predicted classes, percent; as run
beside evaluate's oracle grouping, each segment taking its majority true class, and the mean completeness); the
fragmentation of the large surfaces (``surface_classes``, floor and wall by default: their IoU, completeness and the
segments holding 90 % of them, from miou.json's ``fragmentation``); the IoU, accuracy and completeness of every
class for both; how the predicted classes of both spread over the scenes (miou.json's ``scene_spread``, which
needs no ground truth, :mod:`pointgs_stages.evaluate.scene_spread`); and the fit quality of every scene part
(held-out and training PSNR, Gaussians, fit time) read from ``results/{ds}/{sc}/{p}/fit.json``. A fit.json carries no
scene or part name, so both are taken from its path (``.../<scene>/<part>/fit.json``, the layout of
docs/ARTIFACTS.md). Scenes whose Gaussians were trained elsewhere have no fit.json; pass none for them.

Unlabelled data (miou.json ``"labelled": false``, nothing was scored): the page says so and shows, per method, the
scenes, the points and the predicted classes with their sizes, and the scene spread; the TSV has the first table's
columns.
"""

from __future__ import annotations

import html
import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pointgs_stages.cli import exit_process, run_stage
from pointgs_stages.errors import InputError
from pointgs_stages.evaluate.scene_spread import ONE_SCENE_PERCENT, SPREAD_KEYS
from pointgs_stages.fit.config import TRAIN_PSNR_VIEWS
from pointgs_stages.io import atomic_path

log = logging.getLogger("pointgs.metrics_table")

SUMMARY_KEYS = (("miou", "mIoU"), ("oacc", "oAcc"), ("macc", "mAcc"))
FIT_KEYS = (
    ("psnr_heldout", "PSNR held-out (dB)"), ("psnr_train", f"PSNR train, {TRAIN_PSNR_VIEWS} views (dB)"),
    ("n_views", "views"),
    ("n_initial", "Gaussians (initial)"), ("n_final", "Gaussians (final)"), ("iterations", "iterations"),
    ("seconds", "fit time (s)"), ("backend", "backend"),
)  # fmt: skip


@dataclass
class MetricsTableConfig:
    """Parameters of the metrics_table stage.

    Attributes:
        dataset: dataset name shown in the page title.
        digits: decimals of percentages and PSNR.
        surface_classes: the classes of the fragmentation table (those the dataset has; the large surfaces that
            arrive in pieces).
    """

    dataset: str = ""
    digits: int = 1
    surface_classes: tuple[str, ...] = ("floor", "wall")


def read_json(path: Path, what: str, required: tuple[str, ...]) -> dict[str, Any]:
    """Reads a JSON object and checks that it holds ``required`` keys (InputError naming the file otherwise)."""
    try:
        content = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: file not found (expected {what})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(content, dict):
        raise InputError(f"{path}: expected a JSON object ({what})")
    missing = [k for k in required if k not in content]
    if missing:
        raise InputError(f"{path}: key {missing[0]!r} missing ({what})")
    return content


def read_metrics(path: Path, what: str) -> dict[str, Any]:
    """A ``miou.json`` with the keys its kind needs: the metrics when labelled, the class sizes when not."""
    content = read_json(path, what, ())
    required = ("miou", "oacc", "macc", "per_class_iou") if is_labelled(content) else ("points", "points_per_class")
    return read_json(path, what, required)


def fmt(value: Any, digits: int) -> str:
    """A table cell: floats rounded, None / NaN as an en dash."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


#: Per-class figures of miou.json's ``fragmentation`` in the fragmentation table: key, column label.
SURFACE_KEYS = (("completeness", "completeness"), ("segments_for_90", "segments for 90 %"),
                ("largest_segment_share", "largest segment"))  # fmt: skip


SCENE_SPREAD_TEXT = (
    "<p>Needs no ground truth. effective scenes of a class: exp of the entropy of its points over the scenes (1 for a"
    " class in one scene, n for one spread evenly over n); of the data: that of all its points, the most a class"
    f" spread like the data reaches; classes in one scene: those holding {ONE_SCENE_PERCENT} % or more of their"
    " points in one scene. A grouping that tells the rooms apart, not the things in them, has many; scans of one"
    " room count as scenes of their own. The true classes' row (labelled data only) is what a grouping that names"
    " things comes near.</p>"
)


def is_labelled(metrics: dict) -> bool:
    """Whether a ``miou.json`` holds scores (``"labelled": false`` = unlabelled data; files before the key: true)."""
    return metrics.get("labelled", True) is not False


def fragmentation_of(metrics: dict, name: str) -> dict:
    """The ``fragmentation`` figures of class ``name`` in a ``miou.json`` (empty for files without them)."""
    return ((metrics.get("fragmentation") or {}).get("per_class") or {}).get(name) or {}


def build_tables(
    pointgs: dict, baseline: dict, fits: list[tuple[str, str, dict]], digits: int,
    surface_classes: tuple[str, ...] = MetricsTableConfig.surface_classes,
) -> dict:  # fmt: skip
    """The tables as lists of rows (first row = header), cells already formatted.

    Args:
        pointgs: PointGS ``miou.json``.
        baseline: baseline ``miou.json``.
        fits: ``(scene, part, fit.json content)`` per part.
        digits: decimals.
        surface_classes: the classes of the fragmentation table (those of the dataset are shown).

    Returns:
        ``{"summary": rows, "fragmentation": rows, "per_class": rows, "per_scene": rows, "scene_spread": rows,
        "fit": rows}``; for
        unlabelled data (either file says ``"labelled": false``) ``{"summary": rows, "scene_spread": rows, "fit":
        rows}`` with the predicted classes' sizes.
    """
    methods = (("PointGS", pointgs), ("geometric baseline", baseline))
    fit = [["scene", "part"] + [label for _, label in FIT_KEYS]]
    for scene, part, content in sorted(fits, key=lambda item: (item[0], item[1])):
        fit.append([scene, part] + [fmt(content.get(key), digits) for key, _ in FIT_KEYS])
    spread_rows = scene_spread_rows(methods, digits)
    if not (is_labelled(pointgs) and is_labelled(baseline)):
        return {"summary": unlabelled_summary(methods, digits), "scene_spread": spread_rows, "fit": fit}
    # "as run" beside the oracle grouping (each segment takes its majority true class; evaluate's diagnostic), so
    # the page shows what the grouping loses against what the segments allow
    summary = [
        ["method"] + [label for _, label in SUMMARY_KEYS] + ["predicted classes", "points"]
        + [f"oracle {label}" for _, label in SUMMARY_KEYS] + ["segments per scene", "mean completeness"]
    ]  # fmt: skip
    for name, metrics in methods:
        oracle = metrics.get("oracle_grouping") or {}
        summary.append([name] + [fmt(metrics[key], digits) for key, _ in SUMMARY_KEYS]
                       + [fmt(metrics.get("num_pred"), digits), fmt(metrics.get("num_points"), digits)]
                       + [fmt(oracle.get(key), digits) for key, _ in SUMMARY_KEYS]
                       + [fmt(oracle.get("segments_per_scene"), digits)]
                       + [fmt((metrics.get("fragmentation") or {}).get("mean_completeness"), digits)])  # fmt: skip
    classes = list(pointgs["per_class_iou"])
    surfaces = [name for name in surface_classes if name in classes]
    fragmentation = [
        ["method", "mean completeness", "mean completeness pooled"]
        + [f"{name} {label}" for name in surfaces for label in ("IoU",) + tuple(label for _, label in SURFACE_KEYS)]
    ]  # fmt: skip
    for name, metrics in methods:
        spread = metrics.get("fragmentation") or {}
        row = [name, fmt(spread.get("mean_completeness"), digits), fmt(spread.get("mean_completeness_pooled"), digits)]
        for surface in surfaces:
            row.append(fmt(metrics["per_class_iou"].get(surface), digits))
            row += [fmt(fragmentation_of(metrics, surface).get(key), digits) for key, _ in SURFACE_KEYS]
        fragmentation.append(row)
    per_class = [["class", "IoU PointGS", "IoU baseline", "acc PointGS", "acc baseline", "completeness PointGS",
                  "completeness baseline", "segments for 90 % PointGS", "segments for 90 % baseline"]]  # fmt: skip
    for name in classes:
        per_class.append([
            name, fmt(pointgs["per_class_iou"].get(name), digits), fmt(baseline["per_class_iou"].get(name), digits),
            fmt(pointgs.get("per_class_acc", {}).get(name), digits),
            fmt(baseline.get("per_class_acc", {}).get(name), digits),
        ] + [fmt(fragmentation_of(m, name).get(key), digits)
             for key in ("completeness", "segments_for_90") for m in (pointgs, baseline)])  # fmt: skip
    return {"summary": summary, "fragmentation": fragmentation, "per_class": per_class,
            "per_scene": per_scene_rows(methods, digits), "scene_spread": spread_rows, "fit": fit}  # fmt: skip


def per_scene_rows(methods: tuple[tuple[str, dict], ...], digits: int) -> list[list[str]]:
    """One row per scene: each method's strict mIoU (the dataset's match) and matched mIoU (the scene's own)."""
    header = ["scene"] + [f"{name} {kind}" for name, _ in methods for kind in ("strict", "matched per scene")]
    scenes = sorted({scene for _, metrics in methods for scene in metrics.get("per_scene_miou") or {}})
    rows = [header]
    for scene in scenes:
        row = [scene]
        for _, metrics in methods:
            values = (metrics.get("per_scene_miou") or {}).get(scene) or {}
            row += [fmt(values.get("strict"), digits), fmt(values.get("matched"), digits)]
        rows.append(row)
    return rows


def scene_spread_rows(methods: tuple[tuple[str, dict], ...], digits: int) -> list[list[str]]:
    """Rows of the scene-spread table (miou.json's ``scene_spread``; "–" for files without it), header first; with
    labelled data a last row of the true classes' own figures."""
    rows = [["method", "scenes", "effective scenes of the data", "mean effective scenes per class",
             "classes in one scene"]]  # fmt: skip
    for name, metrics in methods:
        spread = metrics.get("scene_spread") or {}
        scenes = fmt(len(metrics.get("scenes") or []), digits)
        rows.append([name, scenes] + [fmt(spread.get(key), digits) for key in SPREAD_KEYS])
    truth = (methods[0][1].get("scene_spread") or {}).get("ground_truth")
    if truth:
        rows.append(["true classes", rows[1][1]] + [fmt(truth.get(key), digits) for key in SPREAD_KEYS])
    return rows


def unlabelled_summary(methods: tuple[tuple[str, dict], ...], digits: int) -> list[list[str]]:
    """Rows of the summary of unlabelled data: per method the scenes, points and predicted classes with sizes.

    Args:
        methods: ``(name, miou.json content)`` per method.
        digits: decimals.

    Returns:
        The rows, header first; ``class sizes`` lists the predicted classes holding points, largest first, as
        ``id: percent of the points``.
    """
    rows = [["method", "scenes", "points", "predicted classes", "class sizes (% of points)"]]
    for name, metrics in methods:
        sizes = sorted(((int(n), k) for k, n in (metrics.get("points_per_class") or {}).items() if int(n) > 0),
                       reverse=True)  # fmt: skip
        total = sum(n for n, _ in sizes)
        listed = ", ".join(f"{k}: {fmt(100.0 * n / total, digits)}" for n, k in sizes)
        rows.append([name, fmt(len(metrics.get("scenes") or []), digits), fmt(metrics.get("points"), digits),
                     fmt(metrics.get("classes_predicted"), digits), listed or "–"])  # fmt: skip
    return rows


def html_table(rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in rows[0])
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in rows[1:])
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def render_html(tables: dict, dataset: str, protocol: str) -> str:
    """A self-contained HTML page of the tables (of :func:`build_tables`, labelled or unlabelled data)."""
    style = (
        "body{font-family:sans-serif;margin:1em}table{border-collapse:collapse;margin-bottom:1.5em}"
        "th,td{border:1px solid #bbb;padding:3px 8px;text-align:right}th{background:#eee}"
        "td:first-child,th:first-child{text-align:left}"
    )
    title = f"Metrics of dataset {dataset}" if dataset else "Metrics"
    fit = html_table(tables["fit"]) if len(tables["fit"]) > 1 else "<p>No part was fitted here (external 3D-GS).</p>"
    if "per_class" not in tables:
        return (
            f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{style}</style></head><body><h2>{html.escape(title)}</h2>"
            "<p>The data has no ground-truth labels: nothing to score (no mIoU, oAcc or mAcc). The table lists what "
            "each method predicted; the pictures show the classes in their own colours.</p>"
            f"<h3>Predicted classes</h3>{html_table(tables['summary'])}"
            f"<h3>Scene spread</h3>{html_table(tables['scene_spread'])}{SCENE_SPREAD_TEXT}"
            f"<h3>3D-GS fit per part</h3>{fit}</body></html>"
        )
    return (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{style}</style></head><body><h2>{html.escape(title)}</h2>"
        f"<p>Percent, one Hungarian match over the dataset ({html.escape(protocol)}).</p>"
        f"<h3>PointGS vs geometric baseline</h3>{html_table(tables['summary'])}"
        "<p>oracle: a diagnostic that reads the ground truth (each per-scene segment takes its majority true class);"
        " the bound any grouping of the segments into classes can reach, not a result.</p>"
        f"<h3>Fragmentation</h3>{html_table(tables['fragmentation'])}"
        "<p>Diagnostics that read the ground truth. completeness: the share of a class's points in the predicted"
        " class holding most of them, per scene, averaged over scenes weighted by points (pooled: over all points of"
        " all scenes, as the predicted classes are dataset-level); segments for 90 %: the fewest per-scene segments,"
        " largest first, holding 90 % of the class's points in a scene (mean over scenes); largest segment: the share"
        " of the class's points in its largest segment. A surface whole in one class has completeness 100.</p>"
        f"<h3>Per class</h3>{html_table(tables['per_class'])}"
        f"<h3>Per scene</h3>{html_table(tables['per_scene'])}"
        "<p>strict: the scene's points under the dataset's one match (what the dataset's figure is made of); matched"
        " per scene: under the scene's own Hungarian match, what its classes are worth inside the room. A room with"
        " a high matched and a low strict figure has classes of its own that the other rooms' names do not fit.</p>"
        f"<h3>Scene spread</h3>{html_table(tables['scene_spread'])}{SCENE_SPREAD_TEXT}"
        f"<h3>3D-GS fit per part</h3>{fit}</body></html>"
    )


def run(
    config: MetricsTableConfig, threads: int = 1, *, metrics: Path, baseline: Path, fit: list[Path], table: Path,
    summary: Path,
) -> dict:
    """Writes the HTML page ``table`` and the TSV ``summary`` (method, mIoU, oAcc, mAcc) of one dataset."""
    pointgs = read_metrics(metrics, "the PointGS miou.json of stage evaluate")
    base = read_metrics(baseline, "the baseline miou.json of stage evaluate")
    fits = []
    for path in fit:
        path = Path(path)
        if path.name != "fit.json" or len(path.parts) < 3:
            raise InputError(f"{path}: expected a path .../<scene>/<part>/fit.json (scene and part come from it)")
        fits.append((path.parent.parent.name, path.parent.name, read_json(path, "the output of stage fit", ())))
    tables = build_tables(pointgs, base, fits, config.digits, tuple(config.surface_classes))
    protocol = str(pointgs.get("protocol", "")) if not isinstance(pointgs.get("protocol"), dict) else json.dumps(
        pointgs["protocol"], sort_keys=True
    )
    with atomic_path(table) as tmp:
        tmp.write_text(render_html(tables, config.dataset, protocol))
    with atomic_path(summary) as tmp:
        tmp.write_text("\n".join("\t".join(row) for row in tables["summary"]) + "\n")
    if "per_class" not in tables:
        log.info("metrics table of %s: unlabelled data, nothing scored; PointGS %s and baseline %s predicted classes "
                 "hold points, %d fitted parts", config.dataset or "?", pointgs.get("classes_predicted"),
                 base.get("classes_predicted"), len(fits))  # fmt: skip
        return tables
    log.info("metrics table of %s: PointGS mIoU %.2f, baseline %.2f, %d classes, %d fitted parts",
             config.dataset or "?", pointgs["miou"], base["miou"], len(tables["per_class"]) - 1, len(fits))  # fmt: skip
    return tables


def main(argv=None) -> int:
    return run_stage(
        "metrics_table", run, MetricsTableConfig, inputs=["metrics", "baseline"], outputs=["table", "summary"],
        optional_inputs=["fit"], multi=["fit"], argv=argv,
    )  # fmt: skip


if __name__ == "__main__":
    exit_process(main())

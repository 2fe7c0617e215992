"""Stage ``viewer``: every scene of a dataset in 3D on one page that opens from disk, with layers to switch.

``results/{ds}/viewer/index.html`` holds, per scene, the raw points (subsampled, below) and these layers:

- **RGB**, the points' own colours;
- **PointGS classes**: each predicted class in the colour and under the name of the true class that the dataset's
  Hungarian match (``miou.json`` ``matching``) gave it, with that class's IoU over the dataset and in the scene;
  unmatched classes dark grey. The palette is that of the pictures (:mod:`pointgs_stages.report.figures`);
- **PointGS segments**: the per-scene segments before the grouping (``classes.h5`` ``segments``), arbitrary colours;
- **baseline classes**, coloured by the baseline's own match;
- **ground truth** (unlabelled points light grey) and **PointGS right / wrong** under the dataset's match (green /
  red; points that are not scored light grey, as are those of ``evaluate.clutter_class`` with ``drop_clutter``).

Unlabelled data (``miou.json`` ``"labelled": false``) has RGB, classes and segments: each predicted class in its own
colour (the palette indexed by its id, as the pictures do), with its size. A scene without labels in a labelled
dataset has no ground-truth and right / wrong layers. In a corner: the scene's mIoU under the dataset's match and
under a match of its own (as ``per_scene.json``), for PointGS and the baseline.

Points: a scene with more than ``cap = min(max_points, max_page_points // scenes)`` points is drawn with ``cap`` of
them, a uniform random subsample with ``seed`` (the same points in every layer), and the page says so. The default
caps keep a dataset's page under ~50 MB (each point costs ~20 bytes: its position quantised to 16 bits per axis of
the scene's box, at most 1/65535 of the box, its colour and one index per layer, base64-encoded). Scores and legend
shares are of all the points, not of the subsample.

The page is one file: three.js (from the npm registry, by ``workflow/envs/viewer/package-lock.json``, which
``workflow/scripts/env.sh`` installs into the environment) and every scene's data are inlined; nothing is fetched
when it opens (:mod:`pointgs_stages.report.viewer_page`). ``python -m pointgs_stages.report.browser`` takes a
screenshot of it in headless Chromium.
"""

from __future__ import annotations

import base64
import colorsys
import html
import json
import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pointgs_stages.bounds import bounded, check_bounds
from pointgs_stages.cli import exit_process, run_stage
from pointgs_stages.errors import ConfigError, InputError, PointGSError
from pointgs_stages.evaluate import (
    EvaluateConfig,
    compact_ids,
    confusion_histogram,
    evaluate_labels,
    metrics_from_histogram,
    unassigned_per_class,
)
from pointgs_stages.evaluate.stage import drop_clutter, read_ground_truth
from pointgs_stages.io import atomic_path
from pointgs_stages.io.labels import read_classes
from pointgs_stages.io.points import read_points
from pointgs_stages.report import viewer_page
from pointgs_stages.report.figures import UNLABELLED_COLOUR, UNMATCHED_COLOUR, class_palette, matched_class_of_pred
from pointgs_stages.report.metrics_table import is_labelled, read_metrics

log = logging.getLogger("pointgs.viewer")

LAYER_TITLES = {
    "rgb": "RGB", "pointgs": "PointGS classes", "segments": "PointGS segments (per scene)",
    "baseline": "baseline classes", "gt": "ground truth", "correct": "PointGS right / wrong",
}  # fmt: skip
RIGHT_COLOUR = np.array([44, 160, 44], dtype=np.uint8)
WRONG_COLOUR = np.array([214, 39, 40], dtype=np.uint8)
BACKGROUND = "#1f2329"
#: Where ``workflow/scripts/env.sh`` installs the npm lockfile's three.js: inside the Python environment.
THREE_HOME = Path(sys.prefix) / "share" / "pointgs-viewer" / "node_modules" / "three"
#: The three.js files the page inlines, by the name it imports them as.
THREE_MODULES = {
    "three/core": "build/three.core.js", "three": "build/three.module.js",
    "three/addons/controls/OrbitControls.js": "examples/jsm/controls/OrbitControls.js",
}  # fmt: skip


@dataclass
class ViewerConfig:
    """Parameters of the viewer stage.

    Attributes:
        dataset: the dataset's name in the page's title (the workflow sets it).
        max_points: most points drawn of one scene; a larger scene is drawn with a random subsample of this many,
            and the page says so (scores count every point).
        max_page_points: most points of the whole page (each scene gets at most this over the number of scenes),
            which keeps a page under ~50 MB (~20 bytes a point).
        seed: seed of the random subsample.
        point_size: the points' size on screen when the page opens, CSS pixels (a slider changes it).
        cut_height_fraction: points higher than this fraction of a scene's robust height range (1st to 99th
            percentile) are hidden when the page opens, the ceiling, as in the pictures; a slider changes it, and 1
            hides nothing.
    """

    dataset: str = ""
    max_points: int = bounded(200_000, minimum=1)
    max_page_points: int = bounded(2_000_000, minimum=1)
    seed: int = 0
    point_size: float = bounded(2.0, exclusive_minimum=0)
    cut_height_fraction: float = bounded(0.8, exclusive_minimum=0, maximum=1)

    def validate(self) -> None:
        """Raises ConfigError naming the first invalid key."""
        check_bounds(self, "viewer")


# ----------------------------------------------------------------------------------------------------------------
# three.js and the page


def three_home() -> Path:
    """The installed three.js package: ``$POINTGS_THREE_DIR`` when set, else :data:`THREE_HOME`."""
    return Path(os.environ.get("POINTGS_THREE_DIR") or THREE_HOME)


def three_modules(home: Path | None = None) -> tuple[dict[str, str], str]:
    """three.js's ES modules that the page inlines and its version.

    ``three.module.js`` imports ``./three.core.js`` relatively, which a ``data:`` module cannot resolve: that one
    import is renamed to ``three/core``, which the page's import map names.

    Returns:
        ``({import name: source}, version)``.

    Raises:
        PointGSError: three.js is not installed, naming the folder and how to install it.
    """
    home = three_home() if home is None else home
    files = {name: home / rel for name, rel in THREE_MODULES.items()}
    missing = [str(path) for path in files.values() if not path.is_file()]
    if missing or not (home / "package.json").is_file():
        raise PointGSError(
            f"three.js is not installed ({(missing or [home / 'package.json'])[0]} is missing): "
            "`bash workflow/scripts/env.sh true` installs it (npm ci of workflow/envs/viewer/package-lock.json)"
        )
    sources = {name: path.read_text(encoding="utf-8") for name, path in files.items()}
    relative = "from './three.core.js'"
    if relative not in sources["three"]:
        raise PointGSError(f"{files['three']}: no {relative} import to rename (another three.js layout?)")
    sources["three"] = sources["three"].replace(relative, "from 'three/core'")
    version = json.loads((home / "package.json").read_text())["version"]
    return sources, version


def data_module(source: str) -> str:
    """A JavaScript module as a ``data:`` address."""
    return "data:text/javascript;base64," + base64.b64encode(source.encode("utf-8")).decode("ascii")


def script_json(value: Any) -> str:
    """JSON that may stand inside a ``<script>`` element (no ``</`` that would end it)."""
    return json.dumps(value, separators=(",", ":")).replace("</", "<\\/")


def write_page(path: Path, meta: dict, scenes: list[dict]) -> int:
    """Writes the page (atomically) and returns its size in bytes.

    Args:
        path: destination ``index.html``.
        meta: the page's and every scene's small data (titles, layers, scores, notes).
        scenes: each scene's points and layers, shown in the order of ``meta["scenes"]``. [S].
    """
    sources, version = three_modules()
    meta = {**meta, "made_with": f"Drawn with three.js {version} (inlined); opens from disk, nothing is fetched."}
    import_map = {"imports": {name: data_module(source) for name, source in sources.items()}}
    blocks = "\n".join(
        f'<script type="application/json" id="scene-{i}">{script_json(scene)}</script>'
        for i, scene in enumerate(scenes)
    )
    page = viewer_page.PAGE
    for key, value in (
        ("__TITLE__", html.escape(meta["title"])), ("__STYLE__", viewer_page.STYLE),
        ("__ERROR_HOOK__", viewer_page.ERROR_HOOK), ("__IMPORT_MAP__", script_json(import_map)),
        ("__META__", script_json(meta)), ("__SCRIPT__", viewer_page.SCRIPT), ("__SCENES__", blocks),
    ):  # fmt: skip
        page = page.replace(key, value, 1)
    with atomic_path(path) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return len(page.encode("utf-8"))


# ----------------------------------------------------------------------------------------------------------------
# one scene's arrays


def b64(array: np.ndarray) -> str:
    """The array's bytes (little-endian, C order) in base64."""
    return base64.b64encode(np.ascontiguousarray(array).tobytes()).decode("ascii")


def subsample(num_points: int, cap: int, seed: int) -> np.ndarray:
    """The points drawn of a scene: all of them, or ``cap`` at random (without replacement, in their order).

    Returns:
        Indices into the scene's points. [min(N, cap)] int64.
    """
    if num_points <= cap:
        return np.arange(num_points)
    return np.sort(np.random.default_rng(seed).choice(num_points, cap, replace=False))


def quantise(xyz: np.ndarray) -> dict[str, Any]:
    """Positions on a 16-bit grid over the points' box: ``x = low + grid * step``.

    Args:
        xyz: points. [M, 3].

    Returns:
        ``{"xyz": base64 of the grid [M, 3] uint16, "low": [3], "step": [3], "centre": [3]}``.
    """
    low, high = xyz.min(axis=0), xyz.max(axis=0)
    step = np.maximum(high - low, 1e-9) / 65535.0
    grid = np.round((xyz - low) / step).clip(0, 65535).astype("<u2")
    return {"xyz": b64(grid), "low": low.tolist(), "step": step.tolist(), "centre": ((low + high) / 2).tolist()}


def index_layer(values: np.ndarray, palette: np.ndarray, legend: list[dict], title: str) -> dict[str, Any]:
    """A layer as palette indices per point, in the smallest unsigned type that holds them.

    Args:
        values: palette index per drawn point. [M] int.
        palette: [P, 3] uint8.
        legend: ``{"rgb": [3] or absent for a line of text, "label", "detail"}`` per entry.
        title: the legend's heading.
    """
    code = next(code for code in ("u1", "u2", "u4") if len(palette) <= np.iinfo(code).max + 1)
    flat = np.asarray(palette, np.uint8).reshape(-1).tolist()
    return {"index": b64(values.astype("<" + code)), "dtype": code, "palette": flat, "legend": legend,
            "legend_title": title}  # fmt: skip


def swatch(colour: np.ndarray, label: str, detail: str = "") -> dict[str, Any]:
    return {"rgb": [int(c) for c in colour], "label": label, "detail": detail}


def share(count: int, total: int) -> str:
    return f"{100.0 * count / max(total, 1):.1f} %"


def fmt_score(value: float | None) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{value:.1f}"


def segment_palette(count: int, seed: int) -> np.ndarray:
    """Arbitrary, bright colours for ``count`` segments (random hues, fixed by ``seed``). [count, 3] uint8."""
    rng = np.random.default_rng(seed)
    hsv = np.c_[rng.random(count), rng.uniform(0.45, 0.9, count), rng.uniform(0.7, 1.0, count)]
    return (np.array([colorsys.hsv_to_rgb(*c) for c in hsv]).reshape(-1, 3) * 255).round().astype(np.uint8)


def class_layer(
    pred: np.ndarray, chosen: np.ndarray, colour_class: np.ndarray, class_names: list[str], method: dict,
    scene_iou: dict[str, float],
) -> dict[str, Any]:  # fmt: skip
    """A method's classes in the colours of their matched true classes, with the dataset's and the scene's IoU.

    Args:
        pred: predicted class per point of the scene, negative = none. [N].
        chosen: the drawn points. [M].
        colour_class: true class (index into ``class_names``) matched to each predicted class, -1 = unmatched. [K].
        class_names: the dataset's classes, as in gt.h5. [C].
        method: ``{"name", "metrics"}``: the method's name and its ``miou.json``.
        scene_iou: class name -> IoU in this scene under the dataset's match.
    """
    palette = np.vstack([UNMATCHED_COLOUR, class_palette(len(class_names))[np.maximum(colour_class, 0)]])
    palette[1:][colour_class < 0] = UNMATCHED_COLOUR
    values = np.where(pred >= 0, pred + 1, 0)
    counts = np.bincount(values, minlength=len(colour_class) + 1)
    dataset_iou = method["metrics"].get("per_class_iou") or {}
    legend, unmatched = [], int(counts[0])
    for k in sorted(np.nonzero(counts[1:])[0], key=lambda k: (colour_class[k] < 0, colour_class[k], k)):
        if colour_class[k] < 0:
            unmatched += int(counts[k + 1])
            continue
        name = class_names[colour_class[k]]
        detail = f"{fmt_score(dataset_iou.get(name))} · {fmt_score(scene_iou.get(name))}"
        legend.append(swatch(palette[k + 1], name, detail))
    if unmatched:
        legend.append(swatch(UNMATCHED_COLOUR, "unmatched", share(unmatched, len(pred)) + " of the points"))
    title = f"{method['name']} classes: matched true class · IoU dataset · scene"
    return index_layer(values[chosen], palette, legend, title)


def own_class_layer(pred: np.ndarray, chosen: np.ndarray, num_pred: int) -> dict[str, Any]:
    """Unlabelled data: each predicted class in its own colour (palette index = its id), with its size."""
    palette = np.vstack([UNMATCHED_COLOUR, class_palette(num_pred)])
    values = np.where((pred >= 0) & (pred < num_pred), pred + 1, 0)
    counts = np.bincount(values, minlength=num_pred + 1)
    legend = [swatch(palette[k + 1], f"class {k}", f"{counts[k + 1]:,} points · {share(counts[k + 1], len(pred))}")
              for k in np.nonzero(counts[1:])[0]]  # fmt: skip
    if counts[0]:
        legend.append(swatch(UNMATCHED_COLOUR, "no class", f"{counts[0]:,} points"))
    return index_layer(values[chosen], palette, legend, "predicted classes (no labels: own colours) · points")


def segments_layer(segments: np.ndarray, chosen: np.ndarray, seed: int) -> dict[str, Any]:
    """The per-scene segments before the grouping, in arbitrary colours."""
    compact, count = compact_ids(segments)
    palette = np.vstack([UNMATCHED_COLOUR, segment_palette(count, seed)])
    legend = [{"label": f"{count:,} segments in this scene, before the grouping into classes; colours are arbitrary"}]
    if (compact < 0).any():
        legend.append(swatch(UNMATCHED_COLOUR, "no segment", share(int((compact < 0).sum()), len(compact))))
    return index_layer(compact[chosen] + 1, palette, legend, "PointGS segments")


def truth_layers(
    labels: np.ndarray, scored: np.ndarray, pred_class: np.ndarray, chosen: np.ndarray, class_names: list[str],
    scored_names: list[str],
) -> dict[str, dict]:  # fmt: skip
    """The ground-truth layer and PointGS's right / wrong layer of a labelled scene.

    Args:
        labels: true class per point, as in gt.h5, -1 = unlabelled. [N].
        scored: the labels as evaluate scores them (``drop_clutter`` applied), -1 = not scored. [N].
        pred_class: scored class of each point's PointGS class under the dataset's match, -1 = none. [N].
        chosen: the drawn points. [M].
        class_names: gt.h5's classes. [C].
        scored_names: the scored classes. [C'].
    """
    palette = np.vstack([UNLABELLED_COLOUR, class_palette(len(class_names))])
    counts = np.bincount(labels + 1, minlength=len(class_names) + 1)
    legend = [swatch(palette[c + 1], name if name in scored_names else f"{name} (not scored)",
                     share(counts[c + 1], len(labels)))
              for c, name in enumerate(class_names) if counts[c + 1]]  # fmt: skip
    if counts[0]:
        legend.append(swatch(UNLABELLED_COLOUR, "unlabelled", share(counts[0], len(labels))))
    truth = index_layer(labels[chosen] + 1, palette, legend, "ground truth · share of the points")
    verdict = np.where(scored < 0, 0, np.where(pred_class == scored, 1, 2))
    counts = np.bincount(verdict, minlength=3)
    legend = [swatch(RIGHT_COLOUR, "right", share(counts[1], counts[1] + counts[2])),
              swatch(WRONG_COLOUR, "wrong", share(counts[2], counts[1] + counts[2]))]  # fmt: skip
    if counts[0]:
        legend.append(swatch(UNLABELLED_COLOUR, "not scored", share(counts[0], len(verdict)) + " of the points"))
    palette = np.stack([UNLABELLED_COLOUR, RIGHT_COLOUR, WRONG_COLOUR])
    correct = index_layer(verdict[chosen], palette, legend, "PointGS under the dataset's match · share of the scored")
    return {"gt": truth, "correct": correct}


# ----------------------------------------------------------------------------------------------------------------
# scores and the stage


def scene_scores(scored: np.ndarray, pred: np.ndarray, scored_names: list[str], method: dict) -> dict[str, Any]:
    """A method's mIoU in one scene under the dataset's match (``strict``) and under a match of the scene's own
    (``matched``, as per_scene.json), and the per-class IoU under the dataset's match.

    Args:
        scored: the labels as evaluate scores them, -1 = not scored. [N].
        pred: predicted class per point, negative = none. [N].
        scored_names: the scored classes. [C'].
        method: ``{"num_pred", "metrics"}``.
    """
    mapping = matched_class_of_pred(method["metrics"]["matching"], scored_names, method["num_pred"])
    hist = confusion_histogram(scored, pred, len(scored_names), method["num_pred"])
    strict = metrics_from_histogram(hist, scored_names, mapping, unassigned_per_class(scored, pred, len(scored_names)))
    matched = evaluate_labels(scored, pred, scored_names, method["num_pred"])
    return {"strict": strict["miou"], "matched": matched["miou"], "per_class_iou": strict["per_class_iou"],
            "mapping": mapping}  # fmt: skip


def read_method(name: str, classes: Path, metrics: Path, scenes: list[str]) -> dict[str, Any]:
    """A method's classes of every scene and its ``miou.json``; a missing file is named with what makes it."""
    for path, what in ((classes, "classes.h5"), (metrics, "miou.json")):
        if not Path(path).is_file():
            raise InputError(f"{path}: file not found: the viewer needs {name}'s {what} (snakemake {path})")
    pred, segments, num_pred = read_classes(classes, scenes)
    return {"name": name, "pred": pred, "segments": segments, "num_pred": num_pred,
            "metrics": read_metrics(metrics, f"{name}'s miou.json, the output of stage evaluate")}  # fmt: skip


def build_scene(
    scene: str, xyz: np.ndarray, rgb: np.ndarray, labels: np.ndarray, scored: np.ndarray,
    class_names: list[str], scored_names: list[str], methods: list[dict], labelled: bool, cap: int,
    config: ViewerConfig,
) -> tuple[dict, dict]:  # fmt: skip
    """One scene's data (points and layers) and its entry of the page's scene list (layers, scores, notes)."""
    pointgs = methods[0]
    pred = pointgs["pred"][scene]
    for method in methods:
        if len(method["pred"][scene]) != len(xyz):
            raise InputError(f"scene {scene!r}: {method['name']}'s classes.h5 has {len(method['pred'][scene])} points, "
                             f"points.h5 {len(xyz)}")  # fmt: skip
    chosen = subsample(len(xyz), cap, config.seed)
    layers: dict[str, dict] = {"rgb": {"rgb": b64(rgb[chosen].astype(np.uint8)), "legend_title": "RGB",
                                       "legend": [{"label": "the points' own colours"}]}}  # fmt: skip
    info: dict[str, Any] = {"name": scene, "metrics": [], "unscored": ""}
    scene_labelled = labelled and bool((scored >= 0).any())
    if labelled:
        for method in methods:
            colour_class = matched_class_of_pred(method["metrics"]["matching"], class_names, method["num_pred"])
            scores = scene_scores(scored, method["pred"][scene], scored_names, method) if scene_labelled else {}
            layer_id = "pointgs" if method is pointgs else "baseline"
            layers[layer_id] = class_layer(method["pred"][scene], chosen, colour_class, class_names, method,
                                           scores.get("per_class_iou", {}))  # fmt: skip
            if scene_labelled:
                info["metrics"].append([method["name"], fmt_score(scores["strict"]), fmt_score(scores["matched"])])
                if method is pointgs:
                    mapping = scores["mapping"]
                    valid = (pred >= 0) & (pred < len(mapping))
                    pred_class = np.where(valid, mapping[np.where(valid, pred, 0)], -1)
                    layers.update(truth_layers(labels, scored, pred_class, chosen, class_names, scored_names))
        if not scene_labelled:
            info["unscored"] = "this scene has no labelled point: not scored"
    else:
        layers["pointgs"] = own_class_layer(pred, chosen, pointgs["num_pred"])
        info["unscored"] = "no labels: nothing is scored"
    if scene in pointgs["segments"]:
        layers["segments"] = segments_layer(pointgs["segments"][scene], chosen, config.seed)
    info["layers"] = [layer for layer in LAYER_TITLES if layer in layers]
    total, shown = len(xyz), len(chosen)
    info.update(points=total, shown=shown)
    if shown < total:
        info["note"] = (f"{shown:,} of {total:,} points shown ({100.0 * shown / total:.1f} %): a random subsample "
                        f"(seed {config.seed}) for the page's cap of {cap:,} points per scene; scores count every "
                        "point")  # fmt: skip
        info["points_label"] = f"{shown / 1000:.0f}k of {total / 1000:.0f}k"
    else:
        info["note"] = f"all {total:,} points shown"
        info["points_label"] = f"{total / 1000:.0f}k" if total >= 1000 else str(total)
    height = np.percentile(xyz[:, 2], [1.0, 99.0]).tolist()  # z is up in every dataset here
    return {**quantise(xyz[chosen]), "height": height, "layers": layers}, info


def run(
    config: ViewerConfig, threads: int = 1, *, points: list[Path], gt: list[Path], classes: Path, metrics: Path,
    baseline_classes: Path | None = None, baseline_metrics: Path | None = None, page: Path,
) -> dict[str, Any]:  # fmt: skip
    """Writes the 3D viewer page of a dataset's scenes (``points`` and ``gt`` in the same scene order) to ``page``.

    The baseline's layer and scores need ``baseline_classes`` and ``baseline_metrics`` (both, or neither); unlabelled
    data shows no baseline.

    Returns:
        ``{"bytes": page size, "scenes": [{"name", "points", "shown", "layers"}]}``.
    """
    config.validate()
    start = time.perf_counter()
    if not points or len(points) != len(gt):
        raise InputError(f"{len(points)} --points for {len(gt)} --gt files: give one of each per scene")
    if (baseline_classes is None) != (baseline_metrics is None):
        raise InputError("--baseline-classes and --baseline-metrics go together")
    gt_by_scene, class_names, _ = read_ground_truth(gt)
    scenes = list(gt_by_scene)
    methods = [read_method("PointGS", classes, metrics, scenes)]
    labelled = is_labelled(methods[0]["metrics"])
    if labelled and baseline_classes is not None:
        methods.append(read_method("baseline", baseline_classes, baseline_metrics, scenes))
    scored_by_scene, scored_names = gt_by_scene, class_names
    if labelled:
        evaluated = EvaluateConfig(**{k: v for k, v in (methods[0]["metrics"].get("config") or {}).items()
                                      if k in EvaluateConfig.__dataclass_fields__})  # fmt: skip
        scored_by_scene, scored_names = drop_clutter(gt_by_scene, class_names, evaluated)
    cap = max(1, min(config.max_points, config.max_page_points // len(scenes)))
    blocks, infos = [], []
    for index, (path, scene) in enumerate(zip(points, scenes)):
        scene_of_points, xyz, rgb = read_points(path)
        if scene_of_points != scene:
            raise InputError(f"{path}: scene {scene_of_points!r}, but --gt number {index + 1} is scene {scene!r}")
        labels = gt_by_scene[scene]
        if len(labels) != len(xyz):
            raise InputError(f"{path}: {len(xyz)} points, but its gt.h5 has {len(labels)} labels")
        block, info = build_scene(scene, xyz, rgb, labels, scored_by_scene[scene], class_names, scored_names,
                                  methods, labelled, cap, config)  # fmt: skip
        blocks.append(block)
        infos.append(info)
        log.info("scene %s: %d points, %d drawn, layers %s", scene, info["points"], info["shown"],
                 ", ".join(info["layers"]))  # fmt: skip
    name = config.dataset or "dataset"
    if labelled:
        scores = " · ".join(f"{m['name']} {fmt_score(m['metrics'].get('miou'))}" for m in methods)
        subtitle = f"{len(scenes)} scene(s), K = {methods[0]['num_pred']}; mIoU over the dataset: {scores}"
    else:
        subtitle = f"{len(scenes)} scene(s), K = {methods[0]['num_pred']}; no labels, not scored"
    meta = {"title": f"{name}: PointGS in 3D", "subtitle": subtitle, "background": BACKGROUND,
            "point_size": config.point_size, "cut": config.cut_height_fraction, "layer_titles": LAYER_TITLES,
            "scenes": infos}  # fmt: skip
    size = write_page(page, meta, blocks)
    log.info("%s: %d scenes, %.1f MB, cap %d points per scene, %.1f s", page, len(scenes), size / 1e6, cap,
             time.perf_counter() - start)  # fmt: skip
    keys = ("name", "points", "shown", "layers", "note")
    return {"bytes": size, "scenes": [{key: info[key] for key in keys} for info in infos]}


def main(argv=None) -> int:
    return run_stage(
        "viewer", run, ViewerConfig, inputs=["points", "gt", "classes", "metrics"], outputs=["page"],
        optional_inputs=["baseline_classes", "baseline_metrics"], multi=["points", "gt"], argv=argv,
    )  # fmt: skip


if __name__ == "__main__":
    exit_process(main())

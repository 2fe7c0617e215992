"""Stage ``figures``: pictures of one segmented scene for the report.

One PNG per scene and method: the raw points coloured by RGB, by ground truth and by predicted class (a
``classes.h5`` of stage ``group`` or ``baseline``), each seen from above and obliquely, side by side, with a
class-colour legend. Predictions are drawn in the colour of the ground-truth class that the dataset's Hungarian match
(``miou.json`` ``matching``: predicted id -> class name) assigns them, so the prediction panel reads like the ground
truth panel; predicted ids left unmatched are dark grey, unlabelled ground truth (-1) light grey.

Unlabelled data (``miou.json`` says ``"labelled": false``: nothing was matched): RGB | prediction, each predicted
class in its own colour (the palette indexed by the predicted id, so one class has one colour in every scene of the
dataset), points without a class dark grey; no ground-truth column. A scene without labels in a labelled dataset
drops the ground-truth column too but keeps the matched colours, so its classes look as in the other scenes.

Ceiling: both views look into the room from above, so the points above ``zlo + cut_height_fraction * (zhi - zlo)``
are removed before rendering, where ``zlo`` and ``zhi`` are the 1st and 99th percentiles of the height (robust to
stray points). With the default 0.8 the ceiling and the top fifth of the walls go, and the floor, furniture and wall
footprints stay visible. The height axis is ``up_axis`` (``z`` for S3DIS, ScanNet and the synthetic rooms).

Rendering reuses the projection stage's point z-buffer (:func:`pointgs_stages.project.render_depth_index`, discs of
``splat_scale`` times the local point spacing) and the cameras of :mod:`pointgs_stages.geometry.cameras`, so a
picture shows the cloud the way the views of the ``project`` stage do.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from pointgs_stages.geometry.cameras import check_points, intrinsics, look_at, resolve_up
from pointgs_stages.bounds import bounded, check_bounds
from pointgs_stages.cli import exit_process, run_stage
from pointgs_stages.errors import ConfigError, InputError
from pointgs_stages.io import atomic_path, read_h5
from pointgs_stages.io.labels import read_classes, read_gt
from pointgs_stages.project import neighbour_geometry, render_depth_index

log = logging.getLogger("pointgs.figures")

#: Distinct class colours (no greys: grey means unmatched / unlabelled), used in class-index order.
CLASS_COLOURS = np.array(
    [
        [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75],
        [227, 119, 194], [188, 189, 34], [23, 190, 207], [174, 199, 232], [255, 187, 120], [152, 223, 138],
        [255, 152, 150], [197, 176, 213], [196, 156, 148], [247, 182, 210], [219, 219, 141], [158, 218, 229],
        [0, 90, 50], [120, 0, 90], [90, 60, 0], [0, 0, 140],
    ],
    dtype=np.uint8,
)  # fmt: skip
UNMATCHED_COLOUR = np.array([70, 70, 70], dtype=np.uint8)
UNLABELLED_COLOUR = np.array([200, 200, 200], dtype=np.uint8)
BACKGROUND = np.array([255, 255, 255], dtype=np.uint8)

# Layout of the sheet in pixels (panels are placed 1:1, so the PNG size follows from the config).
TITLE_PX = 34
TITLE_PT = 11  # the title's font size, smaller where the sheet is too narrow for it
COLUMN_HEADER_PX = 22
ROW_HEADER_PX = 26
GAP_PX = 4
LEGEND_ROW_PX = 22
LEGEND_COLUMNS = 5
COLUMNS = ("RGB", "ground truth", "prediction (matched colours)")
#: Columns of a scene without labels: no ground truth; matched colours only where the dataset was matched.
COLUMNS_UNLABELLED = ("RGB", "prediction (class colours)")
ROWS = ("top-down", "oblique")


@dataclass
class FiguresConfig:
    """Parameters of the figures stage.

    Attributes:
        method: name of the method shown in the title (``PointGS``, ``geometric baseline``).
        panel_width: width of one panel in pixels.
        panel_height: height of one panel in pixels.
        fov_deg: field of view of the cameras (across the smaller panel side), degrees.
        up_axis: height axis: ``x``, ``y``, ``z`` or ``auto`` (shortest extent).
        cut_height_fraction: points higher than this fraction of the robust height range are removed (ceiling).
        oblique_elevation_deg: elevation of the oblique camera above the horizontal.
        oblique_azimuth_deg: azimuth of the oblique camera around the up axis (0 = along the first horizontal axis).
        fill_fraction: the cloud's bounding circle spans this fraction of the field of view.
        splat_knn: disc radius from the distance to this neighbour (as in ``project``).
        splat_scale: disc radius in units of the point spacing.
        max_splat_px: cap on the disc radius in pixels.
        max_points: clouds with more points are subsampled (evenly, deterministic) to this many for drawing.
        dpi: resolution of the text (the panels are drawn 1:1 whatever the dpi).
    """

    method: str = "PointGS"
    panel_width: int = bounded(360, minimum=1)
    panel_height: int = bounded(280, minimum=1)
    fov_deg: float = bounded(40.0, exclusive_minimum=0, exclusive_maximum=180)
    up_axis: Literal["auto", "x", "y", "z"] = "z"
    cut_height_fraction: float = bounded(0.8, exclusive_minimum=0, maximum=1)
    oblique_elevation_deg: float = bounded(50.0, exclusive_minimum=0, exclusive_maximum=90)
    oblique_azimuth_deg: float = 225.0
    fill_fraction: float = bounded(0.95, exclusive_minimum=0, maximum=1)
    splat_knn: int = bounded(8, minimum=1)
    splat_scale: float = bounded(0.7, exclusive_minimum=0)
    max_splat_px: float = bounded(5.0, exclusive_minimum=0)
    max_points: int = bounded(400_000, minimum=1)
    dpi: int = bounded(100, minimum=1)

    def validate(self) -> None:
        """Raises ConfigError naming the first invalid key (the bounds and ``up_axis``'s choices: check_bounds)."""
        check_bounds(self, "figures")
        for key in ("splat_scale", "max_splat_px"):  # no upper bound, but an infinite radius draws nothing
            value = getattr(self, key)
            if not math.isfinite(value):
                raise ConfigError(f"config key figures.{key}: must be finite, got {value}")


# ----------------------------------------------------------------------------------------------------------------
# colours


def class_palette(num_classes: int) -> np.ndarray:
    """Colour of each class index (cycled when there are more classes than colours).

    Returns:
        [C, 3] uint8.
    """
    return CLASS_COLOURS[np.arange(num_classes) % len(CLASS_COLOURS)]


def colour_gt(labels: np.ndarray, palette: np.ndarray) -> np.ndarray:
    """Colours of ground-truth labels; -1 (unlabelled) is light grey.

    Args:
        labels: class per point, -1 = unlabelled. [N].
        palette: [C, 3] uint8.

    Returns:
        [N, 3] uint8.
    """
    colours = np.tile(UNLABELLED_COLOUR, (len(labels), 1))
    labelled = labels >= 0
    colours[labelled] = palette[labels[labelled]]
    return colours


def matched_class_of_pred(matching: dict, class_names: list[str], num_pred: int) -> np.ndarray:
    """Ground-truth class index of every predicted id under the Hungarian matching, -1 for unmatched ids.

    Args:
        matching: ``miou.json`` ``matching``: predicted id (int or its string) -> class name.
        class_names: the dataset's classes. [C].
        num_pred: number of predicted ids (max id + 1).

    Returns:
        [num_pred] int64.

    Raises:
        InputError: a matched class name is not a class of the dataset.
    """
    index = {name: i for i, name in enumerate(class_names)}
    mapped = np.full(max(num_pred, 0), -1, dtype=np.int64)
    for pred_id, name in matching.items():
        if name not in index:
            raise InputError(f"miou.json matching: class {name!r} (pred {pred_id}) is not one of {class_names}")
        pred_id = int(pred_id)
        if 0 <= pred_id < num_pred:
            mapped[pred_id] = index[name]
    return mapped


def colour_own(pred: np.ndarray, num_pred: int) -> np.ndarray:
    """Colours of predicted ids in their own colours (palette index = predicted id); ids < 0 dark grey.

    Args:
        pred: predicted id per point (negative = none). [N] int.
        num_pred: number of predicted ids K.

    Returns:
        [N, 3] uint8.
    """
    return colour_pred(pred, np.arange(num_pred, dtype=np.int64), class_palette(num_pred))


def colour_pred(pred: np.ndarray, matched: np.ndarray, palette: np.ndarray) -> np.ndarray:
    """Colours of predicted ids in the colour of their matched class; unmatched ids dark grey.

    Args:
        pred: predicted id per point (negative = none). [N].
        matched: class index of each predicted id, -1 = unmatched. [P].
        palette: [C, 3] uint8.

    Returns:
        [N, 3] uint8.
    """
    classes = np.full(len(pred), -1, dtype=np.int64)
    valid = (pred >= 0) & (pred < len(matched))
    classes[valid] = matched[pred[valid]]
    colours = np.tile(UNMATCHED_COLOUR, (len(pred), 1))
    colours[classes >= 0] = palette[classes[classes >= 0]]
    return colours


# ----------------------------------------------------------------------------------------------------------------
# cameras and rendering


def keep_below_ceiling(xyz: np.ndarray, up: np.ndarray, cut_height_fraction: float) -> np.ndarray:
    """Mask of the points lower than ``zlo + f (zhi - zlo)`` (zlo, zhi: 1st / 99th height percentiles).

    Args:
        xyz: points. [N, 3].
        up: unit up direction. [3].
        cut_height_fraction: f in (0, 1]; 1 keeps everything.

    Returns:
        [N] bool.
    """
    height = xyz @ up
    if cut_height_fraction >= 1.0:
        return np.ones(len(xyz), dtype=bool)
    low, high = np.percentile(height, [1.0, 99.0])
    return height <= low + cut_height_fraction * (high - low)


def fit_distance(xyz: np.ndarray, centre: np.ndarray, pose: np.ndarray, K: np.ndarray, config: FiguresConfig) -> float:
    """Camera distance along the pose's optical axis at which every point projects inside ``fill_fraction`` of
    the panel.

    For a point at lateral offset ``a`` (camera x or y, relative to the centre) and depth offset ``d`` (along the
    optical axis), ``f |a| / (D + d) <= fill * half_size`` holds for ``D >= f |a| / (fill * half_size) - d``.

    Args:
        xyz: points. [M, 3].
        centre: the point the camera looks at. [3].
        pose: a world-to-camera matrix looking at ``centre`` (only its rotation is used). [4, 4].
        K: intrinsics. [3, 3].
        config: the stage config.

    Returns:
        The distance from ``centre`` to the camera.
    """
    local = (xyz - centre) @ pose[:3, :3].T
    half_width = config.fill_fraction * config.panel_width / 2.0
    half_height = config.fill_fraction * config.panel_height / 2.0
    need_x = K[0, 0] * np.abs(local[:, 0]) / half_width - local[:, 2]
    need_y = K[1, 1] * np.abs(local[:, 1]) / half_height - local[:, 2]
    # stay outside the cloud so that every point lies in front of the camera
    return float(max(need_x.max(), need_y.max(), (-local[:, 2]).max() + 1e-2))


def figure_cameras(xyz: np.ndarray, up: np.ndarray, config: FiguresConfig) -> tuple[np.ndarray, np.ndarray]:
    """The top-down and the oblique camera of a cloud, each at the distance that frames all its points.

    Args:
        xyz: the points that will be drawn. [M, 3].
        up: unit up direction. [3].
        config: the stage config.

    Returns:
        ``(K [3, 3], world_to_camera [2, 4, 4])``: view 0 looks straight down, view 1 obliquely.
    """
    low, high = xyz.min(axis=0), xyz.max(axis=0)
    centre = (low + high) / 2.0
    # A horizontal axis pair; the top view puts the longer horizontal extent along the panel's longer side.
    helper = np.eye(3)[int(np.argmin(np.abs(up)))]
    first = np.cross(up, np.cross(helper, up))
    first /= np.linalg.norm(first)
    second = np.cross(up, first)
    extent = np.abs((xyz - centre) @ np.stack([first, second], axis=1)).max(axis=0)
    landscape = config.panel_width >= config.panel_height
    if (extent[0] >= extent[1]) != landscape:
        first, second = second, -first
    elevation = math.radians(config.oblique_elevation_deg)
    azimuth = math.radians(config.oblique_azimuth_deg)
    horizontal = math.cos(azimuth) * first + math.sin(azimuth) * second
    directions = [up, math.cos(elevation) * horizontal + math.sin(elevation) * up]
    image_ups = [second, up]  # looking down, "up in the image" is the second horizontal axis
    K = intrinsics(config.panel_width, config.panel_height, config.fov_deg)
    poses = []
    for direction, image_up in zip(directions, image_ups):
        target = centre.copy()
        oriented = look_at(target + direction, target, up=image_up)
        for _ in range(3):
            distance = fit_distance(xyz, target, oriented, K, config)
            pose = look_at(target + distance * direction, target, up=image_up)
            # centre the projected cloud: move the look-at point sideways by the mean of its extreme view rays
            camera = xyz @ pose[:3, :3].T + pose[:3, 3]
            slope = camera[:, :2] / camera[:, 2:3]
            shift = (slope.min(axis=0) + slope.max(axis=0)) / 2.0 * distance
            target = target + shift[0] * oriented[0, :3] + shift[1] * oriented[1, :3]
        poses.append(look_at(target + fit_distance(xyz, target, oriented, K, config) * direction, target, up=image_up))
    return K, np.stack(poses)


def render_index(xyz: np.ndarray, up: np.ndarray, config: FiguresConfig, threads: int = 1) -> np.ndarray:
    """Visible point per pixel of the two views (the ``project`` stage's disc z-buffer).

    Args:
        xyz: the points to draw. [M, 3].
        up: unit up direction. [3].
        config: the stage config.
        threads: kNN workers.

    Returns:
        index into ``xyz`` per pixel, -1 = background. [2, H, W] int32.
    """
    spacing, _ = neighbour_geometry(xyz, config.splat_knn, None, None, threads)
    K, poses = figure_cameras(xyz, up, config)
    _, index = render_depth_index(
        xyz, poses, K, config.splat_scale * spacing, config.panel_width, config.panel_height, config.max_splat_px,
        near=1e-3,
    )  # fmt: skip
    return index


def paint(index: np.ndarray, colours: np.ndarray) -> np.ndarray:
    """Images from a z-buffer index and per-point colours.

    Args:
        index: point per pixel, -1 = background. [..., H, W].
        colours: [M, 3] uint8.

    Returns:
        [..., H, W, 3] uint8 with a white background.
    """
    image = colours[np.maximum(index, 0)]
    image[index < 0] = BACKGROUND
    return image


# ----------------------------------------------------------------------------------------------------------------
# sheet


def legend_entries(
    class_names: list[str], gt: np.ndarray, pred_classes: np.ndarray, any_unmatched: bool
) -> list[tuple[str, np.ndarray]]:
    """Legend labels and colours: the classes present in the ground truth or the matched predictions.

    Args:
        class_names: [C].
        gt: ground-truth label per drawn point. [M].
        pred_classes: matched class per drawn point, -1 = unmatched. [M].
        any_unmatched: whether some drawn point has an unmatched prediction.

    Returns:
        ``[(label, colour [3] uint8), ...]``.
    """
    palette = class_palette(len(class_names))
    present = np.union1d(gt[gt >= 0], pred_classes[pred_classes >= 0]).astype(np.int64)
    entries = [(class_names[c], palette[c]) for c in present]
    if any_unmatched:
        entries.append(("unmatched prediction", UNMATCHED_COLOUR))
    if (gt < 0).any():
        entries.append(("unlabelled", UNLABELLED_COLOUR))
    return entries


def own_legend(pred_kept: np.ndarray, num_pred: int) -> list[tuple[str, np.ndarray]]:
    """Legend of predictions in their own colours: ``class k`` per predicted id drawn, then ``no class``.

    Args:
        pred_kept: predicted id per drawn point, negative = none. [M] int.
        num_pred: number of predicted ids K.

    Returns:
        ``[(label, colour [3] uint8), ...]``.
    """
    palette = class_palette(num_pred)
    entries = [(f"class {k}", palette[k]) for k in np.unique(pred_kept[(pred_kept >= 0) & (pred_kept < num_pred)])]
    if ((pred_kept < 0) | (pred_kept >= num_pred)).any():
        entries.append(("no class", UNMATCHED_COLOUR))
    return entries


def sheet_size(config: FiguresConfig, num_legend: int, num_columns: int = len(COLUMNS)) -> tuple[int, int]:
    """``(width, height)`` in pixels of the sheet of ``num_columns`` panel columns and ``num_legend`` entries."""
    width = ROW_HEADER_PX + num_columns * config.panel_width + (num_columns + 1) * GAP_PX
    legend_rows = max(1, math.ceil(num_legend / LEGEND_COLUMNS))
    height = (TITLE_PX + COLUMN_HEADER_PX + len(ROWS) * config.panel_height + (len(ROWS) + 1) * GAP_PX
              + legend_rows * LEGEND_ROW_PX + GAP_PX)  # fmt: skip
    return width, height


def panel_origin(config: FiguresConfig, row: int, column: int) -> tuple[int, int]:
    """Top-left pixel ``(x, y)`` of panel (row, column) on the sheet."""
    x = ROW_HEADER_PX + GAP_PX + column * (config.panel_width + GAP_PX)
    y = TITLE_PX + COLUMN_HEADER_PX + GAP_PX + row * (config.panel_height + GAP_PX)
    return x, y


def fit_text_width(fig, text, max_px: float, min_pt: float = 5.0) -> float:
    """Shrinks a figure text's font until it spans at most ``max_px`` pixels (a two-column sheet is narrower than a
    long title at its size).

    Args:
        fig: the matplotlib figure holding ``text``.
        text: the figure text (its size is changed in place).
        max_px: the widest it may be, in pixels.
        min_pt: the smallest font size it may take, in points.

    Returns:
        The font size in points.
    """
    renderer = fig.canvas.get_renderer()
    size = text.get_fontsize()
    for _ in range(4):  # the width is not exactly linear in the size (hinting): a few rounds settle it
        extent = text.get_window_extent(renderer).width
        if extent <= max_px or size <= min_pt:
            break
        size = max(min_pt, size * max_px / extent * 0.98)
        text.set_fontsize(size)
    return size


def draw_sheet(
    path: Path, panels: np.ndarray, legend: list[tuple[str, np.ndarray]], title: str, config: FiguresConfig,
    columns: tuple[str, ...] = COLUMNS,
) -> tuple[int, int]:  # fmt: skip
    """Writes the PNG: panels placed 1:1, headers, title and legend.

    Args:
        path: destination ``.png``.
        panels: one image per view and column. [rows, columns, H, W, 3] uint8.
        legend: ``(label, colour [3] uint8)`` per entry.
        title: the sheet's title.
        config: the stage config.
        columns: the column headers. [columns].

    Returns:
        The PNG's ``(width, height)``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    if panels.shape[1] != len(columns):
        raise ValueError(f"{panels.shape[1]} panel columns for {len(columns)} headers")
    width, height = sheet_size(config, len(legend), len(columns))
    dpi = config.dpi
    fig = plt.figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="white")

    def box(x, y, w, h):  # pixel box (top-left origin) -> figure fraction rectangle
        return [x / width, 1.0 - (y + h) / height, w / width, h / height]

    heading = fig.text(0.5, 1.0 - (TITLE_PX / 2) / height, title, ha="center", va="center", fontsize=TITLE_PT,
                       weight="bold")  # fmt: skip
    fit_text_width(fig, heading, width - 2 * GAP_PX)
    for column, name in enumerate(columns):
        x, y = panel_origin(config, 0, column)
        fig.text((x + config.panel_width / 2) / width, 1.0 - (y - GAP_PX - COLUMN_HEADER_PX / 2) / height, name,
                 ha="center", va="center", fontsize=9)  # fmt: skip
    for row, name in enumerate(ROWS):
        x, y = panel_origin(config, row, 0)
        fig.text((ROW_HEADER_PX / 2) / width, 1.0 - (y + config.panel_height / 2) / height, name, rotation=90,
                 ha="center", va="center", fontsize=9)  # fmt: skip
        for column in range(len(columns)):
            x, y = panel_origin(config, row, column)
            ax = fig.add_axes(box(x, y, config.panel_width, config.panel_height))
            ax.imshow(panels[row, column], interpolation="nearest", aspect="auto")
            ax.set_xticks([])
            ax.set_yticks([])
            for spine in ax.spines.values():
                spine.set_color("#999999")
    legend_top = panel_origin(config, len(ROWS), 0)[1]
    column_width = (width - ROW_HEADER_PX) / LEGEND_COLUMNS
    swatch = LEGEND_ROW_PX - 8
    for i, (label, colour) in enumerate(legend):
        row, column = divmod(i, LEGEND_COLUMNS)
        x = ROW_HEADER_PX + GAP_PX + column * column_width
        y = legend_top + row * LEGEND_ROW_PX + 4
        fig.patches.append(Rectangle((x / width, 1.0 - (y + swatch) / height), swatch / width, swatch / height,
                                     transform=fig.transFigure, facecolor=np.asarray(colour) / 255.0,
                                     edgecolor="none", antialiased=False))  # fmt: skip
        fig.text((x + swatch + 5) / width, 1.0 - (y + swatch / 2) / height, label, ha="left", va="center", fontsize=8)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, facecolor="white")
    plt.close(fig)
    return width, height


# ----------------------------------------------------------------------------------------------------------------
# stage


def read_matching(path: Path) -> tuple[dict | None, float | None]:
    """``matching`` and ``miou`` of a ``miou.json``; ``(None, None)`` for unlabelled data (``"labelled": false``)."""
    try:
        metrics = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: file not found (expected the output of stage evaluate)") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from exc
    if isinstance(metrics, dict) and metrics.get("labelled") is False:
        return None, None
    if not isinstance(metrics, dict) or not isinstance(metrics.get("matching"), dict):
        raise InputError(f"{path}: key 'matching' (pred id -> class name) missing")
    return metrics["matching"], metrics.get("miou")


def run(
    config: FiguresConfig, threads: int = 1, *, points: Path, gt: Path, classes: Path, metrics: Path, figure: Path
) -> dict:
    """Draws the segmented scene of ``points`` (RGB | ground truth | prediction, top-down and oblique) to ``figure``.

    Without labels (the scene's, or the whole dataset's: ``miou.json`` ``"labelled": false``) the ground-truth
    column is left out, and an unmatched dataset's classes take their own colours (see the module docstring).

    Returns:
        ``{"size": (width, height), "legend": [(label, colour)], "columns": headers, "foreground": [2]}``.
    """
    config.validate()
    start = time.perf_counter()
    data, _ = read_h5(points, "ingest", ["xyz", "rgb"])
    xyz = check_points(np.asarray(data["xyz"], dtype=np.float64), str(points))
    rgb = np.asarray(data["rgb"], dtype=np.uint8)
    scene, labels, class_names = read_gt(gt)
    preds, _, num_pred = read_classes(classes, [scene])
    pred = preds[scene]
    if not (len(xyz) == len(rgb) == len(labels) == len(pred)):
        raise InputError(
            f"point counts differ: {points} {len(xyz)} xyz / {len(rgb)} rgb, {gt} {len(labels)} labels, "
            f"{classes} {len(pred)} predictions of scene {scene!r}"
        )
    matching, miou = read_matching(metrics)
    scene_labelled = bool((labels >= 0).any())

    up = resolve_up(xyz, config.up_axis)
    keep = keep_below_ceiling(xyz, up, config.cut_height_fraction)
    if len(xyz) > config.max_points:
        keep &= np.arange(len(xyz)) % math.ceil(len(xyz) / config.max_points) == 0
    chosen = np.nonzero(keep)[0]
    if len(chosen) == 0:
        raise InputError(f"{points}: no point left below the ceiling cut (cut_height_fraction)")
    index = render_index(xyz[chosen], up, config, threads)
    palette = class_palette(len(class_names))
    gt_kept, pred_kept = labels[chosen], pred[chosen]
    if matching is None:  # nothing was matched: each predicted class in its own colour
        columns = COLUMNS_UNLABELLED
        colourings = [rgb[chosen], colour_own(pred_kept, num_pred)]
        legend = own_legend(pred_kept, num_pred)
        used = int(np.unique(pred[pred >= 0]).size)
        title = f"{config.method}: scene {scene} ({len(xyz):,} points, {used} predicted classes; no labels, not scored)"
    else:
        matched = matched_class_of_pred(matching, class_names, int(pred.max()) + 1 if len(pred) else 0)
        colourings = [rgb[chosen], colour_gt(gt_kept, palette), colour_pred(pred_kept, matched, palette)]
        columns = COLUMNS
        if not scene_labelled:  # a scene without labels in a labelled dataset: no (all grey) ground-truth column
            columns, colourings = (COLUMNS[0], COLUMNS[2]), [colourings[0], colourings[2]]
        pred_classes = np.full(len(pred_kept), -1, dtype=np.int64)
        valid = (pred_kept >= 0) & (pred_kept < len(matched))
        pred_classes[valid] = matched[pred_kept[valid]]
        shown_gt = gt_kept if scene_labelled else gt_kept[:0]
        legend = legend_entries(class_names, shown_gt, pred_classes, bool((pred_classes < 0).any()))
        score = "" if miou is None else f", dataset mIoU {miou:.1f}"
        title = f"{config.method}: scene {scene} ({len(xyz):,} points{score})"
    panels = np.stack([np.stack([paint(index[view], colours) for colours in colourings]) for view in range(2)])
    size = draw_sheet(figure, panels, legend, title, config, columns)
    foreground = (index >= 0).mean(axis=(1, 2))
    log.info(
        "scene %s: %d points, %d drawn (ceiling cut %.2f), %d classes in legend, foreground top %.2f / oblique "
        "%.2f, %dx%d px, %.1f s", scene, len(xyz), len(chosen), config.cut_height_fraction, len(legend),
        foreground[0], foreground[1], size[0], size[1], time.perf_counter() - start,
    )  # fmt: skip
    return {"size": size, "legend": legend, "columns": columns, "foreground": foreground.tolist()}


def main(argv=None) -> int:
    return run_stage(
        "figures", run, FiguresConfig, inputs=["points", "gt", "classes", "metrics"], outputs=["figure"], argv=argv
    )


if __name__ == "__main__":
    exit_process(main())

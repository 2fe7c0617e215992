"""Segment stage: automatic multi-granularity 2D masks on every dense render, each with a 3D scale.

``renders.h5 ──segment──► masks.h5``. The distill stage lifts these masks into 3D (SAGA / GARField style): every
mask carries the 3D scale of the surface it covers, so the affinity features can learn at which scale two pixels
belong together.

Two maskers (``segment.masker``):

* ``graph`` (default, no weights): a Felzenszwalb-Huttenlocher graph segmentation of each render on 8-neighbour
  edges whose weight combines the colour difference (CIE Lab), a depth-discontinuity term and a normal-change term
  computed from the rendered depth. Level 0 is the pixel-graph segmentation (union-find with the internal-difference
  criterion) with the finest ``k``; each coarser level merges the previous level's regions on their adjacency graph
  (mean edge weight along each boundary <= k / region size, see :func:`merge_regions`) with a larger ``k``, so
  coarser masks are unions of finer ones (the masks of a view form a laminar family: nested or disjoint). Pixels never merge across a strong depth discontinuity
  (``depth_break``) and regions never merge across a boundary made mostly of such edges, so an object in front of
  a wall never joins the wall directly; a board on a wall (same plane, other colour) is cut by the colour term.
* ``sam``: segment_anything's ``SamAutomaticMaskGenerator`` with SAGA's settings. SAM masks get level ``-1``
  (unknown granularity): their granularity is carried by the 3D scale, and levels by area quantiles would invent an
  ordering SAM does not give.

Mask scale (GARField / SAGA): erode the mask with a 3x3 kernel, back-project the remaining pixels with the rendered
depth into world coordinates, ``s = 2 * sqrt(std(X)^2 + std(Y)^2 + std(Z)^2)``. A mask with no pixel of valid depth
after erosion is dropped and counted (``dropped_no_depth``).

masks.h5 (docs/ARTIFACTS.md): ``runs``/``offsets`` (RLE, io/masks.py), ``view``, ``level``, ``area``, ``scale`` per
mask, masks in view order (each view one contiguous range). Graph masks: a region that does not grow from one level
to the next is stored once, at its finest level (``keep_duplicates`` stores it again), so level ``l``'s partition is
the maximal masks among those with level <= l. Every mask lies on surface pixels only (alpha >= 0.5, depth > 0).
Attributes: ``width``, ``height``, ``n_views`` (of renders.h5), ``segmented_views`` (list), ``masker``,
``dropped_no_depth``, ``levels`` (JSON list describing each level value).

Readers: :func:`load_view_masks` (or :class:`MaskFile` for many views) give one view's masks as dense booleans.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import cv2
import numpy as np
from numba import njit

from pointgs_stages.cli import Progress, config_to_dict, run_stage
from pointgs_stages.errors import ConfigError, InputError
from pointgs_stages.io.h5 import atomic_path, open_h5, write_h5
from pointgs_stages.io.masks import rle_decode, rle_encode

log = logging.getLogger("pointgs.segment")

#: Pixel count at which ``SegmentConfig.levels`` are given; k scales with the image area (Felzenszwalb's k is a
#: region size in pixels, so the same objects need k * (H*W / 256^2) at another resolution).
REFERENCE_PIXELS = 256 * 256

#: Level written for masks whose granularity is unknown (SAM).
UNKNOWN_LEVEL = -1

SAM_INSTALL_HINT = (
    "pip install segment-anything torchvision (torchvision must match the installed torch; on CUDA machines use "
    "the CUDA build), then download a checkpoint (e.g. sam_vit_h_4b8939.pth from "
    "https://github.com/facebookresearch/segment-anything#model-checkpoints) and set segment.sam_checkpoint to its "
    "path (and segment.sam_model_type to vit_h / vit_l / vit_b to match)"
)


@dataclass
class SegmentConfig:
    """Configuration of the segment stage (config section ``segment``).

    Attributes:
        masker: ``"graph"`` (built-in graph segmentation on colour + geometry, no weights) or ``"sam"``
            (segment_anything's automatic mask generator; optional extra, see ``sam_checkpoint``).
        levels: graph masker: Felzenszwalb ``k`` of each granularity level, finest first, strictly increasing,
            in pixels of a 256x256 render (scaled by H*W / 256^2). ``levels[0]`` is the pixel-graph segmentation;
            each further level merges adjacent regions of the previous level when the mean edge weight along their
            boundary is <= k / (size of the larger one), so masks are nested across levels. Edge weights are about
            "Lab distance / 100" plus the geometry terms: k = 256 merges two regions of up to 1000 pixels across
            a boundary of mean weight 0.256.
        colour_weight: weight of the colour term (Euclidean CIE Lab distance / 100 of the pre-blurred render).
        depth_weight: weight of the geometry term: the relative depth difference of two neighbours after removing
            the local plane (point-to-plane distance / depth; a slanted wall gives ~0, an occlusion edge ~ the
            relative depth gap), capped at 1.
        normal_weight: weight of the normal term ``1 - n_i . n_j`` (normals from back-projected depth gradients).
        depth_break: geometry term above which an edge is cut for good (never merged at any level), e.g. 0.1 = a
            10 % depth gap not explained by the local plane. None disables the hard cut.
        min_area_fraction: regions smaller than this share of the image are merged into a neighbour, and masks
            smaller than it are dropped (64 px at 256x256 = 1/1024).
        sigma: Gaussian pre-blur (pixels, at 256x256; scaled with resolution) of the render before the colour term.
        normal_sigma: spatial sigma (pixels at 256x256) of the bilateral smoothing of the depth before computing
            normals, which keeps rendering noise in the depth from turning into normal noise. 0 = raw depth.
        normal_depth_tolerance: range sigma of that bilateral filter, in log depth (0.02 = 2 % relative depth):
            pixels across a larger depth gap do not smooth each other.
        keep_duplicates: graph masker: also write a coarse-level mask identical to a finer one (a region that did
            not grow). False writes each distinct region once, at the finest level where it appears.
        sam_checkpoint: path of the SAM checkpoint (``.pth``); required for ``masker: sam``.
        sam_model_type: SAM backbone matching the checkpoint: ``vit_h``, ``vit_l`` or ``vit_b``.
        sam_points_per_side: SamAutomaticMaskGenerator ``points_per_side`` (SAGA: 32).
        sam_pred_iou_thresh: ``pred_iou_thresh`` (SAGA: 0.88).
        sam_box_nms_thresh: ``box_nms_thresh`` (SAGA: 0.7).
        sam_stability_score_thresh: ``stability_score_thresh`` (SAGA: 0.95).
        sam_min_mask_region_area: ``min_mask_region_area`` (SAGA: 100).
        sam_device: torch device for SAM; ``"auto"`` = CUDA when available, else CPU.
        max_views: segment only this many views, evenly spaced over the renders (None = all). Masks keep the
            renders' view indices.
        contact_sheet_views: number of views shown in the contact sheet PNG.
    """

    masker: Literal["graph", "sam"] = "graph"
    levels: list[float] = field(default_factory=lambda: [0.5, 16.0, 64.0, 256.0, 512.0, 1024.0])
    colour_weight: float = 1.0
    depth_weight: float = 4.0
    normal_weight: float = 0.2
    depth_break: float | None = 0.1
    min_area_fraction: float = 64.0 / REFERENCE_PIXELS
    sigma: float = 0.8
    normal_sigma: float = 1.0
    normal_depth_tolerance: float = 0.02
    keep_duplicates: bool = False
    sam_checkpoint: str | None = None
    sam_model_type: str = "vit_h"
    sam_points_per_side: int = 32
    sam_pred_iou_thresh: float = 0.88
    sam_box_nms_thresh: float = 0.7
    sam_stability_score_thresh: float = 0.95
    sam_min_mask_region_area: int = 100
    sam_device: str = "auto"
    max_views: int | None = None
    contact_sheet_views: int = 4

    def __post_init__(self) -> None:
        if not self.levels:
            raise ValueError("segment.levels must list at least one k value")
        if any(k <= 0 for k in self.levels) or any(b <= a for a, b in zip(self.levels, self.levels[1:])):
            raise ValueError(f"segment.levels must be positive and strictly increasing, got {self.levels}")
        for name in ("colour_weight", "depth_weight", "normal_weight", "sigma", "normal_sigma"):
            if getattr(self, name) < 0:
                raise ValueError(f"segment.{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.min_area_fraction < 1:
            raise ValueError(f"segment.min_area_fraction must be in [0, 1), got {self.min_area_fraction}")
        if self.normal_depth_tolerance <= 0:
            raise ValueError(f"segment.normal_depth_tolerance must be > 0, got {self.normal_depth_tolerance}")
        if self.depth_break is not None and self.depth_break <= 0:
            raise ValueError(f"segment.depth_break must be > 0 or null, got {self.depth_break}")
        if self.max_views is not None and self.max_views < 1:
            raise ValueError(f"segment.max_views must be >= 1 or null, got {self.max_views}")
        if self.contact_sheet_views < 0:
            raise ValueError(f"segment.contact_sheet_views must be >= 0, got {self.contact_sheet_views}")


@dataclass
class ViewMasks:
    """The masks of one view.

    Attributes:
        masks: boolean masks. [m, H, W].
        levels: granularity level of each mask (0 = finest, -1 unknown). [m] int16.
        scales: 3D scale of each mask. [m] float32.
        dropped_no_depth: masks dropped because no pixel had valid depth after erosion.
    """

    masks: np.ndarray
    levels: np.ndarray
    scales: np.ndarray
    dropped_no_depth: int = 0

    @property
    def areas(self) -> np.ndarray:
        """Pixel count of each mask. [m] int32."""
        return self.masks.sum(axis=(1, 2)).astype(np.int32)


# ----------------------------------------------------------------------------------------------------------------
# Geometry: back-projection, normals, mask scales
# ----------------------------------------------------------------------------------------------------------------


def backproject(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame 3D points of every pixel centre (OpenCV, pixel centre at i + 0.5).

    Args:
        depth: camera z per pixel (0 = none). [H, W].
        K: intrinsics. [3, 3].

    Returns:
        Camera-frame points (zero where depth is 0). [H, W, 3] float64.
    """
    height, width = depth.shape
    d = depth.astype(np.float64)
    u = np.arange(width, dtype=np.float64) + 0.5
    v = np.arange(height, dtype=np.float64) + 0.5
    x = (u[None, :] - K[0, 2]) / K[0, 0] * d
    y = (v[:, None] - K[1, 2]) / K[1, 1] * d
    return np.stack([x, y, d], axis=-1)


def camera_to_world(points: np.ndarray, world_to_camera: np.ndarray) -> np.ndarray:
    """Maps camera-frame points to world coordinates. points [..., 3], world_to_camera [4, 4] -> [..., 3]."""
    rotation = world_to_camera[:3, :3].astype(np.float64)
    translation = world_to_camera[:3, 3].astype(np.float64)
    return (points - translation) @ rotation


def depth_normals(points: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Unit normals from back-projected depth gradients, facing the camera.

    Each tangent uses the one-sided neighbour difference with the smaller depth change, so pixels next to an
    occlusion edge take their normal from their own surface.

    Args:
        points: camera-frame points. [H, W, 3].
        valid: pixels with a surface. [H, W] bool.

    Returns:
        Normals, zero where no tangent pair exists. [H, W, 3] float64.
    """
    height, width = valid.shape

    def tangent(axis: int) -> np.ndarray:
        diff = np.diff(points, axis=axis)
        both = valid[1:, :] & valid[:-1, :] if axis == 0 else valid[:, 1:] & valid[:, :-1]
        cost = np.where(both, np.abs(diff[..., 2]), np.inf)
        pad_shape = (1, width) if axis == 0 else (height, 1)
        inf_pad = np.full(pad_shape, np.inf)
        zero_pad = np.zeros(pad_shape + (3,))
        fwd_cost = np.concatenate([cost, inf_pad], axis=axis)
        bwd_cost = np.concatenate([inf_pad, cost], axis=axis)
        fwd = np.concatenate([diff, zero_pad], axis=axis)
        bwd = np.concatenate([zero_pad, diff], axis=axis)
        use_fwd = fwd_cost <= bwd_cost
        t = np.where(use_fwd[..., None], fwd, bwd)
        t[~np.isfinite(np.minimum(fwd_cost, bwd_cost))] = 0.0
        return t

    normals = np.cross(tangent(1), tangent(0))
    norm = np.linalg.norm(normals, axis=-1, keepdims=True)
    normals = np.where(norm > 0, normals / np.maximum(norm, 1e-300), 0.0)
    facing_away = np.sum(normals * points, axis=-1) > 0
    normals[facing_away] *= -1.0
    normals[~valid] = 0.0
    return normals


@njit(cache=True)
def _tangent(points, valid, r, c, dr, dc):
    """One-sided difference along (dr, dc) with the smaller depth change; ok=False when neither side exists."""
    height, width = valid.shape
    fwd_cost = np.inf
    bwd_cost = np.inf
    if r + dr < height and c + dc < width and valid[r + dr, c + dc]:
        fwd_cost = abs(points[r + dr, c + dc, 2] - points[r, c, 2])
    if r - dr >= 0 and c - dc >= 0 and valid[r - dr, c - dc]:
        bwd_cost = abs(points[r, c, 2] - points[r - dr, c - dc, 2])
    if fwd_cost == np.inf and bwd_cost == np.inf:
        return False, 0.0, 0.0, 0.0
    if fwd_cost <= bwd_cost:
        return (
            True,
            points[r + dr, c + dc, 0] - points[r, c, 0],
            points[r + dr, c + dc, 1] - points[r, c, 1],
            points[r + dr, c + dc, 2] - points[r, c, 2],
        )
    return (
        True,
        points[r, c, 0] - points[r - dr, c - dc, 0],
        points[r, c, 1] - points[r - dr, c - dc, 1],
        points[r, c, 2] - points[r - dr, c - dc, 2],
    )


@njit(cache=True)
def _depth_normals_kernel(points, valid, out):
    """Fast path of :func:`depth_normals` (same one-sided tangent choice, same orientation)."""
    height, width = valid.shape
    for r in range(height):
        for c in range(width):
            out[r, c, 0] = 0.0
            out[r, c, 1] = 0.0
            out[r, c, 2] = 0.0
            if not valid[r, c]:
                continue
            okx, tx0, tx1, tx2 = _tangent(points, valid, r, c, 0, 1)
            oky, ty0, ty1, ty2 = _tangent(points, valid, r, c, 1, 0)
            if not (okx and oky):
                continue
            n0 = tx1 * ty2 - tx2 * ty1
            n1 = tx2 * ty0 - tx0 * ty2
            n2 = tx0 * ty1 - tx1 * ty0
            norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            if norm == 0.0:
                continue
            if n0 * points[r, c, 0] + n1 * points[r, c, 1] + n2 * points[r, c, 2] > 0:
                norm = -norm
            out[r, c, 0] = n0 / norm
            out[r, c, 1] = n1 / norm
            out[r, c, 2] = n2 / norm


def depth_normals_fast(points: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Numba version of :func:`depth_normals`. points [H, W, 3], valid [H, W] bool -> [H, W, 3] float64."""
    out = np.empty(points.shape, np.float64)
    _depth_normals_kernel(np.ascontiguousarray(points, np.float64), np.ascontiguousarray(valid), out)
    return out


def mask_scale(mask: np.ndarray, depth: np.ndarray, K: np.ndarray, world_to_camera: np.ndarray) -> float | None:
    """3D scale of one mask (reference implementation; GARField / SAGA).

    Erodes the mask with a 3x3 kernel (the image border does not erode, as in ``cv2.erode``), back-projects its
    pixels with depth > 0 to world coordinates and returns ``2 * sqrt(var(X) + var(Y) + var(Z))``.

    Args:
        mask: the mask. [H, W] bool.
        depth: rendered camera z (0 = none). [H, W].
        K: intrinsics. [3, 3].
        world_to_camera: camera pose. [4, 4].

    Returns:
        The scale, or None when no pixel with depth > 0 remains after erosion.
    """
    eroded = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    keep = eroded & (depth > 0)
    if not keep.any():
        return None
    world = camera_to_world(backproject(depth, K)[keep], world_to_camera)
    return float(2.0 * np.sqrt(np.sum(np.var(world, axis=0))))


def partition_scales(
    labels: np.ndarray, n_regions: int, depth: np.ndarray, world_points: np.ndarray
) -> np.ndarray:
    """3D scale of every region of a partition at once (fast path of :func:`mask_scale`).

    A pixel survives the 3x3 erosion of its region's mask exactly when every in-image pixel of its 3x3
    neighbourhood has the same label, so one pass over the label image erodes all regions together.

    Args:
        labels: region id per pixel, -1 = none. [H, W] int.
        n_regions: number of regions (ids 0..n_regions-1).
        depth: rendered camera z. [H, W].
        world_points: world coordinates of every pixel. [H, W, 3].

    Returns:
        Scale per region, NaN where no eroded pixel with depth > 0 remains. [n_regions] float64.
    """
    padded = np.pad(labels, 1, mode="edge")
    height, width = labels.shape
    interior = labels >= 0
    for dv in (0, 1, 2):
        for du in (0, 1, 2):
            if dv == 1 and du == 1:
                continue
            interior &= padded[dv : dv + height, du : du + width] == labels
    interior &= depth > 0
    ids = labels[interior]
    pts = world_points[interior]
    pts = pts - pts.mean(axis=0) if len(pts) else pts
    counts = np.bincount(ids, minlength=n_regions).astype(np.float64)
    total_var = np.zeros(n_regions)
    safe = np.maximum(counts, 1.0)
    for axis in range(3):
        s1 = np.bincount(ids, weights=pts[:, axis], minlength=n_regions)
        s2 = np.bincount(ids, weights=pts[:, axis] ** 2, minlength=n_regions)
        total_var += np.maximum(s2 / safe - (s1 / safe) ** 2, 0.0)
    scales = 2.0 * np.sqrt(total_var)
    scales[counts == 0] = np.nan
    return scales


@njit(cache=True)
def _partition_moments(labels, depth, world, n_regions, centre):
    """Fast path of :func:`partition_scales`: per-region count, sum and sum of squares of eroded pixels."""
    height, width = labels.shape
    counts = np.zeros(n_regions, np.float64)
    sums = np.zeros((n_regions, 3), np.float64)
    squares = np.zeros((n_regions, 3), np.float64)
    for r in range(height):
        for c in range(width):
            label = labels[r, c]
            if label < 0 or depth[r, c] <= 0:
                continue
            interior = True
            for dr in range(-1, 2):
                rr = min(max(r + dr, 0), height - 1)
                for dc in range(-1, 2):
                    cc = min(max(c + dc, 0), width - 1)
                    if labels[rr, cc] != label:
                        interior = False
            if not interior:
                continue
            counts[label] += 1.0
            for i in range(3):
                x = world[r, c, i] - centre[i]
                sums[label, i] += x
                squares[label, i] += x * x
    return counts, sums, squares


def partition_scales_fast(
    labels: np.ndarray, n_regions: int, depth: np.ndarray, world_points: np.ndarray
) -> np.ndarray:
    """Numba version of :func:`partition_scales` (same arguments and result)."""
    valid = (labels >= 0) & (depth > 0)
    centre = world_points[valid].mean(axis=0) if valid.any() else np.zeros(3)
    counts, sums, squares = _partition_moments(
        np.ascontiguousarray(labels, np.int32), np.ascontiguousarray(depth), np.ascontiguousarray(world_points),
        int(n_regions), centre.astype(np.float64),
    )  # fmt: skip
    safe = np.maximum(counts, 1.0)[:, None]
    total_var = np.maximum(squares / safe - (sums / safe) ** 2, 0.0).sum(axis=1)
    scales = 2.0 * np.sqrt(total_var)
    scales[counts == 0] = np.nan
    return scales


# ----------------------------------------------------------------------------------------------------------------
# Graph masker: edges, union-find (numba) and its pure-Python reference
# ----------------------------------------------------------------------------------------------------------------


@njit(cache=True)
def _find(parent, x):
    root = x
    while parent[root] != root:
        root = parent[root]
    while parent[x] != root:
        nxt = parent[x]
        parent[x] = root
        x = nxt
    return root


@njit(cache=True)
def _union(parent, size, internal, a, b, w):
    if size[a] < size[b]:
        a, b = b, a
    parent[b] = a
    size[a] += size[b]
    internal[a] = max(internal[a], internal[b], w)


@njit(cache=True)
def _merge_pass(parent, size, internal, edge_a, edge_b, edge_w, k):
    """Felzenszwalb's criterion over edges sorted by weight: merge when w <= min_C(Int(C) + k/|C|)."""
    for e in range(edge_w.shape[0]):
        a = _find(parent, edge_a[e])
        b = _find(parent, edge_b[e])
        if a == b:
            continue
        w = edge_w[e]
        if w <= internal[a] + k / size[a] and w <= internal[b] + k / size[b]:
            _union(parent, size, internal, a, b, w)


@njit(cache=True)
def _merge_small(parent, size, internal, edge_a, edge_b, edge_w, min_size):
    """Merges every region smaller than min_size into the neighbour across its weakest edge."""
    for e in range(edge_w.shape[0]):
        a = _find(parent, edge_a[e])
        b = _find(parent, edge_b[e])
        if a != b and (size[a] < min_size or size[b] < min_size):
            # Absorbing a speck must not raise the internal difference, or the next level would merge across it.
            _union(parent, size, internal, a, b, 0.0)


@njit(cache=True)
def _drop_internal_edges(parent, edge_a, edge_b, edge_w, n_edges):
    """Moves the edges that still join two regions to the front (order kept); returns their count."""
    n = 0
    for e in range(n_edges):
        if _find(parent, edge_a[e]) != _find(parent, edge_b[e]):
            edge_a[n] = edge_a[e]
            edge_b[n] = edge_b[e]
            edge_w[n] = edge_w[e]
            n += 1
    return n


@njit(cache=True)
def _all_roots(parent, out):
    for i in range(parent.shape[0]):
        out[i] = _find(parent, i)


@njit(cache=True)
def _compact_labels(roots, valid):
    """Region ids 0..n-1 in order of first pixel, -1 for pixels without surface. [N] int32."""
    lookup = np.full(roots.shape[0], -1, np.int64)
    labels = np.full(roots.shape[0], -1, np.int32)
    n = 0
    for i in range(roots.shape[0]):
        if not valid[i]:
            continue
        root = roots[i]
        if lookup[root] < 0:
            lookup[root] = n
            n += 1
        labels[i] = lookup[root]
    return labels


def _find_reference(parent: list[int], x: int) -> int:
    while parent[x] != x:
        x = parent[x]
    return x


def felzenszwalb_levels_reference(
    n_pixels: int, edge_a: np.ndarray, edge_b: np.ndarray, edge_w: np.ndarray, ks: list[float], min_size: int
) -> list[np.ndarray]:
    """Pure-Python reference of :func:`felzenszwalb_levels` (same edge order, same merge rules, no numba).

    Returns:
        Root pixel of every pixel after each level. list of [n_pixels] int64.
    """
    parent = list(range(n_pixels))
    size = [1] * n_pixels
    internal = [0.0] * n_pixels

    def union(a: int, b: int, w: float) -> None:
        if size[a] < size[b]:
            a, b = b, a
        parent[b] = a
        size[a] += size[b]
        internal[a] = max(internal[a], internal[b], w)

    out = []
    for k in ks:
        for a0, b0, w in zip(edge_a.tolist(), edge_b.tolist(), edge_w.tolist()):
            a, b = _find_reference(parent, a0), _find_reference(parent, b0)
            if a != b and w <= internal[a] + k / size[a] and w <= internal[b] + k / size[b]:
                union(a, b, w)
        for a0, b0, w in zip(edge_a.tolist(), edge_b.tolist(), edge_w.tolist()):
            a, b = _find_reference(parent, a0), _find_reference(parent, b0)
            if a != b and (size[a] < min_size or size[b] < min_size):
                union(a, b, 0.0)
        out.append(np.array([_find_reference(parent, i) for i in range(n_pixels)], np.int64))
    return out


def felzenszwalb_levels(
    n_pixels: int, edge_a: np.ndarray, edge_b: np.ndarray, edge_w: np.ndarray, ks: list[float], min_size: int
) -> list[np.ndarray]:
    """Nested Felzenszwalb partitions: one union-find continued with increasing k.

    Args:
        n_pixels: number of graph nodes.
        edge_a: first pixel of each edge, edges sorted by weight. [E] int64.
        edge_b: second pixel of each edge. [E] int64.
        edge_w: edge weights, ascending. [E] float32.
        ks: k of each level, increasing.
        min_size: regions smaller than this are merged into a neighbour at every level.

    Returns:
        Root pixel of every pixel after each level (equal roots = same region). list of [n_pixels] int64.
    """
    parent = np.arange(n_pixels, dtype=np.int64)
    size = np.ones(n_pixels, np.int64)
    internal = np.zeros(n_pixels, np.float64)
    # Working copies: edges inside one region can never matter again, so each pass drops them (order kept).
    edge_a, edge_b, edge_w = edge_a.copy(), edge_b.copy(), edge_w.copy()
    n_edges = edge_w.shape[0]
    out = []
    for k in ks:
        _merge_pass(parent, size, internal, edge_a[:n_edges], edge_b[:n_edges], edge_w[:n_edges], float(k))
        n_edges = _drop_internal_edges(parent, edge_a, edge_b, edge_w, n_edges)
        _merge_small(parent, size, internal, edge_a[:n_edges], edge_b[:n_edges], edge_w[:n_edges], int(min_size))
        n_edges = _drop_internal_edges(parent, edge_a, edge_b, edge_w, n_edges)
        roots = np.empty(n_pixels, np.int64)
        _all_roots(parent, roots)
        out.append(roots)
    return out


#: 8-neighbourhood as (row offset, column offset) of the second pixel; each undirected edge once.
_NEIGHBOUR_OFFSETS = ((0, 1), (1, 0), (1, 1), (1, -1))

#: Edge weights are bucket-sorted on this grid (weight * 8192 -> uint16 key): the merge criterion uses the exact
#: float weights, only the visiting order within one 1.2e-4 bucket follows the pixel order.
_SORT_RESOLUTION = 8192.0


def edge_features(
    rgb: np.ndarray, depth: np.ndarray, valid: np.ndarray, K: np.ndarray, config: SegmentConfig, fast: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel inputs of the edge weights.

    Args:
        rgb: render. [H, W, 3] uint8.
        depth: camera z. [H, W].
        valid: pixels with a surface. [H, W] bool.
        K: intrinsics. [3, 3].
        config: the stage config (sigma, normal_sigma).
        fast: use the numba normals (False: the numpy reference).

    Returns:
        ``(lab, points, normals)``: Lab / 100 of the pre-blurred render [H, W, 3] f32, camera-frame points
        [H, W, 3] f64, unit normals from the smoothed points [H, W, 3] f64 (0 where undefined).
    """
    height, width = depth.shape
    res = np.sqrt(height * width / REFERENCE_PIXELS)
    image = rgb.astype(np.float32) / 255.0
    if config.sigma > 0:
        image = cv2.GaussianBlur(image, (0, 0), config.sigma * res)
    lab = cv2.cvtColor(image, cv2.COLOR_RGB2Lab) / 100.0
    points = backproject(depth, K)
    smooth_points = points
    if config.normal_sigma > 0:
        # Bilateral smoothing of log depth: noise is averaged within a surface, but neighbours across an occlusion
        # (relative depth gap >> normal_depth_tolerance) or the background do not mix in, so pixels next to a
        # depth edge keep their own surface's normal and the point-to-plane term still sees the edge.
        background = np.float32(50.0)
        log_depth = np.where(valid, np.log(np.where(valid, depth, 1.0)), background).astype(np.float32)
        smooth_log = cv2.bilateralFilter(log_depth, -1, config.normal_depth_tolerance, config.normal_sigma * res)
        smooth_points = backproject(np.where(valid, np.exp(smooth_log.astype(np.float64)), 0.0), K)
    normals = depth_normals_fast(smooth_points, valid) if fast else depth_normals(smooth_points, valid)
    return np.ascontiguousarray(lab), points, normals


def edge_weights_reference(
    lab: np.ndarray, points: np.ndarray, normals: np.ndarray, valid: np.ndarray, config: SegmentConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Numpy reference of the edge weights (unsorted; see :func:`graph_edges` for the formula).

    Returns:
        ``(edge_a, edge_b, edge_w, barrier)``: flat pixel indices [E] int64, weights [E] float64 and whether the
        edge crosses a depth break [E] bool.
    """
    height, width = valid.shape
    flat_index = np.arange(height * width, dtype=np.int64).reshape(height, width)
    d = points[..., 2]
    edges_a, edges_b, edges_w, edges_barrier = [], [], [], []
    for dv, du in _NEIGHBOUR_OFFSETS:
        rows_a, rows_b = slice(0, height - dv), slice(dv, height)
        cols_a, cols_b = slice(max(0, -du), width - max(0, du)), slice(max(0, du), width + min(0, du))
        both = valid[rows_a, cols_a] & valid[rows_b, cols_b]
        colour = np.linalg.norm(lab[rows_a, cols_a].astype(np.float64) - lab[rows_b, cols_b], axis=-1)
        da, db = d[rows_a, cols_a], d[rows_b, cols_b]
        near = np.maximum(np.minimum(da, db), 1e-12)
        relative = np.abs(da - db) / near
        na, nb = normals[rows_a, cols_a], normals[rows_b, cols_b]
        delta = points[rows_b, cols_b] - points[rows_a, cols_a]
        plane = 0.5 * (np.abs(np.sum(na * delta, axis=-1)) + np.abs(np.sum(nb * delta, axis=-1))) / near
        has_normals = (np.sum(na * na, axis=-1) > 0) & (np.sum(nb * nb, axis=-1) > 0)
        geometry = np.where(has_normals, np.minimum(relative, plane), relative)
        normal_change = np.where(has_normals, 1.0 - np.sum(na * nb, axis=-1), 0.0)
        weight = (
            config.colour_weight * colour
            + config.depth_weight * np.minimum(geometry, 1.0)
            + config.normal_weight * np.clip(normal_change, 0.0, 2.0)
        )
        barrier = geometry > (np.inf if config.depth_break is None else config.depth_break)
        edges_a.append(flat_index[rows_a, cols_a][both])
        edges_b.append(flat_index[rows_b, cols_b][both])
        edges_w.append(weight[both])
        edges_barrier.append(barrier[both])
    return np.concatenate(edges_a), np.concatenate(edges_b), np.concatenate(edges_w), np.concatenate(edges_barrier)


@njit(cache=True)
def _edge_kernel(
    lab, points, normals, valid, colour_weight, depth_weight, normal_weight, depth_break,
    out_a, out_b, out_w, out_barrier,
):
    """Fast path of :func:`edge_weights_reference` (same formula, edges in pixel order); returns the edge count."""
    height, width = valid.shape
    n = 0
    for r in range(height):
        for c in range(width):
            if not valid[r, c]:
                continue
            na0, na1, na2 = normals[r, c, 0], normals[r, c, 1], normals[r, c, 2]
            for o in range(4):
                if o == 0:
                    r2, c2 = r, c + 1
                elif o == 1:
                    r2, c2 = r + 1, c
                elif o == 2:
                    r2, c2 = r + 1, c + 1
                else:
                    r2, c2 = r + 1, c - 1
                if r2 >= height or c2 < 0 or c2 >= width or not valid[r2, c2]:
                    continue
                l0 = np.float64(lab[r, c, 0]) - lab[r2, c2, 0]
                l1 = np.float64(lab[r, c, 1]) - lab[r2, c2, 1]
                l2 = np.float64(lab[r, c, 2]) - lab[r2, c2, 2]
                colour = np.sqrt(l0 * l0 + l1 * l1 + l2 * l2)
                da = points[r, c, 2]
                db = points[r2, c2, 2]
                near = max(min(da, db), 1e-12)
                relative = abs(da - db) / near
                nb0, nb1, nb2 = normals[r2, c2, 0], normals[r2, c2, 1], normals[r2, c2, 2]
                has_normals = (na0 * na0 + na1 * na1 + na2 * na2 > 0) and (nb0 * nb0 + nb1 * nb1 + nb2 * nb2 > 0)
                if has_normals:
                    e0 = points[r2, c2, 0] - points[r, c, 0]
                    e1 = points[r2, c2, 1] - points[r, c, 1]
                    e2 = db - da
                    plane = 0.5 * (abs(na0 * e0 + na1 * e1 + na2 * e2) + abs(nb0 * e0 + nb1 * e1 + nb2 * e2)) / near
                    geometry = min(relative, plane)
                    normal_change = min(max(1.0 - (na0 * nb0 + na1 * nb1 + na2 * nb2), 0.0), 2.0)
                else:
                    geometry = relative
                    normal_change = 0.0
                out_barrier[n] = geometry > depth_break
                out_a[n] = r * width + c
                out_b[n] = r2 * width + c2
                out_w[n] = colour_weight * colour + depth_weight * min(geometry, 1.0) + normal_weight * normal_change
                n += 1
    return n


@njit(cache=True)
def _bucket_order(weights, resolution):
    """Stable counting sort of weights quantised to uint16 buckets; returns the visiting order. [E] int64."""
    n_buckets = 65536
    keys = np.empty(weights.shape[0], np.int64)
    counts = np.zeros(n_buckets + 1, np.int64)
    for e in range(weights.shape[0]):
        key = int(weights[e] * resolution)
        key = min(max(key, 0), n_buckets - 1)
        keys[e] = key
        counts[key + 1] += 1
    for b in range(n_buckets):
        counts[b + 1] += counts[b]
    order = np.empty(weights.shape[0], np.int64)
    for e in range(weights.shape[0]):
        order[counts[keys[e]]] = e
        counts[keys[e]] += 1
    return order


def graph_edges(
    rgb: np.ndarray, depth: np.ndarray, valid: np.ndarray, K: np.ndarray, config: SegmentConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Weighted 8-neighbour edges between surface pixels, sorted by weight.

    weight = colour_weight * |Lab_i - Lab_j| / 100 + depth_weight * min(geometry, 1) + normal_weight * (1 - n_i.n_j)
    where geometry = min(relative depth difference, mean point-to-plane distance / depth). Edges with geometry >
    depth_break are flagged as barriers: pixels never merge across them, and region boundaries made mostly of
    them never merge either.

    Args:
        rgb: render. [H, W, 3] uint8.
        depth: camera z. [H, W].
        valid: pixels with a surface. [H, W] bool.
        K: intrinsics. [3, 3].
        config: the stage config.

    Returns:
        ``(edge_a, edge_b, edge_w, barrier)``: flat pixel indices [E] int64, weights [E] float32 ascending up to
        the bucket resolution (1/8192), barrier flags [E] bool.
    """
    lab, points, normals = edge_features(rgb, depth, valid, K, config)
    capacity = 4 * valid.size
    out_a = np.empty(capacity, np.int64)
    out_b = np.empty(capacity, np.int64)
    out_w = np.empty(capacity, np.float32)
    out_barrier = np.empty(capacity, np.bool_)
    depth_break = np.inf if config.depth_break is None else float(config.depth_break)
    n = _edge_kernel(
        lab, points, normals, np.ascontiguousarray(valid), float(config.colour_weight), float(config.depth_weight),
        float(config.normal_weight), depth_break, out_a, out_b, out_w, out_barrier,
    )  # fmt: skip
    order = _bucket_order(out_w[:n], _SORT_RESOLUTION)
    return out_a[:n][order], out_b[:n][order], out_w[:n][order], out_barrier[:n][order]


def valid_pixels(depth: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Pixels with a rendered surface: alpha >= 0.5 and finite depth > 0. [H, W] bool."""
    return (alpha >= 0.5) & np.isfinite(depth) & (depth > 0)


def min_area_pixels(config: SegmentConfig, height: int, width: int) -> int:
    """Smallest mask area in pixels at this resolution (at least 1)."""
    return max(1, int(round(config.min_area_fraction * height * width)))


def region_boundaries(
    labels: np.ndarray,
    edge_a: np.ndarray,
    edge_b: np.ndarray,
    edge_w: np.ndarray,
    barrier: np.ndarray,
    max_barrier_share: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Region adjacency graph of a partition, weighted by the mean pixel-edge weight along each boundary.

    Args:
        labels: region id per pixel (-1 none). [N] int32, ids 0..n-1.
        edge_a: first pixel of each edge. [E] int64.
        edge_b: second pixel of each edge. [E] int64.
        edge_w: edge weights. [E] float.
        barrier: depth-break flags. [E] bool.
        max_barrier_share: boundaries with a larger share of depth-break edges are left out (never merged).

    Returns:
        ``(region_a, region_b, mean_weight)`` of the mergeable boundaries, ascending by weight. [B] each.
    """
    n_regions = int(labels.max()) + 1 if labels.size and labels.max() >= 0 else 0
    la, lb = labels[edge_a], labels[edge_b]
    crossing = la != lb
    lo = np.minimum(la[crossing], lb[crossing]).astype(np.int64)
    hi = np.maximum(la[crossing], lb[crossing]).astype(np.int64)
    pairs, pair_of_edge = np.unique(lo * max(n_regions, 1) + hi, return_inverse=True)
    counts = np.bincount(pair_of_edge, minlength=len(pairs)).astype(np.float64)
    means = np.bincount(pair_of_edge, weights=edge_w[crossing].astype(np.float64), minlength=len(pairs))
    means = means / np.maximum(counts, 1.0)
    barrier_share = np.bincount(pair_of_edge, weights=barrier[crossing], minlength=len(pairs))
    barrier_share = barrier_share / np.maximum(counts, 1.0)
    mergeable = barrier_share <= max_barrier_share
    order = np.flatnonzero(mergeable)[np.argsort(means[mergeable], kind="stable")]
    return pairs[order] // max(n_regions, 1), pairs[order] % max(n_regions, 1), means[order]


@njit(cache=True)
def _merge_regions_pass(parent, size, region_a, region_b, weight, k):
    """Region-level merge over boundaries sorted by mean weight: merge when w <= k / max(|A|, |B|)."""
    for e in range(weight.shape[0]):
        a = _find(parent, region_a[e])
        b = _find(parent, region_b[e])
        if a == b:
            continue
        if weight[e] * max(size[a], size[b]) <= k:
            if size[a] < size[b]:
                a, b = b, a
            parent[b] = a
            size[a] += size[b]


def merge_regions_reference(
    labels: np.ndarray, region_a: np.ndarray, region_b: np.ndarray, weight: np.ndarray, k: float
) -> np.ndarray:
    """Pure-Python reference of the region merge in :func:`merge_regions` (same order, same rule)."""
    n_regions = int(labels.max()) + 1 if labels.size and labels.max() >= 0 else 0
    parent = list(range(n_regions))
    size = np.bincount(labels[labels >= 0], minlength=n_regions).tolist()
    for a0, b0, w in zip(region_a.tolist(), region_b.tolist(), weight.tolist()):
        a, b = _find_reference(parent, a0), _find_reference(parent, b0)
        if a != b and w * max(size[a], size[b]) <= k:
            if size[a] < size[b]:
                a, b = b, a
            parent[b] = a
            size[a] += size[b]
    roots = np.array([_find_reference(parent, r) for r in range(n_regions)], np.int64)
    return np.where(labels >= 0, roots[np.maximum(labels, 0)], -1)


def merge_regions(
    labels: np.ndarray,
    edge_a: np.ndarray,
    edge_b: np.ndarray,
    edge_w: np.ndarray,
    barrier: np.ndarray,
    k: float,
    max_barrier_share: float = 0.5,
) -> np.ndarray:
    """One coarser level: merges adjacent regions of a partition whose boundary is weak for their size.

    Boundaries are weighted with the MEAN weight of the pixel edges along them (robust where a boundary has a few
    weak pixels, unlike the pixel level's minimum) and visited in ascending order; two regions merge when
    ``mean <= k / max(|A|, |B|)``, Felzenszwalb's threshold tau = k/|C| on both sides. Unlike the pixel level,
    no internal-difference term is added: raising a region's Int with every boundary it absorbs let merges chain
    (wall -> strip -> floor) and cost about 0.1-0.2 of area-weighted purity at the coarse levels on real S3DIS
    renders. Boundaries made mostly of depth-break edges never merge.

    Args:
        labels: region id per pixel (-1 none). [N] int32, ids 0..n-1.
        edge_a: first pixel of each edge. [E] int64.
        edge_b: second pixel of each edge. [E] int64.
        edge_w: edge weights. [E] float.
        barrier: depth-break flags. [E] bool.
        k: Felzenszwalb k in pixels.
        max_barrier_share: boundaries with a larger share of depth-break edges are never merged.

    Returns:
        Labels of the coarser partition (every new region a union of old ones), compact ids. [N] int32.
    """
    n_regions = int(labels.max()) + 1 if labels.size and labels.max() >= 0 else 0
    if n_regions == 0:
        return labels
    region_a, region_b, weight = region_boundaries(labels, edge_a, edge_b, edge_w, barrier, max_barrier_share)
    parent = np.arange(n_regions, dtype=np.int64)
    size = np.bincount(labels[labels >= 0], minlength=n_regions).astype(np.int64)
    _merge_regions_pass(parent, size, region_a, region_b, weight, float(k))
    roots = np.empty(n_regions, np.int64)
    _all_roots(parent, roots)
    new_of_old = _compact_labels(roots, np.ones(n_regions, np.bool_))
    return np.where(labels >= 0, new_of_old[np.maximum(labels, 0)], -1).astype(np.int32)


def graph_partitions(
    rgb: np.ndarray, depth: np.ndarray, alpha: np.ndarray, K: np.ndarray, config: SegmentConfig
) -> list[np.ndarray]:
    """Nested partitions of one render, finest first (region ids compact per level, -1 = no surface).

    Level 0 is Felzenszwalb's pixel graph segmentation with ``levels[0]`` (no merging across depth breaks,
    regions under the minimum area merged into a neighbour); each further level merges the previous level's
    regions with :func:`merge_regions` and ``levels[i]``.

    Args:
        rgb: render. [H, W, 3] uint8.
        depth: camera z (0 = none). [H, W].
        alpha: accumulated opacity. [H, W].
        K: intrinsics. [3, 3].
        config: the stage config.

    Returns:
        One label image per level. list of [H, W] int32.
    """
    height, width = depth.shape
    valid = valid_pixels(depth, alpha)
    edge_a, edge_b, edge_w, barrier = graph_edges(rgb, depth, valid, K, config)
    ks = [k * height * width / REFERENCE_PIXELS for k in config.levels]
    open_edges = ~barrier
    roots = felzenszwalb_levels(
        height * width, edge_a[open_edges], edge_b[open_edges], edge_w[open_edges], ks[:1],
        min_area_pixels(config, height, width),
    )[0]  # fmt: skip
    labels = _compact_labels(roots, valid.ravel())
    partitions = [labels]
    # Only edges between two regions matter for coarser levels.
    crossing = labels[edge_a] != labels[edge_b]
    edge_a, edge_b, edge_w, barrier = edge_a[crossing], edge_b[crossing], edge_w[crossing], barrier[crossing]
    for k in ks[1:]:
        labels = merge_regions(labels, edge_a, edge_b, edge_w, barrier, k)
        partitions.append(labels)
    return [p.reshape(height, width) for p in partitions]


def graph_view_masks(
    rgb: np.ndarray,
    depth: np.ndarray,
    alpha: np.ndarray,
    K: np.ndarray,
    world_to_camera: np.ndarray,
    config: SegmentConfig,
) -> ViewMasks:
    """Multi-granularity masks of one render with the graph masker.

    Args:
        rgb: render. [H, W, 3] uint8.
        depth: camera z (0 = none). [H, W].
        alpha: accumulated opacity. [H, W].
        K: intrinsics. [3, 3].
        world_to_camera: camera pose. [4, 4].
        config: the stage config.

    Returns:
        The view's masks (laminar across levels), their levels and 3D scales.
    """
    height, width = depth.shape
    partitions = graph_partitions(rgb, depth, alpha, K, config)
    world = camera_to_world(backproject(depth, K), world_to_camera)
    min_area = min_area_pixels(config, height, width)
    masks, levels, scales = [], [], []
    dropped = 0
    previous_area_at_pixel = None
    for level, labels in enumerate(partitions):
        n_regions = int(labels.max()) + 1 if labels.size and labels.max() >= 0 else 0
        flat = labels.ravel()
        inside = flat >= 0
        areas = np.bincount(flat[inside], minlength=n_regions)
        region_scales = partition_scales_fast(labels, n_regions, depth, world)
        area_at_pixel = np.zeros(flat.size, np.int64)
        area_at_pixel[inside] = areas[flat[inside]]
        # A region whose area equals that of the finer region at one of its pixels is that region (nesting).
        representative = np.full(n_regions, -1, np.int64)
        representative[flat[inside]] = np.flatnonzero(inside)
        for region in range(n_regions):
            if areas[region] < min_area:
                continue
            if (
                previous_area_at_pixel is not None
                and not config.keep_duplicates
                and previous_area_at_pixel[representative[region]] == areas[region]
            ):
                continue
            if not np.isfinite(region_scales[region]):
                dropped += 1
                continue
            masks.append(labels == region)
            levels.append(level)
            scales.append(region_scales[region])
        previous_area_at_pixel = area_at_pixel
    return ViewMasks(
        masks=np.array(masks, bool).reshape(len(masks), height, width),
        levels=np.asarray(levels, np.int16),
        scales=np.asarray(scales, np.float32),
        dropped_no_depth=dropped,
    )


# ----------------------------------------------------------------------------------------------------------------
# SAM masker
# ----------------------------------------------------------------------------------------------------------------


class MaskGenerator(Protocol):
    """What the SAM adapter needs: SamAutomaticMaskGenerator's ``generate`` (RGB uint8 HxWx3 -> mask records)."""

    def generate(self, image: np.ndarray) -> list[dict[str, Any]]: ...


def make_sam_generator(config: SegmentConfig) -> MaskGenerator:
    """Builds segment_anything's automatic mask generator with the configured (SAGA) settings.

    Raises:
        ConfigError: segment_anything is not installed, no checkpoint is configured, or the model type is unknown.
        InputError: the configured checkpoint file does not exist or cannot be loaded.
    """
    try:
        # segment_anything first: without it, fail before paying for the torch import.
        from segment_anything import SamAutomaticMaskGenerator, sam_model_registry
        import torch
    except ImportError as exc:
        raise ConfigError(
            f"segment.masker is 'sam' but segment_anything cannot be imported ({exc}); {SAM_INSTALL_HINT}"
        ) from exc
    if config.sam_checkpoint is None:
        raise ConfigError(f"segment.masker is 'sam' but segment.sam_checkpoint is not set; {SAM_INSTALL_HINT}")
    checkpoint = Path(config.sam_checkpoint)
    if not checkpoint.is_file():
        raise InputError(f"{checkpoint}: SAM checkpoint (segment.sam_checkpoint) not found; {SAM_INSTALL_HINT}")
    if config.sam_model_type not in sam_model_registry:
        raise ConfigError(
            f"segment.sam_model_type {config.sam_model_type!r} unknown; one of {sorted(sam_model_registry)}"
        )
    device = config.sam_device
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        model = sam_model_registry[config.sam_model_type](checkpoint=str(checkpoint))
    except (RuntimeError, KeyError, OSError) as exc:
        raise InputError(
            f"{checkpoint}: cannot load as a SAM {config.sam_model_type} checkpoint "
            f"(segment.sam_checkpoint / segment.sam_model_type): {exc}"
        ) from exc
    model.to(device=device)
    log.info("SAM %s from %s on %s", config.sam_model_type, checkpoint, device)
    return SamAutomaticMaskGenerator(
        model,
        points_per_side=config.sam_points_per_side,
        pred_iou_thresh=config.sam_pred_iou_thresh,
        box_nms_thresh=config.sam_box_nms_thresh,
        stability_score_thresh=config.sam_stability_score_thresh,
        min_mask_region_area=config.sam_min_mask_region_area,
    )


def sam_view_masks(
    generator: MaskGenerator,
    rgb: np.ndarray,
    depth: np.ndarray,
    alpha: np.ndarray,
    K: np.ndarray,
    world_to_camera: np.ndarray,
    config: SegmentConfig,
) -> ViewMasks:
    """Converts SAM's automatic masks of one render into this stage's masks.

    Each record's ``segmentation`` (bool HxW) is restricted to pixels with a surface (a render's background
    belongs to no mask); masks then smaller than the minimum area are dropped, and masks without valid depth
    after erosion are dropped and counted. All masks get level -1 (unknown granularity; the 3D scale carries it).

    Args:
        generator: object with ``generate(image)`` taking an RGB uint8 HxWx3 image (SamAutomaticMaskGenerator).
        rgb: render, RGB order as stored in renders.h5. [H, W, 3] uint8.
        depth: camera z. [H, W].
        alpha: accumulated opacity. [H, W].
        K: intrinsics. [3, 3].
        world_to_camera: camera pose. [4, 4].
        config: the stage config.

    Returns:
        The view's masks, largest first.
    """
    height, width = depth.shape
    valid = valid_pixels(depth, alpha)
    records = generator.generate(np.ascontiguousarray(rgb, dtype=np.uint8))
    min_area = min_area_pixels(config, height, width)
    kept: list[tuple[int, np.ndarray, float]] = []
    dropped = 0
    for record in records:
        segmentation = np.asarray(record["segmentation"], dtype=bool)
        if segmentation.shape != (height, width):
            raise InputError(
                f"SAM returned a mask of shape {segmentation.shape} for a {height}x{width} render "
                "(only dense boolean 'segmentation' records are supported: output_mode='binary_mask')"
            )
        mask = segmentation & valid
        area = int(mask.sum())
        if area < min_area:
            continue
        scale = mask_scale(mask, depth, K, world_to_camera)
        if scale is None:
            dropped += 1
            continue
        kept.append((area, mask, scale))
    kept.sort(key=lambda item: -item[0])
    return ViewMasks(
        masks=np.array([m for _, m, _ in kept], bool).reshape(len(kept), height, width),
        levels=np.full(len(kept), UNKNOWN_LEVEL, np.int16),
        scales=np.array([s for _, _, s in kept], np.float32),
        dropped_no_depth=dropped,
    )


# ----------------------------------------------------------------------------------------------------------------
# Reading masks.h5
# ----------------------------------------------------------------------------------------------------------------


class MaskFile:
    """Lazy reader of masks.h5: one view's masks at a time, never the whole file as dense arrays.

    Use as a context manager::

        with MaskFile("p0/masks.h5") as masks:
            for v in range(masks.n_views):
                dense, scales, levels = masks.view(v)
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._context = open_h5(self.path, "segment")
        self._file = self._context.__enter__()
        try:
            self.height = int(self._file.attrs["height"])
            self.width = int(self._file.attrs["width"])
            self.n_views = int(self._file.attrs["n_views"])
            masker = self._file.attrs.get("masker", "")
            self.masker = masker.decode() if isinstance(masker, bytes) else str(masker)
            self.dropped_no_depth = int(self._file.attrs.get("dropped_no_depth", 0))
            self.views = self._file["view"][()]
            self.levels = self._file["level"][()]
            self.scales = self._file["scale"][()]
            self.areas = self._file["area"][()]
            self.offsets = self._file["offsets"][()]
        except KeyError as exc:
            self.close()
            from pointgs_stages.errors import ArtifactError

            raise ArtifactError(f"{self.path}: missing {exc} (not a masks.h5 of this schema?)") from exc
        # Masks are written in view order, so each view is one contiguous range.
        self._starts = np.searchsorted(self.views, np.arange(self.n_views + 1), side="left")

    def close(self) -> None:
        """Closes the file."""
        if self._context is not None:
            self._context.__exit__(None, None, None)
            self._context = None

    def __enter__(self) -> "MaskFile":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def view_range(self, view: int) -> tuple[int, int]:
        """Index range ``[start, stop)`` of the masks of ``view``."""
        if not 0 <= view < self.n_views:
            raise IndexError(f"{self.path}: view {view} out of range (n_views={self.n_views})")
        return int(self._starts[view]), int(self._starts[view + 1])

    def view(self, view: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Dense masks of one view: ``(masks [m,H,W] bool, scales [m] f32, levels [m] i16)``."""
        start, stop = self.view_range(view)
        masks = np.zeros((stop - start, self.height, self.width), bool)
        if stop > start:
            runs = self._file["runs"][self.offsets[start] : self.offsets[stop]]
            base = self.offsets[start]
            for j, i in enumerate(range(start, stop)):
                own = runs[self.offsets[i] - base : self.offsets[i + 1] - base]
                masks[j] = rle_decode(own, self.height, self.width)
        return masks, self.scales[start:stop], self.levels[start:stop]


def load_view_masks(masks_h5: str | os.PathLike, view: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One view's masks from masks.h5, read lazily (only that view's runs are read).

    Args:
        masks_h5: the segment stage's output.
        view: view index (as in renders.h5).

    Returns:
        ``(masks, scales, levels)``: [m, H, W] bool, [m] float32 3D scales, [m] int16 levels (0 = finest,
        -1 = unknown).
    """
    with MaskFile(masks_h5) as masks:
        return masks.view(view)


# ----------------------------------------------------------------------------------------------------------------
# Stage
# ----------------------------------------------------------------------------------------------------------------


@dataclass
class RenderInfo:
    """What the stage needs of renders.h5 besides the per-view images."""

    path: Path
    K: np.ndarray
    world_to_camera: np.ndarray
    n_views: int
    height: int
    width: int


def read_render_info(path: Path) -> RenderInfo:
    """Reads and checks the cameras and image shapes of renders.h5 or views.h5 (images stay on disk).

    The projected point images of views.h5 (stage ``project``) are accepted too, for the ablation that segments
    them without any 3D-GS: they have no ``alpha``, a pixel is surface where its depth is > 0.

    Raises:
        InputError: datasets missing or of inconsistent shapes (e.g. render and camera counts differ).
    """
    with open_h5(path, IMAGE_STAGES) as f:
        needed = ("K", "world_to_camera", "rgb", "depth") + (("alpha",) if _stage_of(f) == "render" else ())
        for name in needed:
            if name not in f:
                raise InputError(f"{path}: dataset {name!r} missing (expected the {_stage_of(f)} stage's layout)")
        K = f["K"][()].astype(np.float64)
        world_to_camera = f["world_to_camera"][()].astype(np.float64)
        rgb_shape, depth_shape = f["rgb"].shape, f["depth"].shape
        alpha_shape = f["alpha"].shape if "alpha" in f else depth_shape
        attr_w, attr_h = f.attrs.get("width"), f.attrs.get("height")
    if K.shape != (3, 3):
        raise InputError(f"{path}: K has shape {K.shape}, expected (3, 3)")
    if len(rgb_shape) != 4 or rgb_shape[3] != 3:
        raise InputError(f"{path}: rgb has shape {rgb_shape}, expected [V, H, W, 3]")
    n_views, height, width = rgb_shape[:3]
    if world_to_camera.ndim != 3 or world_to_camera.shape[1:] != (4, 4):
        raise InputError(f"{path}: world_to_camera has shape {world_to_camera.shape}, expected [V, 4, 4]")
    if world_to_camera.shape[0] != n_views:
        raise InputError(
            f"{path}: {world_to_camera.shape[0]} cameras in world_to_camera but {n_views} rendered views in rgb"
        )
    for name, shape in (("depth", depth_shape), ("alpha", alpha_shape)):
        if tuple(shape) != (n_views, height, width):
            raise InputError(f"{path}: {name} has shape {tuple(shape)}, rgb has {n_views} views of {height}x{width}")
    if attr_w is not None and attr_h is not None and (int(attr_w), int(attr_h)) != (width, height):
        raise InputError(f"{path}: attrs width/height {attr_w}x{attr_h} differ from the images' {width}x{height}")
    return RenderInfo(path, K, world_to_camera, n_views, height, width)


def selected_views(n_views: int, max_views: int | None) -> np.ndarray:
    """Views to segment: all, or ``max_views`` evenly spaced. [n] int64."""
    if max_views is None or max_views >= n_views:
        return np.arange(n_views)
    return np.unique(np.round(np.linspace(0, n_views - 1, max_views)).astype(np.int64))


#: Stages whose images the segment stage reads: dense 3D-GS renders, or the projected point images (ablation).
IMAGE_STAGES = ("render", "project")


def _stage_of(f: Any) -> str:
    stage = f.attrs.get("stage", "")
    return stage.decode() if isinstance(stage, bytes) else str(stage)


def _read_view(path: Path, view: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    with open_h5(path, IMAGE_STAGES) as f:
        depth = f["depth"][view]
        # views.h5 has no alpha: a projected point covers its pixel fully, background has depth 0
        alpha = f["alpha"][view] if "alpha" in f else (depth > 0).astype(np.float32)
        return f["rgb"][view], depth, alpha


@dataclass
class _EncodedView:
    view: int
    runs: list[np.ndarray]
    levels: np.ndarray
    areas: np.ndarray
    scales: np.ndarray
    dropped_no_depth: int
    seconds: float


def _encode(view: int, masks: ViewMasks, seconds: float) -> _EncodedView:
    return _EncodedView(
        view=view,
        runs=[rle_encode(m) for m in masks.masks],
        levels=masks.levels,
        areas=masks.areas,
        scales=masks.scales,
        dropped_no_depth=masks.dropped_no_depth,
        seconds=seconds,
    )


# Worker state of the multiprocessing pool (set once per worker by _init_worker).
_WORKER: dict[str, Any] = {}


def _init_worker(info: RenderInfo, config: SegmentConfig) -> None:
    _WORKER["info"] = info
    _WORKER["config"] = config


def _graph_worker(view: int) -> _EncodedView:
    info: RenderInfo = _WORKER["info"]
    start = time.perf_counter()
    rgb, depth, alpha = _read_view(info.path, view)
    masks = graph_view_masks(rgb, depth, alpha, info.K, info.world_to_camera[view], _WORKER["config"])
    return _encode(view, masks, time.perf_counter() - start)


def _warm_up_numba() -> None:
    """Compiles (or loads from the cache) every numba kernel once, before worker processes fork."""
    size = 16
    depth = np.full((size, size), 2.0, np.float32)
    depth[4:10, 4:10] = 1.0
    rgb = np.zeros((size, size, 3), np.uint8)
    rgb[:, : size // 2] = 200
    K = np.array([[20.0, 0, size / 2], [0, 20.0, size / 2], [0, 0, 1]])
    graph_view_masks(rgb, depth, np.ones_like(depth), K, np.eye(4), SegmentConfig(min_area_fraction=0.0))


def level_description(config: SegmentConfig) -> list[dict[str, Any]]:
    """The ``levels`` attribute of masks.h5: what each level value means for this masker."""
    if config.masker == "sam":
        return [{"level": UNKNOWN_LEVEL, "meaning": "SAM automatic mask, granularity unknown (use scale)"}]
    return [
        {"level": i, "felzenszwalb_k_at_256x256": k, "meaning": "graph partition, nested in coarser levels"}
        for i, k in enumerate(config.levels)
    ]


def write_contact_sheet(
    path: Path, renders: Path, results: list[_EncodedView], info: RenderInfo, config: SegmentConfig
) -> None:
    """Writes a PNG: one row per shown view, columns = the render and its masks per level (boundaries in white).

    A graph level's tile shows that level's partition: its own masks plus the finer masks that did not grow
    (stored once, at their finest level); ``n`` counts the masks stored at that level, ``of`` the tile's regions.
    SAM masks (level -1) are drawn largest first, so small masks stay visible on top of large ones.
    """
    shown = [r for r in results][:: max(1, len(results) // max(1, config.contact_sheet_views))]
    shown = shown[: config.contact_sheet_views]
    level_values = sorted({int(v) for r in results for v in r.levels}) or (
        [UNKNOWN_LEVEL] if config.masker == "sam" else list(range(len(config.levels)))
    )
    tile_h = min(info.height, 256)
    tile_w = max(1, int(round(info.width * tile_h / info.height)))
    rng = np.random.default_rng(0)
    rows = []
    for result in shown:
        rgb, _, _ = _read_view(renders, result.view)
        base = rgb.astype(np.float32)
        dense = [rle_decode(r, info.height, info.width) for r in result.runs]
        colours = rng.uniform(60, 255, (len(dense), 3)).astype(np.float32)
        tiles = [_label_tile(rgb, f"view {result.view}", tile_w, tile_h)]
        for level in level_values:
            overlay = base * 0.45
            boundary = np.zeros((info.height, info.width), bool)
            if level == UNKNOWN_LEVEL:
                chosen = sorted(np.flatnonzero(result.levels == level), key=lambda i: -int(result.areas[i]))
            else:
                # Coarsest first; a finer mask inside an already drawn one belongs to that region at this level.
                candidates = sorted(
                    np.flatnonzero((result.levels <= level) & (result.levels >= 0)),
                    key=lambda i: (-int(result.levels[i]), -int(result.areas[i])),
                )
                covered = np.zeros((info.height, info.width), bool)
                chosen = []
                for i in candidates:
                    if not (dense[i] & covered).any():
                        chosen.append(i)
                        covered |= dense[i]
            for i in chosen:
                mask = dense[i]
                overlay[mask] = 0.45 * base[mask] + 0.55 * colours[i]
                boundary |= mask & ~cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
            overlay[boundary] = 255.0
            label = f"L{level} n={int(np.sum(result.levels == level))} of {len(chosen)}"
            tiles.append(_label_tile(overlay.astype(np.uint8), label, tile_w, tile_h))
        rows.append(np.concatenate(tiles, axis=1))
    if not rows:
        rows = [np.zeros((tile_h, tile_w, 3), np.uint8)]
    sheet = np.concatenate(rows, axis=0)
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    if not ok:  # pragma: no cover - encoding a uint8 image does not fail
        raise RuntimeError("PNG encoding failed")
    with atomic_path(path) as tmp:
        tmp.write_bytes(encoded.tobytes())


def _label_tile(image: np.ndarray, text: str, width: int, height: int) -> np.ndarray:
    if image.shape[:2] != (height, width):
        image = cv2.resize(image, (width, height), interpolation=cv2.INTER_NEAREST)
    tile = np.ascontiguousarray(image).copy()
    cv2.putText(tile, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(tile, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def run(
    config: SegmentConfig,
    threads: int = 1,
    renders: Path | None = None,
    masks: Path | None = None,
    contact_sheet: Path | None = None,
    generator: MaskGenerator | None = None,
) -> None:
    """Segments every render into multi-granularity masks with 3D scales (renders.h5 -> masks.h5 + PNG).

    Args:
        config: the stage config.
        threads: worker processes for the graph masker (views are independent).
        renders: renders.h5 of the render stage, or views.h5 of the project stage (projection-only ablation).
        masks: masks.h5 to write.
        contact_sheet: PNG to write (a few views with mask boundaries per level); None skips it.
        generator: SAM mask generator to use instead of building one from the config (tests inject stubs).
    """
    start = time.perf_counter()
    info = read_render_info(Path(renders))
    views = selected_views(info.n_views, config.max_views)
    log.info(
        "%s: %d views of %dx%d, segmenting %d with masker %s",
        renders, info.n_views, info.width, info.height, len(views), config.masker,
    )  # fmt: skip
    results: list[_EncodedView] = []
    progress = Progress(len(views), "segmented views")
    if config.masker == "sam":
        sam = generator if generator is not None else make_sam_generator(config)
        for done, view in enumerate(views, 1):
            t0 = time.perf_counter()
            rgb, depth, alpha = _read_view(info.path, int(view))
            vm = sam_view_masks(sam, rgb, depth, alpha, info.K, info.world_to_camera[view], config)
            results.append(_encode(int(view), vm, time.perf_counter() - t0))
            progress.update(done)
    else:
        _warm_up_numba()
        workers = max(1, min(int(threads), len(views)))
        if workers == 1:
            _init_worker(info, config)
            for done, view in enumerate(views, 1):
                results.append(_graph_worker(int(view)))
                progress.update(done)
        else:
            context = multiprocessing.get_context("fork" if sys.platform != "win32" else "spawn")
            with context.Pool(workers, initializer=_init_worker, initargs=(info, config)) as pool:
                for done, result in enumerate(pool.imap(_graph_worker, [int(v) for v in views]), 1):
                    results.append(result)
                    progress.update(done)

    n_levels = [UNKNOWN_LEVEL] if config.masker == "sam" else list(range(len(config.levels)))
    for result in results:
        counts = {lv: int(np.sum(result.levels == lv)) for lv in n_levels}
        log.info(
            "view %d: %d masks (per level %s), dropped without depth %d, %.3f s",
            result.view, len(result.runs), counts, result.dropped_no_depth, result.seconds,
        )  # fmt: skip

    all_runs = [r for result in results for r in result.runs]
    offsets = np.zeros(len(all_runs) + 1, np.int64)
    offsets[1:] = np.cumsum([len(r) for r in all_runs])
    runs = np.concatenate(all_runs).astype(np.int32) if all_runs else np.zeros(0, np.int32)
    view_of_mask = np.concatenate([np.full(len(r.runs), r.view, np.int32) for r in results] or [np.zeros(0, np.int32)])
    level = np.concatenate([r.levels for r in results]).astype(np.int16) if results else np.zeros(0, np.int16)
    area = np.concatenate([r.areas for r in results]).astype(np.int32) if results else np.zeros(0, np.int32)
    scale = np.concatenate([r.scales for r in results]).astype(np.float32) if results else np.zeros(0, np.float32)
    dropped = int(sum(r.dropped_no_depth for r in results))
    write_h5(
        masks,
        "segment",
        {"runs": runs, "offsets": offsets, "view": view_of_mask, "level": level, "area": area, "scale": scale},
        params=config_to_dict(config),
        attrs={
            "width": info.width,
            "height": info.height,
            "n_views": info.n_views,
            "segmented_views": [int(v) for v in views],
            "masker": config.masker,
            "source": str(renders),
            "dropped_no_depth": dropped,
            "levels": level_description(config),
        },
    )
    per_level = {lv: int(np.sum(level == lv)) for lv in n_levels}
    seconds = [r.seconds for r in results]
    log.info(
        "wrote %s: %d masks over %d views (per level %s), %d dropped without depth, %.3f s/view, %.1f s total",
        masks, len(all_runs), len(results), per_level, dropped, float(np.mean(seconds)) if seconds else 0.0,
        time.perf_counter() - start,
    )  # fmt: skip
    if contact_sheet is not None:
        write_contact_sheet(Path(contact_sheet), info.path, results, info, config)
        log.info("wrote contact sheet %s", contact_sheet)


def main(argv: list[str] | None = None) -> int:
    """``python -m pointgs_stages.segment --renders R.h5 --masks M.h5 --contact-sheet M.png --config JSON``."""
    return run_stage(
        "segment", run, SegmentConfig, inputs=["renders"], outputs=["masks", "contact_sheet"], argv=argv
    )


if __name__ == "__main__":
    sys.exit(main())

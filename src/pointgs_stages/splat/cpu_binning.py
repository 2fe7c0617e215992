"""Tile binning of the CPU rasteriser (:mod:`pointgs_stages.splat.cpu`): the per-view data every kernel reads.

Each Gaussian is binned to the 16x16 tiles its 3-sigma radius touches (``projection.tile_ranges``' rule, as gsplat);
the Gaussians that touch a tile are sorted by depth (a stable radix sort, ties by id) into the per-tile
front-to-back lists and renumbered grouped by home tile (the tile of their footprint's centre). Per view,
``_Prepared`` holds the lists and packs the Gaussians' parameters into one float64 row each (with the pixel box of
the footprint where alpha can reach 1/255), so a tile's walk reads the rows of the Gaussians centred on it from one
contiguous block. The kernels' per-entry results are summed back per Gaussian here
(``_sum_by_gaussian``), and tiles are dealt to the threads by cost (``_balanced_tile_order``).
"""

from __future__ import annotations

import contextlib
import math

import numba
import numpy as np
import torch
from numba import njit, prange

from pointgs_stages.splat.projection import TILE_SIZE
from pointgs_stages.splat.reference import ALPHA_MIN


# Footprint boxes are widened by this many pixels so float rounding can never cut off a pixel the alpha test keeps.
_FOOTPRINT_MARGIN = 1e-3


@njit(cache=True)
def _stable_argsort(keys):  # pragma: no cover - numba
    """Stable argsort of finite float64 keys: LSD radix sort on their bits, 8 bits per pass.

    The bits of a double, with the sign bit flipped for positive values and all bits flipped for negative ones,
    sort as unsigned integers like the values. A pass whose byte is the same for every key is skipped: depths
    converted from float32 have 29 zero low mantissa bits and share most exponent bits, so a scene's sort costs
    ~4 passes, ~3x faster than a comparison merge sort. The byte histograms are all counted in one pass.
    """
    n = keys.shape[0]
    raw = keys.view(np.uint64)
    sign = np.uint64(1) << np.uint64(63)
    bits = np.empty(n, dtype=np.uint64)
    for i in range(n):
        if keys[i] == 0.0:  # -0.0 ties with 0.0
            bits[i] = sign
        else:
            bits[i] = ~raw[i] if raw[i] & sign else raw[i] | sign
    # the histograms of all 8 bytes in one pass over the keys
    counts = np.zeros((8, 257), dtype=np.int64)
    for i in range(n):
        for byte_index in range(8):
            counts[byte_index, ((bits[i] >> np.uint64(8 * byte_index)) & np.uint64(255)) + 1] += 1
    order = np.arange(n)
    scratch = np.empty(n, dtype=np.int64)
    for byte_index in range(8):
        if counts[byte_index].max() == n:
            continue
        starts = np.cumsum(counts[byte_index])
        shift = np.uint64(8 * byte_index)
        for i in range(n):
            g = order[i]
            byte = (bits[g] >> shift) & np.uint64(255)
            scratch[starts[byte]] = g
            starts[byte] += 1
        order, scratch = scratch, order
    return order


# Columns of the compact per-Gaussian parameter rows the kernels read (one contiguous row per Gaussian, grouped by
# home tile, so that a tile's walk reads most rows from one block instead of scattered over the scene).
_MX, _MY, _CA, _CB, _CC, _OPACITY, _DEPTH, _LEVEL, _ELLIPTIC = range(9)
_N_PARAMS = 9


@njit(parallel=True, cache=True)
def _tile_range_kernel(means2d, radii, width, height):  # pragma: no cover - numba
    """Tiles (x0, x1, y0, y1), half-open, each Gaussian is binned to: ``projection.tile_ranges``' rule (3-sigma
    radius, as gsplat); empty for culled Gaussians. [N, 4] int64."""
    n = means2d.shape[0]
    tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
    tiles_y = (height + TILE_SIZE - 1) // TILE_SIZE
    ranges = np.zeros((n, 4), dtype=np.int64)
    for g in prange(n):
        radius = float(radii[g]) / TILE_SIZE
        cx = float(means2d[g, 0]) / TILE_SIZE
        cy = float(means2d[g, 1]) / TILE_SIZE
        x0 = min(max(np.floor(cx - radius), 0.0), tiles_x)
        x1 = min(max(np.ceil(cx + radius), 0.0), tiles_x)
        y0 = min(max(np.floor(cy - radius), 0.0), tiles_y)
        y1 = min(max(np.ceil(cy + radius), 0.0), tiles_y)
        if radius > 0 and math.isfinite(x0) and math.isfinite(x1) and math.isfinite(y0) and math.isfinite(y1):
            ranges[g, 0], ranges[g, 1], ranges[g, 2], ranges[g, 3] = int(x0), int(x1), int(y0), int(y1)
    return ranges


@njit(parallel=True, cache=True)
def _footprint_kernel(order, means2d, conics, opacities, depths, width, height):  # pragma: no cover - numba
    """The compact parameter rows of the Gaussians ``order`` lists, and the pixel box where alpha >= 1/255 can hold.

    Returns:
        params: mx, my, a, b, c, opacity, depth, level = 2 ln(255 o) (the ellipse q <= level of the box; 0 for
            non-elliptic conics), elliptic (1.0 where the conic is positive definite). [M, 9] float64.
        boxes: Inclusive pixel box (col0, col1, row0, row1); empty (0, -1, 0, -1) where alpha never reaches 1/255,
            the whole image where the conic is not positive definite (the per-pixel test decides). [M, 4] int64.

    The footprint: alpha = min(0.99, o exp(-q/2)) >= 1/255 needs q = d^T Sigma^-1 d <= 2 ln(255 o), an ellipse
    whose bounding box has half-widths sqrt(2 ln(255 o) Sigma_xx) and sqrt(2 ln(255 o) Sigma_yy).
    """
    m = order.shape[0]
    params = np.empty((m, _N_PARAMS))
    boxes = np.empty((m, 4), dtype=np.int64)
    for i in prange(m):
        g = order[i]
        # float64 arithmetic whatever the input dtype
        mx = float(means2d[g, 0])
        my = float(means2d[g, 1])
        a = float(conics[g, 0])
        b = float(conics[g, 1])
        c = float(conics[g, 2])
        opacity = float(opacities[g])
        det = a * c - b * b
        level = 2.0 * math.log(max(opacity, 1e-300) / ALPHA_MIN)
        positive = a > 0 and c > 0 and det > 0 and math.isfinite(det)
        params[i, _MX] = mx
        params[i, _MY] = my
        params[i, _CA] = a
        params[i, _CB] = b
        params[i, _CC] = c
        params[i, _OPACITY] = opacity
        params[i, _DEPTH] = depths[g]
        params[i, _LEVEL] = level if positive else 0.0
        params[i, _ELLIPTIC] = 1.0 if positive else 0.0
        if positive:
            half_x = math.sqrt(max(level, 0.0) * c / det) + _FOOTPRINT_MARGIN
            half_y = math.sqrt(max(level, 0.0) * a / det) + _FOOTPRINT_MARGIN
            # pixel centre col + 0.5 inside [mx - hx, mx + hx]
            col0 = min(max(np.ceil(mx - half_x - 0.5), -1.0), width)
            col1 = min(max(np.floor(mx + half_x - 0.5), -1.0), width)
            row0 = min(max(np.ceil(my - half_y - 0.5), -1.0), height)
            row1 = min(max(np.floor(my + half_y - 0.5), -1.0), height)
        else:
            col0, col1, row0, row1 = 0.0, width - 1.0, 0.0, height - 1.0
        finite = math.isfinite(col0) and math.isfinite(col1) and math.isfinite(row0) and math.isfinite(row1)
        if finite and level >= 0:
            boxes[i, 0], boxes[i, 1], boxes[i, 2], boxes[i, 3] = int(col0), int(col1), int(row0), int(row1)
        else:
            boxes[i, 0], boxes[i, 1], boxes[i, 2], boxes[i, 3] = 0, -1, 0, -1
    return params, boxes


@njit(cache=True)
def _bin_kernel(ranges, depths, tiles_x, tiles_y):  # pragma: no cover - numba
    """The per-tile depth-ordered lists, over the Gaussians that touch a tile, renumbered by home tile.

    A Gaussian's home tile is the middle tile of its range (where its footprint's centre lies). Compact indices
    group the Gaussians by home tile, in depth order within one, so the parameter rows of the Gaussians centred on
    a tile lie side by side: a tile's walk reads most of its rows from one contiguous block instead of one row
    per entry scattered over the whole depth order (a cache miss each); what it saves is in docs/PERFORMANCE.md
    ("Figures behind the code"). The bits are the same: every tile's list is still front to back and every
    Gaussian's slots are still in row-major tile order.

    Returns:
        order: Gaussian id of each compact index. [M] int64.
        offsets: Tile t's list is ``entries[offsets[t]:offsets[t + 1]]``. [T + 1] int64.
        entries: Compact indices, per tile front to back (depth order, ties by id). [E] int64.
        gaussian_offsets: Compact Gaussian i's list entries have the slots ``gaussian_offsets[i]`` to
            ``gaussian_offsets[i + 1] - 1``. [M + 1] int64.
        entry_slots: Each entry's slot: per-entry results written at their slot lie grouped by Gaussian, so
            summing them per Gaussian reads contiguous rows (no races, no scattered reads). [E] int64.
    """
    n = ranges.shape[0]
    n_binned = 0
    for g in range(n):
        if ranges[g, 1] > ranges[g, 0] and ranges[g, 3] > ranges[g, 2]:
            n_binned += 1
    # only Gaussians that touch a tile are sorted (culled ones are often a large share of the scene)
    binned = np.empty(n_binned, dtype=np.int64)
    i = 0
    for g in range(n):
        if ranges[g, 1] > ranges[g, 0] and ranges[g, 3] > ranges[g, 2]:
            binned[i] = g
            i += 1
    keys = np.empty(n_binned)
    for i in range(n_binned):
        keys[i] = depths[binned[i]]
    by_depth = binned[_stable_argsort(keys)]  # stable: ties go by id, as in the reference
    # the tile ranges in depth order, read twice below (gathered once instead of twice at scattered ids)
    sorted_ranges = np.empty((n_binned, 4), dtype=np.int32)
    for i in range(n_binned):
        for c in range(4):
            sorted_ranges[i, c] = ranges[by_depth[i], c]
    # compact index of depth rank i: a stable counting sort of the ranks by home tile
    n_tiles = tiles_x * tiles_y
    home = np.empty(n_binned, dtype=np.int64)
    home_start = np.zeros(n_tiles + 1, dtype=np.int64)
    for i in range(n_binned):
        x0, x1, y0, y1 = sorted_ranges[i, 0], sorted_ranges[i, 1], sorted_ranges[i, 2], sorted_ranges[i, 3]
        home[i] = ((y0 + y1 - 1) // 2) * tiles_x + (x0 + x1 - 1) // 2
        home_start[home[i] + 1] += 1
    home_start = np.cumsum(home_start)
    compact = np.empty(n_binned, dtype=np.int64)
    order = np.empty(n_binned, dtype=np.int64)
    for i in range(n_binned):
        compact[i] = home_start[home[i]]
        home_start[home[i]] += 1
        order[compact[i]] = by_depth[i]
    counts = np.zeros(n_tiles + 1, dtype=np.int64)
    gaussian_offsets = np.zeros(n_binned + 1, dtype=np.int64)
    for i in range(n_binned):
        x0, x1, y0, y1 = sorted_ranges[i, 0], sorted_ranges[i, 1], sorted_ranges[i, 2], sorted_ranges[i, 3]
        for ty in range(y0, y1):
            for tx in range(x0, x1):
                counts[ty * tiles_x + tx + 1] += 1
        gaussian_offsets[compact[i] + 1] = (y1 - y0) * (x1 - x0)
    offsets = np.cumsum(counts)
    gaussian_offsets = np.cumsum(gaussian_offsets)
    cursor = offsets[:-1].copy()
    entries = np.empty(offsets[-1], dtype=np.int64)
    entry_slots = np.empty(offsets[-1], dtype=np.int64)
    # in depth order, so every tile's list is front to back; a Gaussian's slots in row-major tile order
    for i in range(n_binned):
        x0, x1, y0, y1 = sorted_ranges[i, 0], sorted_ranges[i, 1], sorted_ranges[i, 2], sorted_ranges[i, 3]
        c = compact[i]
        j = gaussian_offsets[c]
        for ty in range(y0, y1):
            for tx in range(x0, x1):
                tile = ty * tiles_x + tx
                entries[cursor[tile]] = c
                entry_slots[cursor[tile]] = j
                cursor[tile] += 1
                j += 1
    return order, offsets, entries, gaussian_offsets, entry_slots


@njit(parallel=True, cache=True)
def _sum_by_gaussian(order, gaussian_offsets, slot_values, out):  # pragma: no cover - numba
    """Per-entry rows written at their slots [E, K], summed into ``out[order[i]]`` for each compact Gaussian i
    ([N, K], any float dtype; rows of Gaussians on no tile are left as they are). Sums are float64."""
    for i in prange(order.shape[0]):
        g = order[i]
        for c in range(slot_values.shape[1]):
            total = 0.0
            for j in range(gaussian_offsets[i], gaussian_offsets[i + 1]):
                total += slot_values[j, c]
            out[g, c] = total


@njit(parallel=True, cache=True)
def _gather_rows(values, order):  # pragma: no cover - numba
    """float64 rows ``values[order]`` of any float array. [M, K]."""
    out = np.empty((order.shape[0], values.shape[1]))
    for i in prange(order.shape[0]):
        for c in range(values.shape[1]):
            out[i, c] = values[order[i], c]
    return out


# Below this many tile-list entries the kernels run on one thread: a parallel launch (thread wake-up, cheap on an
# idle machine but slow on an oversubscribed one) costs more than it saves.
PARALLEL_MIN_ENTRIES = 4096


@contextlib.contextmanager
def _threads_for(n_entries):
    """A single thread for small workloads (restored afterwards)."""
    previous = numba.get_num_threads()
    if n_entries < PARALLEL_MIN_ENTRIES:
        numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(previous)


def _balanced_tile_order(offsets: np.ndarray) -> np.ndarray:
    """Tiles permuted so that numba's static split of the prange (one contiguous block per thread) is balanced.

    Tile costs are very uneven (walls vs. empty sky), and numba's dynamic chunking also chunks the array
    allocations inside the loop body, which is far slower; so tiles are dealt round-robin, costliest first, to the
    thread blocks instead (cost ~ list length).
    """
    threads = max(1, numba.get_num_threads())
    by_cost = np.argsort(-np.diff(offsets), kind="stable")
    return np.concatenate([by_cost[t::threads] for t in range(threads)]).astype(np.int64)


def _as_float64(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().to("cpu", torch.float64).numpy())


def _as_numpy(t: torch.Tensor) -> np.ndarray:
    """The tensor's values as a contiguous numpy array in its own dtype (the kernels read any float dtype)."""
    return np.ascontiguousarray(t.detach().cpu().numpy())


class _Prepared:
    """The tile lists and compact float64 parameter rows (grouped by home tile) that every kernel of one view reads.

    Compact indices number the Gaussians that touch a tile, grouped by home tile and in depth order within one
    (``order[i]`` is compact Gaussian i's id); per-Gaussian results go back to ids through ``order`` (see
    ``per_gaussian``).
    """

    def __init__(self, means2d, conics, opacities, depths, radii, width, height):
        self.n = means2d.shape[0]
        self.width, self.height = width, height
        self.tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
        tiles_y = (height + TILE_SIZE - 1) // TILE_SIZE
        means2d_np, depths_np = _as_numpy(means2d), _as_numpy(depths)
        with _threads_for(self.n):
            ranges = _tile_range_kernel(means2d_np, _as_numpy(radii), width, height)
            self.order, self.offsets, self.entries, self.gaussian_offsets, self.entry_slots = _bin_kernel(
                ranges, depths_np, self.tiles_x, tiles_y
            )
            self.params, self.boxes = _footprint_kernel(
                self.order, means2d_np, _as_numpy(conics), _as_numpy(opacities), depths_np, width, height
            )
        self.tile_order = _balanced_tile_order(self.offsets)

    def per_gaussian(self, slot_values: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
        """Per-entry rows at their slots [E, K] summed per Gaussian id, zero for Gaussians on no tile. [N, K] tensor
        of ``dtype``."""
        out = torch.zeros(self.n, slot_values.shape[1], dtype=dtype)
        _sum_by_gaussian(self.order, self.gaussian_offsets, slot_values, out.numpy())
        return out

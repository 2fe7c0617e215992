"""CPU rasteriser: numba forward and hand-written backward kernels, wrapped in a torch.autograd.Function.

Screen-space Gaussians of an indoor room are small (a few pixels), so the kernels are Gaussian-major within each
16x16 tile: the tile's depth-sorted list is walked once and each Gaussian touches only the pixels of its own
footprint (the exact box of the ellipse where alpha can reach 1/255), clipped to the tile, skipping saturated
pixels. A pixel-major loop would instead make every pixel test every Gaussian of its tile, ~60x more work on a
real room. Tiles run in parallel (``prange`` over tiles dealt to the threads by cost, see _balanced_tile_order).

The backward walks the same lists back to front and recovers each contribution's transmittance by division, as
3D-GS does, from the per-pixel final transmittance and index of the last contribution saved by the forward; the
skip/stop rules are re-evaluated with the same float64 arithmetic so both passes see the same contributions.
Gradients are accumulated per list entry (a Gaussian appears once per tile, so tiles never race) and summed per
Gaussian afterwards.

All kernel arithmetic is float64 whatever the input dtype; outputs come back in the dtype of the inputs.
"""

from __future__ import annotations

import contextlib
import math

import numba
import numpy as np
import torch
from numba import njit, prange

from pointgs_stages.splat.projection import TILE_SIZE
from pointgs_stages.splat.reference import ALPHA_MAX, ALPHA_MIN, TRANSMITTANCE_MIN


# Footprint boxes are widened by this many pixels so float rounding can never cut off a pixel the alpha test keeps.
_FOOTPRINT_MARGIN = 1e-3

# LLVM may fuse multiply-adds and turn divisions by a loop invariant into multiplications by its reciprocal in the
# pixel loops (~20% faster); no flag that assumes finite values or reorders sums. Both passes are compiled with the
# same flags, so they take the same skip decisions.
_PIXEL_FASTMATH = {"contract", "arcp"}
# The backward may also reassociate, which vectorises its per-channel loops (the dL/dalpha sum over channels):
# ~1.6x faster at 32 channels. Its skip decisions come from _falloff and _row_span, compiled with the flags above.
_BACKWARD_FASTMATH = {"contract", "arcp", "reassoc"}

# exp(x) = 2^(-n/8) exp(g): a table of 2^(-n/8) and |g| <= ln(2)/16, where a degree-5 polynomial is exact to 1e-11.
_EXP_STEPS = 8
_EXP_STEP = math.log(2.0) / _EXP_STEPS
_EXP_TABLE = np.array([2.0 ** (-n / _EXP_STEPS) for n in range(_EXP_STEPS * 1000)])  # below: exp(x) < 1e-300


@njit(inline="always", cache=True, fastmath=False)
def _exp_nonpositive(x):  # pragma: no cover - numba
    """exp(x) for x <= 0, to 1e-11 relative (tested against math.exp); 0 below -690.

    libm's exp is an opaque call that keeps numba from keeping the pixel loop in registers, and a long Horner
    chain serialises; inlined, this short polynomial makes the compositing loops markedly faster (bench/rasterizer.py).
    """
    y = -x / _EXP_STEP
    if y >= _EXP_STEPS * 1000 - 1:
        return 0.0
    n = int(y + 0.5)
    g = (n - y) * _EXP_STEP
    p = 1.0 + g * (1.0 + g * (1.0 / 2 + g * (1.0 / 6 + g * (1.0 / 24 + g * (1.0 / 120)))))
    return p * _EXP_TABLE[n]


@njit(cache=True)
def _stable_argsort(keys):  # pragma: no cover - numba
    """Stable argsort of finite float64 keys: LSD radix sort on their bits, 8 bits per pass.

    The bits of a double, with the sign bit flipped for positive values and all bits flipped for negative ones,
    sort as unsigned integers like the values. A pass whose byte is the same for every key is skipped: depths
    converted from float32 have 29 zero low mantissa bits and share most exponent bits, so a scene's sort costs
    ~4 passes, ~3x faster than a comparison merge sort.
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
    order = np.arange(n)
    scratch = np.empty(n, dtype=np.int64)
    counts = np.zeros(257, dtype=np.int64)
    for shift in range(0, 64, 8):
        counts[:] = 0
        for i in range(n):
            counts[((bits[i] >> np.uint64(shift)) & np.uint64(255)) + 1] += 1
        if counts.max() == n:
            continue
        for b in range(256):
            counts[b + 1] += counts[b]
        for i in range(n):
            g = order[i]
            byte = (bits[g] >> np.uint64(shift)) & np.uint64(255)
            scratch[counts[byte]] = g
            counts[byte] += 1
        order, scratch = scratch, order
    return order


@njit(cache=True)
def _prepare_kernel(means2d, conics, opacities, depths, radii, width, height):  # pragma: no cover - numba
    """Footprints, tile ranges and the per-tile depth-ordered Gaussian lists in one pass over the Gaussians.

    Returns:
        offsets: Tile t's list is ``entries[offsets[t]:offsets[t + 1]]``. [T + 1] int64.
        entries: Gaussian ids, per tile front to back (ties by id). [E] int64.
        boxes: Inclusive pixel box (col0, col1, row0, row1) where alpha >= 1/255 can hold. [N, 4] int64.
        levels: 2 ln(255 o), the ellipse q <= level of that box (0 for non-elliptic conics). [N] float64.
        elliptic: Whether the conic is positive definite (else the box is the whole image). [N] bool.

    The footprint: alpha = min(0.99, o exp(-q/2)) >= 1/255 needs q = d^T Sigma^-1 d <= 2 ln(255 o), an ellipse
    whose bounding box has half-widths sqrt(2 ln(255 o) Sigma_xx) and sqrt(2 ln(255 o) Sigma_yy). Gaussians that
    can never reach 1/255 get an empty box; conics that are not positive definite get the whole image (the
    per-pixel test decides). The tile ranges are ``projection.tile_ranges``' rule (3-sigma radius, as gsplat).
    """
    n = means2d.shape[0]
    tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
    tiles_y = (height + TILE_SIZE - 1) // TILE_SIZE
    boxes = np.empty((n, 4), dtype=np.int64)
    levels = np.zeros(n)
    elliptic = np.zeros(n, dtype=np.bool_)
    ranges = np.zeros((n, 4), dtype=np.int64)
    counts = np.zeros(tiles_x * tiles_y + 1, dtype=np.int64)
    n_binned = 0
    for g in range(n):
        a = conics[g, 0]
        b = conics[g, 1]
        c = conics[g, 2]
        det = a * c - b * b
        level = 2.0 * math.log(max(opacities[g], 1e-300) / ALPHA_MIN)
        positive = a > 0 and c > 0 and det > 0 and math.isfinite(det)
        if positive:
            half_x = math.sqrt(max(level, 0.0) * c / det) + _FOOTPRINT_MARGIN
            half_y = math.sqrt(max(level, 0.0) * a / det) + _FOOTPRINT_MARGIN
            # pixel centre col + 0.5 inside [mx - hx, mx + hx]
            col0 = min(max(np.ceil(means2d[g, 0] - half_x - 0.5), -1.0), width)
            col1 = min(max(np.floor(means2d[g, 0] + half_x - 0.5), -1.0), width)
            row0 = min(max(np.ceil(means2d[g, 1] - half_y - 0.5), -1.0), height)
            row1 = min(max(np.floor(means2d[g, 1] + half_y - 0.5), -1.0), height)
            levels[g] = level
            elliptic[g] = True
        else:
            col0, col1, row0, row1 = 0.0, width - 1.0, 0.0, height - 1.0
        finite = math.isfinite(col0) and math.isfinite(col1) and math.isfinite(row0) and math.isfinite(row1)
        if finite and level >= 0:
            boxes[g, 0], boxes[g, 1], boxes[g, 2], boxes[g, 3] = int(col0), int(col1), int(row0), int(row1)
        else:
            boxes[g, 0], boxes[g, 1], boxes[g, 2], boxes[g, 3] = 0, -1, 0, -1
        # tiles touched by the 3-sigma box
        radius = radii[g] / TILE_SIZE
        cx = means2d[g, 0] / TILE_SIZE
        cy = means2d[g, 1] / TILE_SIZE
        x0 = min(max(np.floor(cx - radius), 0.0), tiles_x)
        x1 = min(max(np.ceil(cx + radius), 0.0), tiles_x)
        y0 = min(max(np.floor(cy - radius), 0.0), tiles_y)
        y1 = min(max(np.ceil(cy + radius), 0.0), tiles_y)
        if radius > 0 and math.isfinite(x0) and math.isfinite(x1) and math.isfinite(y0) and math.isfinite(y1):
            ranges[g, 0], ranges[g, 1], ranges[g, 2], ranges[g, 3] = int(x0), int(x1), int(y0), int(y1)
            if x1 > x0 and y1 > y0:
                n_binned += 1
    # only Gaussians that touch a tile are sorted (culled ones are often a large share of the scene)
    binned = np.empty(n_binned, dtype=np.int64)
    i = 0
    for g in range(n):
        if ranges[g, 1] > ranges[g, 0] and ranges[g, 3] > ranges[g, 2]:
            binned[i] = g
            i += 1
    order = binned[_stable_argsort(depths[binned])]  # stable: ties go by id, as in the reference
    for i in range(order.shape[0]):
        g = order[i]
        for ty in range(ranges[g, 2], ranges[g, 3]):
            for tx in range(ranges[g, 0], ranges[g, 1]):
                counts[ty * tiles_x + tx + 1] += 1
    offsets = np.cumsum(counts)
    cursor = offsets[:-1].copy()
    entries = np.empty(offsets[-1], dtype=np.int64)
    for i in range(order.shape[0]):
        g = order[i]
        for ty in range(ranges[g, 2], ranges[g, 3]):
            for tx in range(ranges[g, 0], ranges[g, 1]):
                tile = ty * tiles_x + tx
                entries[cursor[tile]] = g
                cursor[tile] += 1
    return offsets, entries, boxes, levels, elliptic


@njit(cache=True, fastmath=_PIXEL_FASTMATH)
def _falloff(dx, dy, ca, cb, cc):  # pragma: no cover - numba
    """(power, exp(power)) at pixel offset (dx, dy): power = -d^T Sigma^-1 d / 2; exp is 0 where power > 0.

    Every kernel calls this one function (numba compiles it once, with its own flags, and LLVM inlines it), so
    the backward, which may reassociate its channel sums, still takes exactly the forward's skip decisions.
    """
    power = -0.5 * (ca * dx * dx + cc * dy * dy) - cb * dx * dy
    if power > 0.0:
        return power, 0.0
    return power, _exp_nonpositive(power)


@njit(cache=True, fastmath=_PIXEL_FASTMATH)
def _row_span(dy, mx, ca, cb, cc, level, elliptic, c0, c1):  # pragma: no cover - numba
    """Columns c0..c1 of one pixel row that lie inside the ellipse q <= level (where alpha >= 1/255 can hold).

    Solves a dx^2 + 2 b dx dy + c dy^2 = level for dx; widened by the footprint margin so that only pixels the
    exact per-pixel test would reject are left out. Non-elliptic conics keep the whole row.
    """
    if not elliptic:
        return c0, c1
    disc = (cb * dy) * (cb * dy) - ca * (cc * dy * dy - level)
    if disc < 0.0:
        return 0, -1
    half = math.sqrt(disc) / ca
    centre = mx - cb * dy / ca
    lo = int(math.ceil(centre - half - 0.5 - _FOOTPRINT_MARGIN))
    hi = int(math.floor(centre + half - 0.5 + _FOOTPRINT_MARGIN))
    return max(c0, lo), min(c1, hi)


@njit(parallel=True, cache=True, fastmath=_PIXEL_FASTMATH)
def _forward_kernel(
    tile_order, offsets, entries, boxes, levels, elliptic, means2d, conics, opacities, colors, depths, background, width, height, tiles_x
):  # pragma: no cover - numba
    n_tiles = offsets.shape[0] - 1
    channels = colors.shape[1]
    n_pixels = width * height
    out_color = np.empty((n_pixels, channels))
    out_transmittance = np.empty(n_pixels)
    out_depth = np.empty(n_pixels)
    out_last = np.empty(n_pixels, dtype=np.int64)
    entry_weight = np.zeros(entries.shape[0])
    visited = np.zeros(n_tiles, dtype=np.int64)
    for tile_rank in prange(n_tiles):
        tile = tile_order[tile_rank]
        tx0 = (tile % tiles_x) * TILE_SIZE
        ty0 = (tile // tiles_x) * TILE_SIZE
        tx1 = min(tx0 + TILE_SIZE, width) - 1
        ty1 = min(ty0 + TILE_SIZE, height) - 1
        n_tile_pixels = (tx1 - tx0 + 1) * (ty1 - ty0 + 1)
        transmittance = np.ones(TILE_SIZE * TILE_SIZE)
        acc = np.zeros((TILE_SIZE * TILE_SIZE, channels))
        acc_depth = np.zeros(TILE_SIZE * TILE_SIZE)
        last = np.full(TILE_SIZE * TILE_SIZE, -1, dtype=np.int64)
        done = np.zeros(TILE_SIZE * TILE_SIZE, dtype=np.bool_)
        n_done = 0
        n_visited = 0
        for k in range(offsets[tile], offsets[tile + 1]):
            if n_done == n_tile_pixels:
                break
            g = entries[k]
            c0 = max(boxes[g, 0], tx0)
            c1 = min(boxes[g, 1], tx1)
            r0 = max(boxes[g, 2], ty0)
            r1 = min(boxes[g, 3], ty1)
            if c0 > c1 or r0 > r1:
                continue
            mx = means2d[g, 0]
            my = means2d[g, 1]
            ca = conics[g, 0]
            cb = conics[g, 1]
            cc = conics[g, 2]
            opacity = opacities[g]
            z = depths[g]
            weight_sum = 0.0
            level = levels[g]
            is_elliptic = elliptic[g]
            for row in range(r0, r1 + 1):
                dy = row + 0.5 - my
                col0, col1 = _row_span(dy, mx, ca, cb, cc, level, is_elliptic, c0, c1)
                for col in range(col0, col1 + 1):
                    li = (row - ty0) * TILE_SIZE + (col - tx0)
                    if done[li]:
                        continue
                    n_visited += 1
                    dx = col + 0.5 - mx
                    power, gauss = _falloff(dx, dy, ca, cb, cc)
                    if power > 0.0:
                        continue
                    alpha = min(ALPHA_MAX, opacity * gauss)
                    if alpha < ALPHA_MIN:
                        continue
                    t = transmittance[li]
                    next_t = t * (1.0 - alpha)
                    if next_t < TRANSMITTANCE_MIN:
                        done[li] = True
                        n_done += 1
                        continue
                    w = alpha * t
                    for ch in range(channels):
                        acc[li, ch] += w * colors[g, ch]
                    acc_depth[li] += w * z
                    weight_sum += w
                    transmittance[li] = next_t
                    last[li] = k
            entry_weight[k] = weight_sum
        visited[tile] = n_visited
        for row in range(ty0, ty1 + 1):
            for col in range(tx0, tx1 + 1):
                li = (row - ty0) * TILE_SIZE + (col - tx0)
                pi = row * width + col
                t = transmittance[li]
                for ch in range(channels):
                    out_color[pi, ch] = acc[li, ch] + t * background[ch]
                out_transmittance[pi] = t
                out_depth[pi] = acc_depth[li]
                out_last[pi] = last[li]
    return out_color, out_transmittance, out_depth, out_last, entry_weight, visited


@njit(parallel=True, cache=True, fastmath=_BACKWARD_FASTMATH)
def _backward_kernel(
    tile_order, offsets, entries, boxes, levels, elliptic, means2d, conics, opacities, colors, depths, background, width, height, tiles_x,
    final_transmittance, last_entry, grad_color, grad_alpha, grad_depth,
):  # pragma: no cover - numba
    n_tiles = offsets.shape[0] - 1
    channels = colors.shape[1]
    n_entries = entries.shape[0]
    # per entry: d/d(mx, my, a, b, c, opacity, depth)
    entry_grad = np.zeros((n_entries, 7))
    entry_grad_color = np.zeros((n_entries, channels))
    for tile_rank in prange(n_tiles):
        tile = tile_order[tile_rank]
        start = offsets[tile]
        tx0 = (tile % tiles_x) * TILE_SIZE
        ty0 = (tile // tiles_x) * TILE_SIZE
        tx1 = min(tx0 + TILE_SIZE, width) - 1
        ty1 = min(ty0 + TILE_SIZE, height) - 1
        transmittance = np.ones(TILE_SIZE * TILE_SIZE)
        t_final = np.ones(TILE_SIZE * TILE_SIZE)
        last = np.full(TILE_SIZE * TILE_SIZE, -1, dtype=np.int64)
        g_color = np.zeros((TILE_SIZE * TILE_SIZE, channels))
        g_depth = np.zeros(TILE_SIZE * TILE_SIZE)
        # dL/dT_final summed over outputs: -dL/dalpha_out + background . dL/dcolor
        g_final = np.zeros(TILE_SIZE * TILE_SIZE)
        behind = np.zeros((TILE_SIZE * TILE_SIZE, channels))
        behind_depth = np.zeros(TILE_SIZE * TILE_SIZE)
        k_max = start - 1
        for row in range(ty0, ty1 + 1):
            for col in range(tx0, tx1 + 1):
                li = (row - ty0) * TILE_SIZE + (col - tx0)
                pi = row * width + col
                t = final_transmittance[pi]
                transmittance[li] = t
                t_final[li] = t
                last[li] = last_entry[pi]
                k_max = max(k_max, last_entry[pi])
                bg_dot = 0.0
                for ch in range(channels):
                    g_color[li, ch] = grad_color[pi, ch]
                    bg_dot += background[ch] * grad_color[pi, ch]
                g_depth[li] = grad_depth[pi]
                g_final[li] = bg_dot - grad_alpha[pi]
        for k in range(k_max, start - 1, -1):
            g = entries[k]
            c0 = max(boxes[g, 0], tx0)
            c1 = min(boxes[g, 1], tx1)
            r0 = max(boxes[g, 2], ty0)
            r1 = min(boxes[g, 3], ty1)
            if c0 > c1 or r0 > r1:
                continue
            mx = means2d[g, 0]
            my = means2d[g, 1]
            ca = conics[g, 0]
            cb = conics[g, 1]
            cc = conics[g, 2]
            opacity = opacities[g]
            z = depths[g]
            g_mx = 0.0
            g_my = 0.0
            g_a = 0.0
            g_b = 0.0
            g_c = 0.0
            g_opacity = 0.0
            g_z = 0.0
            level = levels[g]
            is_elliptic = elliptic[g]
            for row in range(r0, r1 + 1):
                dy = row + 0.5 - my
                col0, col1 = _row_span(dy, mx, ca, cb, cc, level, is_elliptic, c0, c1)
                for col in range(col0, col1 + 1):
                    li = (row - ty0) * TILE_SIZE + (col - tx0)
                    if k > last[li]:
                        continue
                    dx = col + 0.5 - mx
                    power, gauss = _falloff(dx, dy, ca, cb, cc)
                    if power > 0.0:
                        continue
                    raw_alpha = opacity * gauss
                    alpha = min(ALPHA_MAX, raw_alpha)
                    if alpha < ALPHA_MIN:
                        continue
                    one_minus = 1.0 - alpha
                    t = transmittance[li] / one_minus
                    w = alpha * t
                    g_alpha = 0.0
                    for ch in range(channels):
                        gc_pix = g_color[li, ch]
                        entry_grad_color[k, ch] += w * gc_pix
                        color = colors[g, ch]
                        g_alpha += (color - behind[li, ch]) * gc_pix
                        behind[li, ch] = alpha * color + one_minus * behind[li, ch]
                    g_alpha *= t
                    g_alpha += g_depth[li] * t * (z - behind_depth[li])
                    behind_depth[li] = alpha * z + one_minus * behind_depth[li]
                    g_alpha -= t_final[li] / one_minus * g_final[li]
                    g_z += w * g_depth[li]
                    transmittance[li] = t
                    if raw_alpha <= ALPHA_MAX:
                        g_opacity += gauss * g_alpha
                        g_power = alpha * g_alpha
                        g_a -= 0.5 * dx * dx * g_power
                        g_b -= dx * dy * g_power
                        g_c -= 0.5 * dy * dy * g_power
                        g_mx += (ca * dx + cb * dy) * g_power
                        g_my += (cb * dx + cc * dy) * g_power
            entry_grad[k, 0] = g_mx
            entry_grad[k, 1] = g_my
            entry_grad[k, 2] = g_a
            entry_grad[k, 3] = g_b
            entry_grad[k, 4] = g_c
            entry_grad[k, 5] = g_opacity
            entry_grad[k, 6] = g_z
    return entry_grad, entry_grad_color


@njit(cache=True)
def _sum_by_gaussian(entries, values, n):  # pragma: no cover - numba
    """Sums per-entry rows into per-Gaussian rows (serial: entries of one Gaussian live in different tiles)."""
    out = np.zeros((n, values.shape[1]))
    for k in range(entries.shape[0]):
        g = entries[k]
        for j in range(values.shape[1]):
            out[g, j] += values[k, j]
    return out


@njit(parallel=True, cache=True, fastmath=_PIXEL_FASTMATH)
def _weights_kernel(
    tile_order, offsets, entries, boxes, levels, elliptic, means2d, conics, opacities, width, height, tiles_x, min_weight, tile_start,
    out_pixel, out_gaussian, out_weight, write,
):  # pragma: no cover - numba
    """The forward's compositing loop emitting (pixel, Gaussian, w) for w >= min_weight; counts when not ``write``."""
    n_tiles = offsets.shape[0] - 1
    counts = np.zeros(n_tiles, dtype=np.int64)
    for tile_rank in prange(n_tiles):
        tile = tile_order[tile_rank]
        tx0 = (tile % tiles_x) * TILE_SIZE
        ty0 = (tile // tiles_x) * TILE_SIZE
        tx1 = min(tx0 + TILE_SIZE, width) - 1
        ty1 = min(ty0 + TILE_SIZE, height) - 1
        n_tile_pixels = (tx1 - tx0 + 1) * (ty1 - ty0 + 1)
        transmittance = np.ones(TILE_SIZE * TILE_SIZE)
        done = np.zeros(TILE_SIZE * TILE_SIZE, dtype=np.bool_)
        n_done = 0
        cursor = tile_start[tile] if write else 0
        for k in range(offsets[tile], offsets[tile + 1]):
            if n_done == n_tile_pixels:
                break
            g = entries[k]
            c0 = max(boxes[g, 0], tx0)
            c1 = min(boxes[g, 1], tx1)
            r0 = max(boxes[g, 2], ty0)
            r1 = min(boxes[g, 3], ty1)
            mx = means2d[g, 0]
            my = means2d[g, 1]
            ca = conics[g, 0]
            cb = conics[g, 1]
            cc = conics[g, 2]
            level = levels[g]
            is_elliptic = elliptic[g]
            for row in range(r0, r1 + 1):
                dy = row + 0.5 - my
                col0, col1 = _row_span(dy, mx, ca, cb, cc, level, is_elliptic, c0, c1)
                for col in range(col0, col1 + 1):
                    li = (row - ty0) * TILE_SIZE + (col - tx0)
                    if done[li]:
                        continue
                    dx = col + 0.5 - mx
                    power, gauss = _falloff(dx, dy, ca, cb, cc)
                    if power > 0.0:
                        continue
                    alpha = min(ALPHA_MAX, opacities[g] * gauss)
                    if alpha < ALPHA_MIN:
                        continue
                    t = transmittance[li]
                    next_t = t * (1.0 - alpha)
                    if next_t < TRANSMITTANCE_MIN:
                        done[li] = True
                        n_done += 1
                        continue
                    w = alpha * t
                    transmittance[li] = next_t
                    if w >= min_weight:
                        if write:
                            out_pixel[cursor] = row * width + col
                            out_gaussian[cursor] = g
                            out_weight[cursor] = w
                        cursor += 1
        counts[tile] = cursor
    return counts


# Below this many tile-list entries the kernels run on one thread: a parallel launch (thread wake-up, ~0.01 ms on an
# idle machine but ~10-20 ms on an oversubscribed one) costs more than it saves.
PARALLEL_MIN_ENTRIES = 4096


@contextlib.contextmanager
def _threads_for(prepared):
    """A single thread for small workloads (restored afterwards)."""
    previous = numba.get_num_threads()
    if len(prepared.entries) < PARALLEL_MIN_ENTRIES:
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


class _Prepared:
    """Float64 numpy copies of the inputs plus the tile lists and footprints both passes use."""

    def __init__(self, means2d, conics, opacities, depths, radii, width, height):
        as64 = lambda t: np.ascontiguousarray(t.detach().to("cpu", torch.float64).numpy())  # noqa: E731
        self.means2d, self.conics = as64(means2d), as64(conics)
        self.opacities, self.depths = as64(opacities), as64(depths)
        self.width, self.height = width, height
        self.tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
        radii64 = np.ascontiguousarray(radii.detach().to("cpu").numpy().astype(np.float64))
        self.offsets, self.entries, self.boxes, self.levels, self.elliptic = _prepare_kernel(
            self.means2d, self.conics, self.opacities, self.depths, radii64, width, height
        )
        self.tile_order = _balanced_tile_order(self.offsets)


class _RasterizeFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means2d, conics, opacities, colors, depths, background, radii, width, height):
        prepared = _Prepared(means2d, conics, opacities, depths, radii, width, height)
        colors64 = np.ascontiguousarray(colors.detach().to("cpu", torch.float64).numpy())
        background64 = (
            np.zeros(colors.shape[1])
            if background is None
            else np.ascontiguousarray(background.detach().to("cpu", torch.float64).numpy())
        )
        with _threads_for(prepared):
            color, transmittance, depth, last, entry_weight, visited = _forward_kernel(
                prepared.tile_order, prepared.offsets, prepared.entries, prepared.boxes, prepared.levels, prepared.elliptic, prepared.means2d, prepared.conics,
                prepared.opacities, colors64, prepared.depths, background64, width, height, prepared.tiles_x,
            )  # fmt: skip
        contrib = np.bincount(prepared.entries, weights=entry_weight, minlength=len(prepared.depths))
        ctx.prepared, ctx.colors64, ctx.background64 = prepared, colors64, background64
        ctx.transmittance, ctx.last = transmittance, last
        ctx.has_background = background is not None
        ctx.out_dtype, ctx.out_device = colors.dtype, colors.device
        out = dict(dtype=colors.dtype, device=colors.device)
        color_t = torch.from_numpy(color).to(**out).reshape(height, width, -1)
        alpha_t = torch.from_numpy(1.0 - transmittance).to(**out).reshape(height, width)
        depth_t = torch.from_numpy(depth).to(**out).reshape(height, width)
        contrib_t = torch.from_numpy(contrib).to(**out)
        visited_t = torch.tensor(int(visited.sum()), dtype=torch.int64)
        ctx.mark_non_differentiable(contrib_t, visited_t)
        return color_t, alpha_t, depth_t, contrib_t, visited_t

    @staticmethod
    def backward(ctx, grad_color, grad_alpha, grad_depth, _grad_contrib, _grad_visited):
        p = ctx.prepared
        n, channels = ctx.colors64.shape
        n_pixels = p.width * p.height
        as64 = lambda t, shape: (  # noqa: E731
            np.zeros(shape) if t is None else np.ascontiguousarray(t.detach().to("cpu", torch.float64).numpy()).reshape(shape)
        )
        g_color = as64(grad_color, (n_pixels, channels))
        g_alpha = as64(grad_alpha, (n_pixels,))
        g_depth = as64(grad_depth, (n_pixels,))
        with _threads_for(p):
            entry_grad, entry_grad_color = _backward_kernel(
                p.tile_order, p.offsets, p.entries, p.boxes, p.levels, p.elliptic, p.means2d, p.conics, p.opacities, ctx.colors64, p.depths,
                ctx.background64, p.width, p.height, p.tiles_x, ctx.transmittance, ctx.last, g_color, g_alpha,
                g_depth,
            )  # fmt: skip
        dtype, device = ctx.out_dtype, ctx.out_device
        grads_t = torch.from_numpy(_sum_by_gaussian(p.entries, entry_grad, n)).to(dtype=dtype, device=device)
        grad_colors = torch.from_numpy(_sum_by_gaussian(p.entries, entry_grad_color, n)).to(dtype=dtype, device=device)
        grad_background = None
        if ctx.has_background:
            grad_background = torch.from_numpy((ctx.transmittance[:, None] * g_color).sum(0)).to(dtype=dtype, device=device)
        return (
            grads_t[:, 0:2], grads_t[:, 2:5], grads_t[:, 5], grad_colors, grads_t[:, 6], grad_background,
            None, None, None,
        )  # fmt: skip


def rasterize(means2d, conics, opacities, colors, depths, radii, width, height, background=None):
    """Cpu-backend rasterisation; same arguments and returns as ``reference.rasterize``."""
    color, alpha, depth, contrib, visited = _RasterizeFunction.apply(
        means2d, conics, opacities, colors, depths, background, radii, width, height
    )
    return color, alpha, depth, contrib, int(visited)


def composite_weights(means2d, conics, opacities, depths, radii, width, height, min_weight):
    """Cpu-backend compositing weights; same arguments and returns as ``reference.composite_weights``.

    Triplets are grouped by tile and, within a pixel, ordered front to back.
    """
    p = _Prepared(means2d, conics, opacities, depths, radii, width, height)
    empty_i = np.zeros(0, dtype=np.int64)
    n_tiles = len(p.offsets) - 1
    with _threads_for(p):
        counts = _weights_kernel(
            p.tile_order, p.offsets, p.entries, p.boxes, p.levels, p.elliptic, p.means2d, p.conics, p.opacities, width, height, p.tiles_x,
            min_weight, np.zeros(n_tiles, dtype=np.int64), empty_i, empty_i, np.zeros(0), False,
        )  # fmt: skip
        tile_start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        total = int(counts.sum())
        pixel, gaussian, weight = np.empty(total, np.int64), np.empty(total, np.int64), np.empty(total)
        _weights_kernel(
            p.tile_order, p.offsets, p.entries, p.boxes, p.levels, p.elliptic, p.means2d, p.conics, p.opacities, width, height, p.tiles_x,
            min_weight, tile_start, pixel, gaussian, weight, True,
        )  # fmt: skip
    return torch.from_numpy(pixel), torch.from_numpy(gaussian), torch.from_numpy(weight.astype(np.float32))

"""CPU rasteriser: numba forward and hand-written backward kernels, wrapped in a torch.autograd.Function.

Screen-space Gaussians of an indoor room are small (a few pixels), so the kernels are Gaussian-major within each
16x16 tile: the tile's depth-sorted list is walked once and each Gaussian touches only the pixels of its own
footprint (the exact box of the ellipse where alpha can reach 1/255), clipped to the tile, skipping saturated
pixels. A pixel-major loop would instead make every pixel test every Gaussian of its tile, ~60x more work on a
real room. Tiles run in parallel (``prange`` over tiles dealt to the threads by cost, see
``cpu_binning._balanced_tile_order``).

Per view, ``_Prepared`` (:mod:`pointgs_stages.splat.cpu_binning`, with the tile binning and depth sort) renumbers
the Gaussians that touch a tile grouped by the tile their footprint is centred on and packs their parameters into
one float64 row each, so a tile's walk reads most of its rows from one contiguous block.

When a gradient is needed, the forward records every contributing (pixel, Gaussian) pair: the pixel within its
tile and the unclamped alpha. The backward walks those records back to front and recovers each contribution's
transmittance by division, as 3D-GS does, from the per-pixel final transmittance. It evaluates no exponential and
no footprint again, and it visits exactly the pairs the forward composited. Gradients are accumulated per list
entry (a Gaussian appears once per tile, so tiles never race) and then summed per Gaussian, in parallel over
Gaussians.

All kernel arithmetic is float64 whatever the input dtype (the kernels read float32 arrays directly); outputs
come back in the dtype of the inputs.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch
from numba import njit, prange

from pointgs_stages.splat.cpu_binning import (
    _CA,
    _CB,
    _CC,
    _DEPTH,
    _ELLIPTIC,
    _FOOTPRINT_MARGIN,
    _LEVEL,
    _MX,
    _MY,
    _OPACITY,
    _as_float64,
    _as_numpy,
    _gather_rows,
    _Prepared,
    _threads_for,
)
from pointgs_stages.splat.projection import TILE_SIZE
from pointgs_stages.splat.reference import ALPHA_MAX, ALPHA_MIN, TRANSMITTANCE_MIN


# LLVM may fuse multiply-adds and turn divisions by a loop invariant into multiplications by its reciprocal in the
# pixel loops (~20% faster); no flag that assumes finite values or reorders sums. Only the forward takes skip
# decisions: the backward and the compositing weights replay its records.
_PIXEL_FASTMATH = {"contract", "arcp"}
# The backward may also reassociate, which vectorises its per-channel loops (the dL/dalpha sum over channels):
# ~1.6x faster at 32 channels. It takes no skip decisions of its own: it walks the forward's records.
_BACKWARD_FASTMATH = {"contract", "arcp", "reassoc"}

# the forward's ``active`` argument when it composites every pixel
_NO_MASK = np.zeros(0, dtype=np.uint8)


def _variant(kernel, **flags):
    """Names a kernel specialisation after its compile-time flags, before it is compiled.

    The specialisations of one factory share their argument types; under one name numba would give them the same
    cache index and the same symbol names. With such a cache a process that loaded the masked forward and then the
    full one crashed ("NRT_adapt_ndarray_to_python: 'descr' is NULL"; not reproduced from a cold cache, so the exact
    mechanism inside numba is not pinned down). A name of their own gives each its own cache files and symbols.
    """
    tag = "_".join(f"{name}{int(value)}" for name, value in flags.items())
    kernel.__name__ = f"{kernel.__name__}_{tag}"
    kernel.__qualname__ = f"{kernel.__qualname__}_{tag}"
    return kernel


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


@njit(inline="always", cache=True)
def _tile_bounds(tile, tiles_x, width, height):  # pragma: no cover - numba
    """First column and row of a tile and its last ones, clipped to the image."""
    tx0 = (tile % tiles_x) * TILE_SIZE
    ty0 = (tile // tiles_x) * TILE_SIZE
    return tx0, ty0, min(tx0 + TILE_SIZE, width) - 1, min(ty0 + TILE_SIZE, height) - 1


@njit(inline="always", cache=True)
def _gaussian_row(params, g):  # pragma: no cover - numba
    """mx, my, conic (a, b, c), opacity and depth of compact Gaussian g."""
    return (params[g, _MX], params[g, _MY], params[g, _CA], params[g, _CB], params[g, _CC], params[g, _OPACITY],
            params[g, _DEPTH])  # fmt: skip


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


@njit(parallel=True, cache=True)
def _record_capacity(tile_order, offsets, entries, boxes, width, height, tiles_x):  # pragma: no cover - numba
    """Per tile, the sum of its entries' footprint areas clipped to the tile: room for the forward's records."""
    n_tiles = offsets.shape[0] - 1
    capacity = np.zeros(n_tiles + 1, dtype=np.int64)
    for tile_rank in prange(n_tiles):
        tile = tile_order[tile_rank]
        tx0, ty0, tx1, ty1 = _tile_bounds(tile, tiles_x, width, height)
        area = 0
        for k in range(offsets[tile], offsets[tile + 1]):
            g = entries[k]
            area += max(min(boxes[g, 1], tx1) - max(boxes[g, 0], tx0) + 1, 0) * max(
                min(boxes[g, 3], ty1) - max(boxes[g, 2], ty0) + 1, 0
            )
        capacity[tile + 1] = area
    return np.cumsum(capacity)


@functools.cache
def _forward_kernel(rgb: bool, record: bool, masked: bool = False):
    """Front-to-back compositing, Gaussian-major per tile.

    With ``record``, every contributing (pixel, entry) pair is written for the backward: the tile-local pixel
    (row * 16 + col, one byte) and the unclamped alpha o exp(power), entry k's pairs at
    ``record_alpha[record_start[k]:record_stop[k]]`` (tile t's inside ``record_offsets[t]:record_offsets[t + 1]``).
    ``rgb`` (colours have 3 channels) keeps the colour in registers: a loop over a run-time channel count costs
    ~25% of the forward at 3 channels, the case fit trains on.

    With ``masked``, only the pixels with ``active[pixel]`` set are composited (the others start saturated, so they
    take no work and leave no record, and a tile stops once its active pixels saturate); an active pixel's values
    are the same as without the mask, since pixels composite independently. The other pixels' outputs are
    meaningless. Without it, ``active`` is ignored (pass an empty array).

    Returns the kernel ``(tile_order, offsets, entries, entry_slots, boxes, params, colors, background, width, height,
    tiles_x, record_offsets, active) -> (color, transmittance, depth, slot_weight, visited, record_pixel,
    record_alpha, record_start, record_stop)``, compiled for these flags.
    """
    # rgb, record and masked are compile-time constants of the kernel (closure variables), and each specialisation
    # is compiled under a name of its own (_variant): it carries neither the other cases' code nor their registers
    # (~4% of a training step)

    def forward_kernel(
        tile_order, offsets, entries, entry_slots, boxes, params, colors, background, width, height, tiles_x,
        record_offsets, active,
    ):  # pragma: no cover - numba
        n_tiles = offsets.shape[0] - 1
        channels = colors.shape[1]
        red, green, blue = 0.0, 0.0, 0.0
        n_pixels = width * height
        out_color = np.empty((n_pixels, channels))
        out_transmittance = np.empty(n_pixels)
        out_depth = np.empty(n_pixels)
        slot_weight = np.zeros(entries.shape[0])
        visited = np.zeros(n_tiles, dtype=np.int64)
        n_records = record_offsets[-1] if record else 0
        record_pixel = np.empty(n_records, dtype=np.uint8)
        record_alpha = np.empty(n_records)
        record_start = np.zeros(entries.shape[0] if record else 0, dtype=np.int64)
        record_stop = np.zeros(entries.shape[0] if record else 0, dtype=np.int64)
        for tile_rank in prange(n_tiles):
            tile = tile_order[tile_rank]
            tx0, ty0, tx1, ty1 = _tile_bounds(tile, tiles_x, width, height)
            n_tile_pixels = (tx1 - tx0 + 1) * (ty1 - ty0 + 1)
            transmittance = np.ones(TILE_SIZE * TILE_SIZE)
            acc = np.zeros((TILE_SIZE * TILE_SIZE, channels))
            acc_depth = np.zeros(TILE_SIZE * TILE_SIZE)
            done = np.zeros(TILE_SIZE * TILE_SIZE, dtype=np.bool_)
            n_done = 0
            # masked: bit c of open_bits[r] is set while tile pixel (r, c) is active and not saturated, so a
            # footprint row (or a whole footprint) over no open pixel is passed over before its span is solved
            open_bits = np.zeros(TILE_SIZE if masked else 0, dtype=np.uint32)
            if masked:
                for row in range(ty0, ty1 + 1):
                    for col in range(tx0, tx1 + 1):
                        if not active[row * width + col]:
                            done[(row - ty0) * TILE_SIZE + (col - tx0)] = True
                            n_done += 1
                        else:
                            open_bits[row - ty0] |= np.uint32(1) << np.uint32(col - tx0)
            n_visited = 0
            cursor = record_offsets[tile] if record else 0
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
                if masked:
                    box_bits = ((np.uint32(1) << np.uint32(c1 - c0 + 1)) - np.uint32(1)) << np.uint32(c0 - tx0)
                    any_open = False
                    for row in range(r0, r1 + 1):
                        if open_bits[row - ty0] & box_bits:
                            any_open = True
                            break
                    if not any_open:
                        continue
                mx, my, ca, cb, cc, opacity, z = _gaussian_row(params, g)
                level = params[g, _LEVEL]
                is_elliptic = params[g, _ELLIPTIC] > 0.0
                if rgb:
                    red, green, blue = colors[g, 0], colors[g, 1], colors[g, 2]
                weight_sum = 0.0
                if record:
                    record_start[k] = cursor
                for row in range(r0, r1 + 1):
                    if masked and not (open_bits[row - ty0] & box_bits):
                        continue
                    dy = row + 0.5 - my
                    col0, col1 = _row_span(dy, mx, ca, cb, cc, level, is_elliptic, c0, c1)
                    for col in range(col0, col1 + 1):
                        # unsigned: numba indexes it without the wrap-around test of negative indices (~5% here)
                        li = np.uint64((row - ty0) * TILE_SIZE + (col - tx0))
                        if done[li]:
                            continue
                        n_visited += 1
                        dx = col + 0.5 - mx
                        power, gauss = _falloff(dx, dy, ca, cb, cc)
                        if power > 0.0:
                            continue
                        raw_alpha = opacity * gauss
                        alpha = min(ALPHA_MAX, raw_alpha)
                        if alpha < ALPHA_MIN:
                            continue
                        t = transmittance[li]
                        next_t = t * (1.0 - alpha)
                        if next_t < TRANSMITTANCE_MIN:
                            done[li] = True
                            n_done += 1
                            if masked:
                                open_bits[row - ty0] &= ~(np.uint32(1) << np.uint32(col - tx0))
                            continue
                        w = alpha * t
                        if rgb:
                            acc[li, 0] += w * red
                            acc[li, 1] += w * green
                            acc[li, 2] += w * blue
                        else:
                            for ch in range(channels):
                                acc[li, ch] += w * colors[g, ch]
                        acc_depth[li] += w * z
                        weight_sum += w
                        transmittance[li] = next_t
                        if record:
                            record_pixel[cursor] = li
                            record_alpha[cursor] = raw_alpha
                            cursor += 1
                if record:
                    record_stop[k] = cursor
                slot_weight[entry_slots[k]] = weight_sum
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
        return out_color, out_transmittance, out_depth, slot_weight, visited, record_pixel, record_alpha, record_start, record_stop

    return njit(parallel=True, cache=True, fastmath=_PIXEL_FASTMATH)(
        _variant(forward_kernel, rgb=rgb, record=record, masked=masked)
    )


@functools.cache
def _backward_kernel(rgb: bool, color_only: bool = False):
    """Back-to-front over the forward's records, recovering each contribution's transmittance by division.

    Only the recorded pairs (those that contributed) are visited, so the skip and stop decisions are the
    forward's by construction; no exponential or footprint is evaluated again.

    With ``color_only`` the loss reads only the colour and the background is zero (fit's photometric loss on a black
    background): the depth and final-transmittance terms are zero, so the kernel leaves them out, a division and
    five per-pixel loads and stores per record fewer; ``grad_alpha`` and ``grad_depth`` are not read.
    """
    # rgb and color_only are compile-time constants, as in _forward_kernel; returns the kernel (tile_order, offsets,
    # entries, entry_slots, params, colors, background, width, height, tiles_x, final_transmittance, *records,
    # grad_color, grad_alpha, grad_depth) -> per-entry gradients at their slots [E, 7 + D]

    def backward_kernel(
        tile_order, offsets, entries, entry_slots, params, colors, background, width, height, tiles_x, final_transmittance,
        record_pixel, record_alpha, record_start, record_stop, grad_color, grad_alpha, grad_depth,
    ):  # pragma: no cover - numba
        n_tiles = offsets.shape[0] - 1
        channels = colors.shape[1]
        n_entries = entries.shape[0]
        red, green, blue = 0.0, 0.0, 0.0
        # per entry, at its slot (grouped by Gaussian): d/d(mx, my, a, b, c, opacity, depth, colour 0..D-1)
        slot_grad = np.zeros((n_entries, 7 + channels))
        for tile_rank in prange(n_tiles):
            tile = tile_order[tile_rank]
            tx0, ty0, tx1, ty1 = _tile_bounds(tile, tiles_x, width, height)
            # the depth and final-transmittance terms' per-pixel state (none with color_only)
            depth_pixels = 0 if color_only else TILE_SIZE * TILE_SIZE
            transmittance = np.ones(TILE_SIZE * TILE_SIZE)
            t_final = np.ones(depth_pixels)
            g_color = np.zeros((TILE_SIZE * TILE_SIZE, channels))
            g_depth = np.zeros(depth_pixels)
            # dL/dT_final summed over outputs: -dL/dalpha_out + background . dL/dcolor
            g_final = np.zeros(depth_pixels)
            behind = np.zeros((TILE_SIZE * TILE_SIZE, channels))
            behind_depth = np.zeros(depth_pixels)
            for row in range(ty0, ty1 + 1):
                for col in range(tx0, tx1 + 1):
                    li = (row - ty0) * TILE_SIZE + (col - tx0)
                    pi = row * width + col
                    t = final_transmittance[pi]
                    transmittance[li] = t
                    bg_dot = 0.0
                    for ch in range(channels):
                        g_color[li, ch] = grad_color[pi, ch]
                        bg_dot += background[ch] * grad_color[pi, ch]
                    if not color_only:
                        t_final[li] = t
                        g_depth[li] = grad_depth[pi]
                        g_final[li] = bg_dot - grad_alpha[pi]
            for k in range(offsets[tile + 1] - 1, offsets[tile] - 1, -1):
                if record_stop[k] == record_start[k]:
                    continue
                g = entries[k]
                slot = entry_slots[k]
                mx, my, ca, cb, cc, opacity, z = _gaussian_row(params, g)
                g_mx = 0.0
                g_my = 0.0
                g_a = 0.0
                g_b = 0.0
                g_c = 0.0
                g_opacity = 0.0
                g_z = 0.0
                g_red, g_green, g_blue = 0.0, 0.0, 0.0
                if rgb:
                    red, green, blue = colors[g, 0], colors[g, 1], colors[g, 2]
                for r in range(record_start[k], record_stop[k]):
                    li = np.int64(record_pixel[r])
                    pixel = np.uint64(li)  # unsigned indexing, as in the forward
                    raw_alpha = record_alpha[r]
                    dx = tx0 + (li % TILE_SIZE) + 0.5 - mx
                    dy = ty0 + (li // TILE_SIZE) + 0.5 - my
                    alpha = min(ALPHA_MAX, raw_alpha)
                    one_minus = 1.0 - alpha
                    t = transmittance[pixel] / one_minus
                    w = alpha * t
                    if rgb:
                        gc_red, gc_green, gc_blue = g_color[pixel, 0], g_color[pixel, 1], g_color[pixel, 2]
                        behind_red, behind_green, behind_blue = behind[pixel, 0], behind[pixel, 1], behind[pixel, 2]
                        g_red += w * gc_red
                        g_green += w * gc_green
                        g_blue += w * gc_blue
                        g_alpha = (red - behind_red) * gc_red + (green - behind_green) * gc_green + (blue - behind_blue) * gc_blue
                        behind[pixel, 0] = alpha * red + one_minus * behind_red
                        behind[pixel, 1] = alpha * green + one_minus * behind_green
                        behind[pixel, 2] = alpha * blue + one_minus * behind_blue
                    else:
                        g_alpha = 0.0
                        for ch in range(channels):
                            gc_pix = g_color[pixel, ch]
                            slot_grad[slot, 7 + ch] += w * gc_pix
                            color = colors[g, ch]
                            g_alpha += (color - behind[pixel, ch]) * gc_pix
                            behind[pixel, ch] = alpha * color + one_minus * behind[pixel, ch]
                    g_alpha *= t
                    if not color_only:
                        g_alpha += g_depth[pixel] * t * (z - behind_depth[pixel])
                        behind_depth[pixel] = alpha * z + one_minus * behind_depth[pixel]
                        g_alpha -= t_final[pixel] / one_minus * g_final[pixel]
                        g_z += w * g_depth[pixel]
                    transmittance[pixel] = t
                    if raw_alpha <= ALPHA_MAX:
                        g_opacity += raw_alpha / opacity * g_alpha
                        g_power = alpha * g_alpha
                        g_a -= 0.5 * dx * dx * g_power
                        g_b -= dx * dy * g_power
                        g_c -= 0.5 * dy * dy * g_power
                        g_mx += (ca * dx + cb * dy) * g_power
                        g_my += (cb * dx + cc * dy) * g_power
                slot_grad[slot, 0] = g_mx
                slot_grad[slot, 1] = g_my
                slot_grad[slot, 2] = g_a
                slot_grad[slot, 3] = g_b
                slot_grad[slot, 4] = g_c
                slot_grad[slot, 5] = g_opacity
                slot_grad[slot, 6] = g_z
                if rgb:
                    slot_grad[slot, 7] = g_red
                    slot_grad[slot, 8] = g_green
                    slot_grad[slot, 9] = g_blue
        return slot_grad

    return njit(parallel=True, cache=True, fastmath=_BACKWARD_FASTMATH)(
        _variant(backward_kernel, rgb=rgb, color_only=color_only)
    )


@njit(parallel=True, cache=True, fastmath=_PIXEL_FASTMATH)
def _weights_kernel(
    tile_order, offsets, entries, order, width, tiles_x, record_pixel, record_alpha, record_start, record_stop,
    min_weight, tile_start, out_pixel, out_gaussian, out_weight, write,
):  # pragma: no cover - numba
    """(pixel, Gaussian id, w) for w >= min_weight from the forward's records; counts per tile when not ``write``.

    The records are exactly the pairs the forward composited, in its order, so the weights w = alpha T replay the
    forward's transmittance with the forward's arithmetic and flags.
    """
    n_tiles = offsets.shape[0] - 1
    counts = np.zeros(n_tiles, dtype=np.int64)
    for tile_rank in prange(n_tiles):
        tile = tile_order[tile_rank]
        tx0 = (tile % tiles_x) * TILE_SIZE
        ty0 = (tile // tiles_x) * TILE_SIZE
        transmittance = np.ones(TILE_SIZE * TILE_SIZE)
        cursor = tile_start[tile] if write else 0
        for k in range(offsets[tile], offsets[tile + 1]):
            for r in range(record_start[k], record_stop[k]):
                li = np.int64(record_pixel[r])
                alpha = min(ALPHA_MAX, record_alpha[r])
                t = transmittance[li]
                w = alpha * t
                transmittance[li] = t * (1.0 - alpha)
                if w >= min_weight:
                    if write:
                        out_pixel[cursor] = (ty0 + li // TILE_SIZE) * width + tx0 + li % TILE_SIZE
                        out_gaussian[cursor] = order[entries[k]]
                        out_weight[cursor] = w
                    cursor += 1
        counts[tile] = cursor
    return counts


class _RasterizeFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means2d, conics, opacities, colors, depths, background, radii, width, height, record=True,
                with_contrib=True):
        prepared = _Prepared(means2d, conics, opacities, depths, radii, width, height)
        colors64 = _gather_rows(_as_numpy(colors), prepared.order)
        background64 = np.zeros(colors.shape[1]) if background is None else _as_float64(background)
        # the backward's records, 9 bytes per composited pair (~6 MB for 30k Gaussians at 128^2, ~30 per pixel);
        # not kept for renders that need no gradient (``needs_input_grad`` ignores no_grad, so the caller says)
        record = record and any(ctx.needs_input_grad)
        p = prepared
        with _threads_for(len(p.entries)):
            record_offsets = (
                _record_capacity(p.tile_order, p.offsets, p.entries, p.boxes, width, height, p.tiles_x)
                if record
                else np.zeros(1, dtype=np.int64)
            )
            forward_kernel = _forward_kernel(colors64.shape[1] == 3, record)
            color, transmittance, depth, slot_weight, visited, *records = forward_kernel(
                p.tile_order, p.offsets, p.entries, p.entry_slots, p.boxes, p.params, colors64, background64, width,
                height, p.tiles_x, record_offsets, _NO_MASK,
            )  # fmt: skip
        if with_contrib:
            contrib_t = p.per_gaussian(slot_weight[:, None], colors.dtype)[:, 0].to(colors.device)
        else:
            contrib_t = torch.zeros(p.n, dtype=colors.dtype, device=colors.device)
        ctx.prepared, ctx.colors64, ctx.background64 = prepared, colors64, background64
        ctx.transmittance, ctx.records = transmittance, records
        ctx.has_background = background is not None
        ctx.out_dtype, ctx.out_device = colors.dtype, colors.device
        out = dict(dtype=colors.dtype, device=colors.device)
        color_t = torch.from_numpy(color).to(**out).reshape(height, width, -1)
        alpha_t = torch.from_numpy(1.0 - transmittance).to(**out).reshape(height, width)
        depth_t = torch.from_numpy(depth).to(**out).reshape(height, width)
        visited_t = torch.tensor(int(visited.sum()), dtype=torch.int64)
        ctx.mark_non_differentiable(contrib_t, visited_t)
        # an output the loss does not read gets None, not zeros: the backward then leaves its terms out
        ctx.set_materialize_grads(False)
        return color_t, alpha_t, depth_t, contrib_t, visited_t

    @staticmethod
    def backward(ctx, grad_color, grad_alpha, grad_depth, _grad_contrib, _grad_visited):
        p = ctx.prepared
        channels = ctx.colors64.shape[1]
        n_pixels = p.width * p.height
        as64 = lambda t, shape: np.zeros(shape) if t is None else _as_float64(t).reshape(shape)  # noqa: E731
        g_color = as64(grad_color, (n_pixels, channels))
        color_only = grad_alpha is None and grad_depth is None and not ctx.background64.any()
        g_alpha = as64(grad_alpha, (0 if color_only else n_pixels,))
        g_depth = as64(grad_depth, (0 if color_only else n_pixels,))
        with _threads_for(len(p.entries)):
            slot_grad = _backward_kernel(channels == 3, color_only)(
                p.tile_order, p.offsets, p.entries, p.entry_slots, p.params, ctx.colors64, ctx.background64, p.width,
                p.height, p.tiles_x, ctx.transmittance, *ctx.records, g_color, g_alpha, g_depth,
            )  # fmt: skip
            grads_t = p.per_gaussian(slot_grad, ctx.out_dtype).to(ctx.out_device)
        grad_background = None
        if ctx.has_background:
            grad_background = torch.from_numpy((ctx.transmittance[:, None] * g_color).sum(0)).to(dtype=ctx.out_dtype, device=ctx.out_device)
        return (
            grads_t[:, 0:2], grads_t[:, 2:5], grads_t[:, 5], grads_t[:, 7:], grads_t[:, 6], grad_background,
            None, None, None, None, None,
        )  # fmt: skip


def rasterize(means2d, conics, opacities, colors, depths, radii, width, height, background=None, return_contrib=True):
    """Cpu-backend rasterisation; same arguments and returns as ``reference.rasterize`` (``contrib`` is zeros
    unless ``return_contrib``: fit's training steps skip that per-Gaussian sum)."""
    differentiable = (means2d, conics, opacities, colors, depths, background)
    record = torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in differentiable)
    color, alpha, depth, contrib, visited = _RasterizeFunction.apply(
        means2d, conics, opacities, colors, depths, background, radii, width, height, record, return_contrib
    )
    return color, alpha, depth, contrib, int(visited)


def composite_weights(means2d, conics, opacities, depths, radii, width, height, min_weight, pixels=None):
    """Cpu-backend compositing weights; same arguments and returns as ``reference.composite_weights``.

    Triplets are grouped by tile and, within a pixel, ordered front to back. With ``pixels``, the forward composites
    only those pixels (the others start saturated and leave no record), and passes over footprint rows and whole
    footprints that cover no open pixel (a bit per tile pixel) without solving their spans; the binning remains,
    so the forward costs less with fewer pixels, not in proportion (docs/PERFORMANCE.md, "Figures behind the code").
    """
    p = _Prepared(means2d, conics, opacities, depths, radii, width, height)
    n_tiles = len(p.offsets) - 1
    empty_i = np.zeros(0, dtype=np.int64)
    active = _NO_MASK
    if pixels is not None:
        active = np.zeros(width * height, dtype=np.uint8)
        active[torch.as_tensor(pixels).cpu().numpy().astype(np.int64)] = 1
    with _threads_for(len(p.entries)):
        # the forward (one zero channel) records the composited pairs; the weights are read off its records
        record_offsets = _record_capacity(p.tile_order, p.offsets, p.entries, p.boxes, width, height, p.tiles_x)
        records = _forward_kernel(False, True, pixels is not None)(
            p.tile_order, p.offsets, p.entries, p.entry_slots, p.boxes, p.params, np.zeros((len(p.order), 1)),
            np.zeros(1), width, height, p.tiles_x, record_offsets, active,
        )[5:]  # fmt: skip
        counts = _weights_kernel(
            p.tile_order, p.offsets, p.entries, p.order, width, p.tiles_x, *records, min_weight,
            np.zeros(n_tiles, dtype=np.int64), empty_i, empty_i, np.zeros(0), False,
        )  # fmt: skip
        tile_start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        total = int(counts.sum())
        pixel, gaussian, weight = np.empty(total, np.int64), np.empty(total, np.int64), np.empty(total)
        _weights_kernel(
            p.tile_order, p.offsets, p.entries, p.order, width, p.tiles_x, *records, min_weight, tile_start, pixel,
            gaussian, weight, True,
        )  # fmt: skip
    return torch.from_numpy(pixel), torch.from_numpy(gaussian), torch.from_numpy(weight.astype(np.float32))

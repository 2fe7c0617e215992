"""The scale-conditioned correspondence and the pair loss: scale sampling, SAGA's pair selection, Eq. 4.

:func:`sample_scales` draws a view's scales (as mask thresholds); the plain functions
(:func:`scale_correspondence_reference`, :func:`pair_weights`, :func:`select_pairs`, :func:`correspondence_loss`,
together :func:`reference_pair_loss`) are the reference of the fused numba kernels (:func:`fused_pair_loss`, and
:class:`PairLoss`, the loss as a function of the gated rendered features).
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit, prange

from pointgs_stages.distill.config import DistillConfig
from pointgs_stages.errors import ConfigError


def sample_scales(
    mask_scales: np.ndarray, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """SAGA's scale sampling for one view.

    Args:
        mask_scales: The view's mask scales, ascending. [m].
        count: Scales to draw (>= 2): the smallest mask's, one above the largest, and ``count - 2`` random masks'.
        rng: Random generator.

    Returns:
        ``(thresholds, scales)``: per sampled scale the threshold t (masks ``a >= t`` are coarse enough;
        ``t = m`` for the scale above the largest) and the jittered 3D scale. [S] int64, [S] float64.
    """
    m = len(mask_scales)
    picks = rng.permutation(m)[: max(count - 2, 0)]
    thresholds = np.concatenate([[m], picks, [0]]).astype(np.int64)
    largest = mask_scales[-1]
    below_largest = mask_scales[mask_scales < largest]
    second = float(below_largest.max()) if below_largest.size else 0.0
    scales = np.empty(len(thresholds))
    for i, t in enumerate(thresholds):
        jitter = rng.random()
        if t == m:  # above the largest mask, jittered back towards the largest scale below it (SAGA)
            above = largest * (1.0 + rng.random())
            scales[i] = above - (above - second) * jitter
        elif t > 0:  # between this mask's scale and the next finer one
            scales[i] = mask_scales[t] - (mask_scales[t] - mask_scales[t - 1]) * jitter
        else:
            scales[i] = mask_scales[0] * (1.0 - jitter)
    return thresholds, scales


@njit(cache=True)
def _tightest_masks_kernel(member, thresholds, out):  # pragma: no cover - compiled
    m, p = member.shape
    first_from = np.empty(m + 1, np.int32)  # first_from[a]: the finest mask a' >= a holding the pixel, m if none
    for u in range(p):
        first_from[m] = m
        for a in range(m - 1, -1, -1):
            first_from[a] = a if member[a, u] else first_from[a + 1]
        for s in range(len(thresholds)):
            out[s, u] = first_from[thresholds[s]]


def tightest_masks(member: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """Per threshold t and pixel, the finest mask ``a >= t`` holding the pixel, or m (none). [S, P] int32.

    A suffix scan per pixel (numba); equals :func:`tightest_masks_reference`.
    """
    member = np.ascontiguousarray(member, dtype=np.bool_)
    thresholds = np.asarray(thresholds, dtype=np.int64)
    if len(thresholds) and (thresholds.min() < 0 or thresholds.max() > member.shape[0]):
        raise ValueError(f"thresholds must lie in 0..{member.shape[0]}, got {thresholds.min()}..{thresholds.max()}")
    out = np.empty((len(thresholds), member.shape[1]), np.int32)
    _tightest_masks_kernel(member, thresholds, out)
    return out


def tightest_masks_reference(member: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """:func:`tightest_masks` as a suffix minimum over numpy arrays. [S, P] int32."""
    m, p = member.shape
    # first_from[a, u] = smallest a' >= a with member[a', u]; suffix minimum over a
    index = np.where(member, np.arange(m)[:, None], m)
    first_from = np.minimum.accumulate(index[::-1], axis=0)[::-1] if m else np.zeros((0, p), np.int64)
    first_from = np.concatenate([first_from, np.full((1, p), m)], axis=0)
    return first_from[np.asarray(thresholds)].astype(np.int32)


def scale_correspondence_reference(member: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """``Corr_m`` for every pair of sampled pixels at every sampled scale, the obviously-correct way (SAGA's vectors).

    At threshold t each coarse-enough mask (a >= t) keeps only the pixels no finer coarse-enough mask holds; finer
    masks (a < t) stay whole; two pixels correspond when some kept mask holds both. The fused kernel
    (:func:`fused_pair_loss`) computes the same through each pair's first shared mask.

    Args:
        member: Mask membership of the sampled pixels, masks finest first. [m, P] bool.
        thresholds: Per sampled scale, the first coarse-enough mask t (m: none). [S] int.

    Returns:
        Corr_m. [S, P, P] bool.
    """
    m, p = member.shape
    out = np.zeros((len(thresholds), p, p), dtype=bool)
    for s, t in enumerate(thresholds):
        vectors = member.copy()
        for a in range(t, m):  # a coarse-enough mask keeps only pixels that no finer coarse-enough mask holds
            vectors[a] = member[a] & ~member[t:a].any(axis=0)
        shared = vectors.astype(np.int64).T @ vectors.astype(np.int64)
        out[s] = shared > 0
    return out


def pair_weights(mean_mask_area: np.ndarray, max_weight: float) -> np.ndarray:
    """SAGA's pair weights: larger for pairs of pixels in small masks, min-max scaled to [1, max_weight].

    Args:
        mean_mask_area: Per sampled pixel, the mean pixel area of the masks holding it (> 0). [P].
        max_weight: The weight of the pair with the smallest area product.

    Returns:
        Pair weights. [P, P] float32.
    """
    area = np.asarray(mean_mask_area, dtype=np.float64)
    product = area[:, None] * area[None, :]
    ratio = np.maximum(product.max() / np.maximum(product, 1e-12), 1.0)
    low, high = ratio.min(), ratio.max()
    if high - low <= 1e-12:
        return np.ones_like(product, dtype=np.float32)
    return ((ratio - low) / (high - low) * (max_weight - 1.0) + 1.0).astype(np.float32)


def select_pairs(
    corr_m: torch.Tensor,
    corr_f: torch.Tensor,
    draw: torch.Tensor,
    hard_positive_below: float = 0.75,
    hard_negative_above: float = 0.5,
) -> tuple[torch.Tensor, torch.Tensor]:
    """SAGA's pair sampling: which pairs enter the positive and the negative term.

    Args:
        corr_m: Mask correspondence per scale (0/1). [S, P, P].
        corr_f: Feature similarity per scale (detached). [S, P, P].
        draw: Uniform [0, 1) numbers per pair deciding the random share of consistent pairs. [P, P].
        hard_positive_below: A pair positive at some scale with similarity below this is kept for the positive term.
        hard_negative_above: A pair negative at some scale with similarity above this is kept for the negative term.

    Returns:
        ``(positive_pairs, negative_pairs)``: upper-triangular (i < j) pair masks. [P, P] bool each.
    """
    s_count, p, _ = corr_m.shape
    positive_scales = corr_m.sum(dim=0)
    consistent_negative = positive_scales == 0
    consistent_positive = positive_scales == s_count
    inconsistent = ~(consistent_negative | consistent_positive)
    half_inconsistent = inconsistent.count_nonzero().item() / 2.0
    n_pos, n_neg = consistent_positive.count_nonzero().item(), consistent_negative.count_nonzero().item()
    random_positive = consistent_positive & (draw < half_inconsistent / max(n_pos, 1))
    random_negative = consistent_negative & (draw < half_inconsistent / max(n_neg, 1))
    corr_m_bool = corr_m > 0.5
    hard_positive = (corr_m_bool & (corr_f < hard_positive_below)).any(dim=0)
    hard_negative = (~corr_m_bool & (corr_f > hard_negative_above)).any(dim=0)
    upper = torch.ones((p, p), dtype=torch.bool).triu(diagonal=1)
    positive_pairs = (random_positive | hard_positive | inconsistent) & upper
    negative_pairs = (random_negative | hard_negative | inconsistent) & upper
    return positive_pairs, negative_pairs


def correspondence_loss(
    corr_f: torch.Tensor,
    corr_m: torch.Tensor,
    pair_weight: torch.Tensor,
    positive_pairs: torch.Tensor,
    negative_pairs: torch.Tensor,
    clamp_positive: bool = True,
) -> torch.Tensor:
    """The paper's Eq. 4, ``(1 - 2 Corr_m) max(Corr_f, 0)``, weighted, as SAGA averages it.

    The positive term ``-w Corr_m max(Corr_f, 0)`` is averaged over (scales x positive pairs) and the negative term
    ``w (1 - Corr_m) max(Corr_f, 0)`` over (scales x negative pairs); the loss is their sum. A pair selected for a
    term contributes 0 at scales where it is of the other kind (but counts in that term's mean).

    Args:
        corr_f: Feature cosine similarity per scale. [S, P, P].
        corr_m: Mask correspondence per scale (0/1). [S, P, P].
        pair_weight: Per-pair weight. [P, P].
        positive_pairs: Pairs of the positive term. [P, P] bool.
        negative_pairs: Pairs of the negative term. [P, P] bool.
        clamp_positive: Clamp positives' similarity at 0 as Eq. 4 does (False: SAGA's code, plain similarity).

    Returns:
        The loss (scalar tensor).
    """
    s_count = corr_f.shape[0]
    n_pos = positive_pairs.count_nonzero().item()
    n_neg = negative_pairs.count_nonzero().item()
    pos_coeff = pair_weight * positive_pairs / max(n_pos * s_count, 1)
    neg_coeff = pair_weight * negative_pairs / max(n_neg * s_count, 1)
    relu_f = torch.relu(corr_f)
    positive_sim = relu_f if clamp_positive else corr_f
    return (neg_coeff * (1.0 - corr_m) * relu_f).sum() - (pos_coeff * corr_m * positive_sim).sum()


# The fused kernels below compute Corr_m, SAGA's pair selection, the weighted loss and its gradient with respect to
# Corr_f in three passes over the pairs (i < j), without materialising [S, P, P] masks in torch. They reproduce
# scale_correspondence_reference + pair_weights + select_pairs + correspondence_loss (the reference, tested
# against them).


@njit(inline="always")
def _folded_row(task, which, p):  # pragma: no cover - compiled
    # Pair rows i and p - 1 - i in one parallel task: row i has p - 1 - i pairs (j > i), so every task has p - 1
    # pairs and the static schedule splits the triangle evenly. Returns -1 for the duplicate middle row.
    first = np.int64(task)  # prange indices may be unsigned; mixing them with signed ints gives floats
    if which == 0:
        return first
    last = np.int64(p) - 1 - first
    return last if last != first else np.int64(-1)


# Row kernels: each reads 1-D slices of the row (j > i) and accumulates into arrays it allocates itself, so LLVM
# knows they alias nothing and vectorises the pair loops (2.3x faster classification and 2.5x faster loss rows
# than indexing the 2-D arrays in place, the same bits).


@njit(cache=True)
def _classify_row(i, member, tight, thresholds, corr_f, hard_pos_below, hard_neg_above, bits, kind, counts):  # pragma: no cover
    # the inner loops are branch-free (selects on 0/1 values) so they vectorise: the pair kinds are close to random
    m, p = member.shape
    s_count = len(thresholds)
    full = (1 << s_count) - 1
    n = p - 1 - i  # pairs (i, i + 1 + j)
    first = np.full(n, m, dtype=np.int32)  # first (finest) mask shared with pixel i + 1 + j
    for a in range(m - 1, -1, -1):
        if member[a, i]:
            mask_index = np.int32(a)
            holds = member[a, i + 1 :]
            for j in range(n):
                first[j] = mask_index if holds[j] else first[j]
    row_bits = np.zeros(n, dtype=bits.dtype)  # int32 up to 31 scales (twice the vector width of int64)
    hard = np.zeros(n, dtype=np.int32)
    hard_pos = np.float32(hard_pos_below)
    hard_neg = np.float32(hard_neg_above)
    # scale-major inner loops keep corr_f reads contiguous
    for s in range(s_count):
        t = np.int32(thresholds[s])
        ti = np.int32(tight[s, i])
        own_tight = ti if ti < m else np.int32(-1)  # no coarse-enough mask holds i: no pair corresponds through one
        tight_s = tight[s, i + 1 :]
        corr_s = corr_f[s, i, i + 1 :]
        bit = row_bits.dtype.type(1) << s
        for j in range(n):
            corresponds = np.int32(first[j] < t) | np.int32(tight_s[j] == own_tight)
            row_bits[j] |= bit * corresponds
            c = corr_s[j]
            hard_positive = corresponds & np.int32(c < hard_pos)
            hard_negative = (1 - corresponds) & np.int32(c > hard_neg)
            hard[j] |= (hard_positive << 2) | (hard_negative << 3)
    n_negative = 0
    n_positive = 0
    bits_row = bits[i, i + 1 :]
    kind_row = kind[i, i + 1 :]
    for j in range(n):
        b = row_bits[j]
        negative = np.int32(b == 0)
        positive = np.int32(b == full)
        n_negative += negative
        n_positive += positive
        bits_row[j] = b
        kind_row[j] = np.uint8((3 - 2 * negative - positive) | hard[j])  # 1 negative, 2 positive, 3 inconsistent
    counts[i, 0] += n_negative
    counts[i, 1] += n_positive
    counts[i, 2] += n - n_negative - n_positive


@njit(parallel=True, cache=True)
def _classify_pairs_kernel(member, tight, thresholds, corr_f, hard_pos_below, hard_neg_above, bits):  # pragma: no cover
    # bits (zeros, int32 for up to 31 scales, else int64) gets bit s set where the pair corresponds at scale s
    p = member.shape[1]
    # kind: 1 consistent negative, 2 consistent positive, 3 inconsistent; +4 hard positive, +8 hard negative
    kind = np.zeros((p, p), dtype=np.uint8)
    counts = np.zeros((p, 3), dtype=np.int64)
    for task in prange((p + 1) // 2):
        for which in range(2):
            i = _folded_row(task, which, p)
            if i >= 0:
                _classify_row(i, member, tight, thresholds, corr_f, hard_pos_below, hard_neg_above, bits, kind, counts)
    return kind, counts.sum(axis=0)


@njit(cache=True)
def _select_row(i, kind, draw, p_pos, p_neg, selected, counts):  # pragma: no cover - compiled
    n = kind.shape[0] - 1 - i
    kind_row = kind[i, i + 1 :]
    draw_row = draw[i, i + 1 :]
    selected_row = selected[i, i + 1 :]
    n_pos = 0
    n_neg = 0
    for j in range(n):
        k = np.int32(kind_row[j])
        base = k & 3
        inconsistent = np.int32(base == 3)
        d = np.float64(draw_row[j])  # compared in float64, as numpy compares a float32 with a Python float
        pos = inconsistent | ((k >> 2) & 1) | (np.int32(base == 2) & np.int32(d < p_pos))
        neg = inconsistent | ((k >> 3) & 1) | (np.int32(base == 1) & np.int32(d < p_neg))
        n_pos += pos
        n_neg += neg
        selected_row[j] = np.uint8(pos | (neg << 1))  # bit 1 positive term, bit 2 negative term
    counts[i, 0] = n_pos
    counts[i, 1] = n_neg


@njit(parallel=True, cache=True)
def _select_kernel(kind, draw, p_pos, p_neg):  # pragma: no cover - compiled
    p = kind.shape[0]
    selected = np.zeros((p, p), dtype=np.uint8)
    counts = np.zeros((p, 2), dtype=np.int64)
    for task in prange((p + 1) // 2):
        for which in range(2):
            i = _folded_row(task, which, p)
            if i >= 0:
                _select_row(i, kind, draw, p_pos, p_neg, selected, counts)
    return selected, counts.sum(axis=0)


@njit(cache=True, fastmath={"reassoc", "nsz"})
def _loss_grad_row(i, bits, selected, corr_f, area, max_weight, pos_scale, neg_scale, clamp_positive, grad):  # pragma: no cover
    # reassoc lets the row's loss sum vectorise (it is only reported; the gradient does not depend on it)
    s_count, p, _ = corr_f.shape
    a_min, a_max = area.min(), area.max()
    ratio_max = (a_max * a_max) / (a_min * a_min)
    span = ratio_max - 1.0
    n = p - 1 - i  # pairs (i, i + 1 + j)
    # per pair: its gradient in the positive (negative) term at a scale where it is of that kind; 0 unselected
    pos_coeff = np.zeros(n, np.float32)
    neg_coeff = np.zeros(n, np.float32)
    row_bits = bits[i, i + 1 :].copy()
    selected_row = selected[i, i + 1 :]
    for j in range(n):
        ratio = max((a_max * a_max) / (area[i] * area[i + 1 + j]), 1.0)
        weight = 1.0 + (ratio - 1.0) / span * (max_weight - 1.0) if span > 1e-12 else 1.0
        sel = selected_row[j]
        pos_coeff[j] = -weight * pos_scale if sel & 1 else 0.0
        neg_coeff[j] = weight * neg_scale if sel & 2 else 0.0
    one = np.float32(1.0)
    total = 0.0
    # branch-free inner loop (the pair kinds are close to random, so branches were mispredicted)
    for s in range(s_count):
        row_total = np.float32(0.0)
        corr_s = corr_f[s, i, i + 1 :]
        grad_s = grad[s, i, i + 1 :]
        for j in range(n):
            c = corr_s[j]
            positive = np.float32((row_bits[j] >> s) & 1)
            active = np.float32(c > 0)
            positive_gate = active if clamp_positive else one
            g = positive * positive_gate * pos_coeff[j] + (one - positive) * active * neg_coeff[j]
            grad_s[j] = g
            row_total += g * c
        total += row_total
    return total


@njit(parallel=True, cache=True)
def _loss_grad_kernel(bits, selected, corr_f, area, max_weight, pos_scale, neg_scale, clamp_positive, grad):  # pragma: no cover
    # writes every upper-triangle entry of grad and nothing else (the diagonal must be 0; below it is the caller's)
    p = corr_f.shape[1]
    rows = np.zeros(p)
    for task in prange((p + 1) // 2):
        for which in range(2):
            i = _folded_row(task, which, p)
            if i >= 0:
                rows[i] = _loss_grad_row(
                    i, bits, selected, corr_f, area, max_weight, pos_scale, neg_scale, clamp_positive, grad
                )
    return rows.sum()


def fused_pair_loss(
    member: np.ndarray,
    thresholds: np.ndarray,
    mean_mask_area: np.ndarray,
    corr_f: np.ndarray,
    draw: np.ndarray,
    config: "DistillConfig",
    grad_out: np.ndarray | None = None,
) -> tuple[float, np.ndarray, dict[str, int]]:
    """Loss and gradient w.r.t. Corr_f of SAGA's sampled, weighted pairs (numba; equals the torch reference).

    Args:
        member: Mask membership of the sampled pixels, masks finest first. [m, P] bool.
        thresholds: Per sampled scale, the first coarse-enough mask. [S] int.
        mean_mask_area: Per pixel, the mean area of the masks holding it (> 0). [P].
        corr_f: Feature similarity per scale (detached values), read above the diagonal only. [S, P, P] float32.
        draw: Uniform [0, 1) numbers per pair for the random share of consistent pairs. [P, P].
        config: Hard-pair thresholds, maximum pair weight and the positive clamp.
        grad_out: Optional reusable [S, P, P] float32 buffer for the gradient with a zero diagonal: its upper
            triangle is overwritten, the entries below the diagonal are left as they are (zero them for the plain
            gradient; :func:`symmetric_times` reads the upper triangle only). Saves allocating and page-faulting
            40 MB per iteration.

    Returns:
        ``(loss, grad, counts)``: the correspondence loss, d loss / d corr_f (non-zero for i < j only; below
        the diagonal ``grad_out``'s own entries) [S, P, P] float32, and pair counts.
    """
    member = np.ascontiguousarray(member, dtype=np.bool_)
    thresholds = np.asarray(thresholds, dtype=np.int64)
    tight = tightest_masks(member, thresholds)
    corr_f = np.ascontiguousarray(corr_f, dtype=np.float32)
    if len(thresholds) > 62:
        raise ConfigError("config key distill.scales_per_iter must be <= 62")
    p = member.shape[1]
    bits = np.zeros((p, p), dtype=np.int32 if len(thresholds) <= 31 else np.int64)
    kind, classes = _classify_pairs_kernel(
        member, tight, thresholds.astype(np.int32), corr_f, config.hard_positive_below, config.hard_negative_above,
        bits,
    )  # fmt: skip
    n_neg_c, n_pos_c, n_incons = (int(c) for c in classes)
    p_pos = (n_incons / 2.0) / max(n_pos_c, 1)
    p_neg = (n_incons / 2.0) / max(n_neg_c, 1)
    selected, chosen = _select_kernel(kind, np.ascontiguousarray(draw, dtype=np.float32), p_pos, p_neg)
    s_count = len(thresholds)
    pos_scale = 1.0 / max(int(chosen[0]) * s_count, 1)
    neg_scale = 1.0 / max(int(chosen[1]) * s_count, 1)
    grad = np.zeros(corr_f.shape, np.float32) if grad_out is None else grad_out
    loss = _loss_grad_kernel(
        bits, selected, corr_f, np.asarray(mean_mask_area, dtype=np.float64), float(config.max_pair_weight),
        pos_scale, neg_scale, bool(config.clamp_positive), grad,
    )  # fmt: skip
    counts = {"positive_pairs": int(chosen[0]), "negative_pairs": int(chosen[1]), "inconsistent": n_incons}
    return float(loss), grad, counts


def gram_upper(features: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Each scale's feature Gram matrix ``G_s G_s^T``, on and above the diagonal only (BLAS ``ssyrk``).

    Half the multiply-adds of a full matmul: the pair kernels read Corr_f above the diagonal only. A C-ordered
    matrix is the transpose of a Fortran-ordered one, so the C upper triangle is BLAS's lower one.

    Args:
        features: Gated, normalised features G per scale. [S, P, D] float32, C-contiguous.
        out: Buffer the triangles are written into; below the diagonal it is left as it was. [S, P, P] float32.

    Returns:
        ``out``.
    """
    from scipy.linalg import blas

    for s in range(features.shape[0]):
        # trans=1 on G^T (the Fortran view of G) forms G G^T
        _blas_into(out[s].T, blas.ssyrk, 1.0, features[s].T, trans=1, lower=1)
    return out


def symmetric_times(upper: np.ndarray, features: np.ndarray) -> np.ndarray:
    """``(U_s + U_s^T) G_s`` per scale from U's upper triangle (BLAS ``ssymm``), U with a zero diagonal.

    The pair loss's gradient C with respect to Corr_f is upper triangular with a zero diagonal, and the gradient of
    its features is ``C G + C^T G``: one symmetric product, without writing C + C^T.

    Args:
        upper: Per scale, U on and above the diagonal (the diagonal zero); below it is not read. [S, P, P] float32.
        features: G per scale. [S, P, D] float32, C-contiguous.

    Returns:
        ``(U + U^T) G``. [S, P, D] float32.
    """
    from scipy.linalg import blas

    out = np.empty(features.shape, np.float32)
    for s in range(features.shape[0]):
        # in Fortran's view: out_s^T = G_s^T (U_s + U_s^T), the symmetric factor on the right (side=1)
        _blas_into(out[s].T, blas.ssymm, 1.0, upper[s].T, features[s].T, side=1, lower=1)
    return out


def _blas_into(target: np.ndarray, routine, *args, **kwargs) -> None:
    """Runs a scipy BLAS routine whose result is ``c`` with ``c=target``, writing into target's own memory.

    f2py returns the Fortran-ordered ``target`` itself when it can overwrite it; were the result ever a copy, it is
    copied back, so the caller's buffer holds it either way.
    """
    written = routine(*args, c=target, overwrite_c=1, **kwargs)
    if written is not target:
        target[...] = written


class _Buffers:
    """Reusable [S, P, P] float32 buffers for Corr_f and its gradient, reallocated only when the shape changes.

    One pair serves every pixel block of an iteration: :class:`PairLoss` turns a block's Corr_f gradient into the
    gradient of its features before the next block overwrites it, so the working set stays in cache.
    """

    def __init__(self):
        self.held: tuple[tuple[int, ...], torch.Tensor, torch.Tensor] | None = None

    def get(self, shape: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        if self.held is None or self.held[0] != shape:
            self.held = (shape, torch.empty(shape, dtype=torch.float32), torch.zeros(shape, dtype=torch.float32))
        return self.held[1], self.held[2]


def pixel_blocks(n_pixels: int, block_size: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Splits an iteration's pixels at random into blocks whose pairs form the loss.

    Args:
        n_pixels: P, the iteration's sampled pixels.
        block_size: The most pixels per block; ``>= P`` keeps one block, all pairs (SAGA), and draws nothing.
        rng: Random generator.

    Returns:
        ``ceil(P / block_size)`` index arrays of near-equal size (they differ by at most one), each sorted.
    """
    if block_size >= n_pixels:
        return [np.arange(n_pixels)]
    n_blocks = -(-n_pixels // block_size)
    return [np.sort(block) for block in np.array_split(rng.permutation(n_pixels), n_blocks)]


class PairLoss(torch.autograd.Function):
    """The correspondence loss as a function of the gated, normalised rendered features G [S, P, D].

    Forward: the upper triangle of ``Corr_f = G G^T`` (:func:`gram_upper`, into a reused buffer), then
    :func:`fused_pair_loss`, then already the gradient: with C = d loss / d Corr_f (upper triangular),
    ``d loss / d G = C G + C^T G = (C + C^T) G``, one symmetric product read off C's upper triangle
    (:func:`symmetric_times`) while C is in cache (a block's [S, P, D] gradient is kept, not its [S, P, P] C).
    Backward scales it by the incoming gradient.
    """

    @staticmethod
    def forward(ctx, gated, member, thresholds, mean_area, draw, config, buffers):  # noqa: D102
        corr, grad = buffers.get((gated.shape[0], gated.shape[1], gated.shape[1]))
        features = gated.detach().contiguous().numpy()
        # the kernels read Corr_f above the diagonal only, so its upper triangle is all that is computed
        gram_upper(features, corr.numpy())
        loss, _, _ = fused_pair_loss(member, thresholds, mean_area, corr.numpy(), draw, config, grad.numpy())
        # C G + C^T G = (C + C^T) G, read off C's upper triangle (its diagonal is zero)
        ctx.grad_gated = torch.from_numpy(symmetric_times(grad.numpy(), features))
        return gated.new_tensor(loss)

    @staticmethod
    def backward(ctx, grad_output):  # noqa: D102
        return ctx.grad_gated * grad_output, None, None, None, None, None, None


def reference_pair_loss(
    member: np.ndarray,
    thresholds: np.ndarray,
    mean_mask_area: np.ndarray,
    corr_f: torch.Tensor,
    draw: np.ndarray,
    config: "DistillConfig",
) -> torch.Tensor:
    """The same loss as :func:`fused_pair_loss` from the plain functions (torch autograd); for tests."""
    corr_m = torch.from_numpy(scale_correspondence_reference(member, thresholds)).to(torch.float32)
    weight = torch.from_numpy(pair_weights(mean_mask_area, config.max_pair_weight))
    positive_pairs, negative_pairs = select_pairs(
        corr_m, corr_f.detach(), torch.from_numpy(np.asarray(draw, np.float32)), config.hard_positive_below,
        config.hard_negative_above,
    )  # fmt: skip
    return correspondence_loss(corr_f, corr_m, weight, positive_pairs, negative_pairs, config.clamp_positive)

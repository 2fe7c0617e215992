"""Tests of the distill stage: scale quantiles, correspondence kernel vs reference, the loss by hand, sparse feature
rendering vs the rasterizer, determinism, bad inputs, and a two-box toy scene end to end (distill + cluster)."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import torch

from pointgs_stages import splat
from pointgs_stages.cluster import ClusterConfig
from pointgs_stages.cluster import run as cluster_run
from pointgs_stages.distill import mask_bounds, pair_loss, smoothing, sparse_rows, stage, view_weights
from pointgs_stages.distill.config import DistillConfig
from pointgs_stages.geometry import scale_gate
from pointgs_stages.io import GaussianCloud, read_h5, write_gaussians_ply, write_h5
from pointgs_stages.io.masks import pack_masks, unpack_mask

# --------------------------------------------------------------------------------------------------------------
# toy scene: two boxes of Gaussians seen by a ring of cameras, masks from rendering which box each pixel shows


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])  # rows: camera x, y, z in world coordinates
    w2c = np.eye(4)
    w2c[:3, :3] = rotation
    w2c[:3, 3] = -rotation @ eye
    return w2c.astype(np.float32)


def make_two_boxes(tmp_path, n_per_box=120, size=32, n_views=6, seed=0, levels=2):
    """Writes gaussians.ply, renders.h5, masks.h5 of two boxes; masks: each box (fine) and, with levels=2, both."""
    rng = np.random.default_rng(seed)
    centres = np.array([[-0.8, 0.0, 0.0], [0.8, 0.0, 0.0]])
    means = np.concatenate([c + rng.uniform(-0.35, 0.35, (n_per_box, 3)) for c in centres]).astype(np.float32)
    box_of = np.repeat([0, 1], n_per_box)
    n = len(means)
    colours = np.where(box_of[:, None] == 0, [0.9, 0.1, 0.1], [0.1, 0.1, 0.9]).astype(np.float32)
    cloud = GaussianCloud(
        means=means,
        sh_dc=((colours - 0.5) / 0.28209479177387814).astype(np.float32),
        sh_rest=np.zeros((n, 0, 3), np.float32),
        opacity_logits=np.full(n, 3.0, np.float32),
        log_scales=np.full((n, 3), np.log(0.12), np.float32),
        quats=np.tile(np.array([1, 0, 0, 0], np.float32), (n, 1)),
    )
    focal = size * 0.9
    K = np.array([[focal, 0, size / 2], [0, focal, size / 2], [0, 0, 1]], np.float32)
    w2cs = []
    for v in range(n_views):
        angle = 2 * np.pi * v / n_views + 0.3
        eye = np.array([4.0 * np.sin(angle) * 0.6, -4.0 * np.cos(angle), 1.2])
        w2cs.append(_look_at(eye, np.zeros(3)))
    w2cs = np.stack(w2cs)
    masks, views, levels_out, scales = [], [], [], []
    one_hot = torch.from_numpy(np.eye(2, dtype=np.float32)[box_of])
    for v in range(n_views):
        camera = splat.Camera(torch.from_numpy(w2cs[v]), torch.from_numpy(K), size, size)
        raster = splat.render_gaussians(
            torch.from_numpy(means), torch.from_numpy(cloud.quats), torch.from_numpy(cloud.log_scales),
            torch.from_numpy(cloud.opacity_logits), one_hot, camera, backend="reference",
        )  # fmt: skip
        colour = raster.color.detach().numpy()
        for box in range(2):
            mask = (colour[..., box] > colour[..., 1 - box]) & (raster.alpha.detach().numpy() > 0.5)
            if mask.sum() > 0:
                masks.append(mask), views.append(v), levels_out.append(0), scales.append(0.7)
        if levels == 2:
            mask = raster.alpha.detach().numpy() > 0.5
            masks.append(mask), views.append(v), levels_out.append(1), scales.append(2.3)
    runs, offsets = pack_masks(masks)
    paths = {"gaussians": tmp_path / "gaussians.ply", "renders": tmp_path / "renders.h5", "masks": tmp_path / "masks.h5"}
    write_gaussians_ply(paths["gaussians"], cloud)
    write_h5(
        paths["renders"], "render", {"K": K, "world_to_camera": w2cs},
        attrs={"width": size, "height": size, "n_gaussians": n},
    )  # fmt: skip
    write_h5(
        paths["masks"], "segment",
        {"runs": runs, "offsets": offsets, "view": np.array(views, np.int32), "level": np.array(levels_out, np.int16),
         "area": np.array([m.sum() for m in masks], np.int32), "scale": np.array(scales, np.float32)},
        attrs={"width": size, "height": size, "n_views": n_views, "masker": "test", "dropped_no_depth": 0},
    )  # fmt: skip
    return paths, box_of


TOY = dict(iterations=150, pixels_per_iter=200, knn_smooth=4, backend="reference", seed=0)


# --------------------------------------------------------------------------------------------------------------
# quantile transform and gate


def test_quantile_transform_maps_median_to_half_and_clips():
    scales = np.array([0.1, 0.2, 0.5, 1.0, 3.0])
    table = scale_gate.quantile_table(scales, 101)
    q = scale_gate.scale_to_quantile(np.array([0.5, 0.1, 3.0, 0.05, 10.0]), table)
    np.testing.assert_allclose(q, [0.5, 0.0, 1.0, 0.0, 1.0], atol=1e-6)
    # monotone between the sample scales
    grid = np.linspace(0.1, 3.0, 50)
    assert np.all(np.diff(scale_gate.scale_to_quantile(grid, table)) >= 0)


def test_quantile_transform_ties_map_to_block_middle():
    table = scale_gate.quantile_table(np.ones(7), 11)
    np.testing.assert_allclose(scale_gate.scale_to_quantile(np.array([1.0]), table), [0.5])


def test_gated_features_normalised_and_use_the_gate():
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(5, 4)).astype(np.float32)
    data = {"features": feats, "gate_weight": np.array([0, 0, 100, -100.0]), "gate_bias": np.array([50, -50, -40, 40.0])}
    out = scale_gate.gated_features(data, 0.4)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-6)
    # gate at 0.4: channel 0 open, 1 closed, 2 = sigmoid(0) half, 3 = sigmoid(0) half
    expected = feats * np.array([1.0, 0.0, 0.5, 0.5], np.float32)
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(out, expected, atol=1e-5)


# --------------------------------------------------------------------------------------------------------------
# correspondence, pair weights, loss


def test_correspondence_by_hand():
    # masks finest first: a0 = {0, 1}, a1 = {2}, a2 = {0, 1, 2, 3}
    member = np.array([[1, 1, 0, 0], [0, 0, 1, 0], [1, 1, 1, 1]], bool)
    corr = pair_loss.scale_correspondence_reference(member, np.array([0, 2, 3]))
    # t = 0: tightest masks are a0, a0, a1, a2 -> only pixels 0 and 1 pair up
    assert corr[0][0, 1] and not corr[0][0, 2] and not corr[0][2, 3] and not corr[0][0, 3]
    # t = 2: only a2 is coarse enough -> everyone together
    assert corr[1].all()
    # t = 3 (above the largest): any shared mask -> everyone shares a2
    assert corr[2].all()


def test_pair_weights_emphasise_small_masks():
    w = pair_loss.pair_weights(np.array([10.0, 10.0, 100.0]), 10.0)
    assert w[0, 1] == pytest.approx(10.0) and w[2, 2] == pytest.approx(1.0)
    assert 1.0 < w[0, 2] < 10.0
    np.testing.assert_array_equal(pair_loss.pair_weights(np.array([5.0, 5.0]), 10.0), np.ones((2, 2)))


def test_loss_equals_hand_computed_value_on_four_pixels():
    # 4 pixels, one scale; features in 2D: pixels 0,1 along x, pixel 2 at 60 degrees, pixel 3 along -x
    feats = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.5, np.sqrt(3) / 2], [-1.0, 0.0]])
    corr_f = (feats @ feats.T)[None]
    corr_m = torch.tensor([[1, 1, 0, 0], [1, 1, 0, 0], [0, 0, 1, 1], [0, 0, 1, 1]], dtype=torch.float32)[None]
    weight = torch.ones(4, 4)
    weight[0, 1] = 2.0
    upper = torch.ones(4, 4, dtype=torch.bool).triu(1)
    positive = upper & (corr_m[0] > 0)  # (0,1) w 2 sim 1 ; (2,3) w 1 sim -0.5
    negative = upper & (corr_m[0] == 0)  # (0,2) 0.5 ; (0,3) -1 ; (1,2) 0.5 ; (1,3) -1
    loss = pair_loss.correspondence_loss(corr_f, corr_m, weight, positive, negative, clamp_positive=True)
    # positive term: -(2*1 + 1*max(-0.5, 0)) / 2 = -1 ; negative term: (0.5 + 0 + 0.5 + 0) / 4 = 0.25
    assert float(loss) == pytest.approx(-0.75, abs=1e-6)
    unclamped = pair_loss.correspondence_loss(corr_f, corr_m, weight, positive, negative, clamp_positive=False)
    assert float(unclamped) == pytest.approx(-(2.0 - 0.5) / 2 + 0.25, abs=1e-6)


def test_select_pairs_keeps_hard_and_inconsistent_pairs():
    corr_m = torch.zeros(2, 4, 4)
    corr_m[:, 0, 1] = corr_m[:, 1, 0] = 1  # consistent positive
    corr_m[0, 2, 3] = corr_m[0, 3, 2] = 1  # inconsistent
    corr_f = torch.zeros(2, 4, 4)
    corr_f[:, 0, 1] = 0.1  # hard positive (< 0.75)
    corr_f[:, 0, 2] = 0.9  # hard negative (> 0.5)
    pos, neg = pair_loss.select_pairs(corr_m, corr_f, torch.full((4, 4), 0.99))
    assert pos[0, 1] and pos[2, 3] and neg[2, 3] and neg[0, 2]
    assert not pos.tril().any() and not neg.tril().any()


@pytest.mark.slow  # the first run compiles the numba kernels (cached afterwards)
@pytest.mark.parametrize("clamp_positive", [True, False])
@pytest.mark.parametrize("s_count", [5, 40])  # 40: past the 31 scales that int32 pair bits hold
def test_fused_pair_loss_matches_reference_loss_and_gradient(clamp_positive, s_count):
    rng = np.random.default_rng(5)
    m, p = 7, 60
    member = rng.random((m, p)) < 0.4
    member[rng.integers(0, m, p), np.arange(p)] = True  # every pixel in some mask
    thresholds = np.array([m, 3, 1, 5, 0]) if s_count == 5 else np.concatenate([[m], rng.integers(0, m, s_count - 2), [0]])
    areas = rng.uniform(10, 500, m)
    mean_area = (member * areas[:, None]).sum(0) / member.sum(0)
    feats = torch.nn.functional.normalize(torch.from_numpy(rng.normal(size=(s_count, p, 4)).astype(np.float32)), dim=-1)
    corr_f = (feats @ feats.transpose(1, 2)).requires_grad_(True)
    draw = rng.random((p, p)).astype(np.float32)
    config = DistillConfig(clamp_positive=clamp_positive)
    ref = pair_loss.reference_pair_loss(member, thresholds, mean_area, corr_f, draw, config)
    (ref_grad,) = torch.autograd.grad(ref, corr_f)
    loss, grad, counts = pair_loss.fused_pair_loss(member, thresholds, mean_area, corr_f.detach().numpy(), draw, config)
    assert counts["positive_pairs"] > 0 and counts["negative_pairs"] > 0 and counts["inconsistent"] > 0
    assert loss == pytest.approx(ref.item(), rel=1e-5, abs=1e-7)
    np.testing.assert_allclose(grad, ref_grad.numpy(), rtol=1e-5, atol=1e-8)
    # the autograd Function on the gated features gives the same loss and the chain rule through G G^T
    gated = feats.clone().requires_grad_(True)
    fn_loss = pair_loss.PairLoss.apply(gated, member, thresholds, mean_area, draw, config, pair_loss._Buffers())
    (fn_grad,) = torch.autograd.grad(fn_loss, gated)
    ref_g = gated.detach().clone().requires_grad_(True)
    ref2 = pair_loss.reference_pair_loss(member, thresholds, mean_area, ref_g @ ref_g.transpose(1, 2), draw, config)
    (ref_g_grad,) = torch.autograd.grad(ref2, ref_g)
    assert fn_loss.item() == pytest.approx(ref2.item(), rel=1e-5, abs=1e-7)
    torch.testing.assert_close(fn_grad, ref_g_grad, rtol=1e-4, atol=1e-6)


def test_pixel_blocks_partition_the_pixels_evenly():
    rng = np.random.default_rng(0)
    blocks = pair_loss.pixel_blocks(1003, 250, rng)
    assert len(blocks) == 5 and {len(b) for b in blocks} <= {200, 201}
    assert np.array_equal(np.sort(np.concatenate(blocks)), np.arange(1003))
    assert all(np.all(np.diff(b) > 0) for b in blocks)
    state = rng.bit_generator.state
    (whole,) = pair_loss.pixel_blocks(40, 40, rng)  # one block: all pairs, and no random draw
    assert np.array_equal(whole, np.arange(40)) and rng.bit_generator.state == state


@pytest.mark.parametrize("s_count", [1, 10])
@pytest.mark.parametrize("p", [1, 33, 250])
@pytest.mark.parametrize("dim", [4, 32])
def test_gram_upper_writes_the_upper_triangle_of_g_gt_and_keeps_the_rest(s_count, p, dim):
    # PairLoss reuses one buffer: what lies below the diagonal is stale and must be neither read nor needed
    rng = np.random.default_rng(p + dim)
    features = rng.normal(size=(s_count, p, dim)).astype(np.float32)
    stale = rng.normal(size=(s_count, p, p)).astype(np.float32)
    out = pair_loss.gram_upper(features, stale.copy())
    upper = np.triu(np.ones((p, p), dtype=bool))
    expected = features.astype(np.float64) @ features.astype(np.float64).transpose(0, 2, 1)
    np.testing.assert_allclose(out[:, upper], expected[:, upper], rtol=1e-5, atol=1e-5)
    assert np.array_equal(out[:, ~upper], stale[:, ~upper])


@pytest.mark.parametrize("s_count", [1, 10])
@pytest.mark.parametrize("p", [1, 33, 250])
@pytest.mark.parametrize("dim", [4, 32])
def test_symmetric_times_reads_the_upper_triangle_only(s_count, p, dim):
    rng = np.random.default_rng(p * dim)
    upper = np.triu(rng.normal(size=(s_count, p, p)).astype(np.float32), 1)
    with_stale = upper + np.tril(rng.normal(size=(s_count, p, p)).astype(np.float32), -1)
    features = rng.normal(size=(s_count, p, dim)).astype(np.float32)
    product = pair_loss.symmetric_times(with_stale, features)
    symmetric = (upper + upper.transpose(0, 2, 1)).astype(np.float64)
    assert product.dtype == np.float32 and product.shape == features.shape
    np.testing.assert_allclose(product, symmetric @ features, rtol=1e-4, atol=1e-4)


def test_blas_into_leaves_the_result_in_the_target_even_when_f2py_copies():
    from scipy.linalg import blas

    rng = np.random.default_rng(1)
    features = rng.normal(size=(40, 8)).astype(np.float32)
    in_place = np.zeros((40, 40), np.float32).T  # Fortran-ordered: overwritten where it lies
    copied = np.zeros((40, 40), np.float32)  # C-ordered: f2py works on a copy, which is copied back
    for target in (in_place, copied):
        pair_loss._blas_into(target, blas.ssyrk, 1.0, features.T, trans=1, lower=1)
        lower = np.tril(np.ones((40, 40), dtype=bool))  # BLAS's lower triangle, in the target's own indexing
        np.testing.assert_allclose(target[lower], (features @ features.T)[lower], rtol=1e-5, atol=1e-5)


@pytest.mark.slow  # compiles the fused kernels on a first run
def test_blocked_pair_loss_is_the_mean_of_the_blocks_reference_losses():
    # the blocks share one Corr_f buffer: each block's feature gradient must be taken before the next overwrites it
    rng = np.random.default_rng(3)
    m, p, s_count = 6, 90, 4
    member = rng.random((m, p)) < 0.4
    member[rng.integers(0, m, p), np.arange(p)] = True
    thresholds = np.array([m, 2, 4, 0])
    mean_area = rng.uniform(10, 500, p)
    feats = torch.nn.functional.normalize(torch.from_numpy(rng.normal(size=(s_count, p, 4)).astype(np.float32)), dim=-1)
    config = DistillConfig()
    blocks = pair_loss.pixel_blocks(p, 30, rng)
    draws = [rng.random((len(b), len(b))).astype(np.float32) for b in blocks]
    gated = feats.clone().requires_grad_(True)
    buffers = pair_loss._Buffers()
    loss = sum(
        pair_loss.PairLoss.apply(gated[:, torch.from_numpy(b)], member[:, b], thresholds, mean_area[b], d, config,
                                 buffers)  # fmt: skip
        for b, d in zip(blocks, draws)
    ) / len(blocks)
    (grad,) = torch.autograd.grad(loss, gated)
    ref_g = feats.clone().requires_grad_(True)
    ref = sum(
        pair_loss.reference_pair_loss(member[:, b], thresholds, mean_area[b], ref_g[:, b] @ ref_g[:, b].transpose(1, 2),
                                      d, config)  # fmt: skip
        for b, d in zip(blocks, draws)
    ) / len(blocks)
    (ref_grad,) = torch.autograd.grad(ref, ref_g)
    assert loss.item() == pytest.approx(ref.item(), rel=1e-5, abs=1e-7)
    torch.testing.assert_close(grad, ref_grad, rtol=1e-4, atol=1e-6)
    assert grad.abs().sum() > 0


def test_unit_rows_matches_torch_normalize_and_its_gradient():
    x = torch.randn(7, 5, dtype=torch.float64, requires_grad=True)
    torch.autograd.gradcheck(smoothing.unit_rows, (x,))
    torch.testing.assert_close(smoothing.unit_rows(x), torch.nn.functional.normalize(x, dim=-1))


def test_sample_scales_thresholds_and_ranges():
    scales = np.array([0.2, 0.5, 1.0, 2.0])
    rng = np.random.default_rng(0)
    for _ in range(20):
        t, s = pair_loss.sample_scales(scales, 6, rng)
        assert t[0] == 4 and t[-1] == 0 and len(t) == 6
        for ti, si in zip(t, s):
            if ti == 4:
                assert 1.0 <= si <= 4.0
            elif ti == 0:
                assert 0 <= si <= 0.2
            else:
                assert scales[ti - 1] <= si <= scales[ti]


# --------------------------------------------------------------------------------------------------------------
# sparse rendering agrees with the rasterizer


@pytest.mark.parametrize("backend", ["reference", "cpu"])
@pytest.mark.parametrize("pool_share", [1.0, 0.3])
def test_sparse_feature_render_matches_rasterizer(tmp_path, backend, pool_share):
    # the pool's rows (the rasterizer composites only the pool's pixels) render what the dense rasterizer renders
    rng = np.random.default_rng(1)
    n, size = 60, 24
    means = torch.from_numpy(rng.uniform(-1, 1, (n, 3)).astype(np.float32))
    quats = torch.from_numpy(rng.normal(size=(n, 4)).astype(np.float32))
    log_scales = torch.full((n, 3), float(np.log(0.15)))
    opacities = torch.full((n,), 0.7)
    K = torch.tensor([[20.0, 0, 12], [0, 20.0, 12], [0, 0, 1]])
    camera = splat.Camera(torch.from_numpy(_look_at(np.array([0.0, -4.0, 0.5]), np.zeros(3))), K, size, size)
    tensors = {"means": means, "quats": quats, "log_scales": log_scales, "opacities": opacities}
    pool = np.sort(rng.choice(size * size, size=int(pool_share * size * size), replace=False))
    pixel, gauss, weight = view_weights.composite_view_weights(tensors, camera, backend, 0.0, pool)
    view = view_weights.pool_weights(pixel, gauss, weight, pool, max_entries=10**6)
    feats = torch.from_numpy(rng.normal(size=(n, 5)).astype(np.float32))
    rows = np.arange(len(pool))
    out_row, g, w = view_weights.gather_rows(view, rows)
    sparse = torch.zeros(len(rows), 5).index_add_(0, torch.from_numpy(out_row), feats[g] * torch.from_numpy(w)[:, None])
    projected = splat.project_gaussians(means, quats, log_scales, camera)
    dense = splat.rasterize(projected, opacities, feats, camera, backend="reference").color.reshape(-1, 5)
    torch.testing.assert_close(sparse, dense.detach()[torch.from_numpy(pool)], atol=1e-5, rtol=1e-4)


def test_pool_weights_keeps_heaviest_entries_per_pixel():
    pixel = np.array([0, 0, 0, 3, 3, 5])
    gauss = np.array([1, 2, 3, 1, 4, 9])
    weight = np.array([0.1, 0.5, 0.3, 0.2, 0.05, 0.9], np.float32)
    view = view_weights.pool_weights(pixel, gauss, weight, np.array([0, 3, 4]), max_entries=2)
    np.testing.assert_array_equal(view.row_ptr, [0, 2, 4, 4])
    np.testing.assert_array_equal(view.gaussians, [2, 3, 1, 4])
    np.testing.assert_allclose(view.weights, [0.5, 0.3, 0.2, 0.05])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pool_weights_equals_reference_on_random_triplets(seed):
    rng = np.random.default_rng(seed)
    for trial in range(12):
        n_entries, n_pixels = int(rng.integers(0, 3000)), int(rng.integers(1, 300))
        pixel = rng.integers(0, n_pixels, n_entries)
        gauss = rng.integers(0, 50, n_entries)
        # even trials: few distinct weights, so ties decide which entries are kept and in which order
        weight = (rng.choice([0.1, 0.2, 0.5], n_entries) if trial % 2 == 0 else rng.random(n_entries)).astype(np.float32)
        pool = np.sort(rng.choice(n_pixels + 10, size=int(rng.integers(0, n_pixels + 10)), replace=False))
        max_entries = int(rng.integers(1, 100))  # rows keeping > 64 entries take the merge-sort path
        fast = view_weights.pool_weights(pixel, gauss, weight, pool, max_entries)
        reference = view_weights.pool_weights_reference(pixel, gauss, weight, pool, max_entries)
        for field in ("pixels", "row_ptr", "gaussians", "weights"):
            np.testing.assert_array_equal(getattr(fast, field), getattr(reference, field), err_msg=field)
            assert getattr(fast, field).dtype == getattr(reference, field).dtype


def test_covered_pixels_equals_union_of_decoded_masks():
    rng = np.random.default_rng(7)
    height, width = 9, 13
    masks = [rng.random((height, width)) < q for q in (0.05, 0.3, 0.6)]
    masks += [np.ones((height, width), bool), np.zeros((height, width), bool)]  # first run of zeros has length 0
    runs, offsets = pack_masks(masks)
    for subset in ([0], [1, 2], [0, 1, 2, 3], [4], [0, 4]):
        ids = np.array(subset)
        view = mask_bounds.view_masks(runs, offsets, ids, np.arange(len(masks), dtype=float), np.ones(len(masks)))
        expected = np.any([unpack_mask(runs, offsets, int(i), height, width) for i in ids], axis=0).ravel()
        np.testing.assert_array_equal(mask_bounds.covered_pixels(view, height * width), expected)


@pytest.mark.parametrize("order", ["sorted", "shuffled", "repeated"])
def test_membership_equals_decoded_masks(order):
    # the merge walk needs ascending pixels (distill's pool rows); any other order falls back to searchsorted
    rng = np.random.default_rng(11)
    height, width = 9, 13
    masks = [rng.random((height, width)) < q for q in (0.05, 0.3, 0.6)]
    masks += [np.ones((height, width), bool), np.zeros((height, width), bool)]
    runs, offsets = pack_masks(masks)
    scales = np.array([3.0, 1.0, 2.0, 5.0, 4.0])  # view_masks orders them finest first
    view = mask_bounds.view_masks(runs, offsets, np.arange(len(masks)), scales, np.ones(len(masks)))
    pixels = np.sort(rng.choice(height * width, size=60, replace=False))
    if order == "shuffled":
        pixels = rng.permutation(pixels)
    elif order == "repeated":
        pixels = np.sort(np.concatenate([pixels, pixels[:7], [0, height * width - 1]]))
    decoded = np.array([unpack_mask(runs, offsets, int(i), height, width).ravel() for i in np.argsort(scales)])
    member = mask_bounds.membership(view, pixels)
    assert member.dtype == bool and member.shape == (len(masks), len(pixels))
    np.testing.assert_array_equal(member, decoded[:, pixels])
    np.testing.assert_array_equal(member, mask_bounds.membership_reference(view, pixels))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tightest_masks_equals_reference(seed):
    rng = np.random.default_rng(seed)
    m, p = int(rng.integers(0, 12)), int(rng.integers(1, 200))
    member = rng.random((m, p)) < rng.uniform(0.05, 0.6)
    thresholds = rng.integers(0, m + 1, 10)  # m: above every mask
    fast = pair_loss.tightest_masks(member, thresholds)
    assert fast.dtype == np.int32
    np.testing.assert_array_equal(fast, pair_loss.tightest_masks_reference(member, thresholds))


def test_bad_rle_mask_is_named(tmp_path, capsys):
    paths, _ = make_two_boxes(tmp_path, n_per_box=10, size=16, n_views=2)
    with h5py.File(paths["masks"], "r+") as f:
        runs = f["runs"][()]
        runs[f["offsets"][1] - 1] += 3  # mask 0's runs no longer sum to 16 x 16
        f["runs"][...] = runs
    assert _run_distill(paths, tmp_path / "f.h5", **dict(TOY, iterations=2)) == 2
    assert "mask 0 of view 0 is not a 16x16 RLE mask" in capsys.readouterr().err


def test_bag_sum_matches_embedding_bag_and_its_gradient():
    rng = np.random.default_rng(3)
    table = torch.from_numpy(rng.normal(size=(40, 6)).astype(np.float32)).requires_grad_(True)
    counts = rng.integers(0, 5, 25)  # some empty bags
    bag_ptr = np.concatenate([[0], np.cumsum(counts)])
    index = rng.integers(0, 40, bag_ptr[-1])
    weight = rng.random(bag_ptr[-1]).astype(np.float32)
    out = sparse_rows.bag_sum(table, bag_ptr, index, weight)
    upstream = torch.from_numpy(rng.normal(size=out.shape).astype(np.float32))
    (grad,) = torch.autograd.grad((out * upstream).sum(), table)
    ref_table = table.detach().clone().requires_grad_(True)
    ref = torch.nn.functional.embedding_bag(
        torch.from_numpy(index), ref_table, torch.from_numpy(bag_ptr[:-1]), mode="sum",
        per_sample_weights=torch.from_numpy(weight),
    )  # fmt: skip
    (ref_grad,) = torch.autograd.grad((ref * upstream).sum(), ref_table)
    torch.testing.assert_close(out, ref.detach(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(grad, ref_grad, rtol=1e-5, atol=1e-6)


def test_unique_inverse_equals_numpy_unique():
    values = np.random.default_rng(4).integers(0, 1000, 5000)
    unique, inverse = sparse_rows.unique_inverse(values, 1000)
    ref_unique, ref_inverse = np.unique(values, return_inverse=True)
    np.testing.assert_array_equal(unique, ref_unique)
    np.testing.assert_array_equal(inverse, ref_inverse)
    np.testing.assert_array_equal(unique[inverse], values)


def test_lazy_adam_equals_sparse_adam():
    rng = np.random.default_rng(6)
    start = torch.from_numpy(rng.normal(size=(30, 4)).astype(np.float32))
    embedding = torch.nn.Embedding(30, 4, sparse=True)
    with torch.no_grad():
        embedding.weight.copy_(start)
    sparse_adam = torch.optim.SparseAdam(list(embedding.parameters()), lr=0.01)
    table = start.clone()
    lazy = sparse_rows.LazyAdam(table, lr=0.01)
    for _ in range(5):
        rows = torch.from_numpy(np.sort(rng.choice(30, size=8, replace=False)))
        target = torch.from_numpy(rng.normal(size=(8, 4)).astype(np.float32))
        sparse_adam.zero_grad()
        ((embedding(rows) - target) ** 2).sum().backward()
        sparse_adam.step()
        leaf = table[rows].requires_grad_(True)
        ((leaf - target) ** 2).sum().backward()
        lazy.step(rows, leaf.grad)
    torch.testing.assert_close(table, embedding.weight.detach(), rtol=0, atol=1e-7)


# --------------------------------------------------------------------------------------------------------------
# stage runs


def _run_distill(paths, out, **config):
    rc = stage.main(
        ["--gaussians", str(paths["gaussians"]), "--renders", str(paths["renders"]), "--masks", str(paths["masks"]),
         "--features", str(out), "--config", json.dumps(config)]
    )  # fmt: skip
    return rc


@pytest.mark.slow
def test_two_boxes_features_separate_and_cluster_into_two(tmp_path):
    paths, box_of = make_two_boxes(tmp_path)
    out = tmp_path / "features.h5"
    assert _run_distill(paths, out, **TOY) == 0
    data, _ = read_h5(out, "distill")
    assert data["features"].shape == (len(box_of), 32) and data["loss"].shape == (TOY["iterations"],)
    np.testing.assert_allclose(np.linalg.norm(data["features"], axis=1), 1.0, atol=1e-4)
    assert data["loss"][-30:].mean() < data["loss"][:30].mean()
    fine = float(scale_gate.scale_to_quantile(np.array([0.7]), data["scale_quantiles"])[0])
    gated = scale_gate.gated_features(data, fine)
    sim = gated @ gated.T
    same = box_of[:, None] == box_of[None, :]
    assert sim[same].mean() > sim[~same].mean() + 0.3
    # cluster stage at the fine scale's quantile finds the two boxes
    labels_path = tmp_path / "gaussian_labels.h5"
    cluster_run(
        ClusterConfig(scale_gate=fine, sample_fraction=1.0, min_samples_count=10), 1,
        features=out, gaussians=paths["gaussians"], labels=labels_path,
    )  # fmt: skip
    labels_data, attrs = read_h5(labels_path, "cluster")
    labels = labels_data["labels"]
    assert attrs["n_clusters"] == 2
    for box in range(2):
        values, counts = np.unique(labels[box_of == box], return_counts=True)
        assert counts.max() >= 0.95 * (box_of == box).sum()
    assert len(set(labels[box_of == 0]) & set(labels[box_of == 1])) == 0 or (
        np.bincount(labels[box_of == 0]).argmax() != np.bincount(labels[box_of == 1]).argmax()
    )


@pytest.mark.slow
def test_same_seed_same_features(tmp_path):
    paths, _ = make_two_boxes(tmp_path, n_per_box=40, size=24, n_views=3)
    config = dict(TOY, iterations=20, pixels_per_iter=100)
    assert _run_distill(paths, tmp_path / "a.h5", **config) == 0
    assert _run_distill(paths, tmp_path / "b.h5", **config) == 0
    assert _run_distill(paths, tmp_path / "c.h5", **dict(config, seed=1)) == 0
    a, _ = read_h5(tmp_path / "a.h5", "distill")
    b, _ = read_h5(tmp_path / "b.h5", "distill")
    c, _ = read_h5(tmp_path / "c.h5", "distill")
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    assert not np.allclose(a["features"], c["features"])


def test_no_masks_at_all_is_a_clear_error(tmp_path, capsys):
    paths, _ = make_two_boxes(tmp_path, n_per_box=10, size=16, n_views=2)
    write_h5(
        paths["masks"], "segment",
        {"runs": np.zeros(0, np.int32), "offsets": np.zeros(1, np.int64), "view": np.zeros(0, np.int32),
         "level": np.zeros(0, np.int16), "area": np.zeros(0, np.int32), "scale": np.zeros(0, np.float32)},
        attrs={"width": 16, "height": 16, "n_views": 2, "masker": "test", "dropped_no_depth": 0},
    )  # fmt: skip
    out = tmp_path / "features.h5"
    assert _run_distill(paths, out, **dict(TOY, iterations=2)) == 2
    assert "holds no masks" in capsys.readouterr().err
    assert not out.exists()


def test_single_mask_is_handled(tmp_path):
    paths, box_of = make_two_boxes(tmp_path, n_per_box=15, size=16, n_views=2, levels=2)
    with h5py.File(paths["masks"], "r") as f:
        runs, offsets = f["runs"][()], f["offsets"][()]
        views, scale, area = f["view"][()], f["scale"][()], f["area"][()]
    last = len(views) - 1  # the union mask of the last view
    write_h5(
        paths["masks"], "segment",
        {"runs": runs[offsets[last] : offsets[last + 1]], "offsets": np.array([0, offsets[last + 1] - offsets[last]]),
         "view": views[last:], "level": np.array([1], np.int16), "area": area[last:], "scale": scale[last:]},
        attrs={"width": 16, "height": 16, "n_views": 2, "masker": "test", "dropped_no_depth": 0},
    )  # fmt: skip
    out = tmp_path / "features.h5"
    assert _run_distill(paths, out, **dict(TOY, iterations=10, pixels_per_iter=50)) == 0
    data, _ = read_h5(out, "distill")
    assert np.all(np.isfinite(data["loss"])) and np.all(np.isfinite(data["features"]))
    np.testing.assert_allclose(data["scale_quantiles"], scale[last])


def test_bad_config_key_is_refused(tmp_path, capsys):
    paths, _ = make_two_boxes(tmp_path, n_per_box=10, size=16, n_views=2)
    assert _run_distill(paths, tmp_path / "f.h5", iteratons=3) == 2
    assert "distill.iteratons" in capsys.readouterr().err
    with pytest.raises(Exception, match="pixels_per_iter"):
        DistillConfig(pixels_per_iter=0)
    with pytest.raises(Exception, match="backend"):
        DistillConfig(backend="opengl")


def test_bench_distill_runs_at_a_small_size():
    """``bench/distill.py`` drives the stage through its public functions; a signature change there must not leave
    the bench broken (it was, once: ``composite_view_weights`` gained its ``pixels`` argument)."""
    import subprocess
    import sys
    from pathlib import Path

    bench = Path(__file__).resolve().parents[1] / "bench" / "distill.py"
    done = subprocess.run(
        [sys.executable, str(bench), "--gaussians", "3000", "--views", "8", "--iterations", "20", "--size", "64"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert "seconds per iteration" in done.stdout

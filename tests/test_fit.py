"""Tests of the fit stage: initialisation, densification, the hold-out split, a real tiny fit
and bad inputs."""

import json
import math

import numpy as np
import pytest
import torch

from pointgs_stages.errors import ConfigError, InputError
from pointgs_stages.fit import densify, stage, training, views
from pointgs_stages.fit.config import FitConfig
from pointgs_stages.fit.model import expon_lr, voxel_downsample
from pointgs_stages.geometry import cameras
from pointgs_stages.io import read_gaussians_ply, write_h5
from pointgs_stages.splat import Camera, make_camera, render_gaussians
from pointgs_stages.splat.model import PARAM_NAMES, GaussianModel, initial_log_scales

TINY_SIZE = 48
TINY_VIEWS = 16


def tiny_scene_points(n_side: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A checkered floor and an upright shaded wall: xyz [N, 3], rgb [N, 3] in [0, 1]."""
    g = (np.arange(n_side) + 0.5) / n_side * 2 - 1
    gx, gy = np.meshgrid(g, g)
    floor = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1)
    checker = ((np.floor((gx.ravel() + 1) * 2) + np.floor((gy.ravel() + 1) * 2)) % 2)[:, None]
    floor_rgb = checker * [0.9, 0.8, 0.2] + (1 - checker) * [0.1, 0.3, 0.8]
    h = (np.arange(n_side // 2) + 0.5) / (n_side // 2) * 0.8 - 0.4
    hx, hz = np.meshgrid(h, h + 0.45)
    wall = np.stack([hx.ravel(), np.zeros(hx.size), hz.ravel()], 1)
    wall_rgb = np.array([0.8, 0.2, 0.2]) * (0.5 + 0.5 * hz.ravel()[:, None])
    return np.concatenate([floor, wall]), np.clip(np.concatenate([floor_rgb, wall_rgb]), 0, 1)


def tiny_cameras(n_views: int = TINY_VIEWS, size: int = TINY_SIZE) -> tuple[np.ndarray, np.ndarray]:
    K = cameras.intrinsics(size, size, 60.0)
    _, world_to_camera, _, _ = cameras.surround_trajectory(
        np.array([0.0, 0.0, 0.2]), 3.0, n_views, 25.0, 3.0, 360.0 / n_views, up=np.array([0.0, 0.0, 1.0])
    )
    return K, world_to_camera


def render_truth(xyz, rgb, K, world_to_camera, size):
    """Renders opaque ground-truth Gaussians at the points: rgb [V, H, W, 3] u8 and depth [V, H, W] (0 = empty)."""
    log_scale = initial_log_scales(xyz) + 0.2
    means = torch.tensor(xyz, dtype=torch.float32)
    quats = torch.tensor([[1.0, 0, 0, 0]]).repeat(len(xyz), 1)
    log_scales = torch.tensor(np.repeat(log_scale[:, None], 3, 1), dtype=torch.float32)
    logits = torch.full((len(xyz),), 3.0)
    colours = torch.tensor(rgb, dtype=torch.float32)
    images, depths = [], []
    for w2c in world_to_camera:
        camera = Camera(torch.tensor(w2c, dtype=torch.float32), torch.tensor(K, dtype=torch.float32), size, size)
        r = render_gaussians(means, quats, log_scales, logits, colours, camera, backend="cpu")
        alpha = r.alpha.numpy()
        images.append(np.round(r.color.clamp(0, 1).numpy() * 255).astype(np.uint8))
        depths.append(np.where(alpha > 0.5, r.depth.numpy() / np.maximum(alpha, 1e-9), 0.0))
    return np.stack(images), np.stack(depths).astype(np.float32)


def write_tiny_inputs(directory, n_views=TINY_VIEWS, size=TINY_SIZE, **overrides):
    """points.h5 and views.h5 of the tiny scene; ``overrides`` replace views.h5 datasets."""
    xyz, rgb = tiny_scene_points()
    K, world_to_camera = tiny_cameras(n_views, size)
    images, depths = render_truth(xyz, rgb, K, world_to_camera, size)
    points_path, views_path = directory / "points.h5", directory / "views.h5"
    write_h5(points_path, "ingest", {"xyz": xyz.astype(np.float32), "rgb": np.round(rgb * 255).astype(np.uint8)})
    datasets = {
        "K": K.astype(np.float32), "world_to_camera": world_to_camera.astype(np.float32), "rgb": images,
        "depth": depths, "index": np.full(depths.shape, -1, np.int32), "point_index": np.arange(len(xyz), dtype=np.int32),
    }  # fmt: skip
    datasets.update(overrides)
    write_h5(views_path, "project", datasets, attrs={"width": size, "height": size, "part": "p0", "trajectory": {}})
    return points_path, views_path


@pytest.fixture(scope="module")
def tiny_inputs(tmp_path_factory):
    return write_tiny_inputs(tmp_path_factory.mktemp("tiny"))


# ---------------------------------------------------------------------------------------------------------------


def test_holdout_split_every_eighth():
    train, held = views.holdout_split(17, 8)
    assert held.tolist() == [0, 8, 16]
    assert sorted(train.tolist() + held.tolist()) == list(range(17))
    assert views.holdout_split(5, 0)[1].size == 0
    assert views.holdout_split(1, 8)[0].tolist() == [0]  # a single view trains


def test_initial_scale_is_neighbour_spacing():
    g = np.arange(6) * 0.1
    grid = np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3)
    log_scale = initial_log_scales(grid)
    interior = np.all((grid > 0.05) & (grid < 0.45), axis=1)
    np.testing.assert_allclose(np.exp(log_scale[interior]), 0.1, rtol=1e-6)


def test_voxel_downsample_respects_budget():
    rng = np.random.default_rng(0)
    xyz = rng.random((20000, 3))
    rgb = np.repeat(xyz[:, :1], 3, axis=1)  # colour = x, so voxel means keep colour = mean x
    down_xyz, down_rgb = voxel_downsample(xyz, rgb, 1000)
    assert 500 <= len(down_xyz) <= 1000
    np.testing.assert_allclose(down_rgb[:, 0], down_xyz[:, 0], atol=1e-12)
    same = voxel_downsample(xyz[:10], rgb[:10], 1000)
    assert same[0] is xyz[:10].base or np.array_equal(same[0], xyz[:10])


def _three_gaussians() -> GaussianModel:
    cloud = {
        "means": torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]]),
        "sh_dc": torch.zeros(3, 3),
        "sh_rest": torch.zeros(3, 0, 3),
        "opacity_logits": torch.tensor([0.0, 0.0, 0.0]),
        "log_scales": torch.log(torch.tensor([[0.001] * 3, [0.5, 0.1, 0.1], [0.5] * 3])),
        "quats": torch.tensor([[1.0, 0, 0, 0]]).repeat(3, 1),
    }
    return GaussianModel(cloud)


def test_densify_clones_small_and_splits_large():
    model = _three_gaussians()
    model.exp_avg["means"] += 1.0  # state of survivors must follow them
    grads = torch.tensor([1e-3, 1e-3, 1e-5])  # 0 small+high: clone, 1 large+high: split, 2 low: untouched
    result = densify.densify_and_prune(model, grads, 2e-4, extent=1.0, percent_dense=0.01, max_gaussians=100,
                                   min_opacity=0.005, max_world_scale=None,
                                   generator=torch.Generator().manual_seed(0))  # fmt: skip
    assert (result.cloned, result.split, result.pruned) == (1, 1, 0)
    means = model.params["means"].detach()
    scales = model.params["log_scales"].detach().exp()
    assert len(model) == 5  # original small + untouched + clone + two children (the split parent is gone)
    # kept originals (small, untouched) first, then the clone, then the children
    np.testing.assert_allclose(means[0].numpy(), [0, 0, 0])
    np.testing.assert_allclose(means[1].numpy(), [2, 0, 0])
    np.testing.assert_allclose(means[2].numpy(), [0, 0, 0])
    np.testing.assert_allclose(scales[3:].numpy(), np.tile([0.5 / 1.6, 0.1 / 1.6, 0.1 / 1.6], (2, 1)), rtol=1e-5)
    offsets = (means[3:] - torch.tensor([1.0, 0, 0])).abs()
    assert torch.all(offsets <= torch.tensor([0.5, 0.1, 0.1]) * 4)  # drawn from the parent's distribution
    assert not torch.allclose(means[3], means[4])
    assert model.exp_avg["means"][:2].eq(1.0).all() and model.exp_avg["means"][2:].eq(0.0).all()
    assert all(len(model.exp_avg[k]) == 5 and len(model.exp_avg_sq[k]) == 5 for k in PARAM_NAMES)


def test_densify_cap_takes_largest_gradients_and_prunes_transparent():
    model = _three_gaussians()
    with torch.no_grad():
        model.params["opacity_logits"][2] = -10.0  # transparent: pruned
    grads = torch.tensor([5e-4, 1e-3, 1e-5])
    result = densify.densify_and_prune(model, grads, 2e-4, 1.0, 0.01, max_gaussians=4, min_opacity=0.005,
                                   max_world_scale=None)  # fmt: skip
    assert (result.cloned, result.split, result.pruned) == (0, 1, 1)  # room for one: the larger gradient (split)
    assert len(model) == 3  # small original + 2 children


def test_densify_prunes_huge_gaussians_after_reset():
    model = _three_gaussians()
    result = densify.densify_and_prune(model, torch.zeros(3), 2e-4, 1.0, 0.01, 100, 0.005, max_world_scale=0.3)
    assert result.pruned == 2 and len(model) == 1


def test_adam_moves_against_gradient_and_reset_caps_opacity():
    model = _three_gaussians()
    loss = (model.params["means"] ** 2).sum() + model.params["opacity_logits"].sum()
    loss.backward()
    before = model.params["means"].detach().clone()
    model.adam_step({k: 0.1 for k in PARAM_NAMES})
    moved = model.params["means"].detach() - before
    assert torch.all(moved[1:, 0] < 0) and torch.allclose(moved[1:, 0], torch.tensor([-0.1, -0.1]), atol=1e-6)
    model.reset_opacity(0.01)
    assert torch.sigmoid(model.params["opacity_logits"]).max() <= 0.01 + 1e-6


def test_expon_lr_endpoints():
    assert expon_lr(0, 100, 1e-2, 1e-4) == pytest.approx(1e-2)
    assert expon_lr(100, 100, 1e-2, 1e-4) == pytest.approx(1e-4)
    assert expon_lr(50, 100, 1e-2, 1e-4) == pytest.approx(1e-3)


def test_hole_masks_keep_background_and_drop_holes():
    depth = np.zeros((1, 20, 20), np.float32)
    depth[0, 5:15, 5:15] = 1.0
    depth[0, 9, 9] = 0.0  # a one-pixel hole inside the surface
    mask = views.fit_masks(depth, 2)[0]
    assert not mask[9, 9]  # hole: not fitted
    assert mask[0, 0] and mask[19, 19]  # background far away: fitted
    assert mask[5:15, 5:15].sum() == 99  # all foreground fitted


# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_fit_tiny_scene_raises_psnr(tiny_inputs, tmp_path):
    points_path, views_path = tiny_inputs
    # one densification step, capped: a few hundred Gaussians need no more, and each step disturbs the fit;
    # from 3D-GS's faint start (opacity 0.1, ~12 dB) so that the optimiser has to do the work (the default 0.5
    # starts this scene at ~18 dB)
    config = FitConfig(iterations=100, densify_from=50, densify_until=50, densify_every=50, opacity_reset_every=0,
                       max_gaussians=300, backend="cpu", log_every=50, init_opacity=0.1)  # fmt: skip
    gaussians, metrics = tmp_path / "gaussians.ply", tmp_path / "fit.json"
    out = stage.run(config, points=points_path, views=views_path, gaussians=gaussians, metrics=metrics)

    view_set = views.load_views(views_path)
    xyz, rgb = views.load_part_points(points_path, view_set.point_index, views_path)
    initial = GaussianModel.from_points(xyz, rgb, 0, config.init_opacity)
    cams = [make_camera(w, view_set.K, TINY_SIZE, TINY_SIZE) for w in view_set.world_to_camera]
    masks = views.fit_masks(view_set.depth, config.hole_close_px)
    held = views.holdout_split(len(view_set), 8)[1]
    psnr_initial = training.evaluate(initial, view_set, masks, "cpu", torch.zeros(3), cams).psnr(held)

    assert out["psnr_heldout"] > psnr_initial + 6.0  # about 12 dB -> 22 dB
    assert out["psnr_heldout"] > 20.0
    assert out["loss_last"] < 0.5 * out["loss_first"]
    assert out["n_initial"] == len(xyz) and out["n_densified"] > 0
    cloud = read_gaussians_ply(gaussians)
    # each clone and each split (two children replace the parent) adds one Gaussian
    assert out["n_densified"] == out["n_cloned"] + out["n_split"]
    assert len(cloud) == out["n_final"] == (
        out["n_initial"] + out["n_densified"] - out["n_pruned_opacity"]
    )
    saved = json.loads(metrics.read_text())
    for key in ("psnr_heldout", "psnr_train", "n_initial", "n_final", "n_densified",
                "iterations", "seconds", "peak_rss_mb", "backend"):  # fmt: skip
        assert key in saved
    assert saved["backend"] == "cpu" and saved["iterations"] == 100
    np.testing.assert_allclose(np.linalg.norm(cloud.quats, axis=1), 1.0, rtol=1e-5)


def test_cli_refuses_mismatched_view_counts(tmp_path):
    xyz, rgb = tiny_scene_points()
    K, world_to_camera = tiny_cameras(10, 16)
    points_path = tmp_path / "points.h5"
    write_h5(points_path, "ingest", {"xyz": xyz.astype(np.float32), "rgb": np.zeros((len(xyz), 3), np.uint8)})
    views_path = tmp_path / "views.h5"
    write_h5(views_path, "project", {
        "K": K, "world_to_camera": world_to_camera[:9], "rgb": np.zeros((10, 16, 16, 3), np.uint8),
        "depth": np.zeros((10, 16, 16), np.float32), "index": np.zeros((10, 16, 16), np.int32),
        "point_index": np.arange(len(xyz), dtype=np.int32),
    }, attrs={"width": 16, "height": 16})  # fmt: skip
    out = tmp_path / "out"
    argv = ["--points", str(points_path), "--views", str(views_path), "--gaussians", str(out / "g.ply"),
            "--metrics", str(out / "fit.json")]  # fmt: skip
    assert stage.main(argv) == 2
    assert not (out / "g.ply").exists() and not (out / "fit.json").exists()
    with pytest.raises(InputError, match=r"views\.h5.*world_to_camera has 9, rgb 10"):
        views.load_views(views_path)


def _views_with(tmp_path, world_to_camera=None, point_index=None, K=None, depth=None):
    xyz, _ = tiny_scene_points()
    K0, w2c0 = tiny_cameras(4, 16)
    views_path = tmp_path / "views.h5"
    n = len(w2c0)
    write_h5(views_path, "project", {
        "K": K0 if K is None else K, "world_to_camera": w2c0 if world_to_camera is None else world_to_camera,
        "rgb": np.zeros((n, 16, 16, 3), np.uint8),
        "depth": np.zeros((n, 16, 16), np.float32) if depth is None else depth,
        "index": np.zeros((n, 16, 16), np.int32),
        "point_index": np.arange(len(xyz), dtype=np.int32) if point_index is None else point_index,
    }, attrs={"width": 16, "height": 16})  # fmt: skip
    points_path = tmp_path / "points.h5"
    write_h5(points_path, "ingest", {"xyz": xyz.astype(np.float32), "rgb": np.zeros((len(xyz), 3), np.uint8)})
    return points_path, views_path


def test_bad_views_are_refused(tmp_path):
    _, w2c = tiny_cameras(4, 16)
    nan_w2c = w2c.copy()
    nan_w2c[1, 0, 0] = np.nan
    _, path = _views_with(tmp_path, world_to_camera=nan_w2c)
    with pytest.raises(InputError, match="views.h5: K or world_to_camera holds NaN"):
        views.load_views(path)
    _, path = _views_with(tmp_path, depth=np.zeros((4, 16, 17), np.float32))
    with pytest.raises(InputError, match="image size disagrees"):
        views.load_views(path)
    points, path = _views_with(tmp_path, point_index=np.array([0, 10_000], np.int32))
    with pytest.raises(InputError, match="point_index ranges 0..10000"):
        views.load_part_points(points, views.load_views(path).point_index, path)


def test_every_gaussian_behind_the_camera_is_refused(tmp_path):
    _, w2c = tiny_cameras(4, 16)
    turned = w2c.copy()
    turned[2, 2, :] *= -1  # view 2's z axis reversed: it looks away from the scene
    points, path = _views_with(tmp_path, world_to_camera=turned)
    view_set = views.load_views(path)
    xyz, rgb = views.load_part_points(points, view_set.point_index, path)
    with pytest.raises(InputError, match=r"behind the camera in 1 of 4 views \(first: view 2\)"):
        training.fit_gaussians(FitConfig(iterations=1, backend="cpu"), view_set, xyz, rgb, source=str(path))


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="fit.sh_degree"):
        FitConfig(sh_degree=4)
    with pytest.raises(ConfigError, match="fit.background"):
        FitConfig(background=[0.0, 0.0])
    with pytest.raises(ConfigError, match="fit.iterations"):
        FitConfig(iterations=0)


def test_sh_colour_matches_dc_for_degree_zero_coefficients():
    model = _three_gaussians()
    degree3 = GaussianModel({**model.params, "sh_rest": torch.zeros(3, 15, 3)})
    w2c = torch.eye(4)
    torch.testing.assert_close(degree3.colors(w2c), model.colors(w2c))
    assert math.isclose(float(model.colors(w2c)[0, 0].detach()), 0.5)


@pytest.mark.slow
def test_fit_stops_when_validation_psnr_stops_improving(tiny_inputs, tmp_path):
    points_path, views_path = tiny_inputs
    base = dict(iterations=200, densify_from=50, densify_until=50, densify_every=50, max_gaussians=300,
                backend="cpu", log_every=50, validate_every=25)  # fmt: skip
    # no gain of 100 dB is possible: the first measurement (75) has nothing to compare with, the second (100) stops
    out = stage.run(FitConfig(**base, stop_min_gain_db=100.0), points=points_path, views=views_path,
                    gaussians=tmp_path / "a.ply", metrics=tmp_path / "a.json")  # fmt: skip
    assert out["iterations_run"] == 100 and [it for it, _ in out["validation_curve"]] == [75, 100]
    held = views.holdout_split(TINY_VIEWS, 8)[1]
    # validation and reported views split the held-out views
    assert out["n_validation_views"] == len(held[1::2]) > 0
    assert out["n_heldout_views"] + out["n_validation_views"] == len(held)
    # without measurements it runs every iteration, and reports on all held-out views
    out = stage.run(FitConfig(**dict(base, validate_every=0, iterations=120)), points=points_path,
                    views=views_path, gaussians=tmp_path / "b.ply", metrics=tmp_path / "b.json")  # fmt: skip
    assert out["iterations_run"] == 120 and out["validation_curve"] == [] and out["n_heldout_views"] == len(held)
    with pytest.raises(ConfigError, match="fit.stop_min_gain_db"):
        FitConfig(stop_min_gain_db=-1.0)


def test_fit_gives_the_same_gaussians_on_one_and_two_threads(tiny_inputs):
    """The rasterizer's parallel loops write per tile and per entry (no reduction across threads), so a fit's
    thread count (``--set-threads fit=N``) is no rounding-level change: the Gaussians are the same bits."""
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread here")
    points_path, views_path = tiny_inputs
    view_set = views.load_views(views_path)
    xyz, rgb = views.load_part_points(points_path, view_set.point_index, views_path)
    config = FitConfig(iterations=30, densify_from=10, densify_until=20, densify_every=10, validate_every=0,
                       backend="cpu", log_every=50)  # fmt: skip
    params = []
    torch_threads, numba_threads = torch.get_num_threads(), numba.get_num_threads()
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            numba.set_num_threads(threads)
            model = training.fit_gaussians(config, view_set, xyz, rgb).model
            params.append({name: value.detach().numpy().copy() for name, value in model.params.items()})
    finally:
        torch.set_num_threads(torch_threads)
        numba.set_num_threads(numba_threads)
    assert params[0].keys() == params[1].keys()
    for name in params[0]:
        np.testing.assert_array_equal(params[0][name], params[1][name], err_msg=name)

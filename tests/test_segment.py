"""Tests of the segment stage: graph masks on ray-cast synthetic renders, mask scales, SAM adapter, masks.h5."""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import numpy as np
import pytest

from pointgs_stages.cli import config_from_dict
from pointgs_stages.errors import ConfigError, InputError
from pointgs_stages.geometry.cameras import backproject, camera_to_world
from pointgs_stages.io.h5 import read_h5, write_h5
from pointgs_stages.segment.config import SegmentConfig, valid_pixels
from pointgs_stages.segment.depth_geometry import depth_normals, depth_normals_fast
from pointgs_stages.geometry.felzenszwalb import felzenszwalb_levels, felzenszwalb_levels_reference
from pointgs_stages.segment.felzenszwalb import merge_regions, merge_regions_reference, region_boundaries
from pointgs_stages.segment.graph_masker import (
    edge_features,
    edge_weights_reference,
    graph_edges,
    graph_partitions,
    graph_view_masks,
)
from pointgs_stages.segment.mask_scales import mask_scale, partition_scales, partition_scales_fast
from pointgs_stages.segment.masks_file import MaskFile, load_view_masks
from pointgs_stages.segment.sam import make_sam_generator, sam_view_masks
from pointgs_stages.segment.stage import main, run

from helpers import BOX_ROOM, WALL_RGB, look_camera, raycast, write_renders

# ------------------------------------------------------------------------------------------------------------
# Views ray-cast from axis-aligned boxes (world z up; helpers.raycast), standing in for the render stage.
# ------------------------------------------------------------------------------------------------------------

# A box floating in front of the wall, same colour, no floor in sight: nothing but the depth edge tells them apart.
FLOATING = {
    "wall": ((-3.0, 4.0, -2.0), (3.0, 4.2, 4.0), WALL_RGB),
    "box": ((-0.5, 2.5, 0.9), (0.5, 3.0, 1.9), WALL_RGB),
}


def room_view(yaw_deg=0.0, size=256, seed=0):
    K, world_to_camera = look_camera(size, size, yaw_deg=yaw_deg)
    return raycast(K, world_to_camera, size, size, BOX_ROOM, seed=seed)


def segment(view, config=None):
    return graph_view_masks(
        view["rgb"], view["depth"], view["alpha"], view["K"].astype(np.float64),
        view["world_to_camera"].astype(np.float64), config or SegmentConfig(),
    )  # fmt: skip


def best_iou(masks: np.ndarray, region: np.ndarray) -> tuple[float, int]:
    inter = (masks & region).reshape(len(masks), -1).sum(1)
    union = (masks | region).reshape(len(masks), -1).sum(1)
    iou = inter / np.maximum(union, 1)
    return float(iou.max()), int(iou.argmax())


@pytest.fixture(scope="module")
def room():
    view = room_view()
    return view, segment(view)


# ------------------------------------------------------------------------------------------------------------
# Graph masker behaviour
# ------------------------------------------------------------------------------------------------------------


def test_boundaries_follow_objects(room):
    view, result = room
    assert len(result.masks) > 0
    for name, threshold in (("wall", 0.9), ("floor", 0.9), ("board", 0.9), ("sign", 0.9), ("chair", 0.85)):
        region = view["object"] == view["names"].index(name)
        iou, _ = best_iou(result.masks, region)
        assert iou >= threshold, f"{name}: best IoU {iou:.3f}"
    # No mask holds a surface-less pixel.
    assert not (result.masks & ~valid_pixels(view["depth"], view["alpha"])).any()


def test_board_on_wall_is_its_own_mask_at_the_finest_level(room):
    view, result = room
    board = view["object"] == view["names"].index("board")
    fine = result.masks[result.levels == 0]
    iou, _ = best_iou(fine, board)
    assert iou >= 0.9


def test_box_in_front_of_same_coloured_wall_never_merges_with_it():
    K, world_to_camera = look_camera(192, 192, pitch_deg=0.0)
    view = raycast(K, world_to_camera, 192, 192, FLOATING, seed=3)
    wall, box = view["object"] == 0, view["object"] == 1
    result = segment(view)
    assert best_iou(result.masks, box)[0] >= 0.85
    share_wall = (result.masks & wall).reshape(len(result.masks), -1).sum(1) / wall.sum()
    share_box = (result.masks & box).reshape(len(result.masks), -1).sum(1) / box.sum()
    assert not np.any((share_wall > 0.2) & (share_box > 0.2)), "a mask spans both the box and the wall"
    # Control: without the geometry terms the same-coloured box is indistinguishable and joins the wall.
    blind = SegmentConfig(depth_weight=0.0, normal_weight=0.0, depth_break=None)
    result = segment(view, blind)
    share_wall = (result.masks & wall).reshape(len(result.masks), -1).sum(1) / wall.sum()
    share_box = (result.masks & box).reshape(len(result.masks), -1).sum(1) / box.sum()
    assert np.any((share_wall > 0.2) & (share_box > 0.2))


def test_coarser_levels_contain_finer_masks(room):
    _, result = room
    flat = result.masks.reshape(len(result.masks), -1).astype(np.int64)
    inter = flat @ flat.T
    areas = flat.sum(1)
    for fine in range(len(flat)):
        for coarse in range(len(flat)):
            if result.levels[coarse] > result.levels[fine]:
                # Laminar: a fine mask lies inside a coarse one or is disjoint from it.
                assert inter[fine, coarse] in (0, areas[fine])
    # And the hierarchy is not trivial: some coarse mask is the union of several finer ones.
    contained = [
        int(np.sum((inter[:, c] == areas) & (result.levels < result.levels[c]))) for c in range(len(flat))
    ]
    assert max(contained) >= 2
    assert len(np.unique(result.levels)) >= 3


def test_scales_grow_with_object_size(room):
    view, result = room
    scales = {}
    for name in ("sign", "board", "wall"):
        region = view["object"] == view["names"].index(name)
        _, best = best_iou(result.masks, region)
        scales[name] = result.scales[best]
    assert scales["sign"] < scales["board"] < scales["wall"]
    assert np.all(np.isfinite(result.scales)) and np.all(result.scales > 0)


def test_duplicates_dropped_unless_asked(room):
    view, result = room
    flat = result.masks.reshape(len(result.masks), -1)
    assert len(np.unique(flat, axis=0)) == len(flat)
    with_duplicates = segment(view, SegmentConfig(keep_duplicates=True))
    assert len(with_duplicates.masks) > len(result.masks)
    # Every level is then a full partition of the surface pixels.
    valid = valid_pixels(view["depth"], view["alpha"])
    for level in np.unique(with_duplicates.levels):
        cover = with_duplicates.masks[with_duplicates.levels == level].sum(0)
        assert cover.max() == 1
        assert cover.sum() >= 0.97 * valid.sum()  # only masks under the minimum area are missing


def test_resolution_scaling_keeps_objects():
    view = room_view(size=384, seed=5)
    result = segment(view)
    for name in ("board", "chair"):
        region = view["object"] == view["names"].index(name)
        assert best_iou(result.masks, region)[0] >= 0.85, name
    assert result.areas.min() >= round(SegmentConfig().min_area_fraction * 384 * 384)


# ------------------------------------------------------------------------------------------------------------
# Scales
# ------------------------------------------------------------------------------------------------------------


def fronto_parallel_plane(size=128, depth=2.0, focal=200.0):
    K = np.array([[focal, 0, size / 2], [0, focal, size / 2], [0, 0, 1.0]])
    theta = np.radians(30)
    world_to_camera = np.eye(4)
    world_to_camera[:3, :3] = [[np.cos(theta), -np.sin(theta), 0], [np.sin(theta), np.cos(theta), 0], [0, 0, 1]]
    world_to_camera[:3, 3] = [0.3, -1.0, 0.5]
    return K, world_to_camera, np.full((size, size), depth)


def test_square_scale_matches_the_analytic_value():
    K, world_to_camera, depth = fronto_parallel_plane()
    n = 40
    mask = np.zeros(depth.shape, bool)
    mask[30 : 30 + n, 50 : 50 + n] = True
    scale = mask_scale(mask, depth, K, world_to_camera)
    pixel = 2.0 / 200.0
    side = n * pixel
    analytic = 2 * np.sqrt(2 * side**2 / 12)
    eroded_side = (n - 2) * pixel  # a 3x3 erosion removes one pixel all round
    assert 2 * np.sqrt(2 * eroded_side**2 / 12) * 0.99 < scale < analytic
    # Exactly: a grid of m = n - 2 samples spaced `pixel` has variance (m^2 - 1) / 12 * pixel^2 per axis.
    m = n - 2
    assert scale == pytest.approx(2 * np.sqrt(2 * (m**2 - 1) / 12) * pixel, rel=1e-9)
    # A mask too thin to survive erosion has no scale.
    line = np.zeros(depth.shape, bool)
    line[10:12, 10:100] = True
    assert mask_scale(line, depth, K, world_to_camera) is None
    assert mask_scale(mask, np.zeros_like(depth), K, world_to_camera) is None


def test_partition_scales_match_per_mask_reference():
    K, world_to_camera, _ = fronto_parallel_plane(size=64)
    rng = np.random.default_rng(0)
    depth = rng.uniform(1.0, 3.0, (64, 64))
    depth[:5] = 0.0
    labels = np.repeat(np.repeat(rng.integers(0, 6, (8, 8)), 8, 0), 8, 1).astype(np.int32)
    labels[:, :3] = -1
    labels[40:42, :] = 5  # a thin strip merged into region 5 (erosion handles region borders)
    world = camera_to_world(backproject(depth, K), world_to_camera)
    numpy_scales = partition_scales(labels, 7, depth, world)
    fast_scales = partition_scales_fast(labels, 7, depth, world)
    for region in range(7):
        expected = mask_scale(labels == region, depth, K, world_to_camera)
        if expected is None:
            assert np.isnan(numpy_scales[region]) and np.isnan(fast_scales[region])
        else:
            assert numpy_scales[region] == pytest.approx(expected, rel=1e-9)
            assert fast_scales[region] == pytest.approx(expected, rel=1e-9)
    assert np.isnan(fast_scales[6])  # no pixels at all


def test_mask_scales_are_world_scales(room):
    view, result = room
    K = view["K"].astype(np.float64)
    world_to_camera = view["world_to_camera"].astype(np.float64)
    for i in range(0, len(result.masks), max(1, len(result.masks) // 6)):
        expected = mask_scale(result.masks[i], view["depth"], K, world_to_camera)
        assert result.scales[i] == pytest.approx(expected, rel=1e-4)


# ------------------------------------------------------------------------------------------------------------
# Fast kernels against their references
# ------------------------------------------------------------------------------------------------------------


def test_normals_fast_match_reference_and_are_right(room):
    view, _ = room
    valid = valid_pixels(view["depth"], view["alpha"])
    points = backproject(view["depth"], view["K"].astype(np.float64))
    np.testing.assert_allclose(depth_normals_fast(points, valid), depth_normals(points, valid), atol=1e-12)
    # On a noise-free fronto-parallel plane the normal points at the camera.
    K, _, depth = fronto_parallel_plane(size=32)
    normals = depth_normals_fast(backproject(depth, K), depth > 0)
    np.testing.assert_allclose(normals, np.broadcast_to([0.0, 0.0, -1.0], normals.shape), atol=1e-9)


def test_edge_kernel_matches_reference():
    view = room_view(size=96, seed=2)
    config = SegmentConfig()
    valid = valid_pixels(view["depth"], view["alpha"])
    K = view["K"].astype(np.float64)
    lab, points, normals = edge_features(view["rgb"], view["depth"], valid, K, config)
    ref_a, ref_b, ref_w, ref_barrier = edge_weights_reference(lab, points, normals, valid, config)
    edge_a, edge_b, edge_w, barrier = graph_edges(view["rgb"], view["depth"], valid, K, config)
    assert len(edge_a) == len(ref_a)
    ref_order = np.lexsort((ref_b, ref_a))
    order = np.lexsort((edge_b, edge_a))
    np.testing.assert_array_equal(edge_a[order], ref_a[ref_order])
    np.testing.assert_array_equal(edge_b[order], ref_b[ref_order])
    np.testing.assert_allclose(edge_w[order], ref_w[ref_order], rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(barrier[order], ref_barrier[ref_order])
    assert barrier.any() and not barrier.all()
    # Sorted up to the bucket resolution.
    assert np.all(np.diff(np.floor(edge_w.astype(np.float64) * 8192)) >= 0)


def test_union_find_matches_reference_on_a_render():
    """The pixel graph of a render, as the segment stage builds it (float32 weights, bucket-sorted)."""
    view = room_view(size=40, seed=4)
    valid = valid_pixels(view["depth"], view["alpha"])
    edge_a, edge_b, edge_w, barrier = graph_edges(
        view["rgb"], view["depth"], valid, view["K"].astype(np.float64), SegmentConfig()
    )
    keep = ~barrier
    ks, min_size = [0.05, 0.5, 5.0], 4
    fast = felzenszwalb_levels(40 * 40, edge_a[keep], edge_b[keep], edge_w[keep], ks, min_size)
    slow = felzenszwalb_levels_reference(40 * 40, edge_a[keep], edge_b[keep], edge_w[keep], ks, min_size)
    for level_fast, level_slow in zip(fast, slow):
        np.testing.assert_array_equal(level_fast, level_slow)  # the same roots, not only the same partition
    assert len(np.unique(fast[0])) > len(np.unique(fast[-1])) > 1


def same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    pairs = np.unique(np.stack([a.ravel(), b.ravel()], 1), axis=0)
    return len(pairs) == len(np.unique(a)) == len(np.unique(b))


def test_region_merge_matches_reference():
    view = room_view(size=96, seed=6)
    config = SegmentConfig()
    valid = valid_pixels(view["depth"], view["alpha"])
    K = view["K"].astype(np.float64)
    edge_a, edge_b, edge_w, barrier = graph_edges(view["rgb"], view["depth"], valid, K, config)
    fine = graph_partitions(view["rgb"], view["depth"], view["alpha"], K, config)[0].ravel()
    region_a, region_b, weight = region_boundaries(fine, edge_a, edge_b, edge_w, barrier)
    assert np.all(np.diff(weight) >= 0) and np.all(region_a < region_b)
    merged_counts = []
    for k in (4.0, 64.0, 512.0):
        fast = merge_regions(fine, edge_a, edge_b, edge_w, barrier, k * 96 * 96 / 65536)
        slow = merge_regions_reference(fine, region_a, region_b, weight, k * 96 * 96 / 65536)
        assert same_partition(fast, slow)
        assert np.array_equal(fast >= 0, fine >= 0)
        merged_counts.append(len(np.unique(fast[fast >= 0])))
    assert merged_counts[0] >= merged_counts[-1] and merged_counts[-1] < len(np.unique(fine[fine >= 0]))


# ------------------------------------------------------------------------------------------------------------
# SAM adapter
# ------------------------------------------------------------------------------------------------------------


class StubSamGenerator:
    """Stands in for SamAutomaticMaskGenerator: checks its input and returns fixed records."""

    def __init__(self, records, red_pixel):
        self.records, self.red_pixel, self.calls = records, red_pixel, 0

    def generate(self, image):
        self.calls += 1
        assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
        r, g, b = image[self.red_pixel].astype(int)
        assert r > 150 and g < 90 and b < 90, f"expected RGB order (red sign), got {(r, g, b)}"
        return [dict(rec) for rec in self.records]


def sam_records(view):
    height, width = view["depth"].shape
    sign = view["object"] == view["names"].index("sign")
    empty = np.zeros((height, width), bool)
    background = ~valid_pixels(view["depth"], view["alpha"])
    line = np.zeros((height, width), bool)
    rows, cols = np.nonzero(view["object"] == view["names"].index("wall"))
    line[rows.min() + 5 : rows.min() + 7, 100:180] = True  # 2 px wide: nothing left after erosion
    half = np.zeros((height, width), bool)
    half[:, :40] = True  # partly background (left of the wall)
    base = {"predicted_iou": 0.95, "stability_score": 0.97, "bbox": [0, 0, 1, 1], "point_coords": [[0, 0]]}
    masks = [sign, empty, background, line, half]
    return [dict(base, segmentation=m, area=int(m.sum()), crop_box=[0, 0, width, height]) for m in masks]


def test_sam_adapter_converts_records(room):
    view, _ = room
    sign = view["object"] == view["names"].index("sign")
    red_pixel = tuple(np.argwhere(sign)[len(np.argwhere(sign)) // 2])
    stub = StubSamGenerator(sam_records(view), red_pixel)
    config = SegmentConfig(masker="sam")
    result = sam_view_masks(
        stub, view["rgb"], view["depth"], view["alpha"], view["K"].astype(np.float64),
        view["world_to_camera"].astype(np.float64), config,
    )  # fmt: skip
    assert stub.calls == 1
    valid = valid_pixels(view["depth"], view["alpha"])
    assert len(result.masks) == 2  # the sign and the half mask; empty and background dropped, line has no depth
    assert result.dropped_no_depth == 1
    assert np.all(result.levels == -1)
    assert result.areas[0] >= result.areas[1]  # largest first
    half = np.zeros_like(sign)
    half[:, :40] = True
    np.testing.assert_array_equal(result.masks[0], half & valid)
    np.testing.assert_array_equal(result.masks[1], sign)
    expected = mask_scale(sign, view["depth"], view["K"].astype(np.float64), view["world_to_camera"].astype(np.float64))
    assert result.scales[1] == pytest.approx(expected, rel=1e-5)


def test_sam_stage_with_injected_generator(tmp_path, room):
    view, _ = room
    renders = write_renders(tmp_path / "renders.h5", [view, view])
    sign = view["object"] == view["names"].index("sign")
    stub = StubSamGenerator(sam_records(view), tuple(np.argwhere(sign)[0]))
    run(SegmentConfig(masker="sam"), renders=renders, masks=tmp_path / "masks.h5", contact_sheet=tmp_path / "m.png",
        generator=stub)  # fmt: skip
    assert stub.calls == 2
    data, attrs = read_h5(tmp_path / "masks.h5", "segment")
    assert attrs["masker"] == "sam" and attrs["dropped_no_depth"] == 2
    assert data["view"].tolist() == [0, 0, 1, 1]
    assert np.all(data["level"] == -1)
    assert (tmp_path / "m.png").stat().st_size > 0


@pytest.mark.skipif(importlib.util.find_spec("segment_anything") is not None, reason="segment_anything installed")
def test_sam_without_package_says_how_to_install():
    with pytest.raises(ConfigError, match="pip install segment-anything torchvision"):
        make_sam_generator(SegmentConfig(masker="sam", sam_checkpoint="/nonexistent/sam.pth"))


@pytest.mark.skipif(importlib.util.find_spec("segment_anything") is None, reason="segment_anything not installed")
def test_sam_missing_checkpoint_names_the_config_key(tmp_path):
    with pytest.raises(InputError, match="segment.sam_checkpoint"):
        make_sam_generator(SegmentConfig(masker="sam", sam_checkpoint=str(tmp_path / "missing.pth")))
    with pytest.raises(ConfigError, match="segment.sam_checkpoint"):
        make_sam_generator(SegmentConfig(masker="sam"))


def test_sam_stage_without_sam_fails_cleanly(tmp_path, room, capsys):
    if importlib.util.find_spec("segment_anything") is not None and os.environ.get("POINTGS_SAM_CHECKPOINT"):
        pytest.skip("SAM is available here")
    view, _ = room
    renders = write_renders(tmp_path / "renders.h5", [view])
    status = main(["--renders", str(renders), "--masks", str(tmp_path / "m.h5"), "--contact-sheet",
                   str(tmp_path / "m.png"), "--config", json.dumps({"masker": "sam"})])  # fmt: skip
    assert status == 2
    assert "segment.sam_checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "m.h5").exists()


@pytest.mark.slow
@pytest.mark.skipif(
    importlib.util.find_spec("segment_anything") is None or not os.environ.get("POINTGS_SAM_CHECKPOINT"),
    reason="needs segment_anything and POINTGS_SAM_CHECKPOINT",
)
def test_real_sam_on_a_render(tmp_path):
    checkpoint = os.environ["POINTGS_SAM_CHECKPOINT"]
    model_type = next((t for t in ("vit_h", "vit_l", "vit_b") if t in Path(checkpoint).name), "vit_h")
    view = room_view(size=256)
    renders = write_renders(tmp_path / "renders.h5", [view])
    config = SegmentConfig(masker="sam", sam_checkpoint=checkpoint, sam_model_type=model_type)
    run(config, renders=renders, masks=tmp_path / "masks.h5", contact_sheet=tmp_path / "m.png")
    masks, scales, levels = load_view_masks(tmp_path / "masks.h5", 0)
    assert len(masks) > 0 and np.all(levels == -1) and np.all(scales > 0)
    board = view["object"] == view["names"].index("board")
    assert best_iou(masks, board)[0] >= 0.8


# ------------------------------------------------------------------------------------------------------------
# Stage, artifact and bad input
# ------------------------------------------------------------------------------------------------------------


def test_stage_writes_compact_masks_and_reader_round_trips(tmp_path):
    views = [room_view(yaw_deg=yaw, size=128, seed=i) for i, yaw in enumerate((0.0, 25.0, -20.0))]
    renders = write_renders(tmp_path / "renders.h5", views)
    status = main(["--renders", str(renders), "--masks", str(tmp_path / "masks.h5"), "--contact-sheet",
                   str(tmp_path / "masks.png"), "--threads", "2", "--config", "{}"])  # fmt: skip
    assert status == 0
    data, attrs = read_h5(tmp_path / "masks.h5", "segment")
    assert set(data) == {"runs", "offsets", "view", "level", "area", "scale"}
    assert data["runs"].dtype == np.int32 and data["offsets"].dtype == np.int64
    assert data["level"].dtype == np.int16 and data["scale"].dtype == np.float32
    assert attrs["width"] == 128 and attrs["height"] == 128 and attrs["n_views"] == 3
    assert attrs["masker"] == "graph" and len(attrs["levels"]) == len(SegmentConfig().levels)
    assert np.all(np.diff(data["view"]) >= 0)
    for v, view in enumerate(views):
        expected = segment(view)
        masks, scales, levels = load_view_masks(tmp_path / "masks.h5", v)
        np.testing.assert_array_equal(masks, expected.masks)  # threads give the same result as one process
        np.testing.assert_allclose(scales, expected.scales)
        np.testing.assert_array_equal(levels, expected.levels)
        assert np.all(data["area"][data["view"] == v] == masks.reshape(len(masks), -1).sum(1))
    png = (tmp_path / "masks.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_all_background_view_gives_zero_masks(tmp_path):
    view = room_view(size=96)
    empty = dict(view, rgb=np.zeros_like(view["rgb"]), depth=np.zeros_like(view["depth"]),
                 alpha=np.zeros_like(view["alpha"]))  # fmt: skip
    renders = write_renders(tmp_path / "renders.h5", [view, empty, view])
    run(SegmentConfig(), renders=renders, masks=tmp_path / "masks.h5", contact_sheet=tmp_path / "m.png")
    with MaskFile(tmp_path / "masks.h5") as masks:
        assert masks.n_views == 3
        dense, scales, levels = masks.view(1)
        assert dense.shape == (0, 96, 96) and scales.shape == (0,) and levels.shape == (0,)
        assert len(masks.view(0)[0]) > 0 and len(masks.view(2)[0]) == len(masks.view(0)[0])
        with pytest.raises(IndexError):
            masks.view(3)


def test_no_views_with_surface_at_all(tmp_path):
    view = room_view(size=64)
    empty = dict(view, depth=np.zeros_like(view["depth"]), alpha=np.zeros_like(view["alpha"]))
    renders = write_renders(tmp_path / "renders.h5", [empty])
    run(SegmentConfig(), renders=renders, masks=tmp_path / "masks.h5", contact_sheet=tmp_path / "m.png")
    data, attrs = read_h5(tmp_path / "masks.h5", "segment")
    assert len(data["offsets"]) == 1 and len(data["runs"]) == 0 and attrs["dropped_no_depth"] == 0


def test_max_views_keeps_render_indices(tmp_path):
    views = [room_view(yaw_deg=yaw, size=64, seed=i) for i, yaw in enumerate((0, 10, 20, 30, 40))]
    renders = write_renders(tmp_path / "renders.h5", views)
    run(SegmentConfig(max_views=3), renders=renders, masks=tmp_path / "masks.h5", contact_sheet=tmp_path / "m.png")
    data, attrs = read_h5(tmp_path / "masks.h5", "segment")
    assert attrs["segmented_views"] == [0, 2, 4]
    assert set(np.unique(data["view"]).tolist()) == {0, 2, 4}
    assert len(load_view_masks(tmp_path / "masks.h5", 1)[0]) == 0


def test_mismatched_render_and_camera_counts(tmp_path, capsys):
    views = [room_view(size=48), room_view(size=48, seed=1)]
    path = tmp_path / "renders.h5"
    write_h5(path, "render", {
        "K": views[0]["K"], "world_to_camera": np.stack([views[0]["world_to_camera"]] * 3),
        "rgb": np.stack([v["rgb"] for v in views]), "depth": np.stack([v["depth"] for v in views]),
        "alpha": np.stack([v["alpha"] for v in views]),
    }, attrs={"width": 48, "height": 48})  # fmt: skip
    with pytest.raises(InputError, match="3 cameras in world_to_camera but 2 rendered views"):
        run(SegmentConfig(), renders=path, masks=tmp_path / "m.h5", contact_sheet=None)
    status = main(["--renders", str(path), "--masks", str(tmp_path / "m.h5"),
                   "--contact-sheet", str(tmp_path / "m.png")])  # fmt: skip
    assert status == 2
    assert "renders.h5" in capsys.readouterr().err
    assert not (tmp_path / "m.h5").exists()


def test_depth_shape_mismatch_and_wrong_stage(tmp_path):
    view = room_view(size=48)
    path = tmp_path / "renders.h5"
    write_h5(path, "render", {
        "K": view["K"], "world_to_camera": view["world_to_camera"][None], "rgb": view["rgb"][None],
        "depth": view["depth"][None, :40], "alpha": view["alpha"][None],
    })  # fmt: skip
    with pytest.raises(InputError, match="depth has shape"):
        run(SegmentConfig(), renders=path, masks=tmp_path / "m.h5", contact_sheet=None)
    write_h5(tmp_path / "features.h5", "distill", {"K": view["K"]})
    from pointgs_stages.errors import ArtifactError

    with pytest.raises(ArtifactError, match="expected 'render' or 'project'"):
        run(SegmentConfig(), renders=tmp_path / "features.h5", masks=tmp_path / "m.h5", contact_sheet=None)
    write_h5(tmp_path / "views.h5", "project", {"K": view["K"]})
    with pytest.raises(InputError, match="'world_to_camera' missing .*project"):
        run(SegmentConfig(), renders=tmp_path / "views.h5", masks=tmp_path / "m.h5", contact_sheet=None)


def test_projected_views_are_segmented_like_renders_with_alpha_from_depth(tmp_path):
    """views.h5 (stage project: no alpha, an index map) is read with alpha = depth > 0 (projection-only ablation)."""
    views = [room_view(yaw_deg=yaw, size=64, seed=i) for i, yaw in enumerate((0.0, 20.0))]
    for view in views:
        view["alpha"] = (view["depth"] > 0).astype(np.float32)
    renders = write_renders(tmp_path / "renders.h5", views)
    write_h5(tmp_path / "views.h5", "project", {
        "K": views[0]["K"], "world_to_camera": np.stack([v["world_to_camera"] for v in views]),
        "rgb": np.stack([v["rgb"] for v in views]), "depth": np.stack([v["depth"] for v in views]),
        "index": np.where(np.stack([v["depth"] for v in views]) > 0, 0, -1).astype(np.int32),
    }, attrs={"width": 64, "height": 64})  # fmt: skip
    run(SegmentConfig(), renders=renders, masks=tmp_path / "from_renders.h5", contact_sheet=None)
    run(SegmentConfig(), renders=tmp_path / "views.h5", masks=tmp_path / "from_views.h5",
        contact_sheet=tmp_path / "m.png")  # fmt: skip
    for v in range(len(views)):
        expected, expected_scales, _ = load_view_masks(tmp_path / "from_renders.h5", v)
        masks, scales, _ = load_view_masks(tmp_path / "from_views.h5", v)
        assert len(masks) > 3
        np.testing.assert_array_equal(masks, expected)
        np.testing.assert_allclose(scales, expected_scales)
        assert not (masks & (views[v]["depth"] <= 0)).any()


@pytest.mark.parametrize(
    "values, key",
    [
        ({"levels": [4.0, 2.0]}, "segment.levels"),
        ({"levels": []}, "segment.levels"),
        ({"masker": "felzenszwalb"}, "segment.masker"),
        ({"min_area_fraction": 1.5}, "segment.min_area_fraction"),
        ({"depth_break": 0}, "segment.depth_break"),
        ({"colour_weigth": 1.0}, "segment.colour_weigth"),
    ],
)
def test_bad_config_names_the_key(values, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        config_from_dict(SegmentConfig, values, "segment")

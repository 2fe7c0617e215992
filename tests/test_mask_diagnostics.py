"""Tests of the mask diagnostics on constructed masks with known purity."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pointgs_stages.errors import InputError
from pointgs_stages.io.h5 import write_h5
from pointgs_stages.io.masks import pack_masks
from pointgs_stages.report.mask_diagnostics import MaskDiagnosticsConfig, main, mask_purities, run

H, W = 10, 12


def write_case(tmp_path, n_views=2):
    """Points = pixels of view 0 (index = pixel id); class 0 in columns < 6, class 1 from column 6 on."""
    n_points = H * W
    pixel_ids = np.arange(n_points, dtype=np.int32).reshape(H, W)
    index = np.stack([pixel_ids] * n_views)
    index[0, 0, 6:9] = -1  # no visible point: skipped
    labels = np.where(np.arange(n_points) % W < 6, 0, 1).astype(np.int32)
    labels[pixel_ids[9, 0]] = -1  # an ignored point
    write_h5(tmp_path / "views.h5", "project", {
        "K": np.eye(3, dtype=np.float32), "world_to_camera": np.stack([np.eye(4, dtype=np.float32)] * n_views),
        "rgb": np.zeros((n_views, H, W, 3), np.uint8), "depth": np.ones((n_views, H, W), np.float32),
        "index": index, "point_index": np.arange(n_points, dtype=np.int32),
    }, attrs={"width": W, "height": H})  # fmt: skip
    write_h5(tmp_path / "gt.h5", "ingest_gt", {"labels": labels}, attrs={"class_names": ["a", "b"]})

    pure = np.zeros((H, W), bool)
    pure[:, 2:5] = True  # 30 px, all class 0 -> purity 1
    mixed = np.zeros((H, W), bool)
    mixed[:, 3:9] = True  # class 0: columns 3-5 (30 px), class 1: columns 6-8 (30 px) minus 3 unseen -> 27
    corner = np.zeros((H, W), bool)
    corner[9, 0] = True  # only the ignored point: no labelled pixel
    view1 = np.zeros((H, W), bool)
    view1[:, 8:] = True  # view 1: all class 1
    masks = [pure, mixed, corner, view1]
    runs, offsets = pack_masks(masks)
    write_h5(tmp_path / "masks.h5", "segment", {
        "runs": runs, "offsets": offsets, "view": np.array([0, 0, 0, 1], np.int32),
        "level": np.array([0, 1, 0, 0], np.int16), "area": np.array([m.sum() for m in masks], np.int32),
        "scale": np.array([0.1, 0.5, 0.01, 0.2], np.float32),
    }, attrs={"width": W, "height": H, "n_views": n_views, "masker": "graph", "dropped_no_depth": 0,
              "levels": []})  # fmt: skip
    return tmp_path / "masks.h5", tmp_path / "views.h5", tmp_path / "gt.h5"


def test_known_purities(tmp_path):
    masks, views, gt = write_case(tmp_path)
    report_path = tmp_path / "diag.json"
    assert main(["--masks", str(masks), "--views", str(views), "--gt", str(gt), "--report", str(report_path),
                 "--config", "{}"]) == 0  # fmt: skip
    report = json.loads(report_path.read_text())
    level0, level1 = report["per_level"]["0"], report["per_level"]["1"]
    assert level1["n_masks"] == 1 and level1["n_masks_scored"] == 1
    assert level1["area_weighted_purity"] == pytest.approx(30 / 57)
    assert level1["share_pure"] == 0.0
    # Level 0: the pure mask (30/30), the view-1 mask (40/40) and the corner mask with no labelled pixel.
    assert level0["n_masks"] == 3 and level0["n_masks_without_labels"] == 1
    assert level0["area_weighted_purity"] == pytest.approx(1.0)
    assert level0["mean_purity"] == pytest.approx(1.0) and level0["share_pure"] == 1.0
    assert level0["masks_per_view"] == {"mean": 1.5, "min": 1, "max": 2}
    assert report["masks_per_view"] == {"0": {"0": 2, "1": 1}, "1": {"0": 1}}
    assert report["overall"]["area_weighted_purity"] == pytest.approx((30 + 30 + 40) / (30 + 57 + 40))
    skipped = 3 + 1  # unseen pixels of the mixed mask + the corner's ignored point
    assert report["skipped_pixel_share"] == pytest.approx(skipped / (30 + 60 + 1 + 40))
    assert report["n_views_scored"] == 2 and report["masker"] == "graph"


def test_purity_helper_matches_direct_count():
    rng = np.random.default_rng(0)
    classes = rng.integers(-1, 4, (16, 16))
    masks = rng.random((5, 16, 16)) < 0.4
    majority, scored = mask_purities(masks, classes)
    for i in range(5):
        values = classes[masks[i]]
        values = values[values >= 0]
        assert scored[i] == len(values)
        assert majority[i] == np.bincount(values).max()


def test_mismatched_inputs(tmp_path):
    masks, views, gt = write_case(tmp_path)
    write_h5(tmp_path / "gt_small.h5", "ingest_gt", {"labels": np.zeros(10, np.int32)})
    with pytest.raises(InputError, match="labels only 10 points"):
        run(MaskDiagnosticsConfig(), masks=masks, views=views, gt=tmp_path / "gt_small.h5", report=tmp_path / "r.json")
    write_h5(tmp_path / "views_big.h5", "project", {"index": np.zeros((2, H + 1, W), np.int32)})
    with pytest.raises(InputError, match="share the views' cameras and resolution"):
        run(MaskDiagnosticsConfig(), masks=masks, views=tmp_path / "views_big.h5", gt=gt, report=tmp_path / "r.json")
    assert not (tmp_path / "r.json").exists()

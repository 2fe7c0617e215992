"""Direct multi-view mask voting (vote stage) and the projection-only ablation path (project_labels)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pointgs_stages.ablation import project_labels, vote
from pointgs_stages.errors import ConfigError
from pointgs_stages.io import GaussianCloud, read_h5, write_gaussians_ply, write_h5
from pointgs_stages.io.masks import rle_encode
from pointgs_stages.ablation.vote import (
    ViewVotes,
    VoteConfig,
    collect_votes,
    dominant_masks,
    gaussian_contributions,
    merge_masks,
    pixel_partition,
    point_contributions,
    vote_labels,
)

SIZE = 32
FOCAL = 32.0
DEPTH = 4.0  # camera distance to the plane: one pixel = DEPTH / FOCAL world units


def votes_of(view_masks: list[list[set[int]]]) -> tuple[list[ViewVotes], np.ndarray]:
    """Votes from explicit element sets: view_masks[v][m] = elements of mask m of view v, weight 1."""
    votes, mask_view, next_id = [], [], 0
    for v, masks in enumerate(view_masks):
        elements = np.concatenate([np.array(sorted(s), np.int64) for s in masks])
        ids = np.concatenate([np.full(len(s), next_id + j, np.int64) for j, s in enumerate(masks)])
        votes.append(ViewVotes(elements, ids, np.ones(len(elements))))
        mask_view += [v] * len(masks)
        next_id += len(masks)
    return votes, np.array(mask_view)


# ------------------------------------------------------------------ scene: two boxes on a plane, seen from above


def plane_scene():
    """Points on a grid of the plane z = 0, two 'boxes' side by side.

    The points lie on every other pixel centre of the cameras: far enough apart that a tiny Gaussian at a point
    composites almost all its weight into that point's pixel, as the point itself does in the index map.
    """
    pitch = DEPTH / FOCAL
    cols, rows = np.meshgrid(np.arange(0, SIZE, 2), np.arange(0, SIZE, 2))
    x = (cols.ravel() + 0.5 - SIZE / 2) * pitch
    y = (rows.ravel() + 0.5 - SIZE / 2) * pitch
    xyz = np.stack([x, y, np.zeros_like(x)], 1)
    box = (x > 0).astype(int)  # left box 0, right box 1
    return xyz, box, pitch


def camera(shift_px: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """A camera looking along +z at the plane from z = -DEPTH, translated by whole pixels."""
    K = np.array([[FOCAL, 0, SIZE / 2], [0, FOCAL, SIZE / 2], [0, 0, 1]], np.float32)
    pitch = DEPTH / FOCAL
    w2c = np.eye(4, dtype=np.float32)
    w2c[:3, 3] = [shift_px[0] * pitch, shift_px[1] * pitch, DEPTH]
    return K, w2c


SHIFTS = [(0, 0), (5, 0), (-6, 2), (3, -7), (-2, 5)]


def index_map(xyz, K, w2c):
    """The visible point per pixel (each grid point lands on one pixel centre), -1 elsewhere. [H, W]."""
    cam = xyz @ w2c[:3, :3].T + w2c[:3, 3]
    u = np.floor(FOCAL * cam[:, 0] / cam[:, 2] + K[0, 2]).astype(int)
    v = np.floor(FOCAL * cam[:, 1] / cam[:, 2] + K[1, 2]).astype(int)
    inside = (u >= 0) & (u < SIZE) & (v >= 0) & (v < SIZE)
    index = np.full((SIZE, SIZE), -1, np.int32)
    index[v[inside], u[inside]] = np.flatnonzero(inside)
    return index


def box_masks(index, box, split_left=False):
    """The view's masks: one per box (what the pixels show), optionally the left box cut in two (level 0) inside
    a level-1 mask of the whole left box."""
    shown = np.where(index >= 0, box[np.maximum(index, 0)], -1)
    masks, levels = [shown == 0, shown == 1], [0, 0]
    if split_left:
        rows = np.arange(SIZE)[:, None] < SIZE // 2
        masks, levels = [shown == 0, shown == 1, (shown == 0) & rows, (shown == 0) & ~rows], [1, 0, 0, 0]
    keep = [i for i, m in enumerate(masks) if m.any()]
    return np.stack([masks[i] for i in keep]), np.array([levels[i] for i in keep], np.int16)


class FakeMaskFile:
    def __init__(self, per_view):
        self.per_view = per_view
        self.n_views = len(per_view)

    def view(self, v):
        masks, levels = self.per_view[v]
        return masks, np.ones(len(masks), np.float32), levels


def scene_masks(xyz, box, split_view=2):
    per_view, indices = [], []
    for v, shift in enumerate(SHIFTS):
        index = index_map(xyz, *camera(shift))
        indices.append(index)
        per_view.append(box_masks(index, box, split_left=v == split_view))
    return per_view, indices


def gaussian_tensors(xyz, pitch):
    n = len(xyz)
    return {
        "means": torch.from_numpy(xyz.astype(np.float32)),
        "quats": torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1),
        "log_scales": torch.full((n, 3), float(np.log(0.3 * pitch))),
        "opacities": torch.full((n,), 0.95),
    }


# ------------------------------------------------------------------ tests


def test_two_boxes_seen_in_several_views_give_two_segments():
    xyz, box, _ = plane_scene()
    per_view, indices = scene_masks(xyz, box)
    local_of = np.arange(len(xyz))
    contributions = [(v, point_contributions(indices[v], local_of)) for v in range(len(SHIFTS))]
    for level, expected_views_split in ((1, False), (0, True)):
        config = VoteConfig(level=level, min_overlap=5)
        votes, mask_view = collect_votes(FakeMaskFile(per_view), contributions, config, len(SHIFTS))
        labels, stats = vote_labels(votes, mask_view, xyz, config)
        # level 0 sees the left box split in view 2, but the other views' whole-box masks merge the halves
        assert len(np.unique(labels)) == 2, (level, np.unique(labels))
        assert np.all(labels[box == 0] == labels[box == 0][0]) and labels[box == 0][0] != labels[box == 1][0]
        assert stats["unvoted"] == 0.0  # the unshifted view sees every point
        assert stats["merged_segments"] == 2


def test_pixel_partition_levels_and_sam_order():
    masks = np.zeros((3, 4, 4), bool)
    masks[0, :, :2] = True  # level 1: the left half
    masks[1, :2, :2] = True  # level 0: its top quarter
    masks[2, :, 2:] = True  # level 0: the right half
    levels = np.array([1, 0, 0])
    fine = pixel_partition(masks, levels, 0).reshape(4, 4)
    coarse = pixel_partition(masks, levels, 1).reshape(4, 4)
    assert fine[0, 0] == 1 and fine[3, 0] == -1 and fine[0, 3] == 2
    assert coarse[0, 0] == 0 and coarse[3, 0] == 0 and coarse[0, 3] == 2
    sam = pixel_partition(masks, np.array([-1, -1, -1]), 0).reshape(4, 4)
    assert sam[0, 0] == 1 and sam[3, 0] == 0  # the smallest SAM mask holding a pixel wins


def test_dominant_mask_takes_the_largest_weight_share():
    partition = np.array([0, 0, 1, 1, -1])
    element = np.array([0, 0, 0, 1, 1, 2])
    pixel = np.array([0, 1, 2, 2, 3, 4])
    weight = np.array([0.2, 0.2, 0.5, 0.3, 0.1, 5.0])
    elements, masks, weights = dominant_masks(element, pixel, weight, partition, min_view_weight=0.35)
    # element 0: mask 0 holds 0.4, mask 1 0.5 -> mask 1; element 1: 0.4 in mask 1 -> kept; element 2: outside masks
    assert elements.tolist() == [0, 1] and masks.tolist() == [1, 1]
    np.testing.assert_allclose(weights, [0.5, 0.4])
    elements, _, _ = dominant_masks(element, pixel, weight, partition, min_view_weight=0.45)
    assert elements.tolist() == [0]


def test_merging_threshold_is_bidirectional():
    # view 0: A = 0..99, B = 100..199; view 1 cuts differently: 60 % of A with 40 % of B, and the rest
    a, b = set(range(100)), set(range(100, 200))
    n0 = set(range(60)) | set(range(100, 140))
    n1 = set(range(60, 100)) | set(range(140, 200))
    votes, mask_view = votes_of([[a, b], [n0, n1]])
    segments = lambda tau: len(np.unique(merge_masks(votes, mask_view, 200, VoteConfig(overlap_threshold=tau))))
    assert segments(0.5) == 2  # A~n0 (0.6 both ways), B~n1; the 0.4 overlaps stay apart
    assert segments(0.7) == 4  # nothing is shared by 70 % both ways
    assert segments(0.3) == 1  # everything chains together
    # one-sided containment does not merge: a small mask inside a big one is 100 % of itself but 10 % of the big one
    small = set(range(10))
    votes, mask_view = votes_of([[a | b], [small, set(range(10, 200))]])
    component = merge_masks(votes, mask_view, 200, VoteConfig(overlap_threshold=0.5, min_overlap=5))
    assert component[0] != component[1] and component[0] == component[2]


def test_occlusion_does_not_veto_a_merge_but_min_overlap_does():
    # view 1 sees only half of A (the rest occluded / out of frame): counted against what view 1 sees, it is 100 %
    a = set(range(100))
    votes, mask_view = votes_of([[a], [set(range(50))]])
    assert len(np.unique(merge_masks(votes, mask_view, 100, VoteConfig(min_overlap=50)))) == 1
    assert len(np.unique(merge_masks(votes, mask_view, 100, VoteConfig(min_overlap=51)))) == 2


def test_small_segments_dissolve_into_their_nearest_neighbours():
    xyz = np.concatenate([np.zeros((50, 3)), np.ones((50, 3)), np.full((3, 3), 1.05)])
    big_a, big_b, tiny = set(range(50)), set(range(50, 100)), set(range(100, 103))
    votes, mask_view = votes_of([[big_a, big_b, tiny], [big_a, big_b, tiny]])
    labels, stats = vote_labels(votes, mask_view, xyz, VoteConfig(min_segment_size=10))
    assert len(np.unique(labels)) == 2 and np.all(labels[100:] == labels[50])
    assert stats["filled"] == pytest.approx(3 / 103)
    assert labels.dtype == np.int32 and labels[50:].tolist() == [0] * 53  # relabelled by size: B grew to 53


def test_points_and_gaussians_give_the_same_segments():
    """Element-source parity: tiny opaque Gaussians at the points vote like the points do through the index map."""
    xyz, box, pitch = plane_scene()
    per_view, indices = scene_masks(xyz, box)
    config = VoteConfig(level=0, backend="reference")
    local_of = np.arange(len(xyz))
    point_votes = collect_votes(FakeMaskFile(per_view), [(v, point_contributions(indices[v], local_of))
                                                         for v in range(len(SHIFTS))], config, len(SHIFTS))  # fmt: skip
    tensors = gaussian_tensors(xyz, pitch)
    from pointgs_stages import splat

    contributions = []
    for v, shift in enumerate(SHIFTS):
        K, w2c = camera(shift)
        cam = splat.Camera(torch.from_numpy(w2c), torch.from_numpy(K), SIZE, SIZE)
        contributions.append((v, gaussian_contributions(tensors, cam, "reference", config.min_weight)))
    gaussian_votes = collect_votes(FakeMaskFile(per_view), contributions, config, len(SHIFTS))
    for p_view, g_view in zip(point_votes[0], gaussian_votes[0]):
        np.testing.assert_array_equal(p_view.elements, g_view.elements)
        np.testing.assert_array_equal(p_view.masks, g_view.masks)
    from_points, _ = vote_labels(*point_votes, xyz, config)
    from_gaussians, _ = vote_labels(*gaussian_votes, xyz, config)
    np.testing.assert_array_equal(from_points, from_gaussians)
    assert len(np.unique(from_points)) == 2


# ------------------------------------------------------------------ stage files


def write_masks(path, per_view):
    runs, offsets, view, level, area = [], [0], [], [], []
    for v, (masks, levels) in enumerate(per_view):
        for m, lv in zip(masks, levels):
            r = rle_encode(m)
            runs.append(r)
            offsets.append(offsets[-1] + len(r))
            view.append(v), level.append(lv), area.append(int(m.sum()))
    write_h5(path, "segment", {
        "runs": np.concatenate(runs).astype(np.int32), "offsets": np.array(offsets, np.int64),
        "view": np.array(view, np.int32), "level": np.array(level, np.int16), "area": np.array(area, np.int32),
        "scale": np.ones(len(view), np.float32),
    }, attrs={"width": SIZE, "height": SIZE, "n_views": len(per_view)})  # fmt: skip


def test_vote_stage_writes_the_cluster_layout(tmp_path):
    xyz, box, pitch = plane_scene()
    per_view, _ = scene_masks(xyz, box)
    n = len(xyz)
    cloud = GaussianCloud(
        means=xyz.astype(np.float32), sh_dc=np.zeros((n, 3), np.float32), sh_rest=np.zeros((n, 0, 3), np.float32),
        opacity_logits=np.full(n, np.log(0.95 / 0.05), np.float32),
        log_scales=np.full((n, 3), np.log(0.3 * pitch), np.float32), quats=np.tile([1.0, 0, 0, 0], (n, 1)).astype(np.float32),
    )  # fmt: skip
    write_gaussians_ply(tmp_path / "gaussians.ply", cloud)
    cams = [camera(s) for s in SHIFTS]
    write_h5(tmp_path / "renders.h5", "render", {"K": cams[0][0], "world_to_camera": np.stack([c[1] for c in cams])},
             attrs={"width": SIZE, "height": SIZE, "n_gaussians": n})  # fmt: skip
    write_masks(tmp_path / "masks.h5", per_view)
    args = ["--gaussians", str(tmp_path / "gaussians.ply"), "--renders", str(tmp_path / "renders.h5"),
            "--masks", str(tmp_path / "masks.h5"), "--labels", str(tmp_path / "labels.h5")]  # fmt: skip
    assert vote.main(args + ["--config", '{"level": 1, "backend": "reference"}']) == 0
    data, attrs = read_h5(tmp_path / "labels.h5", "cluster")
    np.testing.assert_array_equal(data["xyz"], cloud.means)
    assert data["labels"].dtype == np.int32 and data["labels"].min() >= 0
    assert attrs["n_clusters"] == 2 and attrs["method"] == "vote"
    assert np.all(data["labels"][box == 0] == data["labels"][box == 0][0])
    # bad config and mismatched masks are refused with one clear line
    assert vote.main(args + ["--config", '{"overlap_threshold": 0}']) == 2
    write_h5(tmp_path / "masks.h5", "segment", {"runs": np.zeros(0, np.int32), "offsets": np.zeros(1, np.int64),
             "view": np.zeros(0, np.int32), "level": np.zeros(0, np.int16), "area": np.zeros(0, np.int32),
             "scale": np.zeros(0, np.float32)}, attrs={"width": SIZE, "height": SIZE, "n_views": len(SHIFTS)})  # fmt: skip
    assert vote.main(args + ["--config", '{"backend": "reference"}']) == 2


def test_project_labels_stage_labels_every_point(tmp_path):
    xyz, box, _ = plane_scene()
    # two parts: the even and odd grid rows; a few points out of every view get their neighbours' segment
    far = np.array([[40.0, 0.0, 0.0], [40.0, 0.2, 0.0]])
    all_xyz = np.concatenate([xyz, far]).astype(np.float32)
    write_h5(tmp_path / "points.h5", "ingest", {"xyz": all_xyz, "rgb": np.zeros((len(all_xyz), 3), np.uint8)})
    rows = np.arange(len(xyz)) // (SIZE // 2)
    parts = [np.concatenate([np.flatnonzero(rows % 2 == k), [len(xyz) + k]]) for k in (0, 1)]
    view_paths, mask_paths = [], []
    for k, members in enumerate(parts):
        visible = members[members < len(xyz)]
        sub = np.full(len(xyz), -1)
        sub[visible] = visible
        per_view, indices, cams = [], [], []
        for shift in SHIFTS:
            K, w2c = camera(shift)
            index = index_map(xyz, K, w2c)
            index = np.where(index >= 0, sub[np.maximum(index, 0)], -1).astype(np.int32)
            indices.append(index)
            cams.append(w2c)
            per_view.append(box_masks(index, box))
        write_h5(tmp_path / f"views{k}.h5", "project", {
            "K": K, "world_to_camera": np.stack(cams), "index": np.stack(indices),
            "depth": np.where(np.stack(indices) >= 0, DEPTH, 0).astype(np.float32),
            "point_index": members.astype(np.int32),
        }, attrs={"width": SIZE, "height": SIZE})  # fmt: skip
        write_masks(tmp_path / f"masks{k}.h5", per_view)
        view_paths.append(str(tmp_path / f"views{k}.h5"))
        mask_paths.append(str(tmp_path / f"masks{k}.h5"))
    status = project_labels.main(["--points", str(tmp_path / "points.h5"), "--views", *view_paths,
                                  "--masks", *mask_paths, "--point-labels", str(tmp_path / "labels.h5"),
                                  "--config", '{"level": 0, "min_overlap": 3}'])  # fmt: skip
    assert status == 0
    data, attrs = read_h5(tmp_path / "labels.h5", "transfer")
    segments = data["segments"]
    assert len(segments) == len(all_xyz) and segments.min() >= 0
    assert attrs["n_segments"] == 4  # two boxes per part, part ids offset
    for members in parts:
        inside = members[members < len(xyz)]
        for b in (0, 1):
            assert len(np.unique(segments[inside[box[inside] == b]])) == 1
    # the unseen far points join their own part's nearest segment (the right box)
    for k, members in enumerate(parts):
        grid = members[:-1]
        assert segments[len(xyz) + k] == segments[grid[box[grid] == 1][0]]


@pytest.mark.parametrize("values, key", [({"level": -1}, "vote.level"), ({"overlap_threshold": 1.5}, "vote.overlap_threshold"),
                                         ({"backend": "vulkan"}, "vote.backend"), ({"min_segment_size": 0}, "vote.min_segment_size")])  # fmt: skip
def test_bad_config_names_the_key(values, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        VoteConfig(**values)

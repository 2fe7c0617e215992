"""Segments merged across the seams between a room's parts (pointgs_stages.geometry.seams)."""

import numpy as np
import pytest

from pointgs_stages.errors import ConfigError
from pointgs_stages.geometry.seams import (
    SeamParams,
    merge_across_seams,
    part_of_segments,
    seam_contacts,
    seam_contacts_reference,
)

VOXEL = 0.05


def _voxelise(xyz):
    """Voxel of each point, the voxels' cells, on the module's 5 cm grid."""
    cells = np.floor(xyz / VOXEL).astype(np.int64)
    unique, voxel_of_point = np.unique(cells, axis=0, return_inverse=True)
    return voxel_of_point.reshape(-1), unique


def _plane(origin, u, v, size_u, size_v, step=0.03):
    a, b = np.meshgrid(np.arange(0, size_u, step), np.arange(0, size_v, step), indexing="ij")
    return np.asarray(origin) + a.reshape(-1, 1) * np.asarray(u) + b.reshape(-1, 1) * np.asarray(v)


def _scene():
    """A wall (x = 0) cut at 1.2 m into a lower and an upper part's segment, a board hanging on the upper half
    (its own segment, 2 cm before the wall), a table top (lower part, horizontal) touching the upper part's
    chair back (vertical) at the seam, and a panel flush on the lower half up to the seam (its own segment of the
    lower part): all its seam contacts continue into the upper wall, but they are a small share of the wall's."""
    seam = 1.2
    wall = _plane((0.0, 0.0, 0.0), (0, 1, 0), (0, 0, 1), 3.0, 2.5)
    board = _plane((0.02, 1.0, 1.5), (0, 1, 0), (0, 0, 1), 0.6, 0.6)
    board = board[board[:, 2] > seam + 0.1]
    table = _plane((1.5, 0.5, seam - 0.02), (1, 0, 0), (0, 1, 0), 1.0, 1.0)
    chair = _plane((2.0, 0.5, seam + 0.01), (0, 1, 0), (0, 0, 1), 0.5, 0.5)
    panel = _plane((0.02, 2.0, seam - 0.3), (0, 1, 0), (0, 0, 1), 0.4, 0.29)
    xyz = np.concatenate([wall, board, table, chair, panel])
    lower_wall = np.arange(len(wall))[wall[:, 2] <= seam]
    segments = np.full(len(xyz), 1, np.int64)  # upper wall
    segments[lower_wall] = 0
    n = len(wall)
    segments[n : n + len(board)] = 2
    segments[n + len(board) : n + len(board) + len(table)] = 3
    segments[n + len(board) + len(table) : n + len(board) + len(table) + len(chair)] = 4
    segments[n + len(board) + len(table) + len(chair) :] = 5
    part = np.array([0, 1, 1, 0, 1, 0])
    normals_of_point = np.concatenate([
        np.tile([1.0, 0, 0], (len(wall), 1)), np.tile([1.0, 0, 0], (len(board), 1)),
        np.tile([0, 0, 1.0], (len(table), 1)), np.tile([0, 1.0, 0], (len(chair), 1)),
        np.tile([1.0, 0, 0], (len(panel), 1)),
    ])  # fmt: skip
    voxel_of_point, cells = _voxelise(xyz)
    voxel_normals = np.zeros((len(cells), 3))
    voxel_normals[voxel_of_point] = normals_of_point  # a voxel's points share one normal here
    return segments, part, voxel_of_point, cells, voxel_normals


def test_a_wall_cut_by_the_seam_is_one_segment_again_and_what_touches_across_stays_apart():
    segments, part, voxel_of_point, cells, normals = _scene()
    merged, count = merge_across_seams(segments, 6, part, voxel_of_point, cells, normals, SeamParams())
    assert count == 5
    assert len(set(merged[segments == 0]) | set(merged[segments == 1])) == 1  # the wall's halves
    for other in (2, 3, 4, 5):  # the board, the table top, the chair back, the panel
        assert set(merged[segments == other]).isdisjoint(merged[segments == 0])
    assert set(merged[segments == 3]).isdisjoint(merged[segments == 4])
    np.testing.assert_array_equal(np.unique(merged), np.arange(count))
    # measured against the smaller one's contacts alone, the panel would join the wall
    pairs, continuous, contacts = seam_contacts(cells, normals, voxel_of_point, segments, 6, part, 30.0)
    panel_wall = np.flatnonzero((pairs[:, 0] == 1) & (pairs[:, 1] == 5))
    assert len(panel_wall) == 1 and continuous[panel_wall[0]] >= 0.5 * contacts[5]
    assert continuous[panel_wall[0]] < 0.5 * contacts[1]


def test_nothing_merges_within_one_part_or_without_parts():
    segments, _, voxel_of_point, cells, normals = _scene()
    for part in (np.zeros(6, np.int64), np.full(6, -1)):
        merged, count = merge_across_seams(segments, 6, part, voxel_of_point, cells, normals, SeamParams())
        assert count == 6
        np.testing.assert_array_equal(merged, segments)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("num_parts", [2, 3])
def test_seam_contacts_match_reference(seed, num_parts):
    rng = np.random.default_rng(seed)
    xyz = rng.random((300, 3)) * 0.4
    voxel_of_point, cells = _voxelise(xyz)
    normals = rng.standard_normal((len(cells), 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    segments = rng.integers(0, 7, len(xyz))
    part = rng.integers(-1, num_parts, 7)
    fast = seam_contacts(cells, normals, voxel_of_point, segments, 7, part, 30.0)
    reference = seam_contacts_reference(cells, normals, voxel_of_point, segments, 7, part, 30.0)
    for got, want in zip(fast, reference):
        np.testing.assert_array_equal(got, want)
    assert fast[2].sum() > 0  # the random scene has contacts to compare


def test_part_of_segments_reads_the_transfer_offsets():
    raw = np.array([0, 4, 5, 9, 12, -1, 3])
    np.testing.assert_array_equal(part_of_segments(raw, [12, 0, 5]), [0, 0, 1, 1, 2, -1, 0])


@pytest.mark.parametrize(
    "key, value",
    [("max_angle_deg", 0.0), ("max_angle_deg", 90.0), ("min_share", 0.0), ("min_share", 1.5), ("min_contacts", 0),
     ("min_contacts", 2.5), ("enabled", "yes")],
)  # fmt: skip
def test_seam_params_name_the_bad_key(key, value):
    with pytest.raises(ConfigError, match=f"group.seams.{key}"):
        SeamParams(**{key: value})

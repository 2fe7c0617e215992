"""Segments made whole again across the cuts between a room's parts.

The pipeline cuts every room into parts before projecting it (:mod:`pointgs_stages.partition`: the lower and the
upper half of each piece, as the paper does), and every part is segmented on its own, so each wall, door, curtain
or wardrobe the cut runs through arrives as two segments: one below the seam, one above. On real ScanNet rooms the
halves of one wall then look unlike each other to the grouping (the lower one beside cabinets and doors, the upper
one beside windows and curtains) and land in different classes. The seam is the pipeline's own artefact, not a
boundary in the scene, so this module undoes it before the grouping names the segments:

1. Every segment's voxels (a voxel of the group stage's grid holding points of the segment) meet the voxels of
   the other parts' segments across the seam: a *contact* is a pair of such voxels, of different parts, whose grid
   cells touch (26-neighbours, or the same cell; :func:`seam_contacts`). It is *continuous* when the two voxels'
   normals agree within ``max_angle_deg``: one surface going on across the cut, not a table top meeting a chair's
   back.
2. Two segments of different parts are one thing cut in two when their continuous contacts are at least
   ``min_share`` of the seam contacts of *each* of them, the larger included (:func:`seam_merges`): a segment cut
   by the seam meets mostly its own other half there, on both sides. What merely touches something across the
   seam (a chair under a table top, a board on a wall, a column beside one) is a small share of the larger one's
   contacts and stays apart.
3. The merged segments are the connected components of those pairs (:func:`merge_across_seams`).

A segment's part comes from the transfer stage, which numbers each part's segments in a range of its own
(``parts`` offsets in ``point_labels.h5``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from pointgs_stages.bounds import bounded, check_bounds
from pointgs_stages.errors import ConfigError


@dataclass
class SeamParams:
    """Parameters of the merge across the parts' seams (``group.seams``).

    Attributes:
        enabled: whether segments cut in two by the seam between two parts are merged before the grouping.
        max_angle_deg: largest angle between two touching voxels' normals across the seam for their contact to
            continue one surface. Wide, since a real scan's voxel normals are noisy by 10-20 degrees; a surface
            meeting another at a corner (a table top and a chair's back, a floor and a wall) is at 60-90.
        min_share: least share of each segment's seam contacts (the larger segment's included) that must be
            continuous contacts with the other for the two to merge: an object cut by the seam meets its own other
            half there more than anything else, on both sides, while what merely touches across the seam (a chair
            under a table top, a board on a wall) is a small share of the larger one's.
        min_contacts: fewest continuous contacts for a merge, so that two specks touching at a voxel stay apart.
    """

    enabled: bool = True
    max_angle_deg: float = bounded(30.0, exclusive_minimum=0, exclusive_maximum=90)
    min_share: float = bounded(0.5, maximum=1, exclusive_minimum=0)
    min_contacts: int = bounded(3, minimum=1)

    def __post_init__(self) -> None:
        check_bounds(self, "group.seams")
        if not isinstance(self.enabled, bool):
            raise ConfigError(f"config key group.seams.enabled must be true or false, got {self.enabled!r}")
        if isinstance(self.min_contacts, bool) or not isinstance(self.min_contacts, int):
            raise ConfigError(f"config key group.seams.min_contacts must be an integer, got {self.min_contacts!r}")


def part_of_segments(raw_segments: np.ndarray, part_offsets: np.ndarray) -> np.ndarray:
    """The part of every point's segment, from the first segment id of each part.

    Args:
        raw_segments: the transfer stage's segment id per point (each part's ids in ``[offset, next offset)``;
            negative: unassigned). [N] int.
        part_offsets: first segment id of every part. [P] int.

    Returns:
        Part index (into the sorted offsets) per point, -1 for an unassigned point. [N] int64.
    """
    raw = np.asarray(raw_segments, np.int64).reshape(-1)
    offsets = np.sort(np.asarray(part_offsets, np.int64).reshape(-1))
    part = np.searchsorted(offsets, raw, side="right") - 1
    return np.where(raw < 0, -1, part)


def _segment_voxels(
    voxel_of_point: np.ndarray, segments: np.ndarray, num_segments: int
) -> tuple[np.ndarray, np.ndarray]:
    """Every (voxel, segment) pair that holds a point: ``(voxel [W], segment [W])``, sorted by voxel then segment."""
    key = np.unique(np.asarray(voxel_of_point, np.int64) * num_segments + np.asarray(segments, np.int64))
    return key // num_segments, key % num_segments


def seam_contacts(
    voxel_cells: np.ndarray, voxel_normals: np.ndarray, voxel_of_point: np.ndarray, segments: np.ndarray,
    num_segments: int, segment_part: np.ndarray, max_angle_deg: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Contacts across the seams between segments of different parts (module step 1).

    Args:
        voxel_cells: integer grid cell of every voxel. [V, 3] int.
        voxel_normals: unit normal of every voxel (sign arbitrary). [V, 3].
        voxel_of_point: voxel of each point. [N] int.
        segments: compact segment per point, ``0..num_segments-1``. [N] int.
        num_segments: S.
        segment_part: part of every segment; -1 takes part in no contact. [S] int.
        max_angle_deg: the continuity angle.

    Returns:
        ``(pairs [C, 2] int64, continuous [C] int64, contacts [S] int64)``: the segment pairs ``(a, b)``, ``a < b``,
        with at least one continuous contact, in lexicographic order, and their continuous contacts; and every
        segment's seam contacts of any angle.
    """
    seg_voxel, seg_segment = _segment_voxels(voxel_of_point, segments, num_segments)
    part = np.asarray(segment_part, np.int64)[seg_segment]
    cells = np.asarray(voxel_cells, np.float64)[seg_voxel]
    cos_limit = np.cos(np.deg2rad(max_angle_deg))
    firsts, seconds = [], []
    present = np.unique(part[part >= 0])
    trees = {p: (np.flatnonzero(part == p), cKDTree(cells[part == p])) for p in present}
    for i, p in enumerate(present):
        for q in present[i + 1 :]:
            rows_p, tree_p = trees[p]
            rows_q, tree_q = trees[q]
            # cells touch when they differ by at most one along every axis (26-neighbours or the same cell)
            near = tree_p.sparse_distance_matrix(tree_q, 1.0, p=np.inf, output_type="ndarray")
            firsts.append(rows_p[near["i"]])
            seconds.append(rows_q[near["j"]])
    first = np.concatenate(firsts) if firsts else np.zeros(0, np.int64)
    second = np.concatenate(seconds) if seconds else np.zeros(0, np.int64)
    contacts = np.bincount(seg_segment[first], minlength=num_segments) + np.bincount(
        seg_segment[second], minlength=num_segments
    )
    normals = np.asarray(voxel_normals, np.float64)
    continuous = np.abs(np.sum(normals[seg_voxel[first]] * normals[seg_voxel[second]], axis=1)) >= cos_limit
    a, b = seg_segment[first[continuous]], seg_segment[second[continuous]]
    keys, counts = np.unique(np.minimum(a, b) * num_segments + np.maximum(a, b), return_counts=True)
    pairs = np.column_stack([keys // num_segments, keys % num_segments]).astype(np.int64)
    return pairs, counts.astype(np.int64), contacts.astype(np.int64)


def seam_contacts_reference(
    voxel_cells: np.ndarray, voxel_normals: np.ndarray, voxel_of_point: np.ndarray, segments: np.ndarray,
    num_segments: int, segment_part: np.ndarray, max_angle_deg: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Obviously-correct :func:`seam_contacts`: every pair of (voxel, segment) entries, one loop each."""
    entries = sorted({(int(v), int(s)) for v, s in zip(voxel_of_point, segments)})
    cos_limit = np.cos(np.deg2rad(max_angle_deg))
    contacts = np.zeros(num_segments, np.int64)
    continuous: dict[tuple[int, int], int] = {}
    for i, (voxel_i, segment_i) in enumerate(entries):
        for voxel_j, segment_j in entries[i + 1 :]:
            part_i, part_j = int(segment_part[segment_i]), int(segment_part[segment_j])
            if part_i < 0 or part_j < 0 or part_i == part_j:
                continue
            if np.abs(np.asarray(voxel_cells[voxel_i]) - np.asarray(voxel_cells[voxel_j])).max() > 1:
                continue
            contacts[segment_i] += 1
            contacts[segment_j] += 1
            if abs(float(np.dot(voxel_normals[voxel_i], voxel_normals[voxel_j]))) >= cos_limit:
                pair = (min(segment_i, segment_j), max(segment_i, segment_j))
                continuous[pair] = continuous.get(pair, 0) + 1
    pairs = sorted(continuous)
    return np.array(pairs, np.int64).reshape(-1, 2), np.array([continuous[p] for p in pairs], np.int64), contacts


def seam_merges(pairs: np.ndarray, continuous: np.ndarray, contacts: np.ndarray, params: SeamParams) -> np.ndarray:
    """The pairs that are one thing cut in two (module step 2).

    Args:
        pairs: segment pairs. [C, 2] int.
        continuous: their continuous contacts. [C] int.
        contacts: every segment's seam contacts. [S] int.
        params: the thresholds.

    Returns:
        Whether each pair merges. [C] bool.
    """
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    larger = np.maximum(contacts[pairs[:, 0]], contacts[pairs[:, 1]])
    return (continuous >= params.min_contacts) & (continuous >= params.min_share * larger)


def merge_across_seams(
    segments: np.ndarray, num_segments: int, segment_part: np.ndarray, voxel_of_point: np.ndarray,
    voxel_cells: np.ndarray, voxel_normals: np.ndarray, params: SeamParams,
) -> tuple[np.ndarray, int]:  # fmt: skip
    """One scene's segments with those cut in two by a seam merged (the module's steps).

    Args:
        segments: compact segment per point, ``0..num_segments-1``. [N] int.
        num_segments: S.
        segment_part: part of every segment (-1: none, never merged). [S] int.
        voxel_of_point: voxel of each point on the stage's grid. [N] int.
        voxel_cells: integer grid cell of every voxel. [V, 3] int.
        voxel_normals: unit normal of every voxel. [V, 3].
        params: the thresholds.

    Returns:
        ``(merged segment per point [N] int64, their number)``: compact, numbered in the order of each merged
        segment's first original segment, so a scene with nothing to merge keeps its ids.
    """
    segments = np.asarray(segments, np.int64).reshape(-1)
    pairs, continuous, contacts = seam_contacts(voxel_cells, voxel_normals, voxel_of_point, segments, num_segments,
                                                segment_part, params.max_angle_deg)  # fmt: skip
    merged = pairs[seam_merges(pairs, continuous, contacts, params)]
    graph = coo_matrix((np.ones(len(merged)), (merged[:, 0], merged[:, 1])), shape=(num_segments, num_segments))
    component = connected_components(graph, directed=False)[1]
    # connected_components numbers components in order of their lowest member, which keeps unmerged ids in order
    return component[segments].astype(np.int64), int(component.max()) + 1 if num_segments else 0

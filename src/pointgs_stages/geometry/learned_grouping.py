"""Learned dataset-level grouping: a small network trained across every scene of a dataset, no labels.

The ``group`` stage's ``method: learned`` (and the geometric baseline's ``grouping: learned``). Handcrafted segment
descriptors clustered by k-means lose most of what good segments allow, because a segment's own statistics
cannot tell a cabinet front from the wall beside it. This
module learns, across the dataset, per-voxel features that see each voxel's surroundings, in the way of GrowSP
(Zhang et al., CVPR 2023): superpoint features from a 3D network, k-means pseudo-labels over the superpoints of the
whole dataset, the network retrained on them for a few rounds. What differs, to run on a CPU in minutes:

* the network is a point MLP over 5 cm voxels with mean pooling over grid cells at ``pool_scales`` (each voxel
  sees what surrounds it at 0.3 m and 1 m; a sparse-convolution U-Net is out of reach on two cores). Its inputs are
  geometric: height above the floor, height between floor and ceiling, ``|n_up|`` and the mean and std of height
  and ``|n_up|`` in the cells around the voxel at ``input_scales``
  (:func:`pointgs_stages.geometry.features3d.neighbourhood_context`);
* colour (CIE Lab and its cell statistics) is left out of the network's inputs (``network_colour``) and enters
  the final clustering through the segments' input statistics only. Rooms differ as a whole in colour (paint,
  light), and a network fed with colour learns to tell the rooms apart (its round-0 primitives fall mostly in one
  room) rather than what is alike across them. For the same reason the colour is measured from the scene's own
  median Lab (``colour_reference``): with absolute colour the final k-means names one room's walls with one class
  and another room's, a shade apart, with another;
* the network trains on the scenes' FH superpoints (:mod:`pointgs_stages.geometry.superpoints`, the geometric
  baseline's), not on the segments it then groups (``train_on``). PointGS gives 33-82 segments per scene, objects
  already; a few hundred superpoints per scene give the rounds' k-means many more targets to tell apart, as
  GrowSP's superpoints do, and the grouping of the same segments is better for it on real and synthetic scans
  (docs/RESULTS.md). The superpoints stay fixed (GrowSP grows its superpoints over rounds because its initial ones
  are tiny);
* pseudo-labels: ``primitives_per_class * K`` k-means primitives of the training superpoints' features (round 0:
  their mean and std of the input features; later rounds: the learned features), every voxel taking its
  superpoint's primitive; cross-entropy with a cosine classifier and inverse-frequency class weights. The classifier's
  ``temperature`` is 1, not the 0.1 usual in contrastive work: at 0.1 the features collapse onto P equidistant
  primitive directions, so the final k-means can no longer tell which primitives are alike;
* finally the grouped segments' learned features (each the mean over its voxels; with ``ensemble_rounds``, every
  round's network's side by side), beside the segments' standardised
  input statistics (``input_weight``) and the calling stage's handcrafted descriptors (``descriptor_weight``), are
  clustered into the dataset's K classes. Each block is scaled to a total variance of about 1 (the features are
  unit vectors; the statistics and descriptors standardised columns over the square root of their count), so a
  weight of 1 gives each source of evidence the same say: the network's learned context, the segment's own
  colour and shape statistics, the descriptors' floor-to-ceiling geometry. Segments with a given class (the group
  stage's planes that bound the room) keep it, and the k-means names the rest
  (:func:`pointgs_stages.geometry.kmeans.kmeans_with_fixed`).

Every k-means here weights a segment by the square root of its point count. With point-count weights k-means
spends most of its K on the few classes that hold most points (walls and floors, split by position and colour)
and leaves the small classes, which count as much in mIoU, to share clusters; unweighted, a few-point fragment
counts as much as a wall. The square root sits between.

Deterministic for a fixed seed, whatever the stage's thread count: every torch op runs on one thread, and the
stage's threads take the scenes of a step instead (each scene's forward and backward on one worker, one worker per
scene of a step when the stage has two or more threads, :func:`worker_count`; torch ops release the GIL; the
gradients summed in batch order), and the embeddings of the scenes likewise. Torch's own two-thread matmuls are
not bit-reproducible when other processes load the cores, and a rerun must give the same classes.

Training reads a sample of at most ``max_train_voxels`` voxels per scene and ``scenes_per_step`` scenes per step,
so its cost does not grow with the dataset beyond the per-scene preparation and one pass over all voxels per round
(the segments' features for the next round's k-means, and for the final one).
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pointgs_stages.geometry import features3d
from pointgs_stages.geometry.features3d import majority
from pointgs_stages.geometry.kmeans import kmeans, kmeans_with_fixed
from pointgs_stages.geometry.learned_config import LearnedConfig
from pointgs_stages.optim import Adam

log = logging.getLogger("pointgs.group")


@dataclass
class SceneVoxels:
    """One scene reduced to what the grouping needs: voxels, their inputs and segments.

    The inputs are most of a scene's memory (36 float32 columns a voxel, ~7.7 MB for 50k voxels), so a dataset
    of hundreds of scenes keeps them on disk (``inputs_file``, an ``.npy`` file: :func:`scene_voxels`'s
    ``spill_dir``) and each use loads one scene's: the same values, so the same bits.

    Attributes:
        inputs: raw input features per voxel, or None when they lie in ``inputs_file``. [V, D] float32.
        voxel_xyz: voxel centroids. [V, 3] float64.
        voxel_segment: compact segment of each voxel (its points' majority). [V] int64.
        voxel_points: points per voxel. [V] int64.
        segment_sizes: points per segment. [S] int64.
        train_segment: the segment each voxel trains on (its superpoint, or ``voxel_segment``). [V] int64.
        train_sizes: points per training segment. [T] int64.
        inputs_file: where the inputs lie when ``inputs`` is None.
    """

    inputs: np.ndarray | None
    voxel_xyz: np.ndarray
    voxel_segment: np.ndarray
    voxel_points: np.ndarray
    segment_sizes: np.ndarray
    train_segment: np.ndarray
    train_sizes: np.ndarray
    inputs_file: Path | None = None

    @property
    def num_voxels(self) -> int:
        return len(self.voxel_points)

    @property
    def num_segments(self) -> int:
        return len(self.segment_sizes)

    @property
    def num_train(self) -> int:
        return len(self.train_sizes)

    def load_inputs(self, rows: np.ndarray | None = None) -> np.ndarray:
        """The inputs of every voxel, or of the voxels ``rows`` (a copy when they lie on disk). [V or R, D]."""
        if self.inputs is not None:
            return self.inputs if rows is None else self.inputs[rows]
        if rows is None:
            return np.load(self.inputs_file)
        # mapped, not read whole: the rows are copied out and the mapping closes with the array
        return np.load(self.inputs_file, mmap_mode="r")[rows]

    def segmentation(self, train: bool) -> tuple[np.ndarray, np.ndarray]:
        """``(segment per voxel [V], points per segment [S or T])`` of the training segments (``train``) or of
        the grouped ones."""
        return (self.train_segment, self.train_sizes) if train else (self.voxel_segment, self.segment_sizes)


class _SceneInputs(Sequence):
    """Every scene's inputs as a sequence, each loaded when it is taken (one scene's in memory at a time)."""

    def __init__(self, scenes: Sequence[SceneVoxels]):
        self.scenes = scenes

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, index: int) -> np.ndarray:
        return self.scenes[index].load_inputs()


#: The per-voxel values whose cell statistics the inputs carry, in order.
SURROUNDING_VALUES = ("height", "n_up", "L", "a", "b")
#: Colour values: they differ from room to room as a whole (paint, light, white balance).
COLOUR_VALUES = ("L", "a", "b")


def input_columns(config: LearnedConfig) -> list[str]:
    """Name of every column of :attr:`SceneVoxels.inputs`: ``height`` (above the floor, m), ``height_norm``
    (between floor and ceiling), ``n_up``, ``L``, ``a``, ``b``, then ``{mean|std}_{value}@{scale}`` per input scale."""
    names = ["height", "height_norm", "n_up", "L", "a", "b"] + (["outline"] if config.outline_distance else [])
    for scale in config.input_scales:
        names += [f"{stat}_{value}@{scale:g}" for stat in ("mean", "std") for value in SURROUNDING_VALUES]
    return names


def is_colour(column: str) -> bool:
    """Whether an input column is a colour value or a cell statistic of one."""
    return column.split("@")[0].split("_")[-1] in COLOUR_VALUES


def scene_voxels(
    xyz: np.ndarray, rgb: np.ndarray, segments: np.ndarray, num_segments: int, voxel_size: float, normal_k: int,
    up_axis: int, config: LearnedConfig, train_segments: np.ndarray | None = None, spill_dir: Path | None = None,
) -> SceneVoxels:  # fmt: skip
    """Voxels of one scene with their input features.

    Args:
        xyz: points (metres). [N, 3].
        rgb: colours uint8. [N, 3].
        segments: compact segment id per point, ``0..num_segments-1``. [N].
        num_segments: S.
        voxel_size: voxel edge (metres).
        normal_k: voxels in each normal's PCA neighbourhood.
        up_axis: index of the up coordinate.
        config: the learned grouping's parameters.
        train_segments: compact id per point of the segments the network trains on (``0..T-1``; the scene's
            superpoints); None trains on ``segments``. [N].
        spill_dir: a folder to keep the inputs in (one ``.npy`` file per scene, a new name each); None keeps
            them in memory.

    Returns:
        The scene's :class:`SceneVoxels`; ``inputs`` columns: height above the floor (m), height between floor and
        ceiling, ``|n_up|``, L/100, a/100, b/100, then per ``input_scales`` entry the cell means and stds of
        (height above the floor, ``|n_up|``, Lab/100).
    """
    xyz = np.asarray(xyz, np.float64)
    voxel_of_point, num_voxels = features3d.voxelise(xyz, voxel_size)
    voxel_points = np.bincount(voxel_of_point, minlength=num_voxels)
    voxel_xyz = features3d.segment_mean(voxel_of_point, xyz, num_voxels)
    lab = features3d.segment_mean(voxel_of_point, features3d.rgb_to_lab(rgb).astype(np.float64), num_voxels) / 100.0
    if config.colour_reference == "scene" and num_voxels:
        # a scan's colours shift as a whole with its light and white balance: relative to its own median they compare
        lab = lab - features3d.weighted_median(lab, voxel_points)
    if num_voxels >= 3:
        n_up = np.abs(features3d.local_pca(voxel_xyz, min(normal_k, num_voxels))[0][:, up_axis]).astype(np.float64)
    else:
        n_up = np.ones(num_voxels)
    up = voxel_xyz[:, up_axis]
    floor, ceiling = features3d.estimate_floor_ceiling(up, n_up)
    surroundings = np.column_stack([up - floor, n_up, lab])
    outline = [features3d.outline_distance(voxel_xyz, up_axis)] if config.outline_distance else []
    inputs = np.column_stack([
        up - floor, features3d.normalised_height(up, floor, ceiling), n_up, lab, *outline,
        features3d.neighbourhood_context(voxel_xyz, surroundings, config.input_scales),
    ])  # fmt: skip
    segments = np.asarray(segments, np.int64).reshape(-1)
    voxel_segment = majority(voxel_of_point, segments, num_voxels)
    segment_sizes = np.bincount(segments, minlength=num_segments)
    train_segment, train_sizes = voxel_segment, segment_sizes
    if train_segments is not None:
        train_segments = np.asarray(train_segments, np.int64).reshape(-1)
        train_segment = majority(voxel_of_point, train_segments, num_voxels)
        train_sizes = np.bincount(train_segments, minlength=int(train_segments.max()) + 1 if len(train_segments) else 0)
    inputs = inputs.astype(np.float32)
    inputs_file = None
    if spill_dir is not None:
        handle, name = tempfile.mkstemp(prefix="inputs_", suffix=".npy", dir=spill_dir)
        with os.fdopen(handle, "wb") as fh:
            np.save(fh, inputs)
        inputs_file = Path(name)
        inputs = None
    return SceneVoxels(
        inputs=inputs,
        voxel_xyz=voxel_xyz,
        voxel_segment=voxel_segment,
        voxel_points=voxel_points,
        segment_sizes=segment_sizes,
        train_segment=train_segment,
        train_sizes=train_sizes,
        inputs_file=inputs_file,
    )


def cell_index(xyz: np.ndarray, scale: float) -> tuple[Tensor, int]:
    """Grid cell (edge ``scale``, anchored at the minimum corner) of every point: ``(cell [V] int64, cells)``."""
    if len(xyz) == 0:
        return torch.zeros(0, dtype=torch.int64), 0
    _, cell = np.unique(np.floor((xyz - xyz.min(axis=0)) / scale).astype(np.int64), axis=0, return_inverse=True)
    cell = cell.reshape(-1)
    return torch.from_numpy(cell.astype(np.int64)), int(cell.max()) + 1


def cell_means(values: Tensor, index: Tensor, count: int) -> Tensor:
    """Mean of ``values`` over each index group (0 for an empty group). [count, C]."""
    sums = values.new_zeros(count, values.shape[1]).index_add_(0, index, values)
    sizes = torch.bincount(index, minlength=count).clamp_min(1).to(values.dtype)
    return sums / sizes[:, None]


def pool_mean(values: Tensor, index: Tensor, count: int) -> Tensor:
    """Mean of ``values`` over each index group, broadcast back to the rows. [V, C]."""
    return cell_means(values, index, count)[index]


def pool_mean_reference(values: Tensor, index: Tensor, count: int) -> Tensor:
    """Obviously-correct :func:`pool_mean`: one group at a time."""
    out = torch.zeros_like(values)
    for group in range(count):
        rows = index == group
        if rows.any():
            out[rows] = values[rows].mean(dim=0)
    return out


class GroupingNet(nn.Module):
    """Point MLP with multi-scale cell pooling: unit-length features per voxel.

    Args:
        in_channels: input features per voxel.
        hidden: layer width.
        embedding_dim: output feature size.
        num_pools: number of pooling scales.
    """

    def __init__(self, in_channels: int, hidden: int, embedding_dim: int, num_pools: int) -> None:
        super().__init__()
        self.encode = nn.Sequential(
            nn.Linear(in_channels, hidden), nn.LayerNorm(hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU()
        )
        self.decode = nn.Sequential(nn.Linear(hidden * (1 + num_pools), hidden), nn.ReLU(), nn.Linear(hidden, embedding_dim))

    def forward(self, inputs: Tensor, cells: Sequence[tuple[Tensor, int]]) -> Tensor:
        """Features of the voxels of one scene (or one sample of it).

        Args:
            inputs: standardised input features. [V, in_channels].
            cells: per pooling scale, the cell of each voxel and the number of cells. [V] each.

        Returns:
            Unit-length features. [V, embedding_dim].
        """
        hidden = self.encode(inputs)
        # decode's first layer on [hidden, pooled_1, ...] is W_0 hidden + sum_s W_s pooled_s; a pooled block is
        # constant over its cell, so W_s is applied to the cells' means ([cells, H]) and gathered back: a third of
        # the layer's per-voxel work instead of all of it (the network's costliest layer, forward and backward)
        first = self.decode[0]
        width = hidden.shape[1]
        out = F.linear(hidden, first.weight[:, :width], first.bias)
        for s, (cell, count) in enumerate(cells):
            weight = first.weight[:, width * (s + 1) : width * (s + 2)]
            out = out + (cell_means(hidden, cell, count) @ weight.T)[cell]
        return F.normalize(self.decode[2](self.decode[1](out)), dim=1)

    def forward_reference(self, inputs: Tensor, cells: Sequence[tuple[Tensor, int]]) -> Tensor:
        """Obviously-correct :meth:`forward`: decode on the voxels' concatenated pooled features."""
        hidden = self.encode(inputs)
        pooled = [pool_mean(hidden, cell, count) for cell, count in cells]
        return F.normalize(self.decode(torch.cat([hidden, *pooled], dim=1)), dim=1)


def segment_features(features: Tensor, voxels: SceneVoxels, train: bool = False) -> np.ndarray:
    """Unit-length mean of the voxel features of each segment (``train``: of each training segment), voxels
    weighted by their points. [S, C] (or [T, C]) float64."""
    weights = torch.from_numpy(voxels.voxel_points.astype(np.float32))[:, None]
    voxel_segment, sizes = voxels.segmentation(train)
    index = torch.from_numpy(voxel_segment)
    sums = features.new_zeros(len(sizes), features.shape[1]).index_add_(0, index, features * weights)
    return F.normalize(sums, dim=1).double().numpy()


def _kmeans(data: np.ndarray, weights: np.ndarray, clusters: int, restarts: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    # restarts side by side on numba's threads (the stage's), whatever torch's are set to
    result = kmeans(data, weights, clusters, restarts, seed)
    return result.labels, result.centers


def _side_by_side(blocks: Sequence[np.ndarray]) -> np.ndarray:
    """Feature blocks of the same rows side by side, each over the square root of their count, so that together they
    keep one block's total variance (the ensembles' features: each block is unit vectors). [S, sum of widths]."""
    return np.column_stack(blocks) / np.sqrt(len(blocks))


def _column_mean_std(blocks: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std (population; 1 for a constant column) of the rows of all blocks, one block at a time. [D] each."""
    count = sum(len(b) for b in blocks)
    total = sum(b.sum(axis=0, dtype=np.float64) for b in blocks)
    mean = total / max(count, 1)
    square = sum(((b.astype(np.float64) - mean) ** 2).sum(axis=0) for b in blocks)
    std = np.sqrt(square / max(count, 1))
    return mean, np.where(std > 1e-9, std, 1.0)


def worker_count(threads: int, n_scenes: int, scenes_per_step: int) -> int:
    """Worker threads for the scenes of a step: one per scene of a step when the stage has two or more threads.

    With as many workers as cores, a step of 3 scenes on 2 cores runs 2 of them, then 1 alone (a core idle for a
    third of the step); with a worker per scene the OS shares the cores and the step takes 1.5 scene-times, not 2
    (the same CPU-s and byte-identical classes.h5 and group_model.h5, since the gradients are summed in batch order
    whatever the workers). One thread stays one worker: time-sliced on one core they gain nothing.
    """
    if threads <= 1:
        return 1
    return max(threads, min(n_scenes, scenes_per_step))


def learned_grouping(
    scenes: Sequence[SceneVoxels], num_classes: int, seed: int, config: LearnedConfig,
    descriptors: np.ndarray | None = None, fixed: np.ndarray | None = None,
) -> tuple[list[np.ndarray], dict[str, np.ndarray]]:
    """Trains the grouping network on every scene and clusters the segments' features into K classes.

    Args:
        scenes: every scene of the dataset (:func:`scene_voxels`).
        num_classes: K.
        seed: seeds the network, the samples and every k-means.
        descriptors: optional handcrafted descriptors of every segment of every scene in order, standardised and
            weighted as the descriptors grouping clusters them, joined to the final k-means' features with weight
            ``descriptor_weight``. [S, F].
        config: the learned grouping's parameters.
        fixed: given class of every segment of every scene in order (the group stage's boundary roles), -1 for
            those the final k-means names (:func:`pointgs_stages.geometry.kmeans.kmeans_with_fixed`); None: none
            given. [S].

    Returns:
        ``(class per segment [S_s] int64 per scene, checkpoint)``; the checkpoint maps names to arrays: the network's
        ``model/...`` parameters, ``input_mean``/``input_std`` (input standardisation), ``final_mean``/``final_std``
        (of the input statistics in the final k-means) and the final k-means ``centroids``.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # bit-reproducible whatever else loads the cores (module docstring)
    try:
        # a step's scenes side by side (worker_count), but a whole scene's embedding on each of the stage's threads
        # only: eight of them at once held ~1 GB of activations and, freed and reallocated over 312 scenes, more
        with ThreadPoolExecutor(max_workers=worker_count(threads, len(scenes), config.scenes_per_step)) as pool, \
                ThreadPoolExecutor(max_workers=max(1, threads)) as embed_pool:
            return _learned_grouping(scenes, num_classes, seed, config, descriptors, fixed, (pool, embed_pool))
    finally:
        torch.set_num_threads(threads)


def _learned_grouping(
    scenes: Sequence[SceneVoxels], num_classes: int, seed: int, config: LearnedConfig, descriptors: np.ndarray | None,
    fixed: np.ndarray | None, pools: tuple[ThreadPoolExecutor, ThreadPoolExecutor],
) -> tuple[list[np.ndarray], dict[str, np.ndarray]]:  # fmt: skip
    input_mean, input_std = _column_mean_std(_SceneInputs(scenes))
    network_columns = np.array([i for i, name in enumerate(input_columns(config)) if config.network_colour or not is_colour(name)])

    def network_inputs(scene: SceneVoxels, rows: np.ndarray | None = None) -> Tensor:
        # standardised when needed, so the dataset's voxels are held once (float32 inputs), not twice
        inputs = (scene.load_inputs(rows)[:, network_columns] - input_mean[network_columns]) / input_std[network_columns]
        return torch.from_numpy(inputs.astype(np.float32))

    def standardised_statistics(train: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The (training or grouped) segments' mean and std of the inputs, standardised under their sqrt-size
        weights: ``(statistics, weights, mean, std)``."""
        segmentations = [s.segmentation(train) for s in scenes]
        weights = np.sqrt(np.concatenate([sizes for _, sizes in segmentations]).astype(np.float64))
        statistics = np.concatenate([
            np.column_stack(features3d.segment_mean_std(voxel_segment, s.load_inputs().astype(np.float64), len(sizes)))
            for s, (voxel_segment, sizes) in zip(scenes, segmentations)
        ])  # fmt: skip
        mean, std = features3d.weighted_mean_std(statistics, weights)
        return (statistics - mean) / std, weights, mean, std

    # round 0 of every network clusters the training segments' own statistics of the inputs
    train_statistics, train_weights, _, _ = standardised_statistics(train=True)
    member_finals, checkpoint = [], {}
    for member in range(config.networks):
        # member 0 is seeded as a single network is; the others far from any group seed a sweep would use
        member_seed = seed + _MEMBER_SEED_STRIDE * member
        member_final, network = _train_network(
            scenes, num_classes, member_seed, config, train_statistics, train_weights, network_inputs,
            len(network_columns), pools,
        )  # fmt: skip
        member_finals.append(member_final)
        prefix = "model/" if config.networks == 1 else f"model/{member}/"
        checkpoint.update({prefix + name: value.detach().numpy() for name, value in network.state_dict().items()})
    final = _side_by_side(member_finals)
    # the grouped segments: their learned features beside their own statistics and the descriptors, each block of
    # total variance about 1 (unit feature vectors; standardised columns over the square root of their count)
    statistics, weights, final_mean, final_std = standardised_statistics(train=False)
    offsets = np.cumsum([0] + [s.num_segments for s in scenes])
    if config.input_weight > 0:
        final = np.column_stack([final, config.input_weight * statistics / np.sqrt(statistics.shape[1])])
    if descriptors is not None and config.descriptor_weight > 0:
        final = np.column_stack([final, config.descriptor_weight * descriptors / np.sqrt(np.sum(descriptors.var(axis=0)))])
    # with no given class this is the plain k-means of every segment (kmeans_with_fixed's own fallback)
    result = kmeans_with_fixed(final, weights, num_classes, fixed, config.kmeans_init, seed)
    classes, centroids = result.labels, result.centers
    log.info("learned grouping: %d segments -> %d classes", len(classes), len(np.unique(classes)))
    checkpoint.update(network_columns=network_columns, input_mean=input_mean, input_std=input_std,
                      final_mean=final_mean, final_std=final_std, centroids=centroids)  # fmt: skip
    return np.split(classes, offsets[1:-1]), checkpoint



# seed offset between the ensemble's networks (group.learned.networks): far above any group seed of a sweep
_MEMBER_SEED_STRIDE = 1_000_003


def _train_network(
    scenes: Sequence[SceneVoxels], num_classes: int, seed: int, config: LearnedConfig, train_statistics: np.ndarray,
    train_weights: np.ndarray, network_inputs, in_channels: int, pools: tuple[ThreadPoolExecutor, ThreadPoolExecutor],
) -> tuple[np.ndarray, nn.Module]:  # fmt: skip
    """Trains one grouping network over its pseudo-label rounds.

    Args:
        train_statistics: the training segments' standardised input statistics, round 0's k-means input. [T, F].
        train_weights: their k-means weights (square roots of their point counts). [T].
        network_inputs: ``(scene, rows) -> standardised network inputs of those voxels`` [rows, in_channels].

    Returns:
        ``(final, network)``: the grouped segments' features of every scene in order [S, E] (with
        ``ensemble_rounds``, every round's side by side over the square root of the rounds, [S, rounds * E]), and
        the trained network.
    """
    pool, embed_pool = pools  # a training step's scenes; whole-scene embeddings
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    samples = []  # per scene, the training voxels and their pooling cells
    for scene in scenes:
        rows = np.arange(scene.num_voxels)
        if len(rows) > config.max_train_voxels:
            rows = np.sort(rng.choice(rows, config.max_train_voxels, replace=False))
        cells = [cell_index(scene.voxel_xyz[rows], scale) for scale in config.pool_scales]
        samples.append((rows, cells, torch.from_numpy(scene.train_segment[rows])))

    def embed(scene: SceneVoxels, train: bool) -> np.ndarray:
        cells = [cell_index(scene.voxel_xyz, scale) for scale in config.pool_scales]
        with torch.no_grad():  # inside: grad mode is per thread, and embed runs on the pool's threads
            return segment_features(network(network_inputs(scene), cells), scene, train)

    features = train_statistics  # later rounds: the training segments' learned features
    train_offsets = np.cumsum([0] + [s.num_train for s in scenes])
    network = GroupingNet(in_channels, config.hidden, config.embedding_dim, len(config.pool_scales))
    primitives = config.primitives_per_class * num_classes
    round_finals = []
    for round_index in range(config.rounds):
        start = time.perf_counter()
        segment_primitive, _ = _kmeans(features, train_weights, primitives, config.round_kmeans_init, seed + round_index)
        found = len(np.unique(segment_primitive))
        # a primitive's weight is the inverse of its share, so the many wall and floor voxels do not drown the rest
        share = np.bincount(segment_primitive, weights=train_weights, minlength=found) + 1e-6
        class_weight = torch.tensor(share.sum() / (found * share), dtype=torch.float32)
        classifier = nn.Linear(config.embedding_dim, found, bias=False)
        parameters = [*network.parameters(), *classifier.parameters()]
        optimiser = Adam(parameters, lr=config.learning_rate)
        targets = [
            torch.from_numpy(scene_primitive)[segment]
            for scene_primitive, (_, _, segment) in zip(np.split(segment_primitive, train_offsets[1:-1]), samples)
        ]

        def scene_gradients(i: int, batch_size: int) -> tuple[Tensor, tuple[Tensor, ...]]:
            rows, cells, _ = samples[i]
            logits = network(network_inputs(scenes[i], rows), cells) @ F.normalize(classifier.weight, dim=1).T / config.temperature
            loss = F.cross_entropy(logits, targets[i], weight=class_weight) / batch_size
            return loss.detach(), torch.autograd.grad(loss, parameters)

        for _ in range(config.steps_per_round):
            batch = np.arange(len(scenes))
            if len(batch) > config.scenes_per_step:
                batch = np.sort(rng.choice(batch, config.scenes_per_step, replace=False))
            # each scene's forward and backward on its own (one per worker thread; torch ops release the GIL),
            # summed in batch order: the same bits whatever the number of workers
            results = list(pool.map(scene_gradients, batch, [len(batch)] * len(batch)))
            loss = sum((scene_loss for scene_loss, _ in results), torch.zeros(()))
            for k, param in enumerate(parameters):
                param.grad = sum((grads[k] for _, grads in results[1:]), results[0][1][k].clone())
            optimiser.step()
        if config.ensemble_rounds or round_index + 1 == config.rounds:
            round_finals.append(np.concatenate(list(embed_pool.map(lambda scene: embed(scene, train=False), scenes))))
        if round_index + 1 < config.rounds:
            features = np.concatenate(list(embed_pool.map(lambda scene: embed(scene, train=True), scenes)))
        log.info("learned grouping round %d/%d: loss %.4f, %d primitives, %.1f s", round_index + 1, config.rounds,
                 float(loss.detach()), found, time.perf_counter() - start)  # fmt: skip
    if config.ensemble_rounds:
        return _side_by_side(round_finals), network
    return round_finals[0], network

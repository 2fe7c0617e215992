"""Stage ``align``: bring a part's Gaussian centres onto the raw point cloud (paper Sec. 3.5, Eq. 7-11).

The Gaussians of a part live in the frame they were trained in. For Gaussians fitted by this workflow that is the
points' frame already, but a scene may also bring Gaussians trained elsewhere (``gaussians_ply``: a COLMAP-based
trainer's scene, in its own frame, scale and orientation). Either way the same three steps run:

1. **Density denoising** (Eq. 7). Floaters are isolated Gaussians. Each centre gets a Gaussian kernel density
   ``rho_i = sum_{j != i} exp(-|p_i - p_j|^2 / 2h^2)``, summed over the neighbours within ``3h`` (a KD-tree
   neighbourhood, never all pairs; the kernel is below 1.2 % of its peak there). Centres with ``rho_i < tau`` are
   dropped. By default ``h`` = ``kde_bandwidth_factor`` x the median nearest-neighbour spacing of the centres and
   ``tau`` = ``density_threshold_factor`` x the median density, so both follow the cloud's own sampling and scale.
   A surface interior, an edge and a corner have about 1, 1/2 and 1/4 of the median density, so the default factor
   keeps wall edges and corners while a lone floater (density near 0) goes.
2. **Scale** (Eq. 8). ``s = diam(P_O) / diam(P_G')`` with each diameter the exact diameter of a farthest-point sample
   of its cloud (``diameter_samples`` points: farthest-point sampling picks the extremes first, so the sample's
   diameter is the cloud's up to the sampling's covering radius). The source is scaled about its centroid and moved
   onto the target's centroid (centroids of voxel-downsampled copies, so unevenly dense Gaussians do not pull them).
3. **Two-step ICP** (Eq. 9-11), on voxel-downsampled copies (``icp_voxel``). A coarse point-to-point ICP from that
   start (two rounds: correspondence distance ``icp_max_correspondence`` x diameter, then a third of it), then the
   coarse result is turned by each of the 24 proper rotations of the cube (6 axis directions x 4 spins of
   0/90/180/270 degrees) about its centroid and ICP runs again from each; the ``icp_finalists`` best of those get
   the second, tighter round too. The candidate with the lowest score wins and is refined on finer copies
   (``icp_refine_voxel``, optionally refining the scale too). The untouched identity is scored as well, and kept
   exactly when its score on the fine copies is within ``identity_tolerance`` of the refined winner's: an already
   aligned cloud stays put. alignment.json lists every candidate (identity, coarse, 24 orientations).

The score of a candidate is a symmetric truncated RMSE: nearest-neighbour distances from every (downsampled)
source point to the target and from every target point to the source, each clipped at the ICP correspondence
distance, ``sqrt((mean(d_st^2) + mean(d_ts^2)) / 2)``. Unlike ICP's inlier RMSE it cannot be won by matching few
points (a point without a partner costs the full clip distance), and the target-to-source half stops a source from
scoring well by covering only part of the target.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numba import njit, prange
from scipy.spatial import ConvexHull, QhullError, cKDTree

from pointgs_stages.bounds import bounded, check_bounds
from pointgs_stages.cli import config_to_dict, exit_process, run_stage
from pointgs_stages.errors import InputError
from pointgs_stages.geometry.transforms import decompose_similarity
from pointgs_stages.io import atomic_path, read_gaussians_ply, read_h5, write_h5

log = logging.getLogger("pointgs.align")


@dataclass
class AlignConfig:
    """Parameters of the alignment of labelled Gaussians to the raw points.

    Attributes:
        enabled: run the alignment. False writes the identity transform and keeps every Gaussian (the ablation row
            "3D-GS without alignment").
        kde_bandwidth: kernel bandwidth ``h`` of the density (Eq. 7) in the Gaussians' own units; None = auto,
            ``kde_bandwidth_factor`` x the median nearest-neighbour spacing of the centres.
        kde_bandwidth_factor: the auto bandwidth in median nearest-neighbour spacings.
        density_threshold: absolute density threshold ``tau``; None = auto, ``density_threshold_factor`` x the
            median density.
        density_threshold_factor: the auto threshold as a fraction of the median density. Edges have about half
            and corners a quarter of the median; lone floaters nearly zero.
        diameter_samples: farthest-point samples per cloud for the diameters (Eq. 8).
        icp_voxel: voxel size of the copies used for the coarse ICP and the 24 orientation candidates, as a fraction
            of the target's diameter.
        icp_refine_voxel: voxel size of the copies used to refine the winner, as a fraction of the diameter.
        icp_max_correspondence: ICP correspondence distance of the candidates, as a fraction of the diameter; also
            the clip distance of the score. A second ICP round runs at a third of it.
        icp_refine_max_correspondence: correspondence distance of the refinement, as a fraction of the diameter.
        icp_iterations: ICP iterations per round.
        orientations: how many of the 24 cube rotations to try (1 = only the coarse ICP's own orientation).
        icp_finalists: orientations (best first-round scores) that get the second ICP round at a third of the
            correspondence distance; the others keep their first-round result and score.
        refine_scale: let the refinement adjust the scale too (point-to-point ICP with scaling), correcting the
            diameter ratio where the two clouds' extents differ slightly.
        identity_tolerance: keep the exact identity when its score is at most ``(1 + identity_tolerance)`` x the
            refined winner's.
        seed: seed of the farthest-point samples' start points.
    """

    enabled: bool = True
    kde_bandwidth: float | None = bounded(None, exclusive_minimum=0)
    kde_bandwidth_factor: float = bounded(2.0, exclusive_minimum=0)
    density_threshold: float | None = bounded(None, minimum=0)
    density_threshold_factor: float = bounded(0.1, minimum=0)
    diameter_samples: int = bounded(1024, minimum=2)
    icp_voxel: float = bounded(0.02, exclusive_minimum=0)
    icp_refine_voxel: float = bounded(0.005, exclusive_minimum=0)
    icp_max_correspondence: float = bounded(0.1, exclusive_minimum=0)
    icp_refine_max_correspondence: float = bounded(0.015, exclusive_minimum=0)
    icp_iterations: int = bounded(30, minimum=1)
    orientations: int = bounded(24, minimum=1, maximum=24)
    icp_finalists: int = bounded(4, minimum=1)
    refine_scale: bool = True
    identity_tolerance: float = bounded(0.05, minimum=0)
    seed: int = 0

    def __post_init__(self) -> None:
        check_bounds(self, "align")


# ---------------------------------------------------------------------------------------------------------------
# Kernel density (Eq. 7)


def median_spacing(xyz: np.ndarray, threads: int = 1) -> float:
    """Median distance from each point to its nearest other point.

    Args:
        xyz: points. [N, 3].
        threads: KD-tree query workers.
    """
    if len(xyz) < 2:
        return 0.0
    dist, _ = cKDTree(xyz).query(xyz, k=2, workers=max(1, threads))
    return float(np.median(dist[:, 1]))


def kernel_density(xyz: np.ndarray, bandwidth: float, chunk: int = 65536) -> np.ndarray:
    """Gaussian kernel density of every point from its neighbours within ``3 * bandwidth`` (Eq. 7, self excluded).

    Pairs are found by KD-tree (``sparse_distance_matrix`` of a chunk of query points against the whole cloud), so
    memory and time follow the number of neighbour pairs, never ``N^2``.

    Args:
        xyz: points. [N, 3].
        bandwidth: kernel bandwidth ``h``.
        chunk: query points per KD-tree call (bounds the pair buffer).

    Returns:
        ``rho_i = sum_{j != i, |p_i - p_j| <= 3h} exp(-|p_i - p_j|^2 / 2h^2)``. [N] float64.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    n = len(xyz)
    density = np.zeros(n)
    if n < 2:
        return density
    tree = cKDTree(xyz)
    radius = 3.0 * bandwidth
    inv_two_h2 = 1.0 / (2.0 * bandwidth * bandwidth)
    for start in range(0, n, chunk):
        stop = min(n, start + chunk)
        pairs = cKDTree(xyz[start:stop]).sparse_distance_matrix(tree, radius, output_type="ndarray")
        not_self = pairs["i"] + start != pairs["j"]
        weights = np.exp(-(pairs["v"][not_self] ** 2) * inv_two_h2)
        density[start:stop] = np.bincount(pairs["i"][not_self], weights=weights, minlength=stop - start)
    return density


def kernel_density_reference(xyz: np.ndarray, bandwidth: float, cutoff: float | None = 3.0) -> np.ndarray:
    """Brute-force O(N^2) kernel density, the reference for :func:`kernel_density`.

    Args:
        xyz: points. [N, 3].
        bandwidth: kernel bandwidth ``h``.
        cutoff: neighbours beyond ``cutoff * h`` are ignored; None sums over all pairs.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    dist = np.sqrt(((xyz[:, None, :] - xyz[None, :, :]) ** 2).sum(-1))
    weights = np.exp(-(dist**2) / (2.0 * bandwidth**2))
    if cutoff is not None:
        weights[dist > cutoff * bandwidth] = 0.0
    np.fill_diagonal(weights, 0.0)
    return weights.sum(axis=1)


@dataclass
class Denoised:
    """Result of the density denoising.

    Attributes:
        kept: which centres survive. [G] bool.
        density: kernel density of every centre. [G].
        bandwidth: the kernel bandwidth used.
        threshold: the density threshold used.
        median_density: median of ``density``.
    """

    kept: np.ndarray
    density: np.ndarray
    bandwidth: float
    threshold: float
    median_density: float


def denoise(xyz: np.ndarray, config: AlignConfig, threads: int = 1, source: str = "Gaussians") -> Denoised:
    """Drops low-density centres (floaters), paper Eq. 7.

    Args:
        xyz: Gaussian centres. [G, 3].
        config: bandwidth and threshold settings.
        threads: KD-tree query workers.
        source: file name for error messages.

    Raises:
        InputError: fewer than 3 centres survive (naming the config keys that lower the threshold).
    """
    bandwidth = config.kde_bandwidth
    if bandwidth is None:
        spacing = median_spacing(xyz, threads)
        if spacing <= 0:
            raise InputError(
                f"{source}: median nearest-neighbour spacing of the Gaussian centres is 0 (duplicated centres); "
                f"set align.kde_bandwidth explicitly"
            )
        bandwidth = config.kde_bandwidth_factor * spacing
    density = kernel_density(xyz, bandwidth)
    median_density = float(np.median(density))
    threshold = config.density_threshold
    if threshold is None:
        threshold = config.density_threshold_factor * median_density
    kept = density >= threshold
    if kept.sum() < 3:
        raise InputError(
            f"{source}: density denoising keeps {int(kept.sum())} of {len(xyz)} Gaussians (bandwidth h={bandwidth:.4g}, "
            f"threshold tau={threshold:.4g}, median density {median_density:.4g}); lower align.density_threshold "
            f"(or align.density_threshold_factor), or raise align.kde_bandwidth_factor"
        )
    return Denoised(kept, density, float(bandwidth), float(threshold), median_density)


# ---------------------------------------------------------------------------------------------------------------
# Diameters (Eq. 8)


def _farthest_point_loop(xyz, n_samples, start, n_blocks):
    n = xyz.shape[0]
    nearest = np.full(n, np.inf)
    chosen = np.empty(n_samples, np.int64)
    chosen[0] = start
    block = (n + n_blocks - 1) // n_blocks
    block_best = np.empty(n_blocks)
    block_arg = np.empty(n_blocks, np.int64)
    for s in range(1, n_samples):
        cx, cy, cz = xyz[chosen[s - 1], 0], xyz[chosen[s - 1], 1], xyz[chosen[s - 1], 2]
        # update the distance to the sample set and find the farthest point, block by block
        for b in prange(n_blocks):
            best = -1.0
            arg = 0
            for i in range(b * block, min(n, (b + 1) * block)):
                dx = xyz[i, 0] - cx
                dy = xyz[i, 1] - cy
                dz = xyz[i, 2] - cz
                d = dx * dx + dy * dy + dz * dz
                if d < nearest[i]:
                    nearest[i] = d
                if nearest[i] > best:
                    best = nearest[i]
                    arg = i
            block_best[b] = best
            block_arg[b] = arg
        chosen[s] = block_arg[np.argmax(block_best)]
    return chosen


# one parallel region per sample costs more than it saves on small clouds, hence a serial twin
_farthest_point_parallel = njit(parallel=True, cache=True)(_farthest_point_loop)
_farthest_point_serial = njit(cache=True)(_farthest_point_loop)


def farthest_point_sample(xyz: np.ndarray, n_samples: int, start: int = 0) -> np.ndarray:
    """Indices of a farthest-point sample: each next point is the one farthest from those chosen so far.

    Args:
        xyz: points. [N, 3].
        n_samples: sample size (capped at N).
        start: index of the first sample.

    Returns:
        Sample indices, in the order chosen. [min(n_samples, N)] int64.
    """
    xyz = np.ascontiguousarray(xyz, dtype=np.float64)
    n_samples = min(int(n_samples), len(xyz))
    if len(xyz) > 200_000:
        return _farthest_point_parallel(xyz, n_samples, int(start), 4 * numba.get_num_threads())
    return _farthest_point_serial(xyz, n_samples, int(start), 1)


def farthest_point_sample_reference(xyz: np.ndarray, n_samples: int, start: int = 0) -> np.ndarray:
    """Plain numpy farthest-point sampling, the reference for :func:`farthest_point_sample`."""
    xyz = np.asarray(xyz, dtype=np.float64)
    chosen = [int(start)]
    nearest = np.full(len(xyz), np.inf)
    for _ in range(1, min(n_samples, len(xyz))):
        nearest = np.minimum(nearest, ((xyz - xyz[chosen[-1]]) ** 2).sum(1))
        chosen.append(int(np.argmax(nearest)))
    return np.asarray(chosen, np.int64)


def exact_diameter(xyz: np.ndarray) -> float:
    """Largest pairwise distance of a (small) point set, computed exactly. [M, 3] -> float."""
    xyz = np.asarray(xyz, dtype=np.float64)
    best = 0.0
    for start in range(0, len(xyz), 1024):
        block = xyz[start : start + 1024]
        best = max(best, float((((block[:, None, :] - xyz[None, :, :]) ** 2).sum(-1)).max()))
    return float(np.sqrt(best))


def hull_vertices(xyz: np.ndarray) -> np.ndarray:
    """The points on the convex hull (where every diameter is attained); all points for a flat or tiny cloud.

    Args:
        xyz: points. [N, 3].

    Returns:
        Indices of the hull vertices (or ``arange(N)``). [M] int64.
    """
    if len(xyz) < 5:
        return np.arange(len(xyz))
    try:
        return np.asarray(ConvexHull(np.asarray(xyz, np.float64)).vertices, np.int64)
    except QhullError:  # coplanar, collinear or coincident points
        return np.arange(len(xyz))


def sample_diameter(xyz: np.ndarray, n_samples: int, seed: int = 0, source: str = "points") -> float:
    """Diameter of a cloud, exact on its farthest-point sample (Eq. 8).

    The farthest-point sample is drawn from the convex hull's vertices, which hold every pair at the diameter: the
    same result as sampling the whole cloud, at a fraction of the cost (and exact when the hull has at most
    ``n_samples`` vertices).

    Args:
        xyz: points. [N, 3].
        n_samples: farthest-point samples.
        seed: seed of the first sample.
        source: file name for error messages.

    Raises:
        InputError: the diameter is zero or vanishing (all points equal), naming ``source``.
    """
    if len(xyz) == 0:
        raise InputError(f"{source}: no points to measure")
    candidates = np.asarray(xyz, np.float64)[hull_vertices(xyz)]
    start = int(np.random.default_rng(seed).integers(len(candidates)))
    sample = candidates[farthest_point_sample(candidates, n_samples, start)]
    diameter = exact_diameter(sample)
    magnitude = float(np.abs(xyz).max()) if len(xyz) else 0.0
    if not diameter > 1e-9 * max(magnitude, 1e-30) or diameter == 0.0:
        raise InputError(f"{source}: degenerate cloud, its {len(xyz)} points all coincide (diameter {diameter:.3g})")
    return diameter


# ---------------------------------------------------------------------------------------------------------------
# Rotations and similarity transforms


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def cube_rotations() -> list[tuple[str, np.ndarray]]:
    """The 24 proper rotations of the cube: where the +z axis goes (6 directions) x a spin about it (4 angles).

    Returns:
        ``(name, R)`` pairs, the identity first. R is an exact signed permutation matrix. [3, 3].
    """
    # a rotation taking +z onto each direction
    bases = {
        "+z": np.eye(3),
        "-z": _axis_angle([1, 0, 0], np.pi),
        "+x": _axis_angle([0, 1, 0], np.pi / 2),
        "-x": _axis_angle([0, 1, 0], -np.pi / 2),
        "+y": _axis_angle([1, 0, 0], -np.pi / 2),
        "-y": _axis_angle([1, 0, 0], np.pi / 2),
    }
    out = []
    for name, base in bases.items():
        direction = base[:, 2]
        for spin in (0, 90, 180, 270):
            rotation = np.rint(_axis_angle(direction, np.deg2rad(spin)) @ base)
            out.append((f"{name}_spin{spin}", rotation))
    return out


def similarity(scale: float = 1.0, rotation: np.ndarray | None = None, translation: np.ndarray | None = None) -> np.ndarray:
    """4x4 matrix of ``x -> scale * R x + t``."""
    matrix = np.eye(4)
    matrix[:3, :3] = scale * (np.eye(3) if rotation is None else rotation)
    if translation is not None:
        matrix[:3, 3] = translation
    return matrix


def apply_transform(matrix: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Applies a 4x4 (similarity) transform to points. [N, 3] -> [N, 3] float64."""
    return np.asarray(xyz, np.float64) @ matrix[:3, :3].T + matrix[:3, 3]


def _about(centre: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """4x4 rotation about a centre."""
    return similarity(1.0, rotation, centre - rotation @ centre)


# ---------------------------------------------------------------------------------------------------------------
# Registration (Eq. 9-11)


def _voxel_down(xyz: np.ndarray, voxel: float) -> np.ndarray:
    """One point (the mean) per occupied voxel. [N, 3] -> [M, 3]."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, np.float64)))
    return np.asarray(cloud.voxel_down_sample(voxel).points)


def alignment_score(
    source: np.ndarray, target: np.ndarray, target_tree: cKDTree, clip: float, threads: int = 1
) -> float:
    """Symmetric truncated RMSE between two clouds (the candidates' score, see the module docstring).

    Args:
        source: transformed source points. [M, 3].
        target: target points. [K, 3].
        target_tree: KD-tree of ``target``.
        clip: distances are clipped at this value.
        threads: KD-tree query workers.
    """
    workers = max(1, threads)
    d_st, _ = target_tree.query(source, k=1, workers=workers, distance_upper_bound=clip)
    d_ts, _ = cKDTree(source).query(target, k=1, workers=workers, distance_upper_bound=clip)
    d_st = np.minimum(d_st, clip)
    d_ts = np.minimum(d_ts, clip)
    return float(np.sqrt(0.5 * (np.mean(d_st**2) + np.mean(d_ts**2))))


def _icp(source: np.ndarray, target_cloud: Any, init: np.ndarray, max_distance: float, iterations: int,
         with_scaling: bool = False) -> tuple[np.ndarray, float, float]:  # fmt: skip
    """Point-to-point ICP (open3d). Returns ``(4x4 transform, inlier RMSE, fitness)``."""
    import open3d as o3d

    registration = o3d.pipelines.registration
    source_cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source))
    result = registration.registration_icp(
        source_cloud, target_cloud, max_distance, init,
        registration.TransformationEstimationPointToPoint(with_scaling),
        registration.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=iterations),
    )  # fmt: skip
    return np.asarray(result.transformation).copy(), float(result.inlier_rmse), float(result.fitness)


@dataclass
class Registration:
    """Result of :func:`register`.

    Attributes:
        transform: 4x4 similarity mapping source (Gaussian frame) onto target (points' frame).
        candidates: one dict per scored candidate (name, score, ICP inlier RMSE, fitness, transform).
        winner: name of the chosen candidate (``"identity"`` when the cloud was kept as it was).
        diameter_source: diameter of the source.
        diameter_target: diameter of the target.
        diameter_scale: ``diameter_target / diameter_source``.
        scores: the fine-level scores of the identity and of the refined winner.
        timings: wall seconds per step (``diameters``, ``icp``) and process CPU seconds (``cpu_<step>``).
    """

    transform: np.ndarray
    candidates: list[dict[str, Any]]
    winner: str
    diameter_source: float
    diameter_target: float
    diameter_scale: float
    scores: dict[str, float]
    timings: dict[str, float]


def register(source: np.ndarray, target: np.ndarray, config: AlignConfig, threads: int = 1,
             source_name: str = "Gaussians", target_name: str = "points") -> Registration:  # fmt: skip
    """Similarity transform from the (denoised) Gaussian centres onto the raw points (Eq. 8-11).

    Args:
        source: denoised Gaussian centres, in their own frame. [G', 3].
        target: the part's raw points. [N, 3].
        config: the alignment settings.
        threads: KD-tree query workers.
        source_name: file name of the source for error messages.
        target_name: file name of the target for error messages.
    """
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    source = np.asarray(source, np.float64)
    target = np.asarray(target, np.float64)
    t0, c0 = time.perf_counter(), time.process_time()
    diameter_target = sample_diameter(target, config.diameter_samples, config.seed, target_name)
    diameter_source = sample_diameter(source, config.diameter_samples, config.seed + 1, source_name)
    scale = diameter_target / diameter_source
    t1, c1 = time.perf_counter(), time.process_time()

    voxel = config.icp_voxel * diameter_target
    clip = config.icp_max_correspondence * diameter_target
    target_down = _voxel_down(target, voxel)
    # source scaled first so one voxel size in target units serves both clouds
    source_down = _voxel_down(source * scale, voxel) / scale
    init = similarity(scale, None, target_down.mean(0) - scale * source_down.mean(0))
    target_cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target_down))
    target_tree = cKDTree(target_down)

    def score(matrix: np.ndarray) -> float:
        return alignment_score(apply_transform(matrix, source_down), target_down, target_tree, clip, threads)

    def candidate(name: str, matrix: np.ndarray, rmse: float | None, fitness: float | None) -> dict[str, Any]:
        return {"name": name, "score": score(matrix), "icp_inlier_rmse": rmse, "icp_fitness": fitness,
                "transform": matrix.tolist()}  # fmt: skip

    candidates = [candidate("identity", np.eye(4), None, None)]
    coarse, _, _ = _icp(source_down, target_cloud, init, clip, config.icp_iterations)
    coarse, rmse, fitness = _icp(source_down, target_cloud, coarse, clip / 3.0, config.icp_iterations)
    candidates.append(candidate("coarse", coarse, rmse, fitness))
    centre = apply_transform(coarse, source_down).mean(0)
    searched = []
    for name, rotation in cube_rotations()[: config.orientations]:
        matrix, rmse, fitness = _icp(source_down, target_cloud, _about(centre, rotation) @ coarse, clip,
                                     config.icp_iterations)  # fmt: skip
        searched.append(candidate(name, matrix, rmse, fitness))
    # only the most promising orientations get the tighter second ICP round
    searched.sort(key=lambda c: c["score"])
    for entry in searched[: config.icp_finalists]:
        matrix, rmse, fitness = _icp(source_down, target_cloud, np.asarray(entry["transform"]), clip / 3.0,
                                     config.icp_iterations)  # fmt: skip
        entry.update({"first_round_score": entry["score"], "score": score(matrix), "icp_inlier_rmse": rmse,
                      "icp_fitness": fitness, "transform": matrix.tolist()})  # fmt: skip
    candidates += searched
    best = min(candidates[1:], key=lambda c: c["score"])

    # refine the best candidate on finer copies, then compare it with the untouched identity at that level
    fine_voxel = config.icp_refine_voxel * diameter_target
    fine_clip = config.icp_refine_max_correspondence * diameter_target
    target_fine = _voxel_down(target, fine_voxel)
    source_fine = _voxel_down(source * scale, fine_voxel) / scale
    fine_cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target_fine))
    refined, _, _ = _icp(source_fine, fine_cloud, np.asarray(best["transform"]), 3.0 * fine_clip,
                         config.icp_iterations, config.refine_scale)  # fmt: skip
    refined, _, _ = _icp(source_fine, fine_cloud, refined, fine_clip, config.icp_iterations, config.refine_scale)
    fine_tree = cKDTree(target_fine)
    refined_score = alignment_score(apply_transform(refined, source_fine), target_fine, fine_tree, clip, threads)
    unrefined = np.asarray(best["transform"])
    unrefined_score = alignment_score(apply_transform(unrefined, source_fine), target_fine, fine_tree, clip, threads)
    if unrefined_score < refined_score:  # the refinement drifted (e.g. its scale); keep the candidate as it was
        refined, refined_score = unrefined, unrefined_score
    identity_score = alignment_score(source_fine, target_fine, fine_tree, clip, threads)
    if identity_score <= (1.0 + config.identity_tolerance) * refined_score:
        transform, winner = np.eye(4), "identity"
    else:
        transform, winner = refined, best["name"]
    t2, c2 = time.perf_counter(), time.process_time()
    return Registration(
        transform=transform, candidates=candidates, winner=winner, diameter_source=diameter_source,
        diameter_target=diameter_target, diameter_scale=scale,
        scores={"identity_fine": identity_score, "refined_fine": refined_score, "best_candidate": best["score"],
                "best_candidate_name": best["name"]},
        timings={"diameters": t1 - t0, "icp": t2 - t1, "cpu_diameters": c1 - c0, "cpu_icp": c2 - c1},
    )  # fmt: skip


# ---------------------------------------------------------------------------------------------------------------
# Stage


def part_index(parts_path: Path, part: str) -> int:
    """Index of the part named ``part`` in parts.h5 (``part_of_point`` holds these indices)."""
    _, attrs = read_h5(parts_path, "partition", names=[])
    parts = attrs.get("parts") or []
    names = [p.get("name") for p in parts]
    if part not in names:
        raise InputError(f"{parts_path}: no part named {part!r} (parts: {names})")
    return names.index(part)


def part_points(points_path: Path, parts_path: Path, part: str) -> tuple[np.ndarray, np.ndarray]:
    """The raw points of one part and their indices into points.h5. Returns ``([M, 3] f32, [M] int64)``."""
    points, _ = read_h5(points_path, "ingest", names=["xyz"])
    parts, _ = read_h5(parts_path, "partition", names=["part_of_point"])
    xyz, part_of_point = points["xyz"], parts["part_of_point"]
    if len(part_of_point) != len(xyz):
        raise InputError(f"{parts_path}: part_of_point has {len(part_of_point)} entries, {points_path} {len(xyz)} points")
    index = np.flatnonzero(part_of_point == part_index(parts_path, part))
    if len(index) == 0:
        raise InputError(f"{parts_path}: part {part!r} holds no points")
    target = xyz[index]
    if not np.all(np.isfinite(target)):
        raise InputError(f"{points_path}: {int((~np.isfinite(target).all(1)).sum())} points of part {part!r} are NaN/inf")
    return target, index


def run(config: AlignConfig, threads: int, gaussians: Path, points: Path, parts: Path, part: str, alignment: Path,
        aligned: Path) -> None:  # fmt: skip
    """Aligns one part's Gaussian centres to its raw points; writes alignment.json and aligned.h5.

    The alignment depends on the Gaussians' centres only, not on their segment labels, so it reads the render
    stage's ``gaussians.ply`` (those left by the consistency check): a variant of distill or cluster (or their
    seeds) reuses the alignment of the Gaussians it shares.
    """
    start, cpu_start = time.perf_counter(), time.process_time()
    centres = np.asarray(read_gaussians_ply(gaussians).means, np.float64)
    if len(centres) == 0:
        raise InputError(f"{gaussians}: holds zero Gaussians")
    bad = ~np.isfinite(centres).all(axis=1)
    if bad.any():
        raise InputError(f"{gaussians}: {int(bad.sum())} of {len(centres)} Gaussian centres are NaN/inf")
    target, _ = part_points(points, parts, part)
    t_read = time.perf_counter() - start
    log.info("part %s: %d Gaussians, %d points", part, len(centres), len(target))

    report: dict[str, Any] = {"part": part, "enabled": config.enabled, "n_gaussians": int(len(centres)),
                              "n_points": int(len(target)), "config": config_to_dict(config)}  # fmt: skip
    if config.enabled:
        t0, c0 = time.perf_counter(), time.process_time()
        clean = denoise(centres, config, threads, str(gaussians))
        t_kde, c_kde = time.perf_counter() - t0, time.process_time() - c0
        log.info("denoising: h=%.4g tau=%.4g keeps %d of %d (%.1f s)", clean.bandwidth, clean.threshold,
                 int(clean.kept.sum()), len(centres), t_kde)  # fmt: skip
        result = register(centres[clean.kept], target, config, threads, str(gaussians), str(points))
        kept, transform = clean.kept, result.transform
        scale, _, _ = decompose_similarity(transform)
        log.info("alignment: winner %s, scale %.5g (diameter ratio %.5g), score %.4g (identity %.4g)", result.winner,
                 scale, result.diameter_scale, result.scores["refined_fine"], result.scores["identity_fine"])  # fmt: skip
        report.update({
            "denoise": {"bandwidth": clean.bandwidth, "threshold": clean.threshold,
                        "median_density": clean.median_density, "n_kept": int(kept.sum()),
                        "n_removed": int((~kept).sum())},
            "diameter_points": result.diameter_target, "diameter_gaussians": result.diameter_source,
            "diameter_scale": result.diameter_scale, "winner": result.winner, "scores": result.scores,
            "candidates": result.candidates,
            "score_definition": "sqrt((mean(min(d_st,c)^2) + mean(min(d_ts,c)^2)) / 2) over voxel-downsampled "
                                "copies, c = icp_max_correspondence * diameter_points",
        })  # fmt: skip
        timings = {"kde": t_kde, "cpu_kde": c_kde, **result.timings}
    else:
        kept, transform, scale = np.ones(len(centres), bool), np.eye(4), 1.0
        report.update({"winner": "disabled"})
        timings = {}
    report.update({"transform": transform.tolist(), "scale": scale})

    t0 = time.perf_counter()
    write_h5(
        aligned, "align",
        {"xyz": apply_transform(transform, centres[kept]).astype(np.float32), "kept": kept},
        params=config_to_dict(config),
        attrs={"transform": transform.tolist(), "scale": scale, "part": part},
    )  # fmt: skip
    timings["write"] = time.perf_counter() - t0
    timings["read"] = t_read
    timings["total"] = time.perf_counter() - start
    timings["cpu_total"] = time.process_time() - cpu_start
    report["timings_s"] = timings
    with atomic_path(alignment) as tmp:
        tmp.write_text(json.dumps(report, indent=1))


def main(argv: list[str] | None = None) -> int:
    return run_stage("align", run, AlignConfig, inputs=["gaussians", "points", "parts"],
                     outputs=["alignment", "aligned"], options=["part"], argv=argv)  # fmt: skip


if __name__ == "__main__":
    exit_process(main())

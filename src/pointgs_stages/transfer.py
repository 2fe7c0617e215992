"""Stage ``transfer``: give every raw point the segment of its nearest aligned, labelled Gaussian (paper Eq. 12-13).

Inputs are, for every part, the aligned centres (``aligned.h5`` from stage ``align``, which depends on the
Gaussians alone), the segment labels (``gaussian_labels.h5`` from stage ``cluster``) and the Gaussians
(``gaussians.ply``, in their own frame). Per part:

1. **Label-consistency filter** (optional, as the authors' implementation does before transfer): a labelled Gaussian
   is dropped when fewer than ``filter_min_agreement`` of its ``filter_knn`` nearest labelled neighbours share its
   label, or when its connected component in the ``component_knn``-nearest-neighbour graph restricted to same-label
   edges has fewer than ``min_component_size`` Gaussians. This removes isolated mislabelled Gaussians and small
   label islands that would otherwise paint their Voronoi cell of points.
2. **1-NN transfer**: each raw point of the part takes the label of its nearest surviving Gaussian of the same part
   (KD-tree). Points of a part without any surviving labelled Gaussian fall back to the Gaussians of all parts.

Segment ids become scene-unique by offsetting each part's labels by the sum of ``max label + 1`` over the parts
before it (in parts.h5 order). A Gaussian with a negative label would never label a point; neither cluster nor the
ablation's mask voting writes one (every Gaussian gets a segment, noise included).

Outputs: ``point_labels.h5`` (``segments`` [N] i32), ``segmented.ply`` (points coloured by segment, with ``label``),
and all parts' Gaussians merged into the points' frame as a standard 3D-GS PLY with an integer ``label`` property
(-1 for Gaussians dropped by denoising or filtering, or unlabelled). The similarity ``x -> s R x + t`` moves means,
adds ``log s`` to the log-scales, left-multiplies the quaternions by R's and rotates the view-dependent SH
coefficients band by band, so a 3D-GS viewer renders the moved scene as the original one.
"""

from __future__ import annotations

import logging
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from pointgs_stages.bounds import bounded, check_bounds
from pointgs_stages.cli import config_to_dict, exit_process, run_stage
from pointgs_stages.errors import InputError
from pointgs_stages.geometry.transforms import decompose_similarity
from pointgs_stages.io import GaussianCloud, read_gaussians_ply, read_h5, write_gaussians_ply, write_h5
from pointgs_stages.io.h5 import atomic_path
from pointgs_stages.io.ply import write_points_ply

log = logging.getLogger("pointgs.transfer")


@dataclass
class TransferConfig:
    """Parameters of the label transfer from Gaussians to points.

    Attributes:
        filter: run the label-consistency filter before the transfer.
        filter_knn: neighbours whose labels are compared with a Gaussian's own.
        filter_min_agreement: fraction of those neighbours that must share its label for it to stay.
        component_knn: neighbours per Gaussian in the graph whose same-label components are measured.
        min_component_size: Gaussians in a same-label component for it to stay.
        export_segments: also write one 3D-GS PLY per segment, ``<point_labels dir>/segments/segment_<id>.ply``.
    """

    filter: bool = True
    filter_knn: int = bounded(20, minimum=1)
    filter_min_agreement: float = bounded(0.8, minimum=0, maximum=1)
    component_knn: int = bounded(50, minimum=1)
    min_component_size: int = bounded(30, minimum=1)
    export_segments: bool = False

    def __post_init__(self) -> None:
        check_bounds(self, "transfer")


# ---------------------------------------------------------------------------------------------------------------
# Filtering and nearest neighbours


def _neighbours_without_self(xyz: np.ndarray, k: int, threads: int) -> np.ndarray:
    """The k nearest other points of every point (self removed even among duplicates). [N, 3] -> [N, k]."""
    n = len(xyz)
    _, nn = cKDTree(xyz).query(xyz, k=k + 1, workers=max(1, threads))
    nn = nn.reshape(n, k + 1)
    is_self = nn == np.arange(n)[:, None]
    # a point with k+1 exact duplicates may not find itself; drop its farthest neighbour instead
    missing = ~is_self.any(axis=1)
    is_self[missing, -1] = True
    first = is_self.cumsum(axis=1) == 1
    return nn[~(is_self & first)].reshape(n, k)


def consistency_filter(xyz: np.ndarray, labels: np.ndarray, config: TransferConfig, threads: int = 1) -> np.ndarray:
    """Which labelled Gaussians pass the label-consistency filter (see the module docstring).

    Args:
        xyz: labelled Gaussian centres. [G, 3].
        labels: their labels. [G].
        config: the filter's neighbour counts and thresholds.
        threads: KD-tree query workers.

    Returns:
        Keep mask. [G] bool.
    """
    n = len(xyz)
    k = min(max(config.filter_knn, config.component_knn), n - 1)
    if k < 1:
        return np.ones(n, bool)
    neighbours = _neighbours_without_self(xyz, k, threads)
    k_agree = min(config.filter_knn, k)
    agreement = (labels[neighbours[:, :k_agree]] == labels[:, None]).mean(axis=1)
    k_graph = min(config.component_knn, k)
    rows = np.repeat(np.arange(n), k_graph)
    cols = neighbours[:, :k_graph].ravel()
    same = labels[rows] == labels[cols]
    graph = coo_matrix((np.ones(int(same.sum()), np.int8), (rows[same], cols[same])), shape=(n, n))
    _, component = connected_components(graph, directed=False)
    component_size = np.bincount(component)[component]
    return (agreement >= config.filter_min_agreement) & (component_size >= config.min_component_size)


def nearest_labels(sources: np.ndarray, source_labels: np.ndarray, queries: np.ndarray, threads: int = 1) -> np.ndarray:
    """Label of the nearest source point of every query (Eq. 12-13).

    Args:
        sources: labelled points. [G, 3].
        source_labels: their labels. [G].
        queries: points to label. [N, 3].
        threads: KD-tree query workers.

    Returns:
        Labels. [N].
    """
    if len(queries) == 0:
        return np.zeros(0, source_labels.dtype)
    _, index = cKDTree(sources).query(queries, k=1, workers=max(1, threads))
    return source_labels[index]


def nearest_labels_reference(sources: np.ndarray, source_labels: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Brute-force 1-NN labels, the reference for :func:`nearest_labels`."""
    dist = ((queries[:, None, :].astype(np.float64) - sources[None, :, :].astype(np.float64)) ** 2).sum(-1)
    return source_labels[np.argmin(dist, axis=1)]


# ---------------------------------------------------------------------------------------------------------------
# Moving Gaussians by a similarity


def _sh_basis(directions: np.ndarray, degree: int) -> np.ndarray:
    """The real SH basis of the 3D-GS trainer (``sh_utils.eval_sh``) without the DC term. [M, 3] -> [M, (d+1)^2-1]."""
    x, y, z = directions[:, 0], directions[:, 1], directions[:, 2]
    columns = []
    if degree >= 1:
        c1 = 0.4886025119029199
        columns += [-c1 * y, c1 * z, -c1 * x]
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        columns += [1.0925484305920792 * x * y, -1.0925484305920792 * y * z,
                    0.31539156525252005 * (2 * zz - xx - yy), -1.0925484305920792 * x * z,
                    0.5462742152960396 * (xx - yy)]  # fmt: skip
    if degree >= 3:
        columns += [-0.5900435899266435 * y * (3 * xx - yy), 2.890611442640554 * x * y * z,
                    -0.4570457994644658 * y * (4 * zz - xx - yy), 0.3731763325901154 * z * (2 * zz - 3 * xx - 3 * yy),
                    -0.4570457994644658 * x * (4 * zz - xx - yy), 1.445305721320277 * z * (xx - yy),
                    -0.5900435899266435 * x * (xx - 3 * yy)]  # fmt: skip
    if degree > 3:
        raise ValueError(f"SH degree {degree} > 3 is not supported")
    return np.stack(columns, axis=1) if columns else np.zeros((len(directions), 0))


def sh_rotation(rotation: np.ndarray, degree: int) -> np.ndarray:
    """Matrix acting on the non-DC SH coefficients so the colour seen along ``R d`` equals the old one along ``d``.

    Real SH bands are closed under rotation, so the matrix is block-diagonal per band; each block is the exact
    least-squares solution of ``Y(R d) M = Y(d)`` over sample directions.

    Args:
        rotation: the rotation R. [3, 3].
        degree: SH degree.

    Returns:
        M with ``new_coeffs = M @ old_coeffs``. [(d+1)^2-1, (d+1)^2-1].
    """
    size = (degree + 1) ** 2 - 1
    matrix = np.zeros((size, size))
    if size == 0:
        return matrix
    directions = np.random.default_rng(0).normal(size=(64, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    before = _sh_basis(directions, degree)
    after = _sh_basis(directions @ rotation.T, degree)
    for band in range(1, degree + 1):
        cols = slice(band * band - 1, (band + 1) ** 2 - 1)
        # Y_after @ c_new = Y_before @ c_old for all directions: c_new = lstsq(Y_after, Y_before) @ c_old
        matrix[cols, cols] = np.linalg.lstsq(after[:, cols], before[:, cols], rcond=None)[0]
    return matrix


def transform_gaussians(cloud: GaussianCloud, transform: np.ndarray) -> GaussianCloud:
    """Moves Gaussians by a similarity ``x -> s R x + t`` (means, scales, rotations and SH).

    Args:
        cloud: the Gaussians.
        transform: 4x4 similarity.

    Returns:
        A new cloud (labels copied).
    """
    scale, rotation, translation = decompose_similarity(np.asarray(transform, np.float64))
    means = (cloud.means.astype(np.float64) @ (scale * rotation).T + translation).astype(np.float32)
    log_scales = (cloud.log_scales + np.log(scale)).astype(np.float32)
    qx, qy, qz, qw = Rotation.from_matrix(rotation).as_quat()
    w, x, y, z = (cloud.quats[:, i].astype(np.float64) for i in range(4))
    # Hamilton product q_R * q, (w, x, y, z)
    quats = np.stack([qw * w - qx * x - qy * y - qz * z, qw * x + qx * w + qy * z - qz * y,
                      qw * y - qx * z + qy * w + qz * x, qw * z + qx * y - qy * x + qz * w], axis=1)  # fmt: skip
    sh_rest = cloud.sh_rest
    if sh_rest.shape[1]:
        sh_rest = np.einsum("ij,njc->nic", sh_rotation(rotation, cloud.sh_degree), sh_rest.astype(np.float64))
    return GaussianCloud(
        means, cloud.sh_dc.copy(), sh_rest.astype(np.float32), cloud.opacity_logits.copy(), log_scales,
        quats.astype(np.float32), None if cloud.labels is None else cloud.labels.copy(),
    )  # fmt: skip


def merge_clouds(clouds: list[GaussianCloud]) -> GaussianCloud:
    """Concatenates Gaussian clouds, padding lower SH degrees with zeros to the highest one."""
    width = max(c.sh_rest.shape[1] for c in clouds)
    rest = [np.concatenate([c.sh_rest, np.zeros((len(c), width - c.sh_rest.shape[1], 3), np.float32)], axis=1)
            for c in clouds]  # fmt: skip
    join = lambda name: np.concatenate([getattr(c, name) for c in clouds])  # noqa: E731
    labels = None if any(c.labels is None for c in clouds) else join("labels")
    return GaussianCloud(join("means"), join("sh_dc"), np.concatenate(rest), join("opacity_logits"),
                         join("log_scales"), join("quats"), labels)  # fmt: skip


def segment_colours(segments: np.ndarray) -> np.ndarray:
    """Distinct, deterministic colours per segment id (golden-ratio hue steps); grey for negative ids.

    Args:
        segments: segment ids. [N].

    Returns:
        uint8 RGB. [N, 3].
    """
    ids = np.asarray(segments, np.int64)
    hue = (np.maximum(ids, 0) * 0.618033988749895) % 1.0
    saturation = 0.55 + 0.45 * ((np.maximum(ids, 0) * 7) % 3) / 2.0
    value = 0.95 - 0.25 * ((np.maximum(ids, 0) * 5) % 4) / 3.0
    sector = np.floor(hue * 6.0)
    frac = hue * 6.0 - sector
    p, q, t = value * (1 - saturation), value * (1 - saturation * frac), value * (1 - saturation * (1 - frac))
    sector = sector.astype(np.int64) % 6
    table = np.stack([np.stack(c, axis=1) for c in [(value, t, p), (q, value, p), (p, value, t), (p, q, value),
                                                    (t, p, value), (value, p, q)]])  # fmt: skip
    rgb = table[sector, np.arange(len(ids))]
    rgb[ids < 0] = 0.5
    return np.clip(np.rint(rgb * 255), 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------------------------------------------
# Stage


@dataclass
class _Part:
    name: str
    index: int
    aligned_path: Path
    labels_path: Path
    gaussians_path: Path
    xyz: np.ndarray  # aligned kept centres [G', 3]
    labels: np.ndarray  # [G']
    kept: np.ndarray  # [G] bool
    transform: np.ndarray  # 4x4
    labelled_means: np.ndarray  # the Gaussian centres the labels file was written for [G, 3]


def _read_parts(parts_path: Path, aligned: list[Path], labels: list[Path], gaussians: list[Path],
                n_points: int) -> tuple[np.ndarray, list[str], list[_Part]]:  # fmt: skip
    data, attrs = read_h5(parts_path, "partition", names=["part_of_point"])
    part_of_point = np.asarray(data["part_of_point"], np.int64)
    if len(part_of_point) != n_points:
        raise InputError(f"{parts_path}: part_of_point has {len(part_of_point)} entries for {n_points} points")
    names = [p.get("name") for p in attrs.get("parts") or []]
    if not aligned:
        raise InputError("transfer needs at least one --aligned file")
    if not len(aligned) == len(labels) == len(gaussians):
        raise InputError(f"{len(aligned)} --aligned, {len(labels)} --labels and {len(gaussians)} --gaussians files; "
                         "pass one each per part, in the same order")  # fmt: skip
    parts: list[_Part] = []
    for aligned_path, labels_path, gaussians_path in zip(aligned, labels, gaussians):
        data, attrs = read_h5(aligned_path, "align", names=["xyz", "kept"])
        clusters, _ = read_h5(labels_path, "cluster", names=["xyz", "labels"])
        gaussian_labels = np.asarray(clusters["labels"], np.int64)
        name = attrs.get("part")
        if name not in names:
            raise InputError(f"{aligned_path}: part {name!r} is not in {parts_path} (parts: {names})")
        if any(p.name == name for p in parts):
            raise InputError(f"{aligned_path}: part {name!r} given twice")
        kept = np.asarray(data["kept"], bool)
        if int(kept.sum()) != len(data["xyz"]):
            raise InputError(f"{aligned_path}: xyz and kept disagree in size")
        if len(gaussian_labels) != len(kept):
            raise InputError(f"{labels_path} labels {len(gaussian_labels)} Gaussians but {aligned_path} was aligned "
                             f"from {len(kept)}; are the --labels and --aligned files in the same order?")  # fmt: skip
        parts.append(_Part(name, names.index(name), aligned_path, labels_path, gaussians_path,
                           np.asarray(data["xyz"], np.float64), gaussian_labels[kept], kept,
                           np.asarray(attrs["transform"], np.float64), np.asarray(clusters["xyz"])))  # fmt: skip
    parts.sort(key=lambda p: p.index)
    return part_of_point, names, parts


def run(config: TransferConfig, threads: int, points: Path, parts: Path, aligned: list[Path], labels: list[Path],
        gaussians: list[Path], point_labels: Path, segmented: Path, labelled_gaussians: Path) -> None:  # fmt: skip
    """Labels every raw point from its part's aligned Gaussians; writes point labels, a coloured PLY and labelled Gaussians."""
    start, cpu_start = time.perf_counter(), time.process_time()
    timings: dict[str, float] = {}
    data, _ = read_h5(points, "ingest", names=["xyz"])
    xyz = np.asarray(data["xyz"])
    part_of_point, part_names, scene_parts = _read_parts(parts, aligned, labels, gaussians, len(xyz))
    timings["read"] = time.perf_counter() - start
    timings["cpu_read"] = time.process_time() - cpu_start

    # scene-unique ids: offset each part's labels past those of the parts before it
    offset = 0
    sources: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    gaussian_segments: dict[int, np.ndarray] = {}
    counts: dict[str, dict[str, Any]] = {}
    t0, c0 = time.perf_counter(), time.process_time()
    for part in scene_parts:
        labelled = part.labels >= 0
        keep = labelled.copy()
        if config.filter and labelled.any():
            passed = consistency_filter(part.xyz[labelled], part.labels[labelled], config, threads)
            if passed.any():
                keep[labelled] = passed
            else:
                log.warning("part %s: the consistency filter drops every Gaussian; transferring unfiltered", part.name)
        segment = np.where(keep, part.labels + offset, -1)
        gaussian_segments[part.index] = segment
        if keep.any():
            sources[part.index] = (part.xyz[keep], segment[keep])
        counts[part.name] = {"offset": offset, "gaussians": int(len(part.kept)), "aligned": int(len(part.xyz)),
                             "labelled": int(labelled.sum()), "after_filter": int(keep.sum())}  # fmt: skip
        log.info("part %s: %d Gaussians, %d aligned, %d labelled, %d after filtering", part.name, len(part.kept),
                 len(part.xyz), int(labelled.sum()), int(keep.sum()))  # fmt: skip
        if labelled.any():
            offset += int(part.labels[labelled].max()) + 1
    if not sources:
        raise InputError(f"no labelled Gaussians in {[str(p.aligned_path) for p in scene_parts]}: nothing to transfer")
    timings["filter"] = time.perf_counter() - t0
    timings["cpu_filter"] = time.process_time() - c0

    t0, c0 = time.perf_counter(), time.process_time()
    segments = np.full(len(xyz), -1, np.int32)
    everything = None
    for index, name in enumerate(part_names):
        members = np.flatnonzero(part_of_point == index)
        if len(members) == 0:
            continue
        if index in sources:
            source_xyz, source_segments = sources[index]
        else:
            if everything is None:
                everything = tuple(np.concatenate(a) for a in zip(*sources.values()))
            source_xyz, source_segments = everything
            log.warning("part %s has no labelled Gaussians: its %d points take labels from all parts", name, len(members))
        segments[members] = nearest_labels(source_xyz, source_segments, xyz[members], threads)
        counts.setdefault(name, {})["points"] = int(len(members))
        counts[name]["segments"] = int(len(np.unique(segments[members])))
    timings["nearest_neighbour"] = time.perf_counter() - t0
    timings["cpu_nearest_neighbour"] = time.process_time() - c0
    n_segments = int(len(np.unique(segments[segments >= 0])))
    log.info("%d points labelled with %d segments", len(xyz), n_segments)

    t0, c0 = time.perf_counter(), time.process_time()
    clouds = []
    for part in scene_parts:
        cloud = read_gaussians_ply(part.gaussians_path)
        if len(cloud) != len(part.kept):
            raise InputError(f"{part.gaussians_path} holds {len(cloud)} Gaussians but {part.aligned_path} was aligned "
                             f"from {len(part.kept)}; are the --gaussians and --aligned files in the same order?")  # fmt: skip
        means = cloud.means.astype(np.float32)
        if part.labelled_means.shape != means.shape or not np.array_equal(part.labelled_means, means):
            raise InputError(f"{part.labels_path} labels other Gaussians than {part.gaussians_path} holds (its xyz "
                             f"are not their means); are the --labels and --gaussians files in the same order, and "
                             f"from the same run?")  # fmt: skip
        moved = transform_gaussians(cloud, part.transform)
        # the aligned centres must be these Gaussians' kept means, moved: catches swapped or stale pairings
        deviation = np.abs(moved.means[part.kept].astype(np.float64) - part.xyz).max(initial=0.0)
        extent = float(np.ptp(part.xyz, axis=0).max(initial=0.0)) if len(part.xyz) else 0.0
        if deviation > 1e-4 * extent + 1e-6:
            raise InputError(f"{part.gaussians_path} does not match {part.aligned_path} (kept means, moved by its "
                             f"transform, are up to {deviation:.3g} off the aligned centres); are the --gaussians and "
                             f"--aligned files in the same order, and from the same run?")  # fmt: skip
        labels = np.full(len(cloud), -1, np.int32)
        labels[part.kept] = gaussian_segments[part.index]
        moved.labels = labels
        clouds.append(moved)
    merged = merge_clouds(clouds)
    timings["transform_gaussians"] = time.perf_counter() - t0
    timings["cpu_transform_gaussians"] = time.process_time() - c0

    t0, c0 = time.perf_counter(), time.process_time()
    write_points_ply(segmented, xyz, segment_colours(segments), segments)
    write_gaussians_ply(labelled_gaussians, merged, with_labels=True)
    if config.export_segments:
        _export_segments(Path(point_labels).parent / "segments", merged)
    timings["write_ply"] = time.perf_counter() - t0
    timings["cpu_write_ply"] = time.process_time() - c0
    timings["total"] = time.perf_counter() - start
    timings["cpu_total"] = time.process_time() - cpu_start
    write_h5(point_labels, "transfer", {"segments": segments}, params=config_to_dict(config),
             attrs={"n_segments": n_segments, "parts": counts, "timings_s": timings})  # fmt: skip
    log.info("transfer timings (s): %s", {k: round(v, 2) for k, v in timings.items()})


def _export_segments(folder: Path, merged: GaussianCloud) -> None:
    """Writes one 3D-GS PLY per segment into ``folder`` (replaced as a whole, never left half-written)."""
    tmp = folder.with_name(folder.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    for segment in np.unique(merged.labels[merged.labels >= 0]):
        write_gaussians_ply(tmp / f"segment_{int(segment)}.ply", merged.subset(merged.labels == segment))
    if folder.exists():
        shutil.rmtree(folder)
    tmp.rename(folder)


def main(argv: list[str] | None = None) -> int:
    return run_stage("transfer", run, TransferConfig, inputs=["points", "parts", "aligned", "labels", "gaussians"],
                     outputs=["point_labels", "segmented", "labelled_gaussians"],
                     multi=["aligned", "labels", "gaussians"], argv=argv)  # fmt: skip


if __name__ == "__main__":
    exit_process(main())

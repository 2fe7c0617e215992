"""Scene partitioning before projection (paper Sec. 3.3, as the authors' implementation does it).

Cameras orbiting outside a closed room see only its walls. So, in ``auto`` mode:

1. a room longer than ``max_length_m`` along its longest axis is cut across that axis into equal pieces of
   ``min_piece_m``-``max_piece_m`` (the number of pieces is ``ceil(L / max_piece_m)``, reduced when that would make
   pieces shorter than ``min_piece_m``; for 7 m < L < 8 m no split satisfies both bounds and the room stays whole);
2. each piece is split at the median of its shortest axis into a lower and an upper part. For a room the shortest
   axis is the height, so this separates the floor half from the ceiling half; the lower part is then viewed from
   above (elevation 0 -> +``half_elevation_deg``), the upper from below (0 -> -``half_elevation_deg``).

``halves`` does step 2 only on the whole room; ``none`` keeps one part whose elevations come from the project
config (the part's elevations are null). The longest axis is used as "horizontal" because the height of an indoor
room is never its longest extent; nothing assumes z is up.

Parts are named ``p0, p1, ...`` (per piece: lower, then upper). Each part dict also carries ``split_axis`` (the axis
the halves were split along and the up direction for the cameras, or null) and ``interior_point`` (the piece's
centre, towards which normals are oriented when back faces are culled).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pointgs_stages.bounds import bounded, check_bounds
from pointgs_stages.geometry.cameras import check_points
from pointgs_stages.cli import config_to_dict, exit_process, run_stage
from pointgs_stages.errors import ConfigError
from pointgs_stages.io import read_h5, write_h5

log = logging.getLogger("pointgs.partition")


@dataclass
class PartitionConfig:
    """Parameters of the partition stage.

    Attributes:
        mode: ``auto`` (pieces along the longest axis, then halves), ``halves`` (median split of the shortest axis
            only) or ``none`` (one part).
        max_length_m: rooms longer than this (longest axis) are cut into pieces (auto mode).
        min_piece_m: shortest allowed piece.
        max_piece_m: longest allowed piece.
        half_elevation_deg: elevation range of the halves: the lower part is viewed from 0 to +this, the upper
            part from 0 to -this.
        robust_percentile: extents are measured between this percentile and its complement, so a few stray points
            do not change the number of pieces or the split axis.
    """

    mode: Literal["auto", "halves", "none"] = "auto"
    max_length_m: float = bounded(7.0, exclusive_minimum=0)
    min_piece_m: float = bounded(4.0, exclusive_minimum=0)
    max_piece_m: float = bounded(7.0, exclusive_minimum=0)
    half_elevation_deg: float = bounded(45.0, exclusive_minimum=0, exclusive_maximum=90)
    robust_percentile: float = bounded(0.1, minimum=0, exclusive_maximum=50)

    def validate(self) -> None:
        check_bounds(self, "partition")
        if self.min_piece_m > self.max_piece_m:
            raise ConfigError(
                f"config key partition.min_piece_m ({self.min_piece_m}) exceeds partition.max_piece_m "
                f"({self.max_piece_m})"
            )


def robust_bounds(xyz: np.ndarray, percentile: float) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners between ``percentile`` and ``100 - percentile``. ([3], [3])."""
    low, high = np.percentile(xyz, [percentile, 100.0 - percentile], axis=0)
    return low, high


def number_of_pieces(length: float, config: PartitionConfig) -> int:
    """How many equal pieces a room of ``length`` metres (longest axis) is cut into (see the module docstring)."""
    if config.mode != "auto" or length <= config.max_length_m:
        return 1
    count = max(1, math.ceil(length / config.max_piece_m))
    if count > 1 and length / count < config.min_piece_m:
        count = max(1, math.floor(length / config.min_piece_m))
    return count


def partition_points(xyz: np.ndarray, config: PartitionConfig) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """Assigns every point to one part.

    Args:
        xyz: the scene's points. [N, 3].
        config: partition parameters.

    Returns:
        ``(part_of_point [N] int16, parts)``: ``parts[k]`` describes part ``p<k>`` (name, role, elevation range,
        bounds, num_points, split_axis, interior_point, piece).
    """
    config.validate()
    xyz = np.asarray(xyz, dtype=np.float64)
    low, high = robust_bounds(xyz, config.robust_percentile)
    extent = high - low
    long_axis = int(np.argmax(extent))
    n_pieces = number_of_pieces(float(extent[long_axis]), config)
    cuts = low[long_axis] + extent[long_axis] * np.arange(1, n_pieces) / n_pieces
    piece_of_point = np.searchsorted(cuts, xyz[:, long_axis], side="right")

    part_of_point = np.full(len(xyz), -1, dtype=np.int16)
    parts: list[dict[str, Any]] = []

    def add_part(mask: np.ndarray, role: str, piece: int, split_axis: int | None, interior: np.ndarray) -> None:
        count = int(mask.sum())
        if count == 0:  # an empty piece (a gap in the scan) gets no part: every part has points
            return
        if role == "lower":
            elevations: tuple[float | None, float | None] = (0.0, config.half_elevation_deg)
        elif role == "upper":
            elevations = (0.0, -config.half_elevation_deg)
        else:
            elevations = (None, None)
        part_of_point[mask] = len(parts)
        points = xyz[mask]
        parts.append(
            {
                "name": f"p{len(parts)}",
                "role": role,
                "elevation_start_deg": elevations[0],
                "elevation_end_deg": elevations[1],
                "bounds_min": points.min(axis=0).tolist(),
                "bounds_max": points.max(axis=0).tolist(),
                "num_points": count,
                "split_axis": split_axis,
                "interior_point": interior.tolist(),
                "piece": piece,
            }
        )

    for piece in range(n_pieces):
        in_piece = piece_of_point == piece
        if not in_piece.any():
            continue
        piece_xyz = xyz[in_piece]
        piece_low, piece_high = robust_bounds(piece_xyz, config.robust_percentile)
        interior = (piece_low + piece_high) / 2.0
        if config.mode == "none":
            add_part(in_piece, "whole", piece, None, interior)
            continue
        short_axis = int(np.argmin(piece_high - piece_low))
        median = float(np.median(piece_xyz[:, short_axis]))
        upper = in_piece & (xyz[:, short_axis] > median)
        lower = in_piece & ~upper
        add_part(lower, "lower", piece, short_axis, interior)
        add_part(upper, "upper", piece, short_axis, interior)
    assert (part_of_point >= 0).all(), "every point belongs to a part"
    return part_of_point, parts


def run(config: PartitionConfig, threads: int, points: Path, parts: Path) -> None:
    """Splits a scene into parts that are projected, fitted and segmented independently."""
    start = time.perf_counter()
    config.validate()
    data, _ = read_h5(points, "ingest", ["xyz"])
    xyz = check_points(data["xyz"], str(points))
    part_of_point, part_list = partition_points(xyz, config)
    extent = xyz.max(axis=0) - xyz.min(axis=0)
    log.info(
        "%s: %d points, extent %s m, mode %s -> %d parts", points, len(xyz), np.round(extent, 2).tolist(),
        config.mode, len(part_list),
    )  # fmt: skip
    for part in part_list:
        log.info(
            "  %s %-5s piece %d: %d points, elevation %s..%s, bounds %s - %s", part["name"], part["role"],
            part["piece"], part["num_points"], part["elevation_start_deg"], part["elevation_end_deg"],
            np.round(part["bounds_min"], 2).tolist(), np.round(part["bounds_max"], 2).tolist(),
        )  # fmt: skip
    write_h5(
        parts, "partition", {"part_of_point": part_of_point}, params=config_to_dict(config),
        attrs={"parts": part_list, "num_parts": len(part_list), "points": str(points)},
    )  # fmt: skip
    log.info("wrote %s in %.1f s", parts, time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    return run_stage("partition", run, PartitionConfig, inputs=["points"], outputs=["parts"], argv=argv)


if __name__ == "__main__":
    exit_process(main())

"""Artifact readers and writers: HDF5 with stage/version/params attributes, PLY for points and Gaussians."""

from pointgs_stages.io.h5 import SCHEMA_VERSIONS, atomic_path, open_h5, read_h5, write_h5
from pointgs_stages.io.ply import (
    GaussianCloud,
    read_gaussians_ply,
    read_ply,
    write_gaussians_ply,
    write_ply,
    write_points_ply,
)

__all__ = [
    "SCHEMA_VERSIONS", "atomic_path", "open_h5", "read_h5", "write_h5", "GaussianCloud", "read_gaussians_ply",
    "read_ply", "write_gaussians_ply", "write_ply", "write_points_ply",
]  # fmt: skip

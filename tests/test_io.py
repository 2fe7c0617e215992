"""Tests of the shared artifact layer: HDF5 artifacts, PLY (points and 3D-GS), RLE masks."""

from __future__ import annotations

import struct
from pathlib import Path

import h5py
import numpy as np
import pytest

from pointgs_stages.errors import ArtifactError, InputError
from pointgs_stages.io import (
    SCHEMA_VERSIONS,
    atomic_path,
    open_h5,
    read_gaussians_ply,
    read_h5,
    read_ply,
    write_gaussians_ply,
    write_h5,
    write_ply,
    write_points_ply,
)
from pointgs_stages.io.masks import pack_masks, rle_decode, rle_encode, unpack_mask
from pointgs_stages.io.ply import GaussianCloud, ply_properties

SHARED = Path(__file__).resolve().parents[2] / "shared"
EXTERNAL_3DGS = SHARED / "data" / "external_3dgs" / "point_cloud.ply"


@pytest.fixture
def external_3dgs() -> Path:
    if not EXTERNAL_3DGS.is_file():
        pytest.skip("shared data folder absent")
    return EXTERNAL_3DGS


# ----------------------------------------------------------------------------------------------------------- h5


def test_h5_round_trip(tmp_path):
    path = tmp_path / "points.h5"
    xyz = np.random.default_rng(0).normal(size=(500, 3)).astype(np.float32)
    rgb = np.arange(1500, dtype=np.uint8).reshape(500, 3)
    labels = np.array([3, -1, 0], np.int32)
    write_h5(
        path, "ingest", {"xyz": xyz, "rgb": rgb, "scenes/room_1/pred": labels, "scalar": np.float64(2.5)},
        params={"voxel": 0.02, "names": ["a", "b"]},
        attrs={"scene": "room_1", "class_names": ["wall", "floor"], "parts": [{"name": "p0"}], "flag": False,
               "count": 7, "nothing": None},
    )  # fmt: skip
    data, attrs = read_h5(path, "ingest")
    assert set(data) == {"xyz", "rgb", "scalar"}  # top-level datasets only
    np.testing.assert_array_equal(data["xyz"], xyz)
    assert data["xyz"].dtype == np.float32 and data["rgb"].dtype == np.uint8
    np.testing.assert_array_equal(data["rgb"], rgb)
    assert data["scalar"] == 2.5
    assert attrs["stage"] == "ingest" and attrs["schema_version"] == SCHEMA_VERSIONS["ingest"]
    assert attrs["params"] == {"voxel": 0.02, "names": ["a", "b"]}
    assert attrs["scene"] == "room_1"
    assert attrs["class_names"] == ["wall", "floor"]
    assert attrs["parts"] == [{"name": "p0"}]
    assert attrs["flag"] is False and attrs["count"] == 7 and attrs["nothing"] is None
    with open_h5(path, ("render", "ingest")) as f:
        np.testing.assert_array_equal(f["scenes/room_1/pred"][()], labels)
    # big arrays are compressed, small ones are not
    with h5py.File(path) as f:
        assert f["xyz"].compression == "gzip" and f["scenes/room_1/pred"].compression is None
    subset, _ = read_h5(path, "ingest", names=["rgb"])
    assert list(subset) == ["rgb"]


def test_h5_image_stacks_are_chunked_per_view_and_compressed(tmp_path):
    # the segment stage reads one view at a time: a chunk must not span views
    rng = np.random.default_rng(0)
    depth = rng.random((12, 256, 256), dtype=np.float32)
    rgb = rng.integers(0, 255, (12, 256, 256, 3), dtype=np.uint8)
    poses = rng.random((100, 4, 4), dtype=np.float32)
    path = write_h5(tmp_path / "r.h5", "render", {"depth": depth, "rgb": rgb, "world_to_camera": poses})
    with h5py.File(path) as f:
        assert f["depth"].chunks == (1, 256, 256) and f["rgb"].chunks == (1, 256, 256, 3)
        assert f["depth"].compression == "gzip" and f["depth"].compression_opts == 1
        assert f["world_to_camera"].chunks[0] > 1  # 64-byte entries stay together
        np.testing.assert_array_equal(f["depth"][5], depth[5])
        np.testing.assert_array_equal(f["rgb"][()], rgb)


def test_h5_refuses_another_stage(tmp_path):
    path = tmp_path / "views.h5"
    write_h5(path, "project", {"K": np.eye(3)})
    with pytest.raises(ArtifactError, match="views.h5.*stage 'project', expected 'render'"):
        read_h5(path, "render")
    with pytest.raises(ArtifactError, match="views.h5"):
        with open_h5(path, ("fit", "render")):
            pass


def test_h5_refuses_another_schema_version(tmp_path):
    path = tmp_path / "masks.h5"
    write_h5(path, "segment", {"runs": np.zeros(3, np.int32)})
    with h5py.File(path, "r+") as f:
        f.attrs["schema_version"] = SCHEMA_VERSIONS["segment"] + 1
    with pytest.raises(ArtifactError, match="masks.h5.*schema version"):
        read_h5(path, "segment")


def test_h5_missing_dataset_file_or_not_hdf5(tmp_path):
    path = tmp_path / "gt.h5"
    write_h5(path, "ingest_gt", {"labels": np.zeros(4, np.int32)})
    with pytest.raises(ArtifactError, match="gt.h5.*'segments' missing"):
        read_h5(path, "ingest_gt", names=["labels", "segments"])
    with pytest.raises(ArtifactError, match="absent.h5: file not found"):
        read_h5(tmp_path / "absent.h5", "ingest")
    junk = tmp_path / "junk.h5"
    junk.write_text("not hdf5")
    with pytest.raises(ArtifactError, match="junk.h5: not a readable HDF5"):
        read_h5(junk, "ingest")
    with pytest.raises(ValueError, match="unknown stage"):
        write_h5(tmp_path / "x.h5", "no_such_stage", {})


def test_h5_failed_write_leaves_nothing(tmp_path):
    path = tmp_path / "out.h5"
    with pytest.raises(TypeError):
        write_h5(path, "ingest", {"xyz": np.zeros((10, 3)), "bad": {"a": object()}})
    assert not path.exists() and not (tmp_path / "out.h5.tmp").exists()
    # a failed rewrite leaves the previous complete file untouched
    write_h5(path, "ingest", {"xyz": np.ones(3)})
    with pytest.raises(TypeError):
        write_h5(path, "ingest", {"bad": {"a": object()}})
    np.testing.assert_array_equal(read_h5(path, "ingest")[0]["xyz"], np.ones(3))
    assert not (tmp_path / "out.h5.tmp").exists()


def test_atomic_path_removes_tmp_on_exception(tmp_path):
    path = tmp_path / "sub" / "file.json"
    with pytest.raises(RuntimeError):
        with atomic_path(path) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert not path.exists() and not tmp.exists()
    with atomic_path(path) as tmp:
        tmp.write_text("whole")
    assert path.read_text() == "whole" and not tmp.exists()


# ---------------------------------------------------------------------------------------------------------- ply


@pytest.mark.shared
def test_gaussian_ply_round_trip_of_a_real_3dgs_scene(external_3dgs, tmp_path):
    cloud = read_gaussians_ply(external_3dgs)
    assert len(cloud) == 9080 and cloud.sh_degree == 3
    assert cloud.sh_rest.shape == (9080, 15, 3) and cloud.labels is None
    out = write_gaussians_ply(tmp_path / "copy.ply", cloud)
    original, copy = read_ply(external_3dgs), read_ply(out)
    assert copy.dtype.names == original.dtype.names and len(original.dtype.names) == 62
    for name in original.dtype.names:
        np.testing.assert_array_equal(copy[name], original[name], err_msg=name)
    again = read_gaussians_ply(out)
    for field in ("means", "sh_dc", "sh_rest", "opacity_logits", "log_scales", "quats"):
        np.testing.assert_array_equal(getattr(again, field), getattr(cloud, field), err_msg=field)
    # f_rest is channel-major on disk: f_rest_0..14 are the red coefficients
    np.testing.assert_array_equal(cloud.sh_rest[:, :, 0], np.stack([original[f"f_rest_{i}"] for i in range(15)], 1))


def test_gaussian_ply_with_labels_and_degree_zero(tmp_path):
    rng = np.random.default_rng(1)
    n = 20
    cloud = GaussianCloud(
        rng.normal(size=(n, 3)).astype(np.float32), rng.normal(size=(n, 3)).astype(np.float32),
        np.zeros((n, 0, 3), np.float32), rng.normal(size=n).astype(np.float32),
        rng.normal(size=(n, 3)).astype(np.float32), rng.normal(size=(n, 4)).astype(np.float32),
        labels=np.arange(n, dtype=np.int32) - 3,
    )  # fmt: skip
    again = read_gaussians_ply(write_gaussians_ply(tmp_path / "g.ply", cloud))
    assert again.sh_degree == 0
    np.testing.assert_array_equal(again.labels, cloud.labels)
    np.testing.assert_array_equal(again.quats, cloud.quats)


def test_gaussian_ply_refuses_bad_files(tmp_path):
    points = write_points_ply(tmp_path / "points.ply", np.zeros((3, 3)), np.zeros((3, 3), np.uint8))
    with pytest.raises(InputError, match="points.ply: not a 3D Gaussian Splatting PLY"):
        read_gaussians_ply(points)
    n = 4
    zeros = lambda *shape: np.zeros(shape, np.float32)  # noqa: E731
    cloud = GaussianCloud(zeros(n, 3), zeros(n, 3), zeros(n, 3, 3), zeros(n), zeros(n, 3), np.ones((n, 4), np.float32))
    cloud.means[2, 1] = np.nan
    write_gaussians_ply(tmp_path / "nan.ply", cloud)
    with pytest.raises(InputError, match="nan.ply: 1 Gaussians have NaN/inf means"):
        read_gaussians_ply(tmp_path / "nan.ply")


def _write_header(fmt: str, n_vertices: int, n_faces: int) -> bytes:
    return (
        f"ply\nformat {fmt} 1.0\ncomment made by hand\nelement vertex {n_vertices}\nproperty float x\n"
        f"property float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
        f"property ushort label\nelement face {n_faces}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()


VERTS = [(0.5, -1.25, 2.0, 255, 0, 7, 40), (1.0, 2.0, 3.0, 1, 2, 3, 0), (-4.0, 0.0, 1e-3, 9, 99, 199, 65535)]


def _check_vertices(v):
    assert v.dtype.names == ("x", "y", "z", "red", "green", "blue", "label")
    assert v.dtype["x"] == np.float32 and v.dtype["red"] == np.uint8 and v.dtype["label"] == np.uint16
    assert v.dtype["x"].byteorder in ("=", "|", "<" if np.little_endian else ">")
    for row, expected in zip(v.tolist(), VERTS):
        np.testing.assert_allclose(row[:3], expected[:3], rtol=1e-6)
        assert row[3:] == expected[3:]


def test_read_ply_ascii_with_faces(tmp_path):
    path = tmp_path / "ascii.ply"
    body = "".join(" ".join(str(x) for x in v) + "\n" for v in VERTS) + "3 0 1 2\n4 0 1 2 0\n"
    path.write_bytes(_write_header("ascii", 3, 2) + body.encode())
    _check_vertices(read_ply(path))
    assert ply_properties(path) == ["x", "y", "z", "red", "green", "blue", "label"]


@pytest.mark.parametrize("endian", ["<", ">"])
def test_read_ply_binary_both_endians_with_faces(tmp_path, endian):
    fmt = "binary_little_endian" if endian == "<" else "binary_big_endian"
    path = tmp_path / f"{fmt}.ply"
    body = b"".join(struct.pack(endian + "fffBBBH", *v) for v in VERTS)
    body += struct.pack(endian + "B3i", 3, 0, 1, 2) + struct.pack(endian + "B4i", 4, 0, 1, 2, 0)
    path.write_bytes(_write_header(fmt, 3, 2) + body)
    _check_vertices(read_ply(path))
    faces_first = tmp_path / "faces_first.ply"  # a list element before the vertices is walked row by row
    header = (f"ply\nformat {fmt} 1.0\nelement face 2\nproperty list uchar int vertex_indices\n"
              f"element vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\n"
              f"property uchar green\nproperty uchar blue\nproperty ushort label\nend_header\n").encode()  # fmt: skip
    faces = struct.pack(endian + "B3i", 3, 0, 1, 2) + struct.pack(endian + "B4i", 4, 0, 1, 2, 0)
    faces_first.write_bytes(header + faces + b"".join(struct.pack(endian + "fffBBBH", *v) for v in VERTS))
    _check_vertices(read_ply(faces_first))


def test_read_ply_errors_name_the_file(tmp_path):
    with pytest.raises(InputError, match="missing.ply: file not found"):
        read_ply(tmp_path / "missing.ply")
    (tmp_path / "empty.ply").write_bytes(b"")
    with pytest.raises(InputError, match="empty.ply: not a PLY file"):
        read_ply(tmp_path / "empty.ply")
    truncated = tmp_path / "truncated.ply"
    truncated.write_bytes(_write_header("binary_little_endian", 3, 0) + b"\x00" * 10)
    with pytest.raises(InputError, match="truncated.ply: PLY element 'vertex' is truncated"):
        read_ply(truncated)
    with pytest.raises(InputError, match="truncated.ply: PLY has no element 'edge'"):
        read_ply(truncated, element="edge")
    no_end = tmp_path / "no_end.ply"
    no_end.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n")
    with pytest.raises(InputError, match="no_end.ply: PLY header has no end_header"):
        read_ply(no_end)


def test_write_points_ply_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    xyz = rng.normal(size=(50, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, (50, 3)).astype(np.uint8)
    labels = rng.integers(-1, 13, 50).astype(np.int32)
    v = read_ply(write_points_ply(tmp_path / "p.ply", xyz, rgb, labels))
    np.testing.assert_array_equal(np.stack([v["x"], v["y"], v["z"]], 1), xyz)
    np.testing.assert_array_equal(np.stack([v["red"], v["green"], v["blue"]], 1), rgb)
    np.testing.assert_array_equal(v["label"], labels)
    with pytest.raises(ValueError, match="PLY cannot store"):
        write_ply(tmp_path / "bad.ply", np.zeros(2, [("x", "<f2")]))
    assert not (tmp_path / "bad.ply").exists()


# ---------------------------------------------------------------------------------------------------------- rle


@pytest.mark.parametrize("shape", [(1, 1), (7, 5), (32, 48)])
def test_rle_round_trip(shape):
    rng = np.random.default_rng(shape[0])
    masks = [
        np.zeros(shape, bool), np.ones(shape, bool), rng.random(shape) < 0.5, rng.random(shape) < 0.05,
    ]  # fmt: skip
    first_on = np.zeros(shape, bool)
    first_on.flat[0] = True
    masks.append(first_on)
    for mask in masks:
        runs = rle_encode(mask)
        assert runs.dtype == np.int32 and runs.sum() == mask.size and np.all(runs[1:] > 0)
        np.testing.assert_array_equal(rle_decode(runs, *shape), mask)
    assert rle_encode(np.zeros(shape, bool)).tolist() == [mask.size for mask in masks[:1]]
    assert rle_encode(np.ones(shape, bool)).tolist() == [0, masks[1].size]
    runs, offsets = pack_masks(masks)
    assert offsets.dtype == np.int64 and len(offsets) == len(masks) + 1 and offsets[-1] == len(runs)
    for i, mask in enumerate(masks):
        np.testing.assert_array_equal(unpack_mask(runs, offsets, i, *shape), mask)


def test_rle_edge_cases():
    runs, offsets = pack_masks([])
    assert runs.shape == (0,) and offsets.tolist() == [0]
    assert rle_decode(rle_encode(np.zeros((0, 4), bool)), 0, 4).shape == (0, 4)
    assert rle_encode(np.array([[0, 1, 1, 0, 1]], bool)).tolist() == [1, 2, 1, 1]
    with pytest.raises(ValueError, match="sum to 5, expected 6"):
        rle_decode(np.array([2, 3]), 2, 3)


@pytest.mark.parametrize("line", ["element vertex abc", "element vertex"])
def test_read_ply_malformed_element_line_is_an_input_error(tmp_path, line):
    path = tmp_path / "bad_header.ply"
    path.write_bytes(f"ply\nformat ascii 1.0\n{line}\nproperty float x\nend_header\n1\n".encode())
    with pytest.raises(InputError, match="bad_header.ply"):
        read_ply(path)

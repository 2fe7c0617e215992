"""Tests of the dataset readers (S3DIS text and npy, ScanNet, PLY) and of scene discovery."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from pointgs_stages.datasets import (
    S3DIS_CLASSES,
    SCANNET20_CLASSES,
    SCANNET20_NYU40_IDS,
    discover_scenes,
    read_scene,
)
from pointgs_stages.datasets.scannet import nyu40_to_scannet20
from pointgs_stages.errors import InputError
from pointgs_stages.io import write_points_ply

SHARED = Path(__file__).resolve().parents[2] / "shared"
S3DIS_SAMPLE = SHARED / "data" / "s3dis_sample"


SCANNET_SAMPLE = SHARED / "data" / "scannet_sample"


@pytest.fixture
def scannet_sample() -> Path:
    if not SCANNET_SAMPLE.is_dir():
        pytest.skip("shared data folder absent")
    return SCANNET_SAMPLE


@pytest.fixture
def s3dis_sample() -> Path:
    if not S3DIS_SAMPLE.is_dir():
        pytest.skip("shared data folder absent")
    return S3DIS_SAMPLE


def test_class_lists():
    assert S3DIS_CLASSES == ["ceiling", "floor", "wall", "beam", "column", "window", "door", "table", "chair", "sofa",
                             "bookcase", "board", "clutter"]  # fmt: skip
    assert len(SCANNET20_CLASSES) == 20 == len(SCANNET20_NYU40_IDS)
    assert SCANNET20_CLASSES[9] == "bookshelf" and SCANNET20_CLASSES[15] == "shower-curtain"
    assert SCANNET20_NYU40_IDS == [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36, 39]
    mapped = nyu40_to_scannet20(np.array([0, 1, 13, 14, 39, 40, 41, 65535, -3]))
    assert mapped.tolist() == [-1, 0, -1, 12, 19, -1, -1, -1, -1]
    assert nyu40_to_scannet20(np.arange(41)).max() == 19


# ----------------------------------------------------------------------------------------------------- s3dis txt


def _s3dis_room(root: Path, area: str, room: str, files: dict[str, str]) -> Path:
    folder = root / area / room / "Annotations"
    folder.mkdir(parents=True)
    for name, text in files.items():
        (folder / name).write_text(text)
    return folder


@pytest.mark.shared
def test_read_shared_real_scannet_scans(scannet_sample):
    """The four real ScanNet v2 scans of two rooms in the raw layout, listed by scenes.txt
    (config/datasets/scannet_sample.yaml)."""
    scans = scannet_sample / "scans"
    ids = discover_scenes("scannet", scans, str(scannet_sample / "scenes.txt"))
    assert ids == ["scene0000_00", "scene0000_01", "scene0000_02", "scene0451_01"]
    classes_present = {"scene0000_00": (14, 15), "scene0000_01": (14, 15), "scene0000_02": (14, 15), "scene0451_01": (11,)}
    for scene_id, points in zip(ids, (81_369, 80_583, 86_001, 107_046)):
        scene = read_scene("scannet", scans, scene_id, SCANNET20_CLASSES)
        assert len(scene) == points and scene.xyz.shape == (points, 3) and scene.rgb.shape == (points, 3)
        assert scene.xyz.dtype == np.float32 and scene.rgb.dtype == np.uint8 and scene.labels.dtype == np.int32
        # NYU40 ids outside the 20 benchmark classes (and 0 = unannotated) become the ignore label
        assert scene.labels.min() == -1 and scene.labels.max() <= 19
        annotated = float((scene.labels >= 0).mean())
        assert 0.72 < annotated < 0.79, annotated
        assert len(np.unique(scene.labels[scene.labels >= 0])) in classes_present[scene_id]
        # a room of metres, z up from the floor
        extent = scene.xyz.max(0) - scene.xyz.min(0)
        assert (extent > 2.5).all() and (extent < 10).all() and abs(float(scene.xyz[:, 2].min())) < 0.2
    first = read_scene("scannet", scans, "scene0000_00", SCANNET20_CLASSES)
    np.testing.assert_allclose(first.xyz[0], [-3.4102957, 1.2260485, 0.19869943], atol=1e-6)
    assert first.rgb[0].tolist() == [101, 107, 90]


@pytest.mark.shared
def test_read_shared_real_s3dis_room(s3dis_sample):
    assert discover_scenes("s3dis", s3dis_sample, "Area_5_*") == ["Area_5_conferenceRoom_1"]
    scene = read_scene("s3dis", s3dis_sample, "Area_5_conferenceRoom_1", S3DIS_CLASSES)
    assert len(scene) == 246_417
    assert scene.xyz.dtype == np.float32 and scene.rgb.dtype == np.uint8 and scene.labels.dtype == np.int32
    assert scene.xyz.shape == (246_417, 3) and scene.rgb.shape == (246_417, 3)
    counts = np.bincount(scene.labels, minlength=13)
    present = {S3DIS_CLASSES[i]: int(c) for i, c in enumerate(counts) if c}
    assert present == {"ceiling": 50000, "floor": 50000, "wall": 50000, "door": 25597, "table": 7113, "chair": 4818,
                       "sofa": 8668, "board": 47806, "clutter": 2415}  # fmt: skip
    # the first line of board_1.txt (files are read in name order, board first)
    np.testing.assert_allclose(scene.xyz[0], [-8.376, 5.525, 0.778], atol=1e-6)
    assert scene.rgb[0].tolist() == [145, 142, 127]
    assert scene.class_names == S3DIS_CLASSES and scene.source.endswith("Annotations")


def test_read_s3dis_text_room(tmp_path):
    _s3dis_room(tmp_path, "Area_2", "office_3", {
        "chair_1.txt": "1.5 2.25 0.5 10 20 30\n1.0 2.0 3.0 0 0 255\n",
        "stairs_1.txt": "0.0\t0.0  1.0 1 2 3\r\n\r\n-2.125 1e-3 5 4 5 6 \r\n",  # tabs, CRLF, blank line
        "board_12.txt": "7 7 7 200 200 200",  # no trailing newline
        "._chair_1.txt": "\x00\x05\x16\x07 binary resource fork",  # macOS archive debris, skipped
    })  # fmt: skip
    (tmp_path / "Area_2" / "office_3" / "office_3.txt").write_text("ignored room-level file\n")
    scene = read_scene("s3dis", tmp_path, "Area_2_office_3", S3DIS_CLASSES)
    assert len(scene) == 5
    names = [S3DIS_CLASSES[i] for i in scene.labels]
    assert names == ["board", "chair", "chair", "clutter", "clutter"]  # stairs -> clutter
    np.testing.assert_allclose(scene.xyz[1], [1.5, 2.25, 0.5])
    np.testing.assert_allclose(scene.xyz[4], [-2.125, 0.001, 5.0])
    assert scene.rgb.tolist() == [[200, 200, 200], [10, 20, 30], [0, 0, 255], [1, 2, 3], [4, 5, 6]]
    # another class order is followed by name
    custom = ["clutter", "chair", "board"]
    assert read_scene("s3dis", tmp_path, "Area_2_office_3", custom).labels.tolist() == [2, 1, 1, 0, 0]


BAD_TEXT = [
    ("empty", "", r"chair_1.txt: file is empty"),
    ("blank", "\n\n  \n", r"chair_1.txt: no points"),
    ("columns", "1 2 3 4 5 6\n1 2 3 4 5 6 7\n", r"chair_1.txt:2: expected 6 values .* found 7"),
    ("short", "1 2 3 4 5 6\n1 2 3 4 5 6\n1 2 3 4 5\n", r"chair_1.txt:3: expected 6 values .* found 5"),
    ("text", "1 2 3 4 5 6\n1 2 3 4 5 6\n1 2 abc 4 5 6\n", r"chair_1.txt:3: non-numeric value 'abc'"),
    ("stray", "1 2 3 4 5 6\n103.0\x100000 2 3 4 5 6\n", r"chair_1.txt:2: non-numeric value '103.0\\x100000'"),
    ("nan", "1 2 3 4 5 6\nnan 2 3 4 5 6\n", r"chair_1.txt:2: NaN/inf coordinate"),
    ("inf", "1 2 3 4 5 6\n1 -inf 3 4 5 6\n", r"chair_1.txt:2: NaN/inf coordinate"),
    ("overflow", "1 2 3 4 5 6\n1 2 1e999 4 5 6\n", r"chair_1.txt:2: NaN/inf coordinate"),
    ("colour", "1 2 3 4 5 6\n1 2 3 4 256 6\n", r"chair_1.txt:2: colour outside 0..255"),
    ("negative colour", "1 2 3 -1 5 6\n", r"chair_1.txt:1: colour outside 0..255"),
    ("binary", "\x00\xff\xfe garbage\n", r"chair_1.txt:1: expected 6 values"),
]  # fmt: skip


@pytest.mark.parametrize("case,text,message", BAD_TEXT, ids=[c[0] for c in BAD_TEXT])
def test_s3dis_bad_text_names_file_and_line(tmp_path, case, text, message):
    _s3dis_room(tmp_path, "Area_1", "room_0", {"wall_1.txt": "0 0 0 1 1 1\n", "chair_1.txt": text})
    with pytest.raises(InputError, match=message):
        read_scene("s3dis", tmp_path, "Area_1_room_0", S3DIS_CLASSES)


def test_s3dis_bad_room(tmp_path):
    _s3dis_room(tmp_path, "Area_1", "room_0", {"piano_1.txt": "0 0 0 1 1 1\n"})
    with pytest.raises(InputError, match=r"piano_1.txt: unknown class 'piano'"):
        read_scene("s3dis", tmp_path, "Area_1_room_0", S3DIS_CLASSES)
    (tmp_path / "Area_1" / "room_1" / "Annotations").mkdir(parents=True)
    with pytest.raises(InputError, match=r"room_1/Annotations: no Annotations/\*.txt files"):
        read_scene("s3dis", tmp_path, "Area_1_room_1", S3DIS_CLASSES)
    with pytest.raises(InputError, match=r"Area_1/room_9: S3DIS room folder of scene 'Area_1_room_9' not found"):
        read_scene("s3dis", tmp_path, "Area_1_room_9", S3DIS_CLASSES)
    with pytest.raises(InputError, match="not an S3DIS scene id"):
        read_scene("s3dis", tmp_path, "conferenceRoom_1", S3DIS_CLASSES)
    with pytest.raises(InputError, match=r"nowhere: dataset root folder not found"):
        read_scene("s3dis", tmp_path / "nowhere", "Area_1_room_0", S3DIS_CLASSES)
    with pytest.raises(InputError, match="unknown dataset format"):
        read_scene("kitti", tmp_path, "Area_1_room_0", S3DIS_CLASSES)
    with pytest.raises(InputError, match="distinct names"):
        read_scene("s3dis", tmp_path, "Area_1_room_0", ["wall", "wall"])


# ---------------------------------------------------------------------------------------------------- discovery


def test_discover_s3dis(tmp_path):
    for area, room in [("Area_1", "office_1"), ("Area_1", "hallway_2"), ("Area_5", "office_1"), ("Area_5", "WC_1")]:
        _s3dis_room(tmp_path, area, room, {"wall_1.txt": "0 0 0 0 0 0\n"})
    (tmp_path / "Area_5" / "no_annotations").mkdir()
    (tmp_path / "notes").mkdir()
    (tmp_path / "Area_3.zip").write_text("")
    everything = ["Area_1_hallway_2", "Area_1_office_1", "Area_5_WC_1", "Area_5_office_1"]
    assert discover_scenes("s3dis", tmp_path, None) == everything
    assert discover_scenes("s3dis", tmp_path, "*") == everything
    assert discover_scenes("s3dis", tmp_path, "Area_5_*") == ["Area_5_WC_1", "Area_5_office_1"]
    assert discover_scenes("s3dis", tmp_path, "Area_?_office_*") == ["Area_1_office_1", "Area_5_office_1"]
    assert discover_scenes("s3dis", tmp_path, ["Area_5_office_1", "Area_1_office_1"]) == [
        "Area_5_office_1", "Area_1_office_1"]  # fmt: skip
    with pytest.raises(InputError, match=rf"{tmp_path}: no s3dis scene matches 'Area_6_\*' \(4 scenes found"):
        discover_scenes("s3dis", tmp_path, "Area_6_*")
    with pytest.raises(InputError, match=rf"{tmp_path}: 1 requested s3dis scene\(s\) not found: \['Area_1_lobby'\]"):
        discover_scenes("s3dis", tmp_path, ["Area_1_office_1", "Area_1_lobby"])
    with pytest.raises(InputError, match=r"missing_root: dataset root folder not found"):
        discover_scenes("s3dis", tmp_path / "missing_root", "*")
    with pytest.raises(InputError, match="empty list"):
        discover_scenes("s3dis", tmp_path, [])
    with pytest.raises(InputError, match="no s3dis_npy scene matches"):
        discover_scenes("s3dis_npy", tmp_path, "*")


def test_discover_scannet_split_file_and_ply(tmp_path):
    root = tmp_path / "scans"
    for scene in ["scene0000_00", "scene0011_00", "scene0011_01"]:
        (root / scene).mkdir(parents=True)
        (root / scene / f"{scene}_vh_clean_2.ply").write_bytes(b"")
    (root / "scene0999_00").mkdir()  # no mesh: not a scene
    split = tmp_path / "scannetv2_val.txt"
    split.write_text("scene0011_00\nscene0000_00\n\n")
    assert discover_scenes("scannet", root, str(split)) == ["scene0011_00", "scene0000_00"]
    (root / "val_small.txt").write_text("scene0011_01\n")
    assert discover_scenes("scannet", root, "val_small.txt") == ["scene0011_01"]  # relative to the root
    assert discover_scenes("scannet", root, "scene0011_*") == ["scene0011_00", "scene0011_01"]
    split.write_text("scene0011_00\nscene0999_00\n")
    with pytest.raises(InputError, match=r"not found: \['scene0999_00'\]"):
        discover_scenes("scannet", root, str(split))
    with pytest.raises(InputError, match="scannetv2_test.txt: ScanNet split file not found"):
        discover_scenes("scannet", root, "scannetv2_test.txt")
    plys = tmp_path / "clouds"
    plys.mkdir()
    for name in ["b.ply", "a.PLY", "c.txt"]:
        (plys / name).write_bytes(b"")
    assert discover_scenes("ply", plys, None) == ["a", "b"]


# ---------------------------------------------------------------------------------------------------- s3dis npy


def _npy_room(root: Path, scene: str, n: int = 6, **arrays) -> Path:
    area, room = scene.split("_", 2)[0] + "_" + scene.split("_", 2)[1], scene.split("_", 2)[2]
    folder = root / area / room
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    defaults = {"coord": rng.normal(size=(n, 3)).astype(np.float32), "color": rng.integers(0, 256, (n, 3)).astype(
        np.uint8), "segment": np.arange(n) % 13}  # fmt: skip
    defaults.update(arrays)
    for name, value in defaults.items():
        if value is not None:
            np.save(folder / f"{name}.npy", value)
    return folder


def test_read_s3dis_npy(tmp_path):
    coord = np.array([[0, 0, 0], [1, 2, 3], [4, 5, 6.5]], np.float64)
    color = np.array([[0, 0, 0], [255, 128, 1], [10.0, 20, 30]], np.float32)
    segment = np.array([[12], [-1], [2]], np.int64)
    _npy_room(tmp_path, "Area_5_office_1", coord=coord, color=color, segment=segment)
    assert discover_scenes("s3dis_npy", tmp_path, "*") == ["Area_5_office_1"]
    scene = read_scene("s3dis_npy", tmp_path, "Area_5_office_1", S3DIS_CLASSES)
    assert scene.xyz.dtype == np.float32 and scene.rgb.dtype == np.uint8
    np.testing.assert_array_equal(scene.xyz, coord.astype(np.float32))
    assert scene.rgb.tolist() == [[0, 0, 0], [255, 128, 1], [10, 20, 30]]
    assert scene.labels.tolist() == [12, -1, 2]
    assert read_scene("s3dis_npy", tmp_path, "Area_5_office_1", ["wall", "clutter"]).labels.tolist() == [1, -1, 0]
    with pytest.raises(InputError, match=r"segment.npy: class 'clutter' occurs in the data but is not in"):
        read_scene("s3dis_npy", tmp_path, "Area_5_office_1", ["wall"])
    _npy_room(tmp_path, "Area_5_office_2", segment=None)
    assert read_scene("s3dis_npy", tmp_path, "Area_5_office_2", S3DIS_CLASSES).labels is None


BAD_NPY = [
    ("coord shape", {"coord": np.zeros((6, 2))}, r"coord.npy: expected shape \[N, 3\]"),
    ("coord inf", {"coord": np.array([[0, 0, 0]] * 5 + [[0, np.inf, 0]])},
     r"coord.npy: 1 points have NaN/inf coordinates \(first: point 5\)"),
    ("coord text", {"coord": np.array([["a", "b", "c"]] * 6)}, r"coord.npy: dtype <U1 is not numeric"),
    ("color count", {"color": np.zeros((5, 3))}, r"color.npy: 5 colours for 6 points"),
    ("color range", {"color": np.full((6, 3), 256.0)}, r"color.npy: colour \[256.0, 256.0, 256.0\] of point 0"),
    ("segment count", {"segment": np.zeros(4, int)}, r"segment.npy: 4 labels for 6 points"),
    ("segment range", {"segment": np.full(6, 13)}, r"segment.npy: label 13 outside -1..12"),
    ("segment float", {"segment": np.full(6, 1.5)}, r"segment.npy: labels must be integers"),
    ("empty", {"coord": np.zeros((0, 3)), "color": np.zeros((0, 3)), "segment": np.zeros(0)},
     r"coord.npy: holds no points"),
]  # fmt: skip


@pytest.mark.parametrize("case,arrays,message", BAD_NPY, ids=[c[0] for c in BAD_NPY])
def test_s3dis_npy_bad_input(tmp_path, case, arrays, message):
    _npy_room(tmp_path, "Area_1_room_0", **arrays)
    with pytest.raises(InputError, match=message):
        read_scene("s3dis_npy", tmp_path, "Area_1_room_0", S3DIS_CLASSES)


def test_s3dis_npy_unreadable_or_missing(tmp_path):
    folder = _npy_room(tmp_path, "Area_1_room_0")
    (folder / "color.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(InputError, match=r"color.npy: not a readable .npy file"):
        read_scene("s3dis_npy", tmp_path, "Area_1_room_0", S3DIS_CLASSES)
    (folder / "color.npy").unlink()
    with pytest.raises(InputError, match=r"color.npy: file not found"):
        read_scene("s3dis_npy", tmp_path, "Area_1_room_0", S3DIS_CLASSES)


# ------------------------------------------------------------------------------------------------------ scannet


def _scannet_mesh(path: Path, vertices: list[tuple], faces: list[tuple], alpha: bool = True) -> None:
    """A binary little-endian mesh PLY as ScanNet writes it: x y z float, red green blue alpha uchar, faces."""
    header = ["ply", "format binary_little_endian 1.0", "comment VCGLIB generated", f"element vertex {len(vertices)}",
              "property float x", "property float y", "property float z", "property uchar red",
              "property uchar green", "property uchar blue"]  # fmt: skip
    if alpha:
        header.append("property uchar alpha")
    header += [f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    body = b"".join(struct.pack("<fffBBBB" if alpha else "<fffBBB", *v[: 7 if alpha else 6]) for v in vertices)
    body += b"".join(struct.pack(f"<B{len(f)}i", len(f), *f) for f in faces)
    path.write_bytes(("\n".join(header) + "\n").encode() + body)


def _scannet_labels(path: Path, vertices: list[tuple], labels: list[int]) -> None:
    """The labels PLY (ASCII here, to exercise that path): same vertices plus ``label`` (NYU40 id)."""
    header = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}", "property float x", "property float y",
              "property float z", "property uchar red", "property uchar green", "property uchar blue",
              "property uchar alpha", "property ushort label", "element face 1",
              "property list uchar int vertex_indices", "end_header"]  # fmt: skip
    rows = [" ".join(str(x) for x in (*v[:7], label)) for v, label in zip(vertices, labels)]
    path.write_text("\n".join(header + rows + ["3 0 1 2"]) + "\n")


SCANNET_VERTICES = [(0.0, 0.0, 0.0, 10, 20, 30, 255), (1.0, 0.0, 0.0, 40, 50, 60, 255),
                    (0.0, 1.0, 0.5, 70, 80, 90, 255), (1.0, 1.0, 2.25, 255, 0, 1, 255)]  # fmt: skip


def _scannet_scene(root: Path, scene: str = "scene0011_00", labels=(1, 39, 13, 5)) -> Path:
    folder = root / scene
    folder.mkdir(parents=True)
    _scannet_mesh(folder / f"{scene}_vh_clean_2.ply", SCANNET_VERTICES, [(0, 1, 2), (1, 3, 2)])
    if labels is not None:
        _scannet_labels(folder / f"{scene}_vh_clean_2.labels.ply", SCANNET_VERTICES, list(labels))
    return folder


def test_read_scannet(tmp_path):
    _scannet_scene(tmp_path)
    assert discover_scenes("scannet", tmp_path, "*") == ["scene0011_00"]
    scene = read_scene("scannet", tmp_path, "scene0011_00", SCANNET20_CLASSES)
    np.testing.assert_array_equal(scene.xyz, np.array([v[:3] for v in SCANNET_VERTICES], np.float32))
    assert scene.rgb.tolist() == [list(v[3:6]) for v in SCANNET_VERTICES]
    # NYU40 1 wall -> 0, 39 otherfurniture -> 19, 13 (pillow, not a benchmark class) -> -1, 5 chair -> 4
    assert scene.labels.tolist() == [0, 19, -1, 4]
    assert read_scene("scannet", tmp_path, "scene0011_00", None).class_names == SCANNET20_CLASSES
    with pytest.raises(InputError, match=r"labels.ply: class 'otherfurniture' occurs in the data"):
        read_scene("scannet", tmp_path, "scene0011_00", S3DIS_CLASSES)


def test_read_scannet_without_labels(tmp_path):
    _scannet_scene(tmp_path, "scene0707_00", labels=None)
    scene = read_scene("scannet", tmp_path, "scene0707_00", SCANNET20_CLASSES)
    assert scene.labels is None and len(scene) == 4


def test_scannet_bad_input(tmp_path):
    folder = _scannet_scene(tmp_path)
    labels = folder / "scene0011_00_vh_clean_2.labels.ply"
    _scannet_labels(labels, SCANNET_VERTICES[:3], [1, 2, 3])
    with pytest.raises(InputError, match=r"labels.ply: 3 vertices, but the mesh scene0011_00_vh_clean_2.ply has 4"):
        read_scene("scannet", tmp_path, "scene0011_00", SCANNET20_CLASSES)
    mesh = folder / "scene0011_00_vh_clean_2.ply"
    mesh.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                     b"property float z\nend_header\n" + struct.pack("<fff", 1, 2, 3))  # fmt: skip
    with pytest.raises(InputError, match=r"vh_clean_2.ply: PLY vertex element lacks properties \['red', 'green'"):
        read_scene("scannet", tmp_path, "scene0011_00", SCANNET20_CLASSES)
    mesh.write_bytes(b"")
    with pytest.raises(InputError, match=r"vh_clean_2.ply: not a PLY file"):
        read_scene("scannet", tmp_path, "scene0011_00", SCANNET20_CLASSES)
    nan_vertices = [(np.nan, 0.0, 0.0, 1, 2, 3, 255)] + SCANNET_VERTICES[1:]
    _scannet_mesh(mesh, nan_vertices, [(0, 1, 2)])
    with pytest.raises(InputError, match=r"vh_clean_2.ply: 1 points have NaN/inf coordinates"):
        read_scene("scannet", tmp_path, "scene0011_00", SCANNET20_CLASSES)
    _scannet_mesh(mesh, SCANNET_VERTICES, [(0, 1, 2)])
    _scannet_mesh(labels, SCANNET_VERTICES, [(0, 1, 2)])  # a labels file without the label property
    with pytest.raises(InputError, match=r"labels.ply: PLY vertex element lacks properties \['label'\]"):
        read_scene("scannet", tmp_path, "scene0011_00", SCANNET20_CLASSES)
    with pytest.raises(InputError, match=r"scene0000_00_vh_clean_2.ply: ScanNet mesh of scene 'scene0000_00'"):
        read_scene("scannet", tmp_path, "scene0000_00", SCANNET20_CLASSES)


# ---------------------------------------------------------------------------------------------------------- ply


def test_read_user_ply(tmp_path):
    rng = np.random.default_rng(3)
    xyz = rng.normal(size=(40, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, (40, 3)).astype(np.uint8)
    labels = rng.integers(-1, 13, 40).astype(np.int32)
    labels[0] = -7  # any negative id means ignore
    write_points_ply(tmp_path / "my_room.ply", xyz, rgb, labels)
    write_points_ply(tmp_path / "unlabelled.ply", xyz, rgb)
    assert discover_scenes("ply", tmp_path, "*") == ["my_room", "unlabelled"]
    scene = read_scene("ply", tmp_path, "my_room", S3DIS_CLASSES)
    np.testing.assert_array_equal(scene.xyz, xyz)
    np.testing.assert_array_equal(scene.rgb, rgb)
    assert scene.labels[0] == -1 and np.array_equal(scene.labels[1:], labels[1:])
    assert read_scene("ply", tmp_path, "unlabelled", S3DIS_CLASSES).labels is None
    assert read_scene("ply", tmp_path, "my_room", S3DIS_CLASSES, label_property="semantic").labels is None
    # big-endian ASCII-free variant with float colours in 0..1 and a differently named label property
    header = ("ply\nformat binary_big_endian 1.0\nelement vertex 2\nproperty double x\nproperty double y\n"
              "property double z\nproperty float red\nproperty float green\nproperty float blue\n"
              "property int semantic\nend_header\n").encode()  # fmt: skip
    body = struct.pack(">dddfffi", 1, 2, 3, 0.0, 0.5, 1.0, 2) + struct.pack(">dddfffi", 4, 5, 6, 1.0, 1.0, 1.0, -1)
    (tmp_path / "scanner.ply").write_bytes(header + body)
    scene = read_scene("ply", tmp_path, "scanner", ["a", "b", "c"], label_property="semantic")
    assert scene.xyz.tolist() == [[1, 2, 3], [4, 5, 6]] and scene.rgb.tolist() == [[0, 128, 255], [255, 255, 255]]
    assert scene.labels.tolist() == [2, -1]


def test_user_ply_bad_input(tmp_path):
    xyz, rgb = np.zeros((3, 3), np.float32), np.zeros((3, 3), np.uint8)
    write_points_ply(tmp_path / "labels.ply", xyz, rgb, np.array([0, 13, 1], np.int32))
    with pytest.raises(InputError, match=r"labels.ply: label 13 of vertex 1 is not a class id 0..12"):
        read_scene("ply", tmp_path, "labels", S3DIS_CLASSES)
    (tmp_path / "no_colour.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                                             "property float y\nproperty float z\nend_header\n1 2 3\n")  # fmt: skip
    with pytest.raises(InputError, match=r"no_colour.ply: PLY vertex element lacks properties \['red'"):
        read_scene("ply", tmp_path, "no_colour", S3DIS_CLASSES)
    (tmp_path / "colour.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
        "property short red\nproperty short green\nproperty short blue\nend_header\n1 2 3 300 0 0\n"
    )
    with pytest.raises(InputError, match=r"colour.ply: colour \[300, 0, 0\] of point 0 is outside 0..255"):
        read_scene("ply", tmp_path, "colour", S3DIS_CLASSES)
    (tmp_path / "empty.ply").write_text(
        "ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
        "property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    with pytest.raises(InputError, match=r"empty.ply: PLY has no vertices"):
        read_scene("ply", tmp_path, "empty", S3DIS_CLASSES)
    with pytest.raises(InputError, match=r"absent.ply: PLY of scene 'absent' not found"):
        read_scene("ply", tmp_path, "absent", S3DIS_CLASSES)

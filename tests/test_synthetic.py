"""Tests of the procedural S3DIS-layout room generator (the embedded demo dataset)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pointgs_stages.datasets import S3DIS_CLASSES, discover_scenes, read_scene
from pointgs_stages.datasets.s3dis import read_points_txt
from pointgs_stages.datasets.synthetic.generate import (
    MIN_POINTS_PER_ROOM,
    generate_dataset,
    main,
    room_size,
    scene_ids,
)
from pointgs_stages.datasets.synthetic.text_format import format_rows, format_rows_reference
from pointgs_stages.errors import ConfigError


@pytest.fixture(scope="module")
def default_dataset(tmp_path_factory) -> tuple[Path, dict]:
    root = tmp_path_factory.mktemp("demo") / "demo"
    return root, generate_dataset(root, seed=0)


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory) -> tuple[Path, dict]:
    root = tmp_path_factory.mktemp("tiny") / "tiny"
    return root, generate_dataset(root, seed=0, preset="tiny")


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_default_preset_layout_and_classes(default_dataset):
    root, manifest = default_dataset
    assert manifest["scenes"] == ["Area_1_room_0", "Area_1_room_1", "Area_1_room_2"] == scene_ids()
    assert json.loads((root / "manifest.json").read_text()) == manifest
    assert manifest["classes"] == S3DIS_CLASSES and manifest["seed"] == 0 and manifest["preset"] == "default"
    assert discover_scenes("s3dis", root, "Area_1_*") == manifest["scenes"]
    lengths = []
    for room in manifest["rooms"]:
        scene = read_scene("s3dis", root, room["scene"], S3DIS_CLASSES)
        assert len(scene) == 100_000 == room["points"]
        counts = np.bincount(scene.labels, minlength=13)
        assert np.all(counts > 50), dict(zip(S3DIS_CLASSES, counts.tolist()))  # all 13 classes, each visible
        assert counts.tolist() == [room["class_points"][c] for c in S3DIS_CLASSES]
        length, width, height = room["size"]
        assert 4.0 <= length <= 9.0 and 3.0 <= width <= 6.0 and 2.7 <= height <= 3.3
        lengths.append(length)
        # floor at z = 0, points inside the room (up to the scanner noise)
        local = scene.xyz - np.asarray(room["origin"], np.float32)
        assert np.all(local > -0.1) and np.all(local < np.array([length, width, height]) + 0.1)  # + door recesses
        inside = np.all((local > -0.02) & (local < np.array([length, width, height]) + 0.02), axis=1)
        assert np.all(np.isin(scene.labels[~inside], [S3DIS_CLASSES.index(c) for c in ("door", "window")]))
        floor = scene.labels == S3DIS_CLASSES.index("floor")
        assert abs(np.median(local[floor, 2])) < 0.002
        # point density is even: floor and ceiling (same area, both fully visible but for furniture) are close
        ceiling = scene.labels == S3DIS_CLASSES.index("ceiling")
        assert 0.7 < floor.sum() / ceiling.sum() < 1.05
        # instances come as separate files <class>_<j>.txt numbered from 1
        names = sorted(p.name for p in (root / room["path"] / "Annotations").iterdir())
        assert names == sorted(i["file"] for i in room["instances"])
        assert {"wall_1.txt", "wall_2.txt", "wall_3.txt", "wall_4.txt", "board_1.txt"} <= set(names)
    assert max(lengths) > 7.0  # partitioning is exercised
    assert len(set(lengths)) == 3


def test_tiny_preset(tiny_dataset):
    root, manifest = tiny_dataset
    assert manifest["scenes"] == ["Area_1_room_0"] == scene_ids(preset="tiny")
    assert manifest["points_per_room"] == 10_000 and scene_ids(5, "tiny")[-1] == "Area_1_room_4"
    scene = read_scene("s3dis", root, "Area_1_room_0", S3DIS_CLASSES)
    assert len(scene) == 10_000
    assert np.all(np.bincount(scene.labels, minlength=13) >= 10)
    assert manifest["rooms"][0]["size"][0] < 5.0


@pytest.mark.parametrize("seed", [1, 2])
def test_every_class_in_every_room_for_other_seeds(tmp_path, seed):
    manifest = generate_dataset(tmp_path / "d", rooms=2, seed=seed, points_per_room=4000)
    for room in manifest["rooms"]:
        assert all(room["class_points"][c] >= 10 for c in S3DIS_CLASSES), room["class_points"]
    tiny = generate_dataset(tmp_path / "t", seed=seed, preset="tiny", points_per_room=3000)
    assert all(tiny["rooms"][0]["class_points"][c] >= 10 for c in S3DIS_CLASSES)


def test_boards_hang_flat_on_their_wall(default_dataset):
    root, manifest = default_dataset
    boards = 0
    for room in manifest["rooms"]:
        walls = {i["wall"]: i for i in room["instances"] if i["class"] == "wall"}
        folder = root / room["path"] / "Annotations"
        for board in (i for i in room["instances"] if i["class"] == "board"):
            wall = walls[board["wall"]]
            point, normal = np.array(wall["plane_point"]), np.array(wall["plane_normal"])
            xyz, rgb = read_points_txt(folder / board["file"])
            distance = (xyz - point) @ normal
            assert 0.0 < np.median(distance) < 0.01  # in front of the wall, less than 1 cm
            centred = xyz - xyz.mean(axis=0)
            board_normal = np.linalg.svd(centred, full_matrices=False)[2][-1]
            assert abs(board_normal @ normal) > 0.999  # parallel to the wall
            # the wall behind the board is hidden, and the board has another colour than the wall
            wall_xyz, wall_rgb = read_points_txt(folder / wall["file"])
            lo, hi = xyz.min(axis=0), xyz.max(axis=0)
            inner = np.all((wall_xyz > lo + 0.05) & (wall_xyz < hi - 0.05) | (np.abs(normal) > 0.5), axis=1)
            assert inner.sum() == 0
            assert np.linalg.norm(np.median(rgb, 0).astype(float) - np.median(wall_rgb, 0)) > 20
            boards += 1
    assert boards >= 3


def test_same_seed_same_bytes_other_seed_differs(tmp_path):
    a = generate_dataset(tmp_path / "a", rooms=2, seed=7, points_per_room=5000)
    b = generate_dataset(tmp_path / "b", rooms=2, seed=7, points_per_room=5000)
    assert a == b
    files_a, files_b = _files(tmp_path / "a"), _files(tmp_path / "b")
    assert files_a == files_b and len(files_a) > 20
    c = generate_dataset(tmp_path / "c", rooms=2, seed=8, points_per_room=5000)
    assert c["rooms"][0]["size"] != a["rooms"][0]["size"]
    assert _files(tmp_path / "c") != files_a
    # room i depends only on (seed, i): a 1-room dataset is the first room of the 2-room one
    generate_dataset(tmp_path / "d", rooms=1, seed=7, points_per_room=5000)
    files_d = _files(tmp_path / "d")
    assert {k: v for k, v in files_a.items() if "room_0" in k} == {k: v for k, v in files_d.items() if "room_0" in k}
    assert room_size("default", 7, 0) == tuple(a["rooms"][0]["size"])


def test_regeneration_replaces_rooms_and_leaves_no_temporaries(tmp_path):
    root = tmp_path / "demo"
    generate_dataset(root, rooms=2, seed=0, points_per_room=3000)
    (root / "README.txt").write_text("user file")
    generate_dataset(root, rooms=1, seed=0, points_per_room=3000)
    assert sorted(p.name for p in (root / "Area_1").iterdir()) == ["room_0"]
    assert (root / "README.txt").read_text() == "user file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]
    assert sorted(p.name for p in root.iterdir()) == ["Area_1", "README.txt", "manifest.json"]


def test_bad_parameters():
    with pytest.raises(ConfigError, match="synthetic.preset"):
        generate_dataset("/nonexistent/x", preset="huge")
    with pytest.raises(ConfigError, match="synthetic.rooms"):
        generate_dataset("/nonexistent/x", rooms=0)
    with pytest.raises(ConfigError, match="synthetic.points_per_room"):
        generate_dataset("/nonexistent/x", points_per_room=100)


def test_the_dataset_schema_allows_the_points_per_room_the_generator_takes(tmp_path):
    """One definition: the schema's minimum is the generator's, and the generator takes exactly that many."""
    import yaml

    schema = yaml.safe_load((Path(__file__).resolve().parents[1] / "workflow/schemas/dataset.schema.yaml").read_text())
    assert schema["properties"]["synthetic"]["properties"]["points_per_room"]["minimum"] == MIN_POINTS_PER_ROOM
    with pytest.raises(ConfigError, match=f">= {MIN_POINTS_PER_ROOM}"):
        generate_dataset("/nonexistent/x", preset="tiny", points_per_room=MIN_POINTS_PER_ROOM - 1)
    manifest = generate_dataset(tmp_path / "d", preset="tiny", points_per_room=MIN_POINTS_PER_ROOM)
    assert manifest["points_per_room"] == MIN_POINTS_PER_ROOM


@pytest.mark.slow  # the stage CLI imports torch (set_threads): seconds on a cold start
def test_cli(tmp_path, capsys):
    manifest = tmp_path / "data" / "demo" / "manifest.json"
    config = json.dumps({"rooms": 1, "seed": 3, "points_per_room": 3000, "preset": "tiny"})
    assert main(["--manifest", str(manifest), "--config", config]) == 0
    content = json.loads(manifest.read_text())
    assert content["seed"] == 3 and content["rooms"][0]["points"] == 3000
    assert (manifest.parent / "Area_1" / "room_0" / "Annotations" / "board_1.txt").is_file()
    bad = tmp_path / "bad" / "manifest.json"
    assert main(["--manifest", str(bad), "--config", '{"preset": "huge"}']) == 2
    assert "synthetic.preset" in capsys.readouterr().err and not bad.exists()
    assert main(["--manifest", str(bad), "--config", '{"room": 2}']) == 2


def test_format_rows_matches_reference():
    rng = np.random.default_rng(0)
    edge = np.array([0, -1, 1, -999, -1000, 1000, 999, -1001, 10**9, -(10**9), 5, -5])
    columns = [
        (np.concatenate([edge, rng.integers(-(10**6), 10**6, 500)]), 3),
        (np.concatenate([edge, rng.integers(-50, 50, 500)]), 3),
        (np.concatenate([edge[:12] % 256, rng.integers(0, 256, 500)]), 0),
        (np.concatenate([edge, rng.integers(-(10**7), 10**7, 500)]), 0),
        (np.concatenate([edge, rng.integers(-(10**5), 10**5, 500)]), 1),
    ]
    fast = format_rows(columns)
    assert fast == format_rows_reference(columns)
    assert fast.splitlines()[:2] == [b"0.000 0.000 0 0 0.0", b"-0.001 -0.001 255 -1 -0.1"]

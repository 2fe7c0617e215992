"""End-to-end tests of the ingest stage CLI (points.h5 + gt.h5 from every dataset format)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pointgs_stages.datasets import S3DIS_CLASSES, SCANNET20_CLASSES
from pointgs_stages.datasets.synthetic.generate import generate_dataset
from pointgs_stages.ingest import IngestConfig, main
from pointgs_stages.io import read_h5, write_points_ply

SHARED = Path(__file__).resolve().parents[2] / "shared"
S3DIS_SAMPLE = SHARED / "data" / "s3dis_sample"


@pytest.fixture(scope="module")
def demo_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("data") / "demo"
    generate_dataset(root, seed=0, preset="tiny", points_per_room=3000)
    return root


def _ingest(tmp_path: Path, scene: str, config: dict) -> tuple[int, Path, Path]:
    points, gt = tmp_path / "results" / scene / "points.h5", tmp_path / "results" / scene / "gt.h5"
    argv = ["--points", str(points), "--gt", str(gt), "--scene", scene, "--config", json.dumps(config)]
    return main(argv), points, gt


@pytest.mark.slow  # the stage CLI imports torch (set_threads): seconds on a cold start
def test_ingest_synthetic_demo(tmp_path, demo_root):
    status, points, gt = _ingest(tmp_path, "Area_1_room_0", {"format": "s3dis", "root": str(demo_root),
                                                              "class_names": S3DIS_CLASSES})  # fmt: skip
    assert status == 0
    data, attrs = read_h5(points, "ingest")
    assert set(data) == {"xyz", "rgb"}
    assert data["xyz"].shape == (3000, 3) and data["xyz"].dtype == np.float32 and data["rgb"].dtype == np.uint8
    assert attrs["scene"] == "Area_1_room_0" and attrs["format"] == "s3dis"
    assert attrs["source"].endswith("Area_1/room_0/Annotations")
    assert attrs["params"]["root"] == str(demo_root)
    labels, gt_attrs = read_h5(gt, "ingest_gt")
    assert labels["labels"].dtype == np.int32 and labels["labels"].shape == (3000,)
    assert gt_attrs["class_names"] == S3DIS_CLASSES and gt_attrs["has_labels"] is True
    assert gt_attrs["scene"] == "Area_1_room_0"
    assert set(np.unique(labels["labels"]).tolist()) == set(range(13))
    manifest = json.loads((demo_root / "manifest.json").read_text())
    counts = np.bincount(labels["labels"], minlength=13).tolist()
    assert counts == [manifest["rooms"][0]["class_points"][c] for c in S3DIS_CLASSES]


@pytest.mark.shared
def test_ingest_shared_real_room(tmp_path):
    if not S3DIS_SAMPLE.is_dir():
        pytest.skip("shared data folder absent")
    status, points, gt = _ingest(tmp_path, "Area_5_conferenceRoom_1", {"format": "s3dis", "root": str(S3DIS_SAMPLE)})
    assert status == 0
    assert read_h5(points, "ingest")[0]["xyz"].shape == (246_417, 3)
    labels, attrs = read_h5(gt, "ingest_gt")
    assert attrs["class_names"] == S3DIS_CLASSES  # the format's default class list
    assert int((np.bincount(labels["labels"], minlength=13) > 0).sum()) == 9


def test_ingest_unlabelled_ply(tmp_path):
    clouds = tmp_path / "clouds"
    rng = np.random.default_rng(0)
    write_points_ply(clouds / "office.ply", rng.normal(size=(100, 3)), rng.integers(0, 256, (100, 3)))
    status, points, gt = _ingest(tmp_path, "office", {"format": "ply", "root": str(clouds)})
    assert status == 0
    labels, attrs = read_h5(gt, "ingest_gt")
    assert np.all(labels["labels"] == -1) and attrs["has_labels"] is False
    assert read_h5(points, "ingest")[1]["format"] == "ply"


def test_ingest_ply_with_label_property_and_scannet_classes(tmp_path):
    clouds = tmp_path / "clouds"
    labels = np.array([0, 19, -1, 4], np.int32)
    write_points_ply(clouds / "scan.ply", np.eye(4, 3), np.zeros((4, 3), np.uint8), labels)
    status, _, gt = _ingest(tmp_path, "scan", {"format": "ply", "root": str(clouds), "class_names": SCANNET20_CLASSES})
    assert status == 0
    data, attrs = read_h5(gt, "ingest_gt")
    assert data["labels"].tolist() == [0, 19, -1, 4] and attrs["class_names"] == SCANNET20_CLASSES


def _no_outputs(points: Path, gt: Path) -> bool:
    folder = points.parent
    return not folder.exists() or not any(folder.iterdir())


def test_ingest_bad_input_exits_2_without_outputs(tmp_path, demo_root, capsys):
    status, points, gt = _ingest(tmp_path, "Area_1_room_9", {"format": "s3dis", "root": str(demo_root)})
    assert status == 2 and _no_outputs(points, gt)
    assert "room_9: S3DIS room folder of scene 'Area_1_room_9' not found" in capsys.readouterr().err
    broken = tmp_path / "broken"
    folder = broken / "Area_1" / "room_0" / "Annotations"
    folder.mkdir(parents=True)
    (folder / "wall_1.txt").write_text("0 0 0 1 2 3\n0 0 0 1 2 3\n0 0 x 1 2 3\n")
    status, points, gt = _ingest(tmp_path, "Area_1_room_0", {"format": "s3dis", "root": str(broken)})
    assert status == 2 and _no_outputs(points, gt)
    assert "wall_1.txt:3: non-numeric value 'x'" in capsys.readouterr().err
    status, points, gt = _ingest(tmp_path, "Area_1_room_0", {"format": "s3dis", "root": str(tmp_path / "none")})
    assert status == 2 and _no_outputs(points, gt)
    assert "none: dataset root folder not found" in capsys.readouterr().err


def test_ingest_bad_config_exits_2(tmp_path, demo_root, capsys):
    for config, message in [
        ({"format": "las", "root": str(demo_root)}, "ingest.format"),
        ({"format": "s3dis"}, "ingest.root"),
        ({"format": "s3dis", "root": str(demo_root), "classes": []}, "unknown config key ingest.classes"),
        ({"format": "s3dis", "root": str(demo_root), "class_names": ["wall", "wall"]}, "duplicate names"),
        ({"format": "s3dis", "root": str(demo_root), "class_names": ["wall", "floor"]}, "unknown class 'beam'"),
    ]:
        status, points, gt = _ingest(tmp_path, "Area_1_room_0", config)
        assert status == 2 and _no_outputs(points, gt)
        assert message in capsys.readouterr().err


def test_config_defaults():
    config = IngestConfig(root="x")
    assert config.format == "s3dis" and config.classes() == S3DIS_CLASSES and config.label_property == "label"
    assert IngestConfig(format="scannet", root="x").classes() == SCANNET20_CLASSES
    assert IngestConfig(root="x", class_names=["a", "b"]).classes() == ["a", "b"]

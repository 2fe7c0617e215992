"""Partition: pieces along the longest axis, halves at the median of the shortest, roles/elevations, CLI."""

import numpy as np
import pytest

from pointgs_stages import partition
from pointgs_stages.errors import ConfigError
from pointgs_stages.io import read_h5, write_h5
from pointgs_stages.partition import PartitionConfig, number_of_pieces, partition_points


def box_room(size, count=20000, seed=0, up_axis=2):
    """Points on the six faces of a closed box room (area-proportional), the height along ``up_axis``."""
    rng = np.random.default_rng(seed)
    size = np.asarray(size, dtype=float)
    faces = []
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        area = size[others[0]] * size[others[1]]
        for side in (0.0, size[axis]):
            faces.append((axis, side, area))
    areas = np.array([f[2] for f in faces])
    which = rng.choice(len(faces), size=count, p=areas / areas.sum())
    xyz = rng.uniform(0, 1, (count, 3)) * size
    for number, (axis, side, _) in enumerate(faces):
        xyz[which == number, axis] = side
    if up_axis != 2:  # rotate the axes so the height lies along up_axis
        xyz = np.roll(xyz, up_axis - 2, axis=1)
    return xyz.astype(np.float32)


def test_number_of_pieces():
    config = PartitionConfig()
    assert [number_of_pieces(length, config) for length in (5.0, 7.0, 9.0, 12.0, 14.0, 20.0, 30.0)] == [
        1, 1, 2, 2, 2, 3, 5,
    ]  # fmt: skip
    # 7 < L < 8: two pieces would be under min_piece_m, so the room stays whole (documented)
    assert number_of_pieces(7.5, config) == 1
    assert number_of_pieces(12.0, PartitionConfig(mode="halves")) == 1


def test_five_metre_room_gives_two_halves():
    xyz = box_room((5.0, 4.0, 3.0))
    part_of_point, parts = partition_points(xyz, PartitionConfig())
    assert [p["name"] for p in parts] == ["p0", "p1"]
    assert [p["role"] for p in parts] == ["lower", "upper"]
    lower, upper = parts
    assert (lower["elevation_start_deg"], lower["elevation_end_deg"]) == (0.0, 45.0)  # viewed from above
    assert (upper["elevation_start_deg"], upper["elevation_end_deg"]) == (0.0, -45.0)  # viewed from below
    assert lower["split_axis"] == upper["split_axis"] == 2
    assert part_of_point.dtype == np.int16 and set(np.unique(part_of_point)) == {0, 1}
    assert lower["num_points"] + upper["num_points"] == len(xyz)
    median = np.median(xyz[:, 2])
    assert (xyz[part_of_point == 0, 2] <= median).all() and (xyz[part_of_point == 1, 2] > median).all()
    assert lower["bounds_max"][2] <= upper["bounds_min"][2]
    np.testing.assert_allclose(lower["interior_point"], [2.5, 2.0, 1.5], atol=0.02)


def test_twelve_metre_room_gives_pieces_of_four_to_seven_metres_times_two():
    xyz = box_room((12.0, 4.0, 3.0), count=40000)
    part_of_point, parts = partition_points(xyz, PartitionConfig())
    assert len(parts) == 4
    assert [p["role"] for p in parts] == ["lower", "upper", "lower", "upper"]
    assert [p["piece"] for p in parts] == [0, 0, 1, 1]
    for piece in (0, 1):
        members = np.isin(part_of_point, [2 * piece, 2 * piece + 1])
        length = np.ptp(xyz[members, 0])
        assert 4.0 <= length <= 7.0
    assert np.bincount(part_of_point).tolist() == [p["num_points"] for p in parts]
    # the cut lies across the long axis: pieces do not overlap along x
    assert parts[0]["bounds_max"][0] <= parts[2]["bounds_min"][0]


def test_modes_halves_and_none():
    xyz = box_room((12.0, 4.0, 3.0), count=20000)
    _, halves = partition_points(xyz, PartitionConfig(mode="halves"))
    assert [p["role"] for p in halves] == ["lower", "upper"]
    part_of_point, whole = partition_points(xyz, PartitionConfig(mode="none"))
    assert len(whole) == 1 and whole[0]["role"] == "whole" and (part_of_point == 0).all()
    assert whole[0]["elevation_start_deg"] is None and whole[0]["split_axis"] is None


def test_height_along_another_axis():
    xyz = box_room((5.0, 4.0, 3.0), up_axis=0)
    _, parts = partition_points(xyz, PartitionConfig())
    assert [p["split_axis"] for p in parts] == [0, 0]


def test_bad_config():
    xyz = box_room((5.0, 4.0, 3.0), count=100)
    with pytest.raises(ConfigError, match="partition.min_piece_m"):
        partition_points(xyz, PartitionConfig(min_piece_m=8.0))
    with pytest.raises(ConfigError, match="partition.mode"):
        partition_points(xyz, PartitionConfig(mode="quarters"))


def _write_points(path, xyz):
    rgb = np.full((len(xyz), 3), 128, dtype=np.uint8)
    write_h5(path, "ingest", {"xyz": np.asarray(xyz, np.float32), "rgb": rgb}, attrs={"dataset": "t", "scene": "s"})


def test_cli_end_to_end(tmp_path):
    points, parts = tmp_path / "points.h5", tmp_path / "out" / "parts.h5"
    _write_points(points, box_room((12.0, 4.0, 3.0), count=5000))
    assert partition.main(["--points", str(points), "--parts", str(parts), "--config", '{"mode": "auto"}']) == 0
    data, attrs = read_h5(parts, "partition")
    assert data["part_of_point"].shape == (5000,) and data["part_of_point"].dtype == np.int16
    assert [p["name"] for p in attrs["parts"]] == ["p0", "p1", "p2", "p3"]
    assert sum(p["num_points"] for p in attrs["parts"]) == 5000
    assert set(attrs["parts"][0]) >= {"name", "role", "elevation_start_deg", "elevation_end_deg", "bounds_min",
                                      "bounds_max", "num_points"}  # fmt: skip


def test_cli_bad_input(tmp_path, capsys):
    parts = tmp_path / "parts.h5"
    empty = tmp_path / "empty.h5"
    _write_points(empty, np.zeros((0, 3)))
    assert partition.main(["--points", str(empty), "--parts", str(parts)]) == 2
    assert "empty" in capsys.readouterr().err and not parts.exists()
    nan = tmp_path / "nan.h5"
    xyz = box_room((5.0, 4.0, 3.0), count=100)
    xyz[7] = np.nan
    _write_points(nan, xyz)
    assert partition.main(["--points", str(nan), "--parts", str(parts)]) == 2
    err = capsys.readouterr().err
    assert "NaN" in err and str(nan) in err and not parts.exists()
    good = tmp_path / "good.h5"
    _write_points(good, box_room((5.0, 4.0, 3.0), count=100))
    assert partition.main(["--points", str(good), "--parts", str(parts), "--config", '{"max_piece": 3}']) == 2
    assert "partition.max_piece" in capsys.readouterr().err and not parts.exists()
    assert not list(tmp_path.glob("*.tmp"))


def test_module_run_as_a_process_exits_with_the_stage_status(tmp_path):
    """``python -m`` ends through ``cli.exit_process`` (no interpreter teardown): the status, the whole log and the
    output are still there, and a user error still exits 2 with its one line on stderr."""
    import subprocess
    import sys

    points, parts, log = tmp_path / "points.h5", tmp_path / "parts.h5", tmp_path / "partition.log"
    _write_points(points, box_room((12.0, 4.0, 3.0), count=5000))
    command = [sys.executable, "-m", "pointgs_stages.partition", "--points", str(points), "--parts", str(parts),
               "--log", str(log)]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "stage partition done" in log.read_text().splitlines()[-1]
    from pointgs_stages.cli import logged_usage

    cpu, peak = logged_usage(log)  # the done line reads back (bench/dag.py sums and takes the most of these)
    assert cpu > 0 and peak > 10
    assert logged_usage(tmp_path / "no.log") is None
    assert read_h5(parts, "partition")[0]["part_of_point"].shape == (5000,)
    missing = subprocess.run([*command[:4], str(tmp_path / "absent.h5"), *command[5:]], capture_output=True, text=True)
    assert missing.returncode == 2
    assert "absent.h5" in missing.stderr and "stage partition failed" in log.read_text()

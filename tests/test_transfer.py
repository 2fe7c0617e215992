"""Tests of stage transfer: 1-NN, consistency filter, part merging, moving and writing labelled Gaussians."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pointgs_stages import align, transfer
from pointgs_stages.errors import InputError
from pointgs_stages.io import GaussianCloud, read_gaussians_ply, read_h5, read_ply, write_gaussians_ply, write_h5
from helpers import make_room, write_labels, write_scene

SHARED = Path(__file__).resolve().parents[2] / "shared"


@pytest.fixture
def external_ply():
    path = SHARED / "data" / "external_3dgs" / "point_cloud.ply"
    if not path.is_file():
        pytest.skip(f"{path} absent")
    return path


def random_cloud(xyz: np.ndarray, rng, degree: int = 1) -> GaussianCloud:
    n = len(xyz)
    k = (degree + 1) ** 2 - 1
    return GaussianCloud(
        means=np.asarray(xyz, np.float32), sh_dc=rng.normal(size=(n, 3)).astype(np.float32),
        sh_rest=rng.normal(size=(n, k, 3)).astype(np.float32), opacity_logits=rng.normal(size=n).astype(np.float32),
        log_scales=rng.normal(-3, 0.5, (n, 3)).astype(np.float32), quats=rng.normal(size=(n, 4)).astype(np.float32),
    )  # fmt: skip


def write_aligned(path: Path, xyz_aligned, kept, transform, part) -> Path:
    """An align stage's aligned.h5 (no labels: transfer reads them from the cluster stage's gaussian_labels.h5)."""
    return write_h5(path, "align", {"xyz": np.asarray(xyz_aligned, np.float32), "kept": np.asarray(kept, bool)},
                    attrs={"transform": np.asarray(transform).tolist(), "scale": 1.0, "part": part})  # fmt: skip


def test_nearest_labels_match_brute_force():
    rng = np.random.default_rng(0)
    sources, queries = rng.normal(size=(700, 3)), rng.normal(size=(900, 3))
    labels = rng.integers(0, 9, 700)
    np.testing.assert_array_equal(transfer.nearest_labels(sources, labels, queries, threads=2),
                                  transfer.nearest_labels_reference(sources, labels, queries))  # fmt: skip


def test_filter_drops_isolated_mislabelled_gaussian_and_small_islands():
    rng = np.random.default_rng(1)
    grid = np.stack(np.meshgrid(np.arange(40), np.arange(40), indexing="ij"), -1).reshape(-1, 2) * 0.05
    xyz = np.c_[grid, np.zeros(len(grid))] + rng.normal(0, 0.002, (len(grid), 3))
    labels = (xyz[:, 0] > 1.0).astype(np.int64)  # two halves
    centre = np.argmin(np.linalg.norm(xyz[:, :2] - [0.5, 1.0], axis=1))
    labels[centre] = 1  # one mislabelled Gaussian in the middle of segment 0
    island = np.linalg.norm(xyz[:, :2] - [1.5, 0.3], axis=1) < 0.09  # a small island of label 2 in segment 1
    labels[island] = 2
    keep = transfer.consistency_filter(xyz, labels, transfer.TransferConfig())
    assert not keep[centre] and not keep[island].any()
    far_from_boundary = (np.abs(xyz[:, 0] - 1.0) > 0.2) & ~island
    far_from_boundary &= np.linalg.norm(xyz[:, :2] - [0.5, 1.0], axis=1) > 0.2
    far_from_boundary &= np.linalg.norm(xyz[:, :2] - [1.5, 0.3], axis=1) > 0.3
    assert keep[far_from_boundary].all()
    assert transfer.consistency_filter(xyz, labels, transfer.TransferConfig(min_component_size=1,
                                                                            filter_min_agreement=0.0)).all()


def test_sh_rotation_keeps_view_dependent_colour():
    rng = np.random.default_rng(2)
    rotation = Rotation.random(random_state=3).as_matrix()
    coeffs = rng.normal(size=(15, 3))
    directions = rng.normal(size=(50, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    rotated = transfer.sh_rotation(rotation, 3) @ coeffs
    before = transfer._sh_basis(directions, 3) @ coeffs
    after = transfer._sh_basis(directions @ rotation.T, 3) @ rotated
    np.testing.assert_allclose(after, before, atol=1e-10)


def _covariance(cloud: GaussianCloud) -> np.ndarray:
    q = cloud.quats.astype(np.float64)
    r = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    s = np.exp(cloud.log_scales.astype(np.float64))
    return np.einsum("nij,nj,nkj->nik", r, s**2, r)


def test_transform_gaussians_moves_means_scales_rotations():
    rng = np.random.default_rng(4)
    cloud = random_cloud(rng.normal(size=(200, 3)), rng, degree=2)
    rotation = Rotation.random(random_state=5).as_matrix()
    matrix = align.similarity(2.5, rotation, np.array([1.0, -2.0, 3.0]))
    moved = transfer.transform_gaussians(cloud, matrix)
    np.testing.assert_allclose(moved.means, align.apply_transform(matrix, cloud.means), rtol=1e-5, atol=1e-5)
    expected = 2.5**2 * np.einsum("ij,njk,lk->nil", rotation, _covariance(cloud), rotation)
    np.testing.assert_allclose(_covariance(moved), expected, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(moved.quats, axis=1), np.linalg.norm(cloud.quats, axis=1), rtol=1e-5)


def _two_part_scene(tmp_path: Path, rng, n_gaussians=(4000, 4000)):
    """A room split at x = 3 into two parts, each with its own Gaussians in its own frame: per part its
    gaussians.ply, the cluster stage's gaussian_labels.h5 (its xyz the PLY's means) and align's aligned.h5."""
    xyz, labels = make_room(20000, 0)
    part_of_point = (xyz[:, 0] > 3.0).astype(np.int16)
    points, parts = write_scene(tmp_path, xyz, part_of_point, ("p0", "p1"))
    aligned, label_files, plys, truth = [], [], [], {}
    for index in (0, 1):
        members = np.flatnonzero(part_of_point == index)
        pick = rng.choice(members, n_gaussians[index], replace=False)
        centres = xyz[pick].astype(np.float64)
        to_own = align.similarity(0.5 + index, Rotation.random(random_state=index).as_matrix(), np.array([index, 2.0, 0]))
        own = align.apply_transform(to_own, centres)
        kept = np.ones(len(pick), bool)
        kept[:10] = False  # as if denoising had dropped these
        write_gaussians_ply(tmp_path / f"p{index}" / "gaussians.ply", random_cloud(own, rng))
        write_labels(tmp_path / f"p{index}" / "gaussian_labels.h5", own, labels[pick])  # all Gaussians, PLY order
        write_aligned(tmp_path / f"p{index}" / "aligned.h5", centres[kept], kept, np.linalg.inv(to_own), f"p{index}")
        aligned.append(tmp_path / f"p{index}" / "aligned.h5")
        label_files.append(tmp_path / f"p{index}" / "gaussian_labels.h5")
        plys.append(tmp_path / f"p{index}" / "gaussians.ply")
        truth[index] = (centres, labels[pick], kept)
    return xyz, labels, part_of_point, points, parts, aligned, label_files, plys, truth


def _run_transfer(tmp_path, points, parts, aligned, label_files, plys, **config):
    outputs = {"point_labels": tmp_path / "point_labels.h5", "segmented": tmp_path / "segmented.ply",
               "labelled_gaussians": tmp_path / "gaussians_labelled.ply"}  # fmt: skip
    transfer.run(transfer.TransferConfig(**config), 2, points=points, parts=parts, aligned=aligned,
                 labels=label_files, gaussians=plys, **outputs)  # fmt: skip
    return outputs


def test_parts_merge_with_unique_ids_and_labelled_ply(tmp_path):
    rng = np.random.default_rng(6)
    xyz, labels, part_of_point, points, parts, aligned, label_files, plys, truth = _two_part_scene(tmp_path, rng)
    # given in reverse order: pairing is by order, the part by each aligned.h5's attr
    out = _run_transfer(tmp_path, points, parts, aligned[::-1], label_files[::-1], plys[::-1], filter=False,
                        export_segments=True)  # fmt: skip
    data, attrs = read_h5(out["point_labels"], "transfer")
    segments = data["segments"]
    offset = int(truth[0][1].max()) + 1
    assert attrs["parts"]["p1"]["offset"] == offset
    # each part's points took labels of its own part only, ids never collide
    assert segments[part_of_point == 0].max() < offset <= segments[part_of_point == 1].min()
    for index in (0, 1):
        centres, gl, kept = truth[index]
        members = part_of_point == index
        expected = transfer.nearest_labels(centres[kept], gl[kept] + index * offset, xyz[members])
        np.testing.assert_array_equal(segments[members], expected)
    assert attrs["n_segments"] == len(np.unique(segments))
    # segmented.ply: coordinates, label property, colours constant per segment
    ply = read_ply(out["segmented"])
    np.testing.assert_array_equal(ply["label"], segments)
    colours = np.c_[ply["red"], ply["green"], ply["blue"]]
    for segment in np.unique(segments)[:5]:
        assert len(np.unique(colours[segments == segment], axis=0)) == 1
    assert len(np.unique(transfer.segment_colours(np.arange(40)), axis=0)) == 40
    # labelled Gaussians: all parts merged in the points' frame, label property, -1 where dropped
    merged = read_gaussians_ply(out["labelled_gaussians"])
    assert len(merged) == 8000 and merged.labels is not None
    np.testing.assert_allclose(merged.means[:4000], truth[0][0], atol=2e-4)
    np.testing.assert_allclose(merged.means[4000:], truth[1][0], atol=2e-4)
    assert (merged.labels[:10] == -1).all() and (merged.labels[4000:4010] == -1).all()
    np.testing.assert_array_equal(merged.labels[10:4000], truth[0][1][10:])
    np.testing.assert_array_equal(merged.labels[4010:], truth[1][1][10:] + offset)
    exported = sorted((tmp_path / "segments").glob("segment_*.ply"))
    assert len(exported) == len(np.unique(merged.labels[merged.labels >= 0]))
    assert sum(len(read_ply(p)) for p in exported) == int((merged.labels >= 0).sum())


def test_part_without_labels_falls_back_to_all_parts(tmp_path):
    rng = np.random.default_rng(7)
    xyz, labels, part_of_point, points, parts, aligned, label_files, plys, truth = _two_part_scene(tmp_path, rng)
    data, _ = read_h5(label_files[1], "cluster")
    write_labels(label_files[1], data["xyz"], np.full(len(data["labels"]), -1))  # p1's clustering labelled nothing
    out = _run_transfer(tmp_path, points, parts, aligned, label_files, plys)
    segments = read_h5(out["point_labels"], "transfer")[0]["segments"]
    assert (segments >= 0).all()
    assert set(np.unique(segments[part_of_point == 1])) <= set(np.unique(truth[0][1]))


def test_filter_in_the_stage_and_bad_pairing(tmp_path):
    rng = np.random.default_rng(8)
    xyz, labels, part_of_point, points, parts, aligned, label_files, plys, truth = _two_part_scene(tmp_path, rng)
    out = _run_transfer(tmp_path, points, parts, aligned, label_files, plys)  # filter on by default
    _, attrs = read_h5(out["point_labels"], "transfer")
    assert attrs["parts"]["p0"]["after_filter"] < attrs["parts"]["p0"]["labelled"]
    out["point_labels"].unlink()
    with pytest.raises(InputError, match="same order"):
        _run_transfer(tmp_path, points, parts, aligned, label_files, plys[::-1][:1] + plys[1:])
    # labels and Gaussians both of p1 beside p0's aligned.h5: the aligned centres do not match the Gaussians
    with pytest.raises(InputError, match=re.escape(f"{plys[1]} does not match {aligned[0]}")):
        _run_transfer(tmp_path, points, parts, aligned, label_files[::-1][:1] + label_files[1:],
                      plys[::-1][:1] + plys[1:])  # fmt: skip
    with pytest.raises(InputError, match="--gaussians"):
        _run_transfer(tmp_path, points, parts, aligned, label_files, plys[:1])
    assert not out["point_labels"].exists()
    # the CLI: a bad pairing is one line and exit status 2
    argv = ["--points", str(points), "--parts", str(parts), "--aligned", str(aligned[0]), "--aligned", str(aligned[1]),
            "--labels", str(label_files[0]), "--labels", str(label_files[1]), "--gaussians", str(plys[0]),
            "--point-labels", str(tmp_path / "x.h5"), "--segmented", str(tmp_path / "x.ply"), "--labelled-gaussians",
            str(tmp_path / "xg.ply"), "--config", json.dumps({"filter": False})]  # fmt: skip
    assert transfer.main(argv) == 2
    assert not (tmp_path / "x.h5").exists()
    assert transfer.main(argv[:14] + ["--gaussians", str(plys[1])] + argv[14:]) == 0
    assert (tmp_path / "x.h5").exists()


def test_labels_of_another_part_are_refused(tmp_path):
    """The --labels files pair with --aligned by order: a labels file of another part (here: the order swapped,
    the parts of 4000 and 3000 Gaussians) is refused, naming it, before anything is written."""
    rng = np.random.default_rng(9)
    xyz, labels, part_of_point, points, parts, aligned, label_files, plys, truth = _two_part_scene(tmp_path, rng,
                                                                                                   (4000, 3000))
    with pytest.raises(InputError, match="--labels and --aligned files in the same order") as error:
        _run_transfer(tmp_path, points, parts, aligned, label_files[::-1], plys)
    assert str(label_files[1]) in str(error.value) and str(aligned[0]) in str(error.value)
    assert "4000" in str(error.value) and "3000" in str(error.value)
    # one part's labels twice
    with pytest.raises(InputError, match="--labels and --aligned files in the same order") as error:
        _run_transfer(tmp_path, points, parts, aligned, [label_files[0], label_files[0]], plys)
    assert str(label_files[0]) in str(error.value) and str(aligned[1]) in str(error.value)
    assert not (tmp_path / "point_labels.h5").exists()
    # in the right order (all three lists reversed alike) it runs
    out = _run_transfer(tmp_path, points, parts, aligned[::-1], label_files[::-1], plys[::-1], filter=False)
    data, attrs = read_h5(out["point_labels"], "transfer")
    assert attrs["parts"]["p0"]["gaussians"] == 4000 and attrs["parts"]["p1"]["gaussians"] == 3000
    assert (data["segments"] >= 0).all()


def test_labels_of_other_gaussians_with_the_same_count_are_refused(tmp_path):
    """A labels file of as many Gaussians as the part has, but written for other Gaussians (its xyz are not the
    PLY's means: another part, or a stale fit), is refused, naming it."""
    rng = np.random.default_rng(10)
    xyz, labels, part_of_point, points, parts, aligned, label_files, plys, truth = _two_part_scene(tmp_path, rng)
    with pytest.raises(InputError, match="--labels and --gaussians files in the same order") as error:
        _run_transfer(tmp_path, points, parts, aligned, label_files[::-1], plys)
    assert str(label_files[1]) in str(error.value) and str(plys[0]) in str(error.value)
    assert not (tmp_path / "point_labels.h5").exists()


@pytest.mark.parametrize("counts", [(2, 1, 2), (2, 2, 1), (1, 2, 2), (2, 3, 2)])
def test_list_length_mismatch(tmp_path, counts):
    """--aligned, --labels and --gaussians: one each per part; lists of different lengths are refused."""
    rng = np.random.default_rng(11)
    xyz, labels, part_of_point, points, parts, aligned, label_files, plys, truth = _two_part_scene(tmp_path, rng)
    lists = [(paths * 2)[:n] for n, paths in zip(counts, (aligned, label_files, plys))]
    expected = f"{counts[0]} --aligned, {counts[1]} --labels and {counts[2]} --gaussians files"
    with pytest.raises(InputError, match=re.escape(expected)):
        _run_transfer(tmp_path, points, parts, *lists)
    assert not (tmp_path / "point_labels.h5").exists()
    # the CLI: exit status 2, nothing written
    argv = ["--points", str(points), "--parts", str(parts)]
    for flag, paths in zip(("--aligned", "--labels", "--gaussians"), lists):
        argv += [item for path in paths for item in (flag, str(path))]
    argv += ["--point-labels", str(tmp_path / "x.h5"), "--segmented", str(tmp_path / "x.ply"), "--labelled-gaussians",
             str(tmp_path / "xg.ply")]  # fmt: skip
    assert transfer.main(argv) == 2
    assert not (tmp_path / "x.h5").exists()


@pytest.mark.shared
def test_external_3dgs_ply_labelled_round_trip(tmp_path, external_ply):
    cloud = read_gaussians_ply(external_ply)
    matrix = align.similarity(0.01, align.cube_rotations()[7][1], np.array([1.0, 2.0, 0.5]))
    moved = transfer.transform_gaussians(cloud, matrix)
    moved.labels = np.arange(len(moved), dtype=np.int32) % 13
    path = write_gaussians_ply(tmp_path / "labelled.ply", moved)
    back = read_gaussians_ply(path)
    np.testing.assert_array_equal(back.labels, moved.labels)
    np.testing.assert_array_equal(back.sh_rest, moved.sh_rest)
    np.testing.assert_allclose(back.means, align.apply_transform(matrix, cloud.means), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(back.log_scales, cloud.log_scales + np.log(0.01), atol=1e-5)
    # the same 62 INRIA properties a 3D-GS viewer expects, plus label
    names = read_ply(path).dtype.names
    assert names[:62] == read_ply(external_ply).dtype.names and names[62:] == ("label",)


@pytest.mark.shared
@pytest.mark.slow
def test_external_3dgs_centres_align_onto_moved_copy(external_ply):
    """Real trained Gaussians (not a room): align their centres onto a moved, subsampled copy of themselves."""
    centres = read_gaussians_ply(external_ply).means.astype(np.float64)
    rng = np.random.default_rng(0)
    truth = align.similarity(0.02, align._axis_angle([1, 1, 0], 0.1) @ align.cube_rotations()[14][1], np.array([3.0, -1, 2]))
    target = align.apply_transform(truth, centres[rng.choice(len(centres), len(centres) // 2, replace=False)])
    config = align.AlignConfig()
    clean = align.denoise(centres, config)
    result = align.register(centres[clean.kept], target, config)
    moved = align.apply_transform(result.transform, centres)
    expected = align.apply_transform(truth, centres)
    error = np.linalg.norm(moved - expected, axis=1)
    assert np.median(error) < 0.01 * result.diameter_target

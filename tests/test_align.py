"""Tests of stage align: KDE denoising, diameters, cube rotations, ICP over 24 orientations, errors, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from scipy.spatial import cKDTree

from pointgs_stages import align
from pointgs_stages.errors import InputError
from pointgs_stages.io import GaussianCloud, read_h5, write_gaussians_ply, write_points_ply

from helpers import make_gaussians, make_room, random_similarity, write_scene


def gaussian_cloud(centres) -> GaussianCloud:
    """Plain Gaussians (grey, isotropic, unrotated) at ``centres``: align reads only their means."""
    n = len(centres)
    return GaussianCloud(
        means=np.asarray(centres, np.float32), sh_dc=np.zeros((n, 3), np.float32),
        sh_rest=np.zeros((n, 0, 3), np.float32), opacity_logits=np.zeros(n, np.float32),
        log_scales=np.full((n, 3), -4.0, np.float32), quats=np.tile(np.float32([1, 0, 0, 0]), (n, 1)),
    )  # fmt: skip


def write_gaussians(path: Path, centres) -> Path:
    """A part's gaussians.ply with its centres at ``centres`` (stored as float32, as a fit writes them)."""
    return write_gaussians_ply(path, gaussian_cloud(centres))


def run_align(tmp_path: Path, xyz, centres, config=None, part="p0"):
    points, parts = write_scene(tmp_path, xyz)
    gaussians = write_gaussians(tmp_path / part / "gaussians.ply", centres)
    out_json, out_h5 = tmp_path / part / "alignment.json", tmp_path / part / "aligned.h5"
    align.run(config or align.AlignConfig(), 2, gaussians=gaussians, points=points, parts=parts, part=part,
              alignment=out_json, aligned=out_h5)  # fmt: skip
    data, attrs = read_h5(out_h5, "align")
    # aligned.h5 holds the aligned kept centres and the kept mask; the labels are transfer's to read from cluster
    assert set(data) == {"xyz", "kept"} and len(data["kept"]) == len(centres)
    assert len(data["xyz"]) == int(data["kept"].sum())
    return data, attrs, json.loads(out_json.read_text())


# ---------------------------------------------------------------------------------------------------------------


def test_kde_matches_brute_force():
    rng = np.random.default_rng(3)
    xyz = np.concatenate([rng.normal(0, 1, (600, 3)), rng.uniform(-4, 4, (100, 3))])
    h = 0.4
    fast = align.kernel_density(xyz, h, chunk=97)  # several chunks, sizes not dividing N
    np.testing.assert_allclose(fast, align.kernel_density_reference(xyz, h, cutoff=3.0), rtol=1e-10, atol=1e-12)
    # the 3h cutoff loses at most P(chi_3 > 3) = 2.9 % of a uniform density's kernel mass
    full = align.kernel_density_reference(xyz, h, cutoff=None)
    assert np.all(fast <= full + 1e-12)
    assert np.all(full - fast <= 0.035 * full.max())


def test_farthest_point_sampling_matches_reference_and_diameter_is_exact():
    rng = np.random.default_rng(1)
    xyz = rng.normal(size=(3000, 3)) * [3.0, 1.0, 0.5]
    np.testing.assert_array_equal(align.farthest_point_sample(xyz, 64, 7), align.farthest_point_sample_reference(xyz, 64, 7))
    # hull-restricted farthest-point sample vs the exact all-pairs diameter
    assert align.sample_diameter(xyz, 1024) == pytest.approx(align.exact_diameter(xyz), rel=1e-12)
    # a flat cloud (qhull refuses it) falls back to sampling every point
    flat = np.c_[rng.random((500, 2)), np.zeros(500)]
    assert align.sample_diameter(flat, 1024) == pytest.approx(align.exact_diameter(flat), rel=1e-12)


def test_cube_rotations_are_the_24_proper_ones():
    rotations = align.cube_rotations()
    assert len(rotations) == 24 and rotations[0][0] == "+z_spin0"
    np.testing.assert_array_equal(rotations[0][1], np.eye(3))
    keys = set()
    for _, r in rotations:
        assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
        assert set(np.abs(r).ravel()) == {0.0, 1.0}
        keys.add(r.astype(int).tobytes())
    assert len(keys) == 24


def test_denoise_removes_floaters_and_keeps_edges():
    rng = np.random.default_rng(0)
    xyz, _ = make_room(40000, 0)
    centres = xyz[rng.choice(len(xyz), 15000, replace=False)].astype(np.float64)
    # floaters inside the room, at least 30 cm from any surface
    candidates = rng.uniform(np.min(xyz, 0), np.max(xyz, 0), (20000, 3))
    far, _ = cKDTree(xyz).query(candidates)
    floaters = candidates[far > 0.3][:750]
    cloud = np.concatenate([centres, floaters])
    lone = np.array([[np.max(xyz[:, 0]) + 1.0, 2.0, 1.5]])  # a far floater outside the room
    cloud = np.concatenate([cloud, lone])
    clean = align.denoise(cloud, align.AlignConfig())
    assert not clean.kept[-1]
    # a few floaters that happen to cluster keep some density; nearly all go
    assert clean.kept[len(centres) : -1].mean() < 0.08
    assert clean.kept[: len(centres)].mean() > 0.998
    # wall edges and corners: Gaussians within 3 cm of two of the room's bounding planes
    low, high = np.min(xyz, 0), np.max(xyz, 0)
    near = (np.abs(centres - low) < 0.03) | (np.abs(centres - high) < 0.03)
    edges = near.sum(axis=1) >= 2
    assert edges.sum() > 50
    assert clean.kept[: len(centres)][edges].all()


@pytest.mark.slow
def test_identity_stays_exact(tmp_path):
    rng = np.random.default_rng(0)
    xyz, labels = make_room(40000, 0)
    centres, gl, _ = make_gaussians(xyz, labels, rng, 12000)
    data, attrs, report = run_align(tmp_path, xyz, centres)
    assert report["winner"] == "identity"
    np.testing.assert_array_equal(np.asarray(attrs["transform"]), np.eye(4))
    np.testing.assert_array_equal(data["xyz"], centres[data["kept"]].astype(np.float32))
    assert "labels" not in data and data["kept"].dtype == bool
    assert len(report["candidates"]) == 26 and report["denoise"]["n_kept"] == int(data["kept"].sum())


def test_disabled_is_identity_keeping_everything(tmp_path):
    xyz, labels = make_room(5000, 0)
    centres = xyz[::3] * 2.0
    data, attrs, report = run_align(tmp_path, xyz, centres, align.AlignConfig(enabled=False))
    assert data["kept"].all() and report["winner"] == "disabled"
    np.testing.assert_array_equal(data["xyz"], centres)
    assert "labels" not in data
    with h5py.File(tmp_path / "p0" / "aligned.h5", "r") as fh:
        assert set(fh) == {"xyz", "kept"} and fh.attrs["schema_version"] == 2


def _similarity_error(found: np.ndarray, truth_inverse: np.ndarray) -> float:
    return float(np.abs(found @ truth_inverse - np.eye(4))[:3].max())


@pytest.mark.slow
@pytest.mark.parametrize("seed, n_points, n_gaussians", [(1, 40000, 12000), (2, 40000, 12000), (3, 40000, 12000),
                                                         (4, 200000, 60000)])  # fmt: skip
def test_recovers_random_similarity_and_labels(tmp_path, seed, n_points, n_gaussians):
    """1-NN from sparse Gaussians mislabels a band along every label boundary whatever the alignment (about 2 %
    of this room's points at 12k Gaussians): the alignment is judged against the labels that the untransformed,
    perfectly aligned Gaussians give (>= 99 % equal), the denser case also against the ground truth (>= 99 %)."""
    from pointgs_stages import transfer

    rng = np.random.default_rng(seed)
    xyz, labels = make_room(n_points, seed)
    centres, gl, _ = make_gaussians(xyz, labels, rng, n_gaussians)
    truth = random_similarity(rng)  # points frame -> the Gaussians' own frame
    data, attrs, report = run_align(tmp_path, xyz, align.apply_transform(truth, centres))
    found = np.asarray(attrs["transform"])
    assert _similarity_error(found, truth) < 0.01, report["winner"]
    kept = data["kept"]
    assert kept.sum() < len(kept)  # floaters went
    predicted = transfer.nearest_labels(data["xyz"], gl[kept], xyz)  # the labels stay in gaussian_labels.h5's order
    perfect = transfer.nearest_labels(centres[kept], gl[kept], xyz)
    assert (predicted == perfect).mean() >= 0.99
    assert (predicted == labels).mean() >= (0.99 if n_gaussians >= 60000 else 0.97)


@pytest.mark.slow
def test_external_frame_end_to_end_cli(tmp_path):
    """Through the CLI, with a 90-degree turn, scale 3 and a far translation."""
    rng = np.random.default_rng(9)
    xyz, labels = make_room(30000, 5)
    centres, _, _ = make_gaussians(xyz, labels, rng, 9000)
    truth = align.similarity(3.0, align.cube_rotations()[9][1], np.array([40.0, -25.0, 7.0]))
    points, parts = write_scene(tmp_path, xyz)
    gaussians = write_gaussians(tmp_path / "p0" / "gaussians.ply", align.apply_transform(truth, centres))
    argv = ["--gaussians", str(gaussians), "--points", str(points), "--parts", str(parts), "--part", "p0",
            "--alignment", str(tmp_path / "a.json"), "--aligned", str(tmp_path / "a.h5"), "--config",
            json.dumps({"seed": 3})]  # fmt: skip
    assert align.main(argv) == 0
    data, attrs = read_h5(tmp_path / "a.h5", "align")
    assert set(data) == {"xyz", "kept"} and len(data["kept"]) == len(centres)
    assert _similarity_error(np.asarray(attrs["transform"]), truth) < 0.01
    report = json.loads((tmp_path / "a.json").read_text())
    assert set(report["timings_s"]) >= {"kde", "diameters", "icp", "total"}
    assert report["scale"] == pytest.approx(1 / 3.0, rel=0.01)


# ---------------------------------------------------------------------------------------------------------------
# Bad input


def test_empty_after_denoising_names_the_key(tmp_path):
    xyz, labels = make_room(4000, 0)
    with pytest.raises(InputError, match="align.density_threshold"):
        run_align(tmp_path, xyz, xyz[::2], align.AlignConfig(density_threshold=1e9))


def test_degenerate_diameter(tmp_path):
    xyz, labels = make_room(4000, 0)
    same = np.repeat(xyz[:1], 500, axis=0)
    with pytest.raises(InputError, match="degenerate"):
        run_align(tmp_path, same, xyz[::4])
    with pytest.raises(InputError, match="degenerate"):
        align.sample_diameter(same, 1024)


def test_nan_centres(tmp_path):
    xyz, _ = make_room(4000, 0)
    centres = xyz[::4].copy()
    centres[5, 1] = np.nan
    with pytest.raises(InputError, match="NaN") as error:
        run_align(tmp_path, xyz, centres)
    assert str(tmp_path / "p0" / "gaussians.ply") in str(error.value)
    assert not (tmp_path / "p0" / "aligned.h5").exists()


def test_zero_gaussians(tmp_path):
    xyz, _ = make_room(4000, 0)
    with pytest.raises(InputError, match="zero Gaussians") as error:
        run_align(tmp_path, xyz, np.zeros((0, 3), np.float32))
    assert str(tmp_path / "p0" / "gaussians.ply") in str(error.value)
    assert not (tmp_path / "p0" / "aligned.h5").exists()


def test_not_a_gaussians_ply(tmp_path):
    """A PLY of plain points (no 3D-GS properties) is refused, naming it."""
    xyz, _ = make_room(4000, 0)
    points, parts = write_scene(tmp_path, xyz)
    ply = write_points_ply(tmp_path / "points.ply", xyz[::4], np.full((1000, 3), 128, np.uint8))
    with pytest.raises(InputError, match="not a 3D Gaussian Splatting PLY") as error:
        align.run(align.AlignConfig(), 1, gaussians=ply, points=points, parts=parts, part="p0",
                  alignment=tmp_path / "a.json", aligned=tmp_path / "a.h5")  # fmt: skip
    assert str(ply) in str(error.value)


def test_unknown_part_and_cli_exit_status(tmp_path, capsys):
    xyz, _ = make_room(4000, 0)
    points, parts = write_scene(tmp_path, xyz)
    gaussians = write_gaussians(tmp_path / "g.ply", xyz[::4])
    argv = ["--gaussians", str(gaussians), "--points", str(points), "--parts", str(parts), "--part", "p7",
            "--alignment", str(tmp_path / "a.json"), "--aligned", str(tmp_path / "a.h5")]  # fmt: skip
    assert align.main(argv) == 2
    assert "no part named 'p7'" in capsys.readouterr().err
    assert not (tmp_path / "a.h5").exists() and not (tmp_path / "a.json").exists()
    assert align.main(argv[:-4] + ["--config", '{"kde_bandwidth": -1}'] + argv[-4:]) == 2

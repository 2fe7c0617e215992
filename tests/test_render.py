"""Tests of the render stage: shapes, the depth of a known plane, the multi-view consistency check, cameras placed
around external Gaussians, bad inputs."""

from pathlib import Path

import numpy as np
import pytest

from pointgs_stages import render
from pointgs_stages.errors import ConfigError, InputError
from pointgs_stages.io import GaussianCloud, read_h5, write_gaussians_ply, write_h5, write_ply
from pointgs_stages.io.ply import read_ply
from pointgs_stages.render import RenderConfig

SHARED = Path(__file__).resolve().parents[2] / "shared"
EXTERNAL_PLY = SHARED / "data" / "external_3dgs" / "point_cloud.ply"


@pytest.fixture
def shared_data():
    if not EXTERNAL_PLY.is_file():
        pytest.skip(f"{EXTERNAL_PLY} is absent")
    return EXTERNAL_PLY


def plane_cloud(depth: float = 2.0, n_side: int = 24, half: float = 1.0, sh_degree: int = 0) -> GaussianCloud:
    """Flat, opaque Gaussians tiling the plane z = depth over [-half, half]^2, coloured by x."""
    g = (np.arange(n_side) + 0.5) / n_side * 2 * half - half
    gx, gy = np.meshgrid(g, g)
    n = gx.size
    means = np.stack([gx.ravel(), gy.ravel(), np.full(n, depth)], 1).astype(np.float32)
    spacing = 2 * half / n_side
    log_scales = np.log(np.tile([spacing, spacing, 1e-4], (n, 1))).astype(np.float32)
    rgb = np.stack([(gx.ravel() + half) / (2 * half), np.full(n, 0.5), np.full(n, 0.2)], 1)
    return GaussianCloud(
        means=means, sh_dc=((rgb - 0.5) / 0.28209479177387814).astype(np.float32),
        sh_rest=np.zeros((n, (sh_degree + 1) ** 2 - 1, 3), np.float32), opacity_logits=np.full(n, 6.0, np.float32),
        log_scales=log_scales, quats=np.tile([1.0, 0, 0, 0], (n, 1)).astype(np.float32),
    )  # fmt: skip


def frontal_views(path: Path, n_views: int = 3, size: int = 32, rgb_views: int | None = None) -> Path:
    """views.h5 with cameras at the origin looking down +z (OpenCV), slightly shifted sideways per view."""
    f = size / (2 * np.tan(np.radians(20)))  # 40 degree field of view: the plane at z=2 fills the image
    K = np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1]], np.float32)
    world_to_camera = np.tile(np.eye(4, dtype=np.float32), (n_views, 1, 1))
    world_to_camera[:, 0, 3] = np.linspace(-0.05, 0.05, n_views)
    n_rgb = n_views if rgb_views is None else rgb_views
    write_h5(path, "project", {
        "K": K, "world_to_camera": world_to_camera, "rgb": np.zeros((n_rgb, size, size, 3), np.uint8),
        "depth": np.zeros((n_rgb, size, size), np.float32), "index": np.zeros((n_rgb, size, size), np.int32),
        "point_index": np.arange(4, dtype=np.int32),
    }, attrs={"width": size, "height": size})  # fmt: skip
    return path


def test_render_shapes_and_plane_depth(tmp_path):
    ply = write_gaussians_ply(tmp_path / "g.ply", plane_cloud())
    views = frontal_views(tmp_path / "views.h5")
    out, sheet, kept = tmp_path / "renders.h5", tmp_path / "renders.png", tmp_path / "kept.ply"
    render.run(RenderConfig(backend="cpu", consistency_check=False), gaussians=ply, views=views, renders=out,
               contact_sheet=sheet, rendered_gaussians=kept)  # fmt: skip
    data, attrs = read_h5(out, "render")
    assert data["rgb"].shape == (3, 32, 32, 3) and data["rgb"].dtype == np.uint8
    assert data["depth"].shape == data["alpha"].shape == (3, 32, 32)
    assert data["K"].shape == (3, 3) and data["world_to_camera"].shape == (3, 4, 4)
    assert (attrs["width"], attrs["height"], attrs["n_gaussians"]) == (32, 32, 24 * 24)
    assert attrs["n_pruned_consistency"] == 0 and len(read_ply(kept)) == 24 * 24
    surface = data["alpha"] >= 0.5
    assert surface.mean() > 0.9  # the plane covers the view
    np.testing.assert_allclose(data["depth"][surface], 2.0, rtol=1e-4)
    assert np.all(data["depth"][~surface] == 0)
    # colour follows x: red rises from left to right
    red = data["rgb"][1, 16, :, 0].astype(int)
    assert red[28] > red[16] > red[3]
    assert sheet.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_degree_three_renders_view_dependent_colour(tmp_path):
    cloud = plane_cloud(sh_degree=3)
    cloud.sh_rest[:, 3, 0] = 2.0  # the -x term of degree 1 on red: colour changes with the viewing direction
    ply = write_gaussians_ply(tmp_path / "g.ply", cloud)
    views = frontal_views(tmp_path / "views.h5")
    full = render.run(RenderConfig(backend="cpu"), gaussians=ply, views=views, renders=tmp_path / "a.h5",
                      contact_sheet=tmp_path / "a.png", rendered_gaussians=tmp_path / "a.ply")  # fmt: skip
    base = render.run(RenderConfig(backend="cpu", sh_degree=0), gaussians=ply, views=views,
                      renders=tmp_path / "b.h5", contact_sheet=tmp_path / "b.png",
                      rendered_gaussians=tmp_path / "b.ply")  # fmt: skip
    left, right = full.rgb[1, 16, 3, 0].astype(int), full.rgb[1, 16, 28, 0].astype(int)
    base_left, base_right = base.rgb[1, 16, 3, 0].astype(int), base.rgb[1, 16, 28, 0].astype(int)
    # -SH_C1 * x * c: left of centre (x < 0) brighter, right darker than the base colour
    assert left > base_left + 5 and right < base_right - 5
    assert read_h5(tmp_path / "a.h5", "render")[1]["sh_degree"] == 3


@pytest.mark.shared
@pytest.mark.slow
def test_render_external_3dgs_without_views(shared_data, tmp_path):
    out, sheet, kept = tmp_path / "renders.h5", tmp_path / "renders.png", tmp_path / "kept.ply"
    config = RenderConfig(backend="cpu", trajectory={"num_views": 4, "width": 48, "height": 40})
    code = render.main(["--gaussians", str(shared_data), "--renders", str(out), "--contact-sheet", str(sheet),
                        "--rendered-gaussians", str(kept),
                        "--config", __import__("json").dumps({"backend": "cpu", "trajectory": config.trajectory})])
    assert code == 0
    data, attrs = read_h5(out, "render")
    assert data["rgb"].shape == (4, 40, 48, 3)
    assert attrs["n_gaussians_in"] == 9080 and attrs["sh_degree"] == 3 and attrs["cameras_from"] == "make_trajectory"
    # 4 views and a window of 3: what two consecutive views miss goes; most of the scene stays
    assert attrs["n_gaussians"] + attrs["n_pruned_consistency"] == 9080 and attrs["n_gaussians"] > 0.3 * 9080
    assert len(read_ply(kept)) == attrs["n_gaussians"]
    assert data["alpha"].mean() > 0.2  # the cameras look at the scene
    surface = data["alpha"] >= 0.5
    centres = np.asarray(attrs["trajectory"]["center"])
    radius = attrs["trajectory"]["radius"]
    assert np.all(data["depth"][surface] > 0) and np.median(data["depth"][surface]) < 2 * radius
    assert centres.shape == (3,)


def test_missing_properties_and_nan_are_refused(tmp_path):
    cloud = plane_cloud()
    full = read_ply(write_gaussians_ply(tmp_path / "full.ply", cloud))
    names = [n for n in full.dtype.names if n != "opacity"]
    write_ply(tmp_path / "no_opacity.ply", full[names])
    views = frontal_views(tmp_path / "views.h5")
    args = {"views": views, "renders": tmp_path / "r.h5", "contact_sheet": tmp_path / "r.png",
            "rendered_gaussians": tmp_path / "r.ply"}
    with pytest.raises(InputError, match=r"no_opacity\.ply.*missing vertex properties \['opacity'\]"):
        render.run(RenderConfig(backend="cpu"), gaussians=tmp_path / "no_opacity.ply", **args)
    cloud.log_scales[5, 1] = np.nan
    write_gaussians_ply(tmp_path / "nan.ply", cloud)
    code = render.main(["--gaussians", str(tmp_path / "nan.ply"), "--views", str(views), "--renders",
                        str(args["renders"]), "--contact-sheet", str(args["contact_sheet"]), "--rendered-gaussians",
                        str(args["rendered_gaussians"]), "--config", '{"backend": "cpu"}'])  # fmt: skip
    assert code == 2
    assert not any(args[name].exists() for name in ("renders", "contact_sheet", "rendered_gaussians"))


def test_gaussians_behind_every_camera_are_refused(tmp_path):
    ply = write_gaussians_ply(tmp_path / "g.ply", plane_cloud(depth=-2.0))
    views = frontal_views(tmp_path / "views.h5")
    with pytest.raises(InputError, match=r"g\.ply.*every Gaussian is behind the camera in 3 of 3 views"):
        render.run(RenderConfig(backend="cpu"), gaussians=ply, views=views, renders=tmp_path / "r.h5",
                   contact_sheet=tmp_path / "r.png", rendered_gaussians=tmp_path / "r.ply")  # fmt: skip
    assert not (tmp_path / "r.h5").exists()


def test_mismatched_view_counts_are_refused(tmp_path):
    ply = write_gaussians_ply(tmp_path / "g.ply", plane_cloud())
    views = frontal_views(tmp_path / "views.h5", n_views=9, rgb_views=10)
    with pytest.raises(InputError, match=r"views\.h5: view counts disagree: world_to_camera has 9, rgb 10"):
        render.run(RenderConfig(backend="cpu"), gaussians=ply, views=views, renders=tmp_path / "r.h5",
                   contact_sheet=tmp_path / "r.png", rendered_gaussians=tmp_path / "r.ply")  # fmt: skip


def sideways_views(path: Path, n_views: int = 6, size: int = 32) -> Path:
    """views.h5 with cameras looking down +z, 0.2 apart sideways: at depth 1 a view moves ~9 pixels from the last."""
    frontal_views(path, n_views, size)
    import h5py

    with h5py.File(path, "r+") as fh:
        world_to_camera = fh["world_to_camera"][()]
        world_to_camera[:, 0, 3] = np.linspace(-0.5, 0.5, n_views)
        fh["world_to_camera"][...] = world_to_camera
    return path


def with_extra(cloud: GaussianCloud, means, log_scale: float, opacity_logit: float) -> GaussianCloud:
    """``cloud`` and isotropic grey Gaussians at ``means``."""
    means = np.asarray(means, np.float32)
    n = len(means)
    extra = GaussianCloud(
        means=means, sh_dc=np.zeros((n, 3), np.float32), sh_rest=np.zeros((n, 0, 3), np.float32),
        opacity_logits=np.full(n, opacity_logit, np.float32), log_scales=np.full((n, 3), log_scale, np.float32),
        quats=np.tile([1.0, 0, 0, 0], (n, 1)).astype(np.float32),
    )  # fmt: skip
    names = ("means", "sh_dc", "sh_rest", "opacity_logits", "log_scales", "quats")
    return GaussianCloud(*(np.concatenate([getattr(cloud, k), getattr(extra, k)]) for k in names))


@pytest.mark.parametrize("min_contrib", [0.0, 1.0])
def test_consistency_check_renders_what_the_kept_gaussians_render(tmp_path, min_contrib):
    """The check deletes the Gaussians seen in fewer than 3 consecutive views and renders the views they showed
    again: every view is bit for bit the render of the kept Gaussians alone."""
    plane = plane_cloud(depth=2.0, n_side=40, half=2.5)
    # behind the opaque plane (never composited: deleted, no view rendered again); in front of it at the right edge
    # of the field of view, where only the last views see it; faint and small in the middle of every view (seen in
    # the check's sense only when min_contrib is 0)
    cloud = with_extra(plane, [[0.0, 0.0, 3.0], [0.85, 0.0, 1.0]], np.log(0.03), 4.0)
    cloud = with_extra(cloud, [[0.0, 0.05, 1.0]], np.log(0.02), -3.0)
    ply = write_gaussians_ply(tmp_path / "g.ply", cloud)
    views = sideways_views(tmp_path / "views.h5")
    config = RenderConfig(backend="cpu", consistency_min_contrib=min_contrib)
    result = render.run(config, gaussians=ply, views=views, renders=tmp_path / "r.h5", contact_sheet=tmp_path / "r.png",
                        rendered_gaussians=tmp_path / "kept.ply")  # fmt: skip
    behind, edge, faint = len(plane), len(plane) + 1, len(plane) + 2
    assert not result.keep[behind] and not result.keep[edge]
    assert result.keep[faint] == (min_contrib == 0.0)
    # the deleted Gaussians that were composited: the plane's beyond the first and last views' edges and the edge
    # one (views 0, 1, 4, 5); the faint one, deleted at min_contrib 1, shows in the middle views too
    assert (0 < result.n_rerendered < 6) if min_contrib == 0.0 else result.n_rerendered == 6
    kept = read_h5(tmp_path / "r.h5", "render")
    assert kept[1]["n_gaussians"] == result.keep.sum() and kept[1]["n_pruned_consistency"] == (~result.keep).sum()
    alone = render.run(RenderConfig(backend="cpu", consistency_check=False), gaussians=tmp_path / "kept.ply",
                       views=views, renders=tmp_path / "a.h5", contact_sheet=tmp_path / "a.png",
                       rendered_gaussians=tmp_path / "a.ply")  # fmt: skip
    for name in ("rgb", "depth", "alpha"):
        np.testing.assert_array_equal(getattr(result, name), getattr(alone, name), err_msg=name)


def test_consistency_check_that_would_delete_everything_is_refused(tmp_path):
    ply = write_gaussians_ply(tmp_path / "g.ply", plane_cloud())
    views = frontal_views(tmp_path / "views.h5")
    with pytest.raises(InputError, match=r"g\.ply: the multi-view consistency check would remove all 576"):
        render.run(RenderConfig(backend="cpu", consistency_min_contrib=1e6), gaussians=ply, views=views,
                   renders=tmp_path / "r.h5", contact_sheet=tmp_path / "r.png", rendered_gaussians=tmp_path / "r.ply")
    assert not (tmp_path / "r.h5").exists()


def test_render_config_errors():
    with pytest.raises(ConfigError, match="render.sh_degree"):
        RenderConfig(sh_degree=5)
    with pytest.raises(ConfigError, match="render.background"):
        RenderConfig(background=[1.0])
    with pytest.raises(ConfigError, match="render.consistency_window"):
        RenderConfig(consistency_window=0)


def test_consistency_rule_window_of_three():
    contrib = np.zeros((10, 5), np.float32)
    contrib[3:5, 0] = 1.0  # two adjacent views: removed
    contrib[5:8, 1] = 1.0  # three adjacent views: kept
    contrib[[0, 2, 4, 6, 8], 2] = 1.0  # five views, never adjacent: removed
    contrib[:, 3] = 1e-4  # every view, but below the threshold of the last assertion
    contrib[7:10, 4] = 2.0  # the last three views: kept (runs end at the sequence end)
    assert render.consistency_keep(contrib > 0, 3).tolist() == [False, True, False, True, True]
    assert render.consistency_keep(contrib > 1e-3, 3).tolist() == [False, True, False, False, True]
    assert render.consistency_keep(contrib > 0, 2).tolist() == [True, True, False, True, True]

"""Tests of the render stage: shapes, the depth of a known plane, cameras placed around external Gaussians, bad
inputs."""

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
    out, sheet = tmp_path / "renders.h5", tmp_path / "renders.png"
    render.run(RenderConfig(backend="cpu"), gaussians=ply, views=views, renders=out, contact_sheet=sheet)
    data, attrs = read_h5(out, "render")
    assert data["rgb"].shape == (3, 32, 32, 3) and data["rgb"].dtype == np.uint8
    assert data["depth"].shape == data["alpha"].shape == (3, 32, 32)
    assert data["contrib"].shape == (3, 24 * 24) and data["contrib"].dtype == np.float32
    assert data["K"].shape == (3, 3) and data["world_to_camera"].shape == (3, 4, 4)
    assert (attrs["width"], attrs["height"], attrs["n_gaussians"]) == (32, 32, 24 * 24)
    surface = data["alpha"] >= 0.5
    assert surface.mean() > 0.9  # the plane covers the view
    np.testing.assert_allclose(data["depth"][surface], 2.0, rtol=1e-4)
    assert np.all(data["depth"][~surface] == 0)
    # every pixel's weights sum to its alpha, so the contributions of a view add up to its total alpha
    np.testing.assert_allclose(data["contrib"].sum(axis=1), data["alpha"].sum(axis=(1, 2)), rtol=1e-3)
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
                      contact_sheet=tmp_path / "a.png")  # fmt: skip
    base = render.run(RenderConfig(backend="cpu", sh_degree=0), gaussians=ply, views=views,
                      renders=tmp_path / "b.h5", contact_sheet=tmp_path / "b.png")  # fmt: skip
    left, right = full.rgb[1, 16, 3, 0].astype(int), full.rgb[1, 16, 28, 0].astype(int)
    base_left, base_right = base.rgb[1, 16, 3, 0].astype(int), base.rgb[1, 16, 28, 0].astype(int)
    # -SH_C1 * x * c: left of centre (x < 0) brighter, right darker than the base colour
    assert left > base_left + 5 and right < base_right - 5
    assert read_h5(tmp_path / "a.h5", "render")[1]["sh_degree"] == 3


@pytest.mark.shared
@pytest.mark.slow
def test_render_external_3dgs_without_views(shared_data, tmp_path):
    out, sheet = tmp_path / "renders.h5", tmp_path / "renders.png"
    config = RenderConfig(backend="cpu", trajectory={"num_views": 4, "width": 48, "height": 40})
    code = render.main(["--gaussians", str(shared_data), "--renders", str(out), "--contact-sheet", str(sheet),
                        "--config", __import__("json").dumps({"backend": "cpu", "trajectory": config.trajectory})])
    assert code == 0
    data, attrs = read_h5(out, "render")
    assert data["rgb"].shape == (4, 40, 48, 3)
    assert data["contrib"].shape == (4, 9080)
    assert attrs["n_gaussians"] == 9080 and attrs["sh_degree"] == 3 and attrs["cameras_from"] == "make_trajectory"
    assert data["alpha"].mean() > 0.2  # the cameras look at the scene
    assert (data["contrib"] > 0).any(axis=0).mean() > 0.3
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
    args = {"views": views, "renders": tmp_path / "r.h5", "contact_sheet": tmp_path / "r.png"}
    with pytest.raises(InputError, match=r"no_opacity\.ply.*missing vertex properties \['opacity'\]"):
        render.run(RenderConfig(backend="cpu"), gaussians=tmp_path / "no_opacity.ply", **args)
    cloud.log_scales[5, 1] = np.nan
    write_gaussians_ply(tmp_path / "nan.ply", cloud)
    code = render.main(["--gaussians", str(tmp_path / "nan.ply"), "--views", str(views), "--renders",
                        str(args["renders"]), "--contact-sheet", str(args["contact_sheet"]), "--config",
                        '{"backend": "cpu"}'])  # fmt: skip
    assert code == 2
    assert not args["renders"].exists() and not args["contact_sheet"].exists()


def test_gaussians_behind_every_camera_are_refused(tmp_path):
    ply = write_gaussians_ply(tmp_path / "g.ply", plane_cloud(depth=-2.0))
    views = frontal_views(tmp_path / "views.h5")
    with pytest.raises(InputError, match=r"g\.ply.*every Gaussian is behind the camera in 3 of 3 views"):
        render.run(RenderConfig(backend="cpu"), gaussians=ply, views=views, renders=tmp_path / "r.h5",
                   contact_sheet=tmp_path / "r.png")  # fmt: skip
    assert not (tmp_path / "r.h5").exists()


def test_mismatched_view_counts_are_refused(tmp_path):
    ply = write_gaussians_ply(tmp_path / "g.ply", plane_cloud())
    views = frontal_views(tmp_path / "views.h5", n_views=9, rgb_views=10)
    with pytest.raises(InputError, match=r"views\.h5: view counts disagree: world_to_camera has 9, rgb 10"):
        render.run(RenderConfig(backend="cpu"), gaussians=ply, views=views, renders=tmp_path / "r.h5",
                   contact_sheet=tmp_path / "r.png")  # fmt: skip


def test_render_config_errors():
    with pytest.raises(ConfigError, match="render.sh_degree"):
        RenderConfig(sh_degree=5)
    with pytest.raises(ConfigError, match="render.background"):
        RenderConfig(background=[1.0])

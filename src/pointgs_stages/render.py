"""Stage render: dense re-renders of every view from fitted (or externally trained) 3D Gaussians, and the
multi-view consistency check.

``python -m pointgs_stages.render --gaussians p0/gaussians_fit.ply [--views p0/views.h5] --renders p0/renders.h5
--contact-sheet p0/renders.png --rendered-gaussians p0/gaussians.ply --config '{...}'``

With ``--views`` the cameras (K, world_to_camera, image size) are those of the project stage, so the dense renders
line up pixel for pixel with the sparse projections they replace downstream. Without it (Gaussians trained
elsewhere, e.g. a user's 3D-GS ``point_cloud.ply`` that comes with no cameras), cameras are placed around the
Gaussian centres with :func:`pointgs_stages.geometry.cameras.make_trajectory` and the project configuration nested here as
``trajectory`` (a dict with the keys of the project stage's config).

Multi-view consistency (paper Sec. 3.3, ``consistency_check``): the pass over the views records which Gaussians take
part in each view, the Gaussians seen in fewer than ``consistency_window`` consecutive views are deleted
(:func:`consistency_keep`, after SuGaR), and the views they took part in are rendered again without them; a view
where none of them was composited renders the same bits without them (the tile lists are sorted stably, so the
other Gaussians keep their order), so those renders stand. The check sits here rather than at the end of the fit
because it needs this very pass: run in the fit it rendered every view a second time, and a variant without the
check (the paper's ablation) shares the fit. ``--rendered-gaussians`` receives
the Gaussians the renders show, the set every later stage reads.

Colour: SH coefficients are evaluated per view (view-dependent colour, as the trainer renders) up to the file's
degree; ``sh_degree: 0`` renders the degree-0 colour only. renders.h5 holds per view the colour (uint8), the expected
depth ``sum w z / alpha`` where alpha >= ``depth_alpha_threshold`` (else 0) and alpha.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from pointgs_stages.bounds import bounded, check_bounds
from pointgs_stages.cli import Progress, config_from_dict, config_to_dict, exit_process, run_stage
from pointgs_stages.errors import ConfigError, InputError
from pointgs_stages.geometry.cameras import check_cameras, check_in_front
from pointgs_stages.io import (GaussianCloud, atomic_path, open_h5, read_gaussians_ply, read_h5, write_gaussians_ply,
                               write_h5)
from pointgs_stages.splat.model import GaussianModel

log = logging.getLogger("pointgs.render")


@dataclass
class RenderConfig:
    """Parameters of the render stage.

    Attributes:
        backend: rasterizer backend ("auto", "cpu", "reference", "gsplat").
        background: background colour RGB in [0, 1] (use the fit stage's).
        sh_degree: SH degree to evaluate; None = the file's degree (view-dependent colour), 0 = base colour only.
        depth_alpha_threshold: pixels with accumulated alpha below this get depth 0 (no surface).
        contact_sheet_views: number of views (evenly spread over the trajectory) on the contact sheet.
        consistency_check: run the multi-view consistency pruning (an ablation row of the paper).
        consistency_window: number of consecutive views of the trajectory a Gaussian must contribute to (3 in the
            paper).
        consistency_min_contrib: a Gaussian takes part in a view when its summed compositing weight there exceeds
            this (in pixels).
        trajectory: the project stage's config, used to place cameras when no views.h5 is given.
    """

    backend: str = "auto"
    background: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    sh_degree: int | None = bounded(None, minimum=0, maximum=3)
    depth_alpha_threshold: float = bounded(0.5, exclusive_minimum=0, maximum=1)
    contact_sheet_views: int = bounded(8, minimum=1)
    consistency_check: bool = True
    consistency_window: int = bounded(3, minimum=1)
    consistency_min_contrib: float = bounded(0.0, minimum=0)
    trajectory: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_bounds(self, "render")
        if len(self.background) != 3:
            raise ConfigError(f"config key render.background must hold 3 numbers, got {self.background}")


@dataclass
class Cameras:
    """The cameras to render: intrinsics, extrinsics in trajectory order and the image size.

    Attributes:
        K: intrinsics. [3, 3].
        world_to_camera: extrinsics. [V, 4, 4].
        width: image width.
        height: image height.
        trajectory: description of where they came from (stored as an attribute).
    """

    K: np.ndarray
    world_to_camera: np.ndarray
    width: int
    height: int
    trajectory: dict


def cameras_from_views(path: Path) -> Cameras:
    """Reads the cameras of a project stage's views.h5, checking that they agree with its images.

    Raises:
        InputError / ArtifactError: naming the file (mismatched view counts, bad matrices, missing datasets).
    """
    data, attrs = read_h5(path, "project", ["K", "world_to_camera"])
    K, world_to_camera = data["K"].astype(np.float64), data["world_to_camera"].astype(np.float64)
    with open_h5(path, "project") as f:  # the images' shape only: decompressing them would be work for nothing
        if "rgb" not in f:
            raise InputError(f"{path}: dataset 'rgb' missing (written by an incompatible version?)")
        rgb_shape = f["rgb"].shape
    if len(rgb_shape) != 4:
        raise InputError(f"{path}: rgb has shape {rgb_shape}, expected (V, H, W, 3)")
    width, height = int(attrs.get("width", rgb_shape[2])), int(attrs.get("height", rgb_shape[1]))
    check_cameras(path, K, world_to_camera, width, height)
    if rgb_shape[0] != len(world_to_camera):
        raise InputError(f"{path}: view counts disagree: world_to_camera has {len(world_to_camera)}, rgb {rgb_shape[0]}")
    if rgb_shape[1:3] != (height, width):
        raise InputError(f"{path}: rgb images are {rgb_shape[2]}x{rgb_shape[1]}, attrs say {width}x{height}")
    trajectory = attrs.get("trajectory")
    return Cameras(K, world_to_camera, width, height, trajectory if isinstance(trajectory, dict) else {})


def cameras_from_trajectory(means: np.ndarray, project_section: dict) -> Cameras:
    """Places the project stage's trajectory around Gaussian centres (no views.h5 given)."""
    from pointgs_stages.geometry.cameras import make_trajectory
    from pointgs_stages.geometry.project_config import ProjectConfig

    project_config = config_from_dict(ProjectConfig, project_section, "render.trajectory")
    K, world_to_camera, info = make_trajectory(means, project_config)
    return Cameras(np.asarray(K, np.float64), np.asarray(world_to_camera, np.float64), int(project_config.width),
                   int(project_config.height), {**info, "source": "make_trajectory"})  # fmt: skip


@dataclass
class Renders:
    """Dense renders of every view, and the Gaussians they show.

    Attributes:
        rgb: colours. [V, H, W, 3] uint8.
        depth: expected depth where alpha >= threshold, else 0. [V, H, W] float32.
        alpha: accumulated opacity. [V, H, W] float32.
        keep: which of the input Gaussians the renders show (all of them without the consistency check). [G] bool.
        n_rerendered: views rendered again after the consistency check deleted Gaussians they showed.
    """

    rgb: np.ndarray
    depth: np.ndarray
    alpha: np.ndarray
    keep: np.ndarray
    n_rerendered: int = 0


def consistency_keep(seen: np.ndarray, window: int) -> np.ndarray:
    """The multi-view consistency rule: which Gaussians take part in at least ``window`` consecutive views.

    A Gaussian takes part in view ``v`` when its contribution there (sum of its compositing weights over the pixels)
    exceeds the participation threshold (``render.consistency_min_contrib``; the caller applies it, so the render
    stage holds one bool per view and Gaussian, not a float). Views are in trajectory order and the order is not
    wrapped around (the trajectory is an open sequence of rings). A Gaussian is kept when some run of ``window``
    consecutive views all see it; the rest took part in rendering in at most ``window - 1`` adjacent views and are
    deleted.

    Args:
        seen: whether each Gaussian takes part in each view, views in trajectory order. [V, N] bool.
        window: required number of consecutive views (3 in the paper).

    Returns:
        Keep mask. [N] bool. With fewer than ``window`` views, the Gaussians seen in every view are kept.
    """
    seen = np.asarray(seen, bool)
    n_views = len(seen)
    window = min(window, n_views)
    if window <= 1:
        return seen.any(axis=0)
    # run length of consecutive participation ending at each view; kept once any run reaches the window
    run = np.zeros(seen.shape[1], np.int32)
    keep = np.zeros(seen.shape[1], bool)
    for v in range(n_views):
        run = np.where(seen[v], run + 1, 0)
        keep |= run >= window
    return keep


def render_views(cloud: GaussianCloud, cams: Cameras, config: RenderConfig, source: str = "gaussians") -> Renders:
    """Renders every camera of ``cams`` from ``cloud``, after the multi-view consistency check when it is on.

    Args:
        cloud: the Gaussians.
        cams: the cameras, in trajectory order (the check counts consecutive views).
        config: render parameters.
        source: name of the Gaussians for error messages.

    Returns:
        The renders.

    Raises:
        InputError: naming ``source`` when the check would delete every Gaussian.
    """
    from pointgs_stages.splat import make_camera, project_gaussians, rasterize, resolve_backend

    backend = resolve_backend(config.backend)
    check_in_front(cloud.means.astype(np.float64), cams.world_to_camera, f"{source} seen from the given cameras")
    degree = cloud.sh_degree if config.sh_degree is None else min(config.sh_degree, cloud.sh_degree)
    if config.sh_degree is not None and config.sh_degree > cloud.sh_degree:
        log.warning("render: sh_degree %d asked, %s holds degree %d; rendering degree %d", config.sh_degree, source,
                    cloud.sh_degree, degree)  # fmt: skip
    rest = (degree + 1) ** 2 - 1
    model = GaussianModel.from_cloud(GaussianCloud(cloud.means, cloud.sh_dc, cloud.sh_rest[:, :rest],
                                                   cloud.opacity_logits, cloud.log_scales, cloud.quats))  # fmt: skip
    background = torch.tensor(config.background, dtype=torch.float32)
    n_views, height, width = len(cams.world_to_camera), cams.height, cams.width
    rgb = np.zeros((n_views, height, width, 3), np.uint8)
    depth = np.zeros((n_views, height, width), np.float32)
    alpha = np.zeros((n_views, height, width), np.float32)
    check = config.consistency_check
    # per view: which Gaussians were composited at all (weight > 0, what decides whether a view must be rendered
    # again without the deleted ones) and which take part in the check's sense (weight > consistency_min_contrib)
    composited = np.zeros((n_views, len(cloud)) if check else (0, 0), bool)
    seen = composited if not check or config.consistency_min_contrib == 0 else np.zeros_like(composited)

    def render_pass(view_ids, record: bool, what: str) -> None:
        progress = Progress(len(view_ids), what)
        with torch.no_grad():
            p = model.params
            opacities = torch.sigmoid(p["opacity_logits"])
            quats = F.normalize(p["quats"], dim=-1)
            for done, v in enumerate(view_ids, 1):
                camera = make_camera(cams.world_to_camera[v], cams.K, width, height)
                projected = project_gaussians(p["means"], quats, p["log_scales"], camera, backend=backend)
                raster = rasterize(projected, opacities, model.colors(camera.world_to_camera), camera,
                                   backend=backend, background=background, return_contrib=record)  # fmt: skip
                a = raster.alpha.cpu().numpy()
                rgb[v] = np.round(raster.color.clamp(0, 1).cpu().numpy() * 255.0).astype(np.uint8)
                alpha[v] = a
                surface = a >= config.depth_alpha_threshold
                depth[v] = np.where(surface, raster.depth.cpu().numpy() / np.maximum(a, 1e-12), 0.0)
                if record:
                    contrib = raster.contrib.cpu().numpy()
                    composited[v] = contrib > 0
                    if seen is not composited:
                        seen[v] = contrib > config.consistency_min_contrib
                progress.update(done)

    render_pass(range(n_views), check, "render: views")
    if not check:
        return Renders(rgb, depth, alpha, np.ones(len(cloud), bool))
    keep = consistency_keep(seen, config.consistency_window)
    if not keep.any():
        raise InputError(
            f"{source}: the multi-view consistency check would remove all {len(cloud)} Gaussians (none is seen in "
            f"{config.consistency_window} consecutive views); check the trajectory or set render.consistency_check "
            "to false"
        )  # fmt: skip
    again = np.flatnonzero(composited[:, ~keep].any(axis=1))  # the views that showed a deleted Gaussian
    log.info("render: multi-view consistency check removed %d of %d Gaussians (window %d views); %d views showed "
             "them and are rendered again", int((~keep).sum()), len(keep), config.consistency_window,
             len(again))  # fmt: skip
    if len(again):
        model.keep(torch.from_numpy(keep))
        render_pass(again, False, "render: views again")
    return Renders(rgb, depth, alpha, keep, len(again))


def make_contact_sheet(rgb: np.ndarray, count: int, columns: int = 4) -> np.ndarray:
    """A grid of ``count`` views evenly spread over the sequence, each labelled with its index. [H', W', 3] uint8."""
    import cv2

    n_views, height, width = rgb.shape[:3]
    chosen = np.unique(np.linspace(0, n_views - 1, min(count, n_views)).round().astype(int))
    columns = min(columns, len(chosen))
    rows = (len(chosen) + columns - 1) // columns
    sheet = np.full((rows * height, columns * width, 3), 255, np.uint8)
    for slot, v in enumerate(chosen):
        tile = np.ascontiguousarray(rgb[v])
        cv2.putText(tile, str(int(v)), (2, max(10, height // 12)), cv2.FONT_HERSHEY_SIMPLEX, max(0.3, height / 512),
                    (255, 255, 255), 1, cv2.LINE_AA)  # fmt: skip
        r, c = divmod(slot, columns)
        sheet[r * height:(r + 1) * height, c * width:(c + 1) * width] = tile
    return sheet


def write_png(path: Path, image: np.ndarray) -> None:
    """Writes an RGB uint8 image as PNG, atomically."""
    import cv2

    ok, encoded = cv2.imencode(".png", np.ascontiguousarray(image[..., ::-1]))
    if not ok:
        raise RuntimeError(f"could not encode {path}")
    with atomic_path(path) as tmp:
        tmp.write_bytes(encoded.tobytes())


def run(config: RenderConfig, threads: int = 1, *, gaussians: Path, renders: Path, contact_sheet: Path,
        rendered_gaussians: Path, views: Path | None = None) -> Renders:  # fmt: skip
    """Re-renders every view densely from the Gaussians (after the consistency check) and writes renders.h5, a
    contact sheet and the Gaussians the renders show."""
    start = time.perf_counter()
    cloud = read_gaussians_ply(gaussians)
    if views is not None:
        cams = cameras_from_views(views)
        where = f"the views of {views}"
    else:
        cams = cameras_from_trajectory(cloud.means.astype(np.float64), config.trajectory)
        where = "a trajectory placed around the Gaussian centres"
    log.info("render: %d Gaussians (SH degree %d) from %s, %d views of %dx%d", len(cloud), cloud.sh_degree, gaussians,
             len(cams.world_to_camera), cams.width, cams.height)  # fmt: skip
    log.info("render: cameras from %s", where)
    result = render_views(cloud, cams, config, source=str(gaussians))
    sheet = make_contact_sheet(result.rgb, config.contact_sheet_views)
    write_h5(
        renders, "render",
        {"K": cams.K.astype(np.float32), "world_to_camera": cams.world_to_camera.astype(np.float32),
         "rgb": result.rgb, "depth": result.depth, "alpha": result.alpha},
        params=config_to_dict(config),
        attrs={"width": cams.width, "height": cams.height, "n_gaussians": int(result.keep.sum()),
               "n_gaussians_in": len(cloud), "n_pruned_consistency": int((~result.keep).sum()),
               "n_views_rendered_again": result.n_rerendered, "trajectory": cams.trajectory,
               "sh_degree": cloud.sh_degree if config.sh_degree is None else min(config.sh_degree, cloud.sh_degree),
               "cameras_from": "views" if views is not None else "make_trajectory"},
    )  # fmt: skip
    write_png(contact_sheet, sheet)
    write_gaussians_ply(rendered_gaussians, cloud.subset(result.keep))
    covered = float((result.alpha >= config.depth_alpha_threshold).mean())
    log.info("render: wrote %s and %s in %.1f s; %.1f %% of pixels have a surface", renders, contact_sheet,
             time.perf_counter() - start, 100.0 * covered)  # fmt: skip
    return result


def main(argv=None) -> int:
    return run_stage("render", run, RenderConfig, inputs=["gaussians"],
                     outputs=["renders", "contact_sheet", "rendered_gaussians"],
                     optional_inputs=["views"], argv=argv)  # fmt: skip


if __name__ == "__main__":
    exit_process(main())

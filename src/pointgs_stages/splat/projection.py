"""EWA projection of 3D Gaussians to screen-space 2D Gaussians (3D-GS / gsplat conventions), in differentiable torch.

The projection is plain torch so that autograd carries gradients from the 2D parameters (means2d, conics, depths)
back to the 3D means, quaternions and log-scales, and so that ``means2d`` is an ordinary non-leaf tensor on which
3D-GS densification can call ``retain_grad()``. Only rasterisation needs a custom kernel.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

TILE_SIZE = 16
# Radius clamp of the eigenvalue discriminant, as gsplat does, so radii agree with the CUDA backend.
_DISCRIMINANT_FLOOR = 0.01
# Camera-space x/z and y/z are clamped to this many half-frustums before building the Jacobian (3D-GS: 1.3).
_FRUSTUM_CLIP_MARGIN = 0.3


@dataclass
class Camera:
    """A pinhole camera in the OpenCV convention (x right, y down, z forward; pixel centre at i + 0.5).

    Attributes:
        world_to_camera: Maps homogeneous world points to camera coordinates. [4, 4].
        K: Intrinsics ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``. [3, 3].
        width: Image width in pixels.
        height: Image height in pixels.
    """

    world_to_camera: torch.Tensor
    K: torch.Tensor
    width: int
    height: int

    def to(self, device: torch.device | str, dtype: torch.dtype = torch.float32) -> "Camera":
        """Returns this camera with its matrices on ``device`` in ``dtype``."""
        return Camera(
            torch.as_tensor(self.world_to_camera).to(device=device, dtype=dtype),
            torch.as_tensor(self.K).to(device=device, dtype=dtype),
            int(self.width),
            int(self.height),
        )

    @property
    def tiles(self) -> tuple[int, int]:
        """Number of 16x16 tiles across and down (the last ones may be partial)."""
        return (self.width + TILE_SIZE - 1) // TILE_SIZE, (self.height + TILE_SIZE - 1) // TILE_SIZE

    def center(self) -> torch.Tensor:
        """The camera centre in world coordinates. [3]."""
        w2c = torch.as_tensor(self.world_to_camera)
        rotation, translation = w2c[:3, :3], w2c[:3, 3]
        return -rotation.T @ translation


def make_camera(world_to_camera: "np.ndarray", K: "np.ndarray", width: int, height: int) -> Camera:
    """A rasterizer camera from numpy extrinsics/intrinsics."""
    return Camera(
        world_to_camera=torch.as_tensor(world_to_camera, dtype=torch.float32),
        K=torch.as_tensor(K, dtype=torch.float32),
        width=int(width),
        height=int(height),
    )


@dataclass
class Projected:
    """Screen-space Gaussians.

    Attributes:
        means2d: Projected centres in pixels (pixel centre at i + 0.5). [N, 2].
        conics: Upper triangle (a, b, c) of the inverse 2D covariance [[a, b], [b, c]]. [N, 3].
        depths: Camera-space z of the centres. [N].
        radii: Screen-space radius ceil(3 sqrt(largest eigenvalue)) in pixels; 0 = culled. [N] int32.
    """

    means2d: torch.Tensor
    conics: torch.Tensor
    depths: torch.Tensor
    radii: torch.Tensor


def quaternion_to_rotation(quats: torch.Tensor) -> torch.Tensor:
    """Rotation matrices from (w, x, y, z) quaternions, normalised here.

    Args:
        quats: Quaternions, any non-zero norm. [N, 4].

    Returns:
        Rotation matrices. [N, 3, 3].
    """
    q = quats / quats.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)


def covariance_3d(quats: torch.Tensor, log_scales: torch.Tensor) -> torch.Tensor:
    """World-space covariances R S S^T R^T.

    Args:
        quats: (w, x, y, z) quaternions. [N, 4].
        log_scales: Natural-log standard deviations along the Gaussian's axes. [N, 3].

    Returns:
        Covariances. [N, 3, 3].
    """
    m = quaternion_to_rotation(quats) * torch.exp(log_scales)[:, None, :]
    return m @ m.transpose(-1, -2)


def _projected_covariance(quats, log_scales, rotation, fx, fy, inv_z, tx, ty):
    """Upper triangle of J W Sigma W^T J^T (before the low-pass), with Sigma = R S S^T R^T.

    It is B B^T with B = J W R diag(s), two rows of three; everything is written out on [N] component tensors
    because batched 3x3 matmuls (bmm) and [N, 3, 3] temporaries dominate the cost of CPU autograd.
    """
    q = quats / quats.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    r = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    s = torch.exp(log_scales).unbind(-1)
    cam = rotation if rotation.requires_grad else rotation.tolist()
    # axes[i][k] = s_k (W R)_ik: the Gaussian's k-th scaled axis in camera coordinates
    axes = [[s[k] * (cam[i][0] * r[0][k] + cam[i][1] * r[1][k] + cam[i][2] * r[2][k]) for k in range(3)] for i in range(3)]
    j_u, j_v = fx * inv_z, fy * inv_z
    j_uz, j_vz = -fx * tx * inv_z * inv_z, -fy * ty * inv_z * inv_z
    row_u = [j_u * axes[0][k] + j_uz * axes[2][k] for k in range(3)]
    row_v = [j_v * axes[1][k] + j_vz * axes[2][k] for k in range(3)]
    cov_a = row_u[0] * row_u[0] + row_u[1] * row_u[1] + row_u[2] * row_u[2]
    cov_b = row_u[0] * row_v[0] + row_u[1] * row_v[1] + row_u[2] * row_v[2]
    cov_c = row_v[0] * row_v[0] + row_v[1] * row_v[1] + row_v[2] * row_v[2]
    return cov_a, cov_b, cov_c


def project_gaussians(
    means: torch.Tensor,
    quats: torch.Tensor,
    log_scales: torch.Tensor,
    camera: Camera,
    eps2d: float = 0.3,
    near: float = 0.01,
) -> Projected:
    """Projects 3D Gaussians with the EWA (local affine) approximation of the perspective map.

    Gaussians with camera z < ``near``, a non-positive-definite 2D covariance, or a 3-sigma box entirely off screen
    get radius 0; their other outputs stay finite (and their gradients zero) so autograd never sees NaN.

    Args:
        means: Gaussian centres in world coordinates. [N, 3].
        quats: (w, x, y, z) rotation quaternions (normalised here). [N, 4].
        log_scales: Log standard deviations along the Gaussian's axes. [N, 3].
        camera: The camera; its matrices are moved to ``means``' device and dtype.
        eps2d: Low-pass variance in pixels^2 added to the 2D covariance's diagonal (3D-GS: 0.3).
        near: Near-plane distance; Gaussians closer than this are culled.

    Returns:
        The screen-space Gaussians, differentiable w.r.t. means, quats and log_scales.
    """
    cam = camera.to(means.device, means.dtype)
    rotation, translation = cam.world_to_camera[:3, :3], cam.world_to_camera[:3, 3]
    fx, fy, cx, cy = cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]
    width, height = cam.width, cam.height

    means_cam = means @ rotation.T + translation
    x, y, z = means_cam.unbind(-1)
    in_front = z >= near
    z_safe = torch.where(in_front, z, torch.ones_like(z))  # keeps culled Gaussians' maths finite
    inv_z = 1.0 / z_safe

    tan_fovx = 0.5 * width / fx
    tan_fovy = 0.5 * height / fy
    lim_x_pos = (width - cx) / fx + _FRUSTUM_CLIP_MARGIN * tan_fovx
    lim_x_neg = cx / fx + _FRUSTUM_CLIP_MARGIN * tan_fovx
    lim_y_pos = (height - cy) / fy + _FRUSTUM_CLIP_MARGIN * tan_fovy
    lim_y_neg = cy / fy + _FRUSTUM_CLIP_MARGIN * tan_fovy
    tx = z_safe * torch.minimum(torch.maximum(x * inv_z, -lim_x_neg), lim_x_pos)
    ty = z_safe * torch.minimum(torch.maximum(y * inv_z, -lim_y_neg), lim_y_pos)

    cov_a, cov_b, cov_c = _projected_covariance(quats, log_scales, rotation, fx, fy, inv_z, tx, ty)
    cov_a = cov_a + eps2d
    cov_c = cov_c + eps2d

    det = cov_a * cov_c - cov_b * cov_b
    positive = det > 0
    det_safe = torch.where(positive, det, torch.ones_like(det))
    conics = torch.stack([cov_c / det_safe, -cov_b / det_safe, cov_a / det_safe], dim=-1)
    means2d = torch.stack([fx * x * inv_z + cx, fy * y * inv_z + cy], dim=-1)

    with torch.no_grad():
        half_trace = 0.5 * (cov_a + cov_c)
        largest = half_trace + torch.sqrt(torch.clamp(half_trace * half_trace - det, min=_DISCRIMINANT_FLOOR))
        radius = torch.ceil(3.0 * torch.sqrt(largest.clamp_min(0)))
        u, v = means2d[:, 0], means2d[:, 1]
        on_screen = (u + radius > 0) & (u - radius < width) & (v + radius > 0) & (v - radius < height)
        keep = in_front & positive & on_screen & torch.isfinite(radius)
        radii = torch.where(keep, radius, torch.zeros_like(radius)).to(torch.int32)
    return Projected(means2d=means2d, conics=conics, depths=z, radii=radii)


def tile_ranges(means2d: torch.Tensor, radii: torch.Tensor, width: int, height: int) -> "np.ndarray":
    """Tiles touched by each Gaussian's 3-sigma box, the rule every backend bins by (as gsplat's isect_tiles).

    Args:
        means2d: Projected centres (only read, never differentiated). [N, 2].
        radii: Screen-space radii, 0 = culled. [N] int32.
        width: Image width in pixels.
        height: Image height in pixels.

    Returns:
        Half-open tile ranges (x0, x1, y0, y1) per Gaussian; empty for culled ones. [N, 4] int64 numpy.
    """
    import numpy as np

    tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
    tiles_y = (height + TILE_SIZE - 1) // TILE_SIZE
    centre = means2d.detach().to("cpu", torch.float64).numpy() / TILE_SIZE
    radius = radii.detach().to("cpu").numpy().astype(np.float64) / TILE_SIZE
    with np.errstate(invalid="ignore"):
        x0 = np.clip(np.floor(centre[:, 0] - radius), 0, tiles_x)
        x1 = np.clip(np.ceil(centre[:, 0] + radius), 0, tiles_x)
        y0 = np.clip(np.floor(centre[:, 1] - radius), 0, tiles_y)
        y1 = np.clip(np.ceil(centre[:, 1] + radius), 0, tiles_y)
    ranges = np.stack([x0, x1, y0, y1], axis=1)
    ranges[~np.isfinite(ranges).all(axis=1) | (radius <= 0)] = 0
    return ranges.astype(np.int64)

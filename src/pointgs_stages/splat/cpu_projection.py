"""CPU projection: the EWA projection of ``projection.project_gaussians`` as numba kernels with a hand-written backward.

The torch version builds ~150 autograd nodes on [N] tensors; on a CPU their dispatch and temporaries cost more
than the maths (docs/PERFORMANCE.md, "Figures behind the code"). The formulas are the torch
version's, step by step, so that values and gradients agree with it (tested in tests/test_splat.py, including the
culled, clamped and non-positive-definite branches):

    p = R m + t;  z_safe = z if z >= near else 1;  tx, ty = z_safe clamp(x / z_safe), z_safe clamp(y / z_safe)
    B = J W R_q diag(exp(s)),  J = [[fx/z, 0, -fx tx/z^2], [0, fy/z, -fy ty/z^2]]
    (a, b, c) = B B^T + eps2d I;  conic = (c, -b, a) / det (det := 1 where det <= 0);  mean2d = (fx x/z + cx, fy y/z + cy)

All arithmetic is float64; outputs come back in the dtype of the inputs.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit, prange

from pointgs_stages.splat.projection import _DISCRIMINANT_FLOOR, _FRUSTUM_CLIP_MARGIN, Projected


@njit(cache=True)
def _frustum_limits(intrinsics, width, height):  # pragma: no cover - numba
    """x/z and y/z clamp bounds of the Jacobian (-x, +x, -y, +y): the image plus a margin (as projection.py)."""
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    margin_x = _FRUSTUM_CLIP_MARGIN * 0.5 * width / fx
    margin_y = _FRUSTUM_CLIP_MARGIN * 0.5 * height / fy
    return cx / fx + margin_x, (width - cx) / fx + margin_x, cy / fy + margin_y, (height - cy) / fy + margin_y


@njit(cache=True)
def _to_camera(mean, rotation, translation):  # pragma: no cover - numba
    """Camera coordinates R m + t of one centre."""
    x = rotation[0, 0] * mean[0] + rotation[0, 1] * mean[1] + rotation[0, 2] * mean[2] + translation[0]
    y = rotation[1, 0] * mean[0] + rotation[1, 1] * mean[1] + rotation[1, 2] * mean[2] + translation[1]
    z = rotation[2, 0] * mean[0] + rotation[2, 1] * mean[1] + rotation[2, 2] * mean[2] + translation[2]
    return x, y, z


@njit(parallel=True, cache=True)
def _project_forward_kernel(means, quats, scales, rotation, translation, intrinsics, width, height, eps2d, near):  # pragma: no cover - numba
    n = means.shape[0]
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    lim_x_neg, lim_x_pos, lim_y_neg, lim_y_pos = _frustum_limits(intrinsics, width, height)
    means2d = np.empty((n, 2))
    conics = np.empty((n, 3))
    depths = np.empty(n)
    radii = np.zeros(n, dtype=np.int32)
    for g in prange(n):
        x, y, z = _to_camera(means[g], rotation, translation)
        in_front = z >= near
        z_safe = z if in_front else 1.0
        inv_z = 1.0 / z_safe
        tx = z_safe * min(max(x * inv_z, -lim_x_neg), lim_x_pos)
        ty = z_safe * min(max(y * inv_z, -lim_y_neg), lim_y_pos)
        cov_a, cov_b, cov_c = _covariance_2d(quats[g], scales[g], rotation, fx, fy, inv_z, tx, ty)
        cov_a += eps2d
        cov_c += eps2d
        det = cov_a * cov_c - cov_b * cov_b
        positive = det > 0
        det_safe = det if positive else 1.0
        conics[g, 0] = cov_c / det_safe
        conics[g, 1] = -cov_b / det_safe
        conics[g, 2] = cov_a / det_safe
        u = fx * x * inv_z + cx
        v = fy * y * inv_z + cy
        means2d[g, 0] = u
        means2d[g, 1] = v
        depths[g] = z
        half_trace = 0.5 * (cov_a + cov_c)
        largest = half_trace + math.sqrt(max(half_trace * half_trace - det, _DISCRIMINANT_FLOOR))
        radius = math.ceil(3.0 * math.sqrt(max(largest, 0.0))) if math.isfinite(largest) else -1.0
        on_screen = (u + radius > 0) and (u - radius < width) and (v + radius > 0) and (v - radius < height)
        if in_front and positive and on_screen and math.isfinite(radius) and radius >= 0:
            radii[g] = int(radius)
    return means2d, conics, depths, radii


@njit(cache=True)
def _rotation(q):  # pragma: no cover - numba
    """Normalised quaternion (w, x, y, z), its norm, and its rotation matrix (row-major 9-tuple)."""
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    inv = 1.0 / max(norm, 1e-12)
    w, x, y, z = q[0] * inv, q[1] * inv, q[2] * inv, q[3] * inv
    r = (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip
    return w, x, y, z, norm, r


@njit(cache=True)
def _covariance_2d(q, scale, rotation, fx, fy, inv_z, tx, ty):  # pragma: no cover - numba
    """(a, b, c) of J W Sigma W^T J^T before the low-pass: B B^T with B = J (W R) diag(s), two rows of three."""
    _, _, _, _, _, r = _rotation(q)
    j_u, j_v = fx * inv_z, fy * inv_z
    j_uz, j_vz = -fx * tx * inv_z * inv_z, -fy * ty * inv_z * inv_z
    cov_a = 0.0
    cov_b = 0.0
    cov_c = 0.0
    for k in range(3):
        s = scale[k]
        # the Gaussian's k-th scaled axis in camera coordinates
        axis0 = s * (rotation[0, 0] * r[k] + rotation[0, 1] * r[3 + k] + rotation[0, 2] * r[6 + k])
        axis1 = s * (rotation[1, 0] * r[k] + rotation[1, 1] * r[3 + k] + rotation[1, 2] * r[6 + k])
        axis2 = s * (rotation[2, 0] * r[k] + rotation[2, 1] * r[3 + k] + rotation[2, 2] * r[6 + k])
        row_u = j_u * axis0 + j_uz * axis2
        row_v = j_v * axis1 + j_vz * axis2
        cov_a += row_u * row_u
        cov_b += row_u * row_v
        cov_c += row_v * row_v
    return cov_a, cov_b, cov_c


@njit(parallel=True, cache=True)
def _project_backward_kernel(
    means, quats, scales, rotation, translation, intrinsics, width, height, eps2d, near,
    grad_means2d, grad_conics, grad_depths,
):  # pragma: no cover - numba
    n = means.shape[0]
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    lim_x_neg, lim_x_pos, lim_y_neg, lim_y_pos = _frustum_limits(intrinsics, width, height)
    grad_means = np.zeros((n, 3))
    grad_quats = np.zeros((n, 4))
    grad_log_scales = np.zeros((n, 3))
    for g in prange(n):
        # a Gaussian on no tile gets no gradient from the rasteriser, so it passes none on (zeros, as computed)
        if (
            grad_means2d[g, 0] == 0.0 and grad_means2d[g, 1] == 0.0 and grad_conics[g, 0] == 0.0
            and grad_conics[g, 1] == 0.0 and grad_conics[g, 2] == 0.0 and grad_depths[g] == 0.0
        ):  # fmt: skip
            continue
        # ---- forward, keeping what the backward needs
        x, y, z = _to_camera(means[g], rotation, translation)
        in_front = z >= near
        z_safe = z if in_front else 1.0
        inv_z = 1.0 / z_safe
        x_ratio = x * inv_z
        y_ratio = y * inv_z
        x_clamped = min(max(x_ratio, -lim_x_neg), lim_x_pos)
        y_clamped = min(max(y_ratio, -lim_y_neg), lim_y_pos)
        tx = z_safe * x_clamped
        ty = z_safe * y_clamped
        qw, qx, qy, qz, q_norm, r = _rotation(quats[g])
        j_u, j_v = fx * inv_z, fy * inv_z
        j_uz, j_vz = -fx * tx * inv_z * inv_z, -fy * ty * inv_z * inv_z
        scale = np.empty(3)
        m_cam = np.empty((3, 3))  # (W R)_ik
        row_u = np.empty(3)
        row_v = np.empty(3)
        for k in range(3):
            scale[k] = scales[g, k]
            for i in range(3):
                m_cam[i, k] = rotation[i, 0] * r[k] + rotation[i, 1] * r[3 + k] + rotation[i, 2] * r[6 + k]
            row_u[k] = j_u * scale[k] * m_cam[0, k] + j_uz * scale[k] * m_cam[2, k]
            row_v[k] = j_v * scale[k] * m_cam[1, k] + j_vz * scale[k] * m_cam[2, k]
        cov_a = row_u[0] * row_u[0] + row_u[1] * row_u[1] + row_u[2] * row_u[2] + eps2d
        cov_b = row_u[0] * row_v[0] + row_u[1] * row_v[1] + row_u[2] * row_v[2]
        cov_c = row_v[0] * row_v[0] + row_v[1] * row_v[1] + row_v[2] * row_v[2] + eps2d
        det = cov_a * cov_c - cov_b * cov_b

        # ---- conic = (c, -b, a) / det_safe
        g_conic_a, g_conic_b, g_conic_c = grad_conics[g, 0], grad_conics[g, 1], grad_conics[g, 2]
        if det > 0:
            inv_det = 1.0 / det
            g_det = -(g_conic_a * cov_c - g_conic_b * cov_b + g_conic_c * cov_a) * inv_det * inv_det
            g_a = g_conic_c * inv_det + g_det * cov_c
            g_b = -g_conic_b * inv_det - 2.0 * g_det * cov_b
            g_c = g_conic_a * inv_det + g_det * cov_a
        else:
            g_a, g_b, g_c = g_conic_c, -g_conic_b, g_conic_a

        # ---- covariance -> rows of B -> scaled axes, J and scales
        g_j_u = 0.0
        g_j_v = 0.0
        g_j_uz = 0.0
        g_j_vz = 0.0
        g_m = np.empty((3, 3))
        for k in range(3):
            g_row_u = 2.0 * g_a * row_u[k] + g_b * row_v[k]
            g_row_v = g_b * row_u[k] + 2.0 * g_c * row_v[k]
            axis0 = scale[k] * m_cam[0, k]
            axis1 = scale[k] * m_cam[1, k]
            axis2 = scale[k] * m_cam[2, k]
            g_j_u += g_row_u * axis0
            g_j_uz += g_row_u * axis2
            g_j_v += g_row_v * axis1
            g_j_vz += g_row_v * axis2
            g_axis0 = g_row_u * j_u
            g_axis1 = g_row_v * j_v
            g_axis2 = g_row_u * j_uz + g_row_v * j_vz
            grad_log_scales[g, k] = (g_axis0 * m_cam[0, k] + g_axis1 * m_cam[1, k] + g_axis2 * m_cam[2, k]) * scale[k]
            g_m[0, k] = g_axis0 * scale[k]
            g_m[1, k] = g_axis1 * scale[k]
            g_m[2, k] = g_axis2 * scale[k]
        # (W R)_ik = sum_j W_ij R_jk  ->  dR_jk = sum_i W_ij dM_ik
        g_r = np.empty(9)
        for j in range(3):
            for k in range(3):
                g_r[3 * j + k] = rotation[0, j] * g_m[0, k] + rotation[1, j] * g_m[1, k] + rotation[2, j] * g_m[2, k]
        # rotation matrix of the normalised quaternion
        g_qw = 2.0 * (-qz * g_r[1] + qy * g_r[2] + qz * g_r[3] - qx * g_r[5] - qy * g_r[6] + qx * g_r[7])
        g_qx = 2.0 * (qy * g_r[1] + qz * g_r[2] + qy * g_r[3] - 2 * qx * g_r[4] - qw * g_r[5] + qz * g_r[6]
                      + qw * g_r[7] - 2 * qx * g_r[8])  # fmt: skip
        g_qy = 2.0 * (-2 * qy * g_r[0] + qx * g_r[1] + qw * g_r[2] + qx * g_r[3] + qz * g_r[5] - qw * g_r[6]
                      + qz * g_r[7] - 2 * qy * g_r[8])  # fmt: skip
        g_qz = 2.0 * (-2 * qz * g_r[0] - qw * g_r[1] + qx * g_r[2] + qw * g_r[3] - 2 * qz * g_r[4] + qy * g_r[5]
                      + qx * g_r[6] + qy * g_r[7])  # fmt: skip
        # q / max(|q|, 1e-12): the norm only carries gradient where it is above the clamp
        inv_norm = 1.0 / max(q_norm, 1e-12)
        radial = (g_qw * qw + g_qx * qx + g_qy * qy + g_qz * qz) if q_norm > 1e-12 else 0.0
        grad_quats[g, 0] = (g_qw - qw * radial) * inv_norm
        grad_quats[g, 1] = (g_qx - qx * radial) * inv_norm
        grad_quats[g, 2] = (g_qy - qy * radial) * inv_norm
        grad_quats[g, 3] = (g_qz - qz * radial) * inv_norm

        # ---- J = J(inv_z, tx, ty), the means2d and the depth
        g_u, g_v = grad_means2d[g, 0], grad_means2d[g, 1]
        g_inv_z = fx * g_j_u + fy * g_j_v
        g_inv_z += -2.0 * fx * tx * inv_z * g_j_uz - 2.0 * fy * ty * inv_z * g_j_vz
        g_tx = -fx * inv_z * inv_z * g_j_uz
        g_ty = -fy * inv_z * inv_z * g_j_vz
        g_x = fx * inv_z * g_u
        g_y = fy * inv_z * g_v
        g_inv_z += fx * x * g_u + fy * y * g_v
        # tx = z_safe clamp(x inv_z): the ratio's gradient only where the clamp is inactive (torch's min/max)
        g_z_safe = g_tx * x_clamped + g_ty * y_clamped
        if -lim_x_neg < x_ratio < lim_x_pos:
            g_x += g_tx * z_safe * inv_z
            g_inv_z += g_tx * z_safe * x
        if -lim_y_neg < y_ratio < lim_y_pos:
            g_y += g_ty * z_safe * inv_z
            g_inv_z += g_ty * z_safe * y
        g_z_safe -= g_inv_z * inv_z * inv_z
        g_z = grad_depths[g] + (g_z_safe if in_front else 0.0)
        for j in range(3):
            grad_means[g, j] = rotation[0, j] * g_x + rotation[1, j] * g_y + rotation[2, j] * g_z
    return grad_means, grad_quats, grad_log_scales


def _as64(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().to("cpu", torch.float64).numpy())


def _camera_arrays(camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    w2c = np.asarray(torch.as_tensor(camera.world_to_camera).detach().cpu().to(torch.float64))
    k = np.asarray(torch.as_tensor(camera.K).detach().cpu().to(torch.float64))
    intrinsics = np.array([k[0, 0], k[1, 1], k[0, 2], k[1, 2]])
    return np.ascontiguousarray(w2c[:3, :3]), np.ascontiguousarray(w2c[:3, 3]), intrinsics


class _ProjectFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means, quats, log_scales, camera_arrays, width, height, eps2d, near):
        rotation, translation, intrinsics = camera_arrays
        # exp(log-scale) vectorised here: libm's exp called per Gaussian in both kernels cost ~10% of them
        inputs = (_as64(means), _as64(quats), np.exp(_as64(log_scales)))
        means2d, conics, depths, radii = _project_forward_kernel(
            *inputs, rotation, translation, intrinsics, width, height, eps2d, near
        )
        ctx.inputs, ctx.camera_arrays, ctx.settings = inputs, camera_arrays, (width, height, eps2d, near)
        ctx.grad_dtypes = (means.dtype, quats.dtype, log_scales.dtype)
        ctx.device = means.device
        out = dict(dtype=means.dtype, device=means.device)
        radii_t = torch.from_numpy(radii).to(means.device)
        ctx.mark_non_differentiable(radii_t)
        return (
            torch.from_numpy(means2d).to(**out), torch.from_numpy(conics).to(**out), torch.from_numpy(depths).to(**out),
            radii_t,
        )  # fmt: skip

    @staticmethod
    def backward(ctx, grad_means2d, grad_conics, grad_depths, _grad_radii):
        n = ctx.inputs[0].shape[0]
        zeros = lambda shape: np.zeros(shape)  # noqa: E731
        g_means2d = zeros((n, 2)) if grad_means2d is None else _as64(grad_means2d)
        g_conics = zeros((n, 3)) if grad_conics is None else _as64(grad_conics)
        g_depths = zeros(n) if grad_depths is None else _as64(grad_depths)
        grads = _project_backward_kernel(*ctx.inputs, *ctx.camera_arrays, *ctx.settings, g_means2d, g_conics, g_depths)
        return tuple(
            torch.from_numpy(g).to(dtype=dtype, device=ctx.device) for g, dtype in zip(grads, ctx.grad_dtypes)
        ) + (None,) * 5


def project_gaussians(
    means: torch.Tensor,
    quats: torch.Tensor,
    log_scales: torch.Tensor,
    camera,
    eps2d: float = 0.3,
    near: float = 0.01,
) -> Projected:
    """Numba version of ``projection.project_gaussians`` (same arguments, same returns, same gradients).

    The camera is a constant here: its matrices get no gradient (use the torch version to optimise poses).
    """
    width, height = int(camera.width), int(camera.height)
    means2d, conics, depths, radii = _ProjectFunction.apply(
        means, quats, log_scales, _camera_arrays(camera), width, height, float(eps2d), float(near)
    )
    return Projected(means2d=means2d, conics=conics, depths=depths, radii=radii)

"""Real spherical harmonics up to degree 3, evaluated in torch (the 3D-GS convention and constants)."""

from __future__ import annotations

import torch

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)


def num_sh_coefficients(degree: int) -> int:
    """(degree + 1)^2 coefficients per colour channel."""
    return (degree + 1) ** 2


def eval_sh(degree: int, coefficients: torch.Tensor, directions: torch.Tensor) -> torch.Tensor:
    """View-dependent colour from SH coefficients, 0.5 offset added and clamped at 0 as 3D-GS does.

    Args:
        degree: SH degree 0..3; only the first (degree + 1)^2 coefficients are used.
        coefficients: SH coefficients, DC first (``f_dc`` then ``f_rest`` in the usual order). [N, K, 3].
        directions: Viewing directions camera -> Gaussian (normalised here). [N, 3].

    Returns:
        RGB colours >= 0. [N, 3].
    """
    if not 0 <= degree <= 3:
        raise ValueError(f"SH degree must be 0..3, got {degree}")
    needed = num_sh_coefficients(degree)
    if coefficients.shape[1] < needed:
        raise ValueError(f"SH degree {degree} needs {needed} coefficients per channel, got {coefficients.shape[1]}")
    sh = coefficients
    result = SH_C0 * sh[:, 0]
    if degree > 0:
        d = directions / directions.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        x, y, z = d[:, 0:1], d[:, 1:2], d[:, 2:3]
        result = result - SH_C1 * y * sh[:, 1] + SH_C1 * z * sh[:, 2] - SH_C1 * x * sh[:, 3]
        if degree > 1:
            xx, yy, zz = x * x, y * y, z * z
            xy, yz, xz = x * y, y * z, x * z
            result = (
                result
                + SH_C2[0] * xy * sh[:, 4]
                + SH_C2[1] * yz * sh[:, 5]
                + SH_C2[2] * (2.0 * zz - xx - yy) * sh[:, 6]
                + SH_C2[3] * xz * sh[:, 7]
                + SH_C2[4] * (xx - yy) * sh[:, 8]
            )
            if degree > 2:
                result = (
                    result
                    + SH_C3[0] * y * (3.0 * xx - yy) * sh[:, 9]
                    + SH_C3[1] * xy * z * sh[:, 10]
                    + SH_C3[2] * y * (4.0 * zz - xx - yy) * sh[:, 11]
                    + SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh[:, 12]
                    + SH_C3[4] * x * (4.0 * zz - xx - yy) * sh[:, 13]
                    + SH_C3[5] * z * (xx - yy) * sh[:, 14]
                    + SH_C3[6] * x * (xx - 3.0 * yy) * sh[:, 15]
                )
    return torch.clamp_min(result + 0.5, 0.0)

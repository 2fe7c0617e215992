"""The trainable :class:`GaussianModel`: 3D Gaussians as torch leaf tensors with their Adam state, and their colour
seen from a camera. The fit stage trains it, the render stage renders with it.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from pointgs_stages.io import GaussianCloud
from pointgs_stages.io.ply import SH_C0, rgb_to_sh_dc


def initial_log_scales(xyz: np.ndarray, neighbours: int = 3) -> np.ndarray:
    """Log of the mean distance to the ``neighbours`` nearest other points (3D-GS's init, floored at 1e-7). [N]."""
    from scipy.spatial import cKDTree

    if len(xyz) == 1:
        return np.zeros(1)
    k = min(neighbours, len(xyz) - 1) + 1
    dist, _ = cKDTree(xyz).query(xyz, k=k)
    # 3D-GS: sqrt(clamp(mean squared distance, 1e-7)); the mean of squared distances, as simple-knn computes it
    mean_sq = np.maximum((dist[:, 1:] ** 2).mean(axis=1), 1e-7)
    return 0.5 * np.log(mean_sq)


def inverse_sigmoid(x: np.ndarray | torch.Tensor):
    """logit(x)."""
    if isinstance(x, torch.Tensor):
        return torch.log(x / (1 - x))
    return np.log(x / (1 - x))


PARAM_NAMES = ("means", "sh_dc", "sh_rest", "opacity_logits", "log_scales", "quats")


class GaussianModel:
    """Trainable Gaussians with their Adam state, which densification and pruning keep row-aligned.

    Attributes:
        params: name -> leaf tensor requiring grad: ``means`` [N, 3], ``sh_dc`` [N, 3], ``sh_rest`` [N, K, 3],
            ``opacity_logits`` [N], ``log_scales`` [N, 3], ``quats`` [N, 4].
        exp_avg, exp_avg_sq: Adam moments per parameter (same shapes).
        step: Adam step count (shared, as every tensor is stepped together).
    """

    def __init__(self, params: dict[str, torch.Tensor], betas=(0.9, 0.999), eps: float = 1e-15):
        self.params = {k: params[k].detach().float().contiguous().requires_grad_(True) for k in PARAM_NAMES}
        self.exp_avg = {k: torch.zeros_like(v) for k, v in self.params.items()}
        self.exp_avg_sq = {k: torch.zeros_like(v) for k, v in self.params.items()}
        self.betas, self.eps, self.step = betas, eps, 0

    @classmethod
    def from_points(cls, xyz: np.ndarray, rgb: np.ndarray, sh_degree: int, init_opacity: float) -> "GaussianModel":
        n = len(xyz)
        rest = (sh_degree + 1) ** 2 - 1
        return cls({
            "means": torch.from_numpy(xyz),
            "sh_dc": torch.from_numpy(rgb_to_sh_dc(rgb)),
            "sh_rest": torch.zeros(n, rest, 3),
            "opacity_logits": torch.full((n,), float(inverse_sigmoid(np.float64(init_opacity)))),
            "log_scales": torch.from_numpy(np.repeat(initial_log_scales(xyz)[:, None], 3, axis=1)),
            "quats": torch.tensor([1.0, 0.0, 0.0, 0.0]).repeat(n, 1),
        })  # fmt: skip

    @classmethod
    def from_cloud(cls, cloud: GaussianCloud) -> "GaussianModel":
        return cls({k: torch.from_numpy(np.asarray(getattr(cloud, k), np.float32)) for k in PARAM_NAMES})

    def __len__(self) -> int:
        return len(self.params["means"])

    def to_cloud(self) -> GaussianCloud:
        p = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in self.params.items()}
        quats = p["quats"] / np.linalg.norm(p["quats"], axis=1, keepdims=True)
        return GaussianCloud(p["means"], p["sh_dc"], p["sh_rest"], p["opacity_logits"], p["log_scales"], quats)

    @property
    def sh_degree(self) -> int:
        return int(round(math.sqrt(self.params["sh_rest"].shape[1] + 1))) - 1

    def adam_step(self, lrs: dict[str, float]) -> None:
        """One Adam update of every parameter with a gradient (3D-GS uses torch Adam, eps 1e-15)."""
        self.step += 1
        beta1, beta2 = self.betas
        correction1 = 1 - beta1**self.step
        correction2 = 1 - beta2**self.step
        with torch.no_grad():
            for name, param in self.params.items():
                if param.grad is None or lrs[name] == 0:
                    continue
                grad = param.grad
                self.exp_avg[name].mul_(beta1).add_(grad, alpha=1 - beta1)
                self.exp_avg_sq[name].mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
                denom = (self.exp_avg_sq[name] / correction2).sqrt_().add_(self.eps)
                param.addcdiv_(self.exp_avg[name], denom, value=-lrs[name] / correction1)
                param.grad = None

    def keep(self, mask: torch.Tensor) -> None:
        """Keeps the Gaussians where ``mask`` is True, with their optimiser state. [N] bool."""
        for store in (self.exp_avg, self.exp_avg_sq):
            for name in store:
                store[name] = store[name][mask].contiguous()
        self.params = {k: v.detach()[mask].contiguous().requires_grad_(True) for k, v in self.params.items()}

    def append(self, new: dict[str, torch.Tensor]) -> None:
        """Adds Gaussians with fresh (zero) optimiser state. ``new`` holds every parameter name."""
        for name in PARAM_NAMES:
            self.exp_avg[name] = torch.cat([self.exp_avg[name], torch.zeros_like(new[name])])
            self.exp_avg_sq[name] = torch.cat([self.exp_avg_sq[name], torch.zeros_like(new[name])])
        self.params = {
            k: torch.cat([v.detach(), new[k].to(v.dtype)]).contiguous().requires_grad_(True)
            for k, v in self.params.items()
        }

    def reset_opacity(self, ceiling: float = 0.01) -> None:
        """Sets every opacity to at most ``ceiling`` and clears its Adam state, as 3D-GS's reset does."""
        with torch.no_grad():
            limit = float(inverse_sigmoid(np.float64(ceiling)))
            self.params["opacity_logits"].clamp_(max=limit)
        self.exp_avg["opacity_logits"].zero_()
        self.exp_avg_sq["opacity_logits"].zero_()

    def colors(self, world_to_camera: torch.Tensor) -> torch.Tensor:
        """Per-Gaussian RGB seen from a camera (degree 0: view-independent), clamped at 0 as 3D-GS. [N, 3]."""
        if self.sh_degree == 0:
            return torch.clamp_min(self.params["sh_dc"] * SH_C0 + 0.5, 0.0)
        from pointgs_stages.splat.sh import eval_sh

        rotation, translation = world_to_camera[:3, :3], world_to_camera[:3, 3]
        centre = (-rotation.T @ translation).to(self.params["means"].dtype)
        coeffs = torch.cat([self.params["sh_dc"][:, None, :], self.params["sh_rest"]], dim=1)
        return eval_sh(self.sh_degree, coeffs, self.params["means"] - centre)

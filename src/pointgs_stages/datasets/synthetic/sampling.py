"""Sampling of a synthetic room: area-proportional points on the visible surfaces, scanner noise and shading.

Surfaces inside or touching another solid and faces pressed against the room's shell are removed, then exactly
the requested number of points is drawn; positions get noise along the normal and isotropic noise, colours get
shading from a light under the ceiling and noise.
"""

from __future__ import annotations

import math

import numpy as np

from pointgs_stages.datasets.synthetic.materials import _texture
from pointgs_stages.datasets.synthetic.shell import _RoomShell

NORMAL_NOISE_M = 0.004  # scanner range noise, along the surface normal
ISOTROPIC_NOISE_M = 0.0015
CONTACT_EPS_M = 0.008  # a surface this close to another solid counts as touching it (hidden)
SHELL_CULL_M = 0.015  # furniture faces this close to the floor, ceiling or a wall are pressed against it


class _Sampling(_RoomShell):
    """Draws the room's visible, noisy, shaded points."""

    def sample(self, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exactly ``count`` visible surface points: positions [count, 3], colours [count, 3] u8, instances [count]."""
        rng = self.rng
        areas = np.array([s.area() for s in self.surfaces])
        oversample = 1.3
        for _ in range(6):
            density = count * oversample / areas.sum()
            points, normals, colours, instance = self._sample_visible(rng, density)
            if len(points) >= count:
                break
            oversample *= 1.1 * count / max(len(points), 1)
        else:  # pragma: no cover - only if nearly everything were hidden
            raise RuntimeError("synthetic room: too few visible points")
        keep = np.sort(rng.choice(len(points), count, replace=False))
        points, normals, colours, instance = points[keep], normals[keep], colours[keep], instance[keep]
        points = points + normals * rng.normal(0, NORMAL_NOISE_M, (count, 1))
        points = points + rng.normal(0, ISOTROPIC_NOISE_M, (count, 3))
        colours = colours * self._shading(points, normals)[:, None]
        colours = colours * rng.normal(1.0, 0.03, (count, 1)) + rng.normal(0, 4.0, (count, 3))
        return points, np.clip(np.rint(colours), 0, 255).astype(np.uint8), instance

    def _sample_visible(self, rng, density):
        """Samples every surface at ``density`` points/m^2 and drops the hidden points."""
        chunks, counts = [], []
        for surface in self.surfaces:
            n = int(math.ceil(surface.area() * density))
            points, normals, local = surface.sample(rng, n)
            chunks.append((points, np.array(normals), _texture(surface, local, rng),
                           np.full(n, surface.instance, np.int32), np.full(n, surface.cull, bool)))  # fmt: skip
            counts.append(n)
        points, normals, colours, instance, cull = (np.concatenate([c[i] for c in chunks]) for i in range(5))
        offsets = np.concatenate([[0], np.cumsum(counts)])
        visible = np.ones(len(points), bool)
        # each box is tested only against the points of surfaces whose bounds meet it (and that it does not own)
        surface_lo, surface_hi = (np.array(b) for b in zip(*(s.bounds() for s in self.surfaces)))
        owners = np.array([s.owner for s in self.surfaces])
        for i, box in enumerate(self.boxes):
            lo, hi = box.bounds()
            meets = np.all((surface_lo < hi + CONTACT_EPS_M) & (surface_hi > lo - CONTACT_EPS_M), axis=1)
            for j in np.flatnonzero(meets & (owners != i)):
                span = slice(offsets[j], offsets[j + 1])
                visible[span] &= ~box.contains(points[span], CONTACT_EPS_M)
        lo = np.full(3, SHELL_CULL_M)
        hi = np.array([self.length, self.width, self.height]) - SHELL_CULL_M
        visible &= ~cull | np.all((points > lo) & (points < hi), axis=1)
        return points[visible], normals[visible], colours[visible], instance[visible]

    def _shading(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        light = np.array([self.length / 2, self.width / 2, self.height - 0.3])
        to_light = light - points
        distance = np.linalg.norm(to_light, axis=1)
        lambert = np.abs(np.sum(normals * to_light, axis=1)) / np.maximum(distance, 1e-6)
        return (0.62 + 0.38 * lambert) * (1.0 - 0.03 * distance)

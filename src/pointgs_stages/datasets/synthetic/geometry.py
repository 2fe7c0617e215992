"""Geometry of the synthetic rooms: sampled surfaces (rectangles, cylinder sides, disks) and solid boxes.

A :class:`_Surface` draws uniform points with their normals and local coordinates (for textures); a :class:`_Box`
is an oriented solid that hides the points of other surfaces inside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class _Surface:
    """A sampled surface: ``rect`` (origin + a*u + b*v, normal u x v), ``cyl`` (side) or ``disk`` (top, facing +z)."""

    kind: str
    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    instance: int
    owner: int  # the occluder this surface bounds (never hidden by it); -1 for none
    colour: np.ndarray
    pattern: tuple = ()
    cull: bool = True  # hidden where pressed against the room shell

    def area(self) -> float:
        if self.kind == "rect":
            return float(np.linalg.norm(_cross(self.u, self.v)))
        radius, height = float(self.u[0]), float(self.u[1])
        return 2 * math.pi * radius * height if self.kind == "cyl" else math.pi * radius**2

    def sample(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Uniform points on the surface: positions [n, 3], normals [n, 3], local coordinates in metres [n, 2]."""
        a, b = rng.random(n), rng.random(n)
        if self.kind == "rect":
            points = self.origin + a[:, None] * self.u + b[:, None] * self.v
            normal = _cross(self.u, self.v)
            normals = np.broadcast_to(normal / np.linalg.norm(normal), (n, 3))
            local = np.stack([a * np.linalg.norm(self.u), b * np.linalg.norm(self.v)], axis=1)
            return points, normals, local
        radius, height = float(self.u[0]), float(self.u[1])
        theta = 2 * math.pi * a
        if self.kind == "cyl":
            normals = np.stack([np.cos(theta), np.sin(theta), np.zeros(n)], axis=1)
            points = self.origin + radius * normals + (b * height)[:, None] * np.array([0.0, 0.0, 1.0])
            return points, normals, np.stack([theta * radius, b * height], axis=1)
        r = radius * np.sqrt(b)
        offsets = np.stack([r * np.cos(theta), r * np.sin(theta), np.zeros(n)], axis=1)
        return self.origin + offsets, np.broadcast_to(np.array([0.0, 0.0, 1.0]), (n, 3)), offsets[:, :2]


    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned 3D bounds (lo, hi) of the surface."""
        if self.kind == "rect":
            corners = self.origin + np.array([[0, 0], [1, 0], [0, 1], [1, 1]], float) @ np.stack([self.u, self.v])
            return corners.min(axis=0), corners.max(axis=0)
        radius, height = float(self.u[0]), float(self.u[1])
        top = height if self.kind == "cyl" else 0.0
        return self.origin - [radius, radius, 0.0], self.origin + [radius, radius, top]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross is slow on single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@dataclass
class _Box:
    """An oriented solid box that hides other surfaces inside it (yaw about z)."""

    centre: np.ndarray
    half: np.ndarray
    yaw: float

    def axes(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])

    def contains(self, points: np.ndarray, eps: float) -> np.ndarray:
        local = np.abs((points - self.centre) @ self.axes().T)
        return np.all(local < self.half + eps, axis=1)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned 3D bounds (lo, hi)."""
        extent = np.abs(self.axes()).T @ self.half
        return self.centre - extent, self.centre + extent

    def footprint(self) -> tuple[float, float, float, float]:
        """Axis-aligned 2D bounds (xmin, ymin, xmax, ymax)."""
        ax = self.axes()
        ext = np.abs(ax[0, :2]) * self.half[0] + np.abs(ax[1, :2]) * self.half[1]
        return (self.centre[0] - ext[0], self.centre[1] - ext[1], self.centre[0] + ext[0], self.centre[1] + ext[1])


def _overlap(a, b, margin: float = 0.0) -> bool:
    return a[0] < b[2] + margin and b[0] < a[2] + margin and a[1] < b[3] + margin and b[1] < a[3] + margin

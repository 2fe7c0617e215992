"""Materials of the synthetic rooms: colour palettes of real indoor materials, colour jitter and surface textures.

:func:`_texture` applies a surface's pattern (floor and ceiling tiles, wood grain, smooth paint, board frames with
marker strokes, window frames, mullions and glass) to the base colour of its sampled points.
"""

from __future__ import annotations

import math

import numpy as np

from pointgs_stages.datasets.synthetic.geometry import _Surface


def _jitter(rng: np.random.Generator, colour, spread: float = 8.0) -> np.ndarray:
    return np.clip(np.asarray(colour, float) + rng.normal(0, spread, 3), 0, 255)


# palettes (RGB 0-255) of real indoor materials
_WALL = [(196, 188, 170), (176, 182, 186), (205, 196, 178), (186, 178, 160), (170, 175, 160)]
_FLOOR = [(96, 100, 112), (128, 118, 104), (150, 140, 120), (84, 92, 100), (118, 100, 84)]
_CEILING = [(214, 214, 208), (222, 220, 212), (204, 206, 204)]
_WOOD = [(168, 122, 80), (140, 96, 60), (186, 150, 108), (96, 70, 50), (204, 198, 186)]
_CHAIR = [(42, 42, 48), (52, 70, 128), (138, 44, 42), (92, 92, 98), (40, 90, 80)]
_SOFA = [(120, 62, 52), (62, 82, 112), (140, 132, 112), (72, 92, 72), (60, 60, 64)]
_DOOR = [(140, 96, 62), (118, 120, 126), (170, 130, 90), (200, 200, 196)]
_METAL = (150, 150, 156)
_BOARD = (234, 236, 238)
_BOARD_FRAME = (150, 156, 162)
_GLASS = (150, 172, 188)
_WINDOW_FRAME = (226, 226, 224)


def _texture(surface: _Surface, local: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Base colour of points on a surface with its pattern applied. [n, 3] float."""
    n = len(local)
    colour = np.broadcast_to(surface.colour, (n, 3)).astype(float)
    if not surface.pattern:
        return colour
    kind = surface.pattern[0]
    if kind == "grid":
        period, line, darker = surface.pattern[1:]
        phase = np.mod(local, period)
        on_line = np.any((phase < line) | (phase > period - line), axis=1)
        tile = np.floor(local / period).astype(int).sum(axis=1) % 2
        colour = colour * (1.0 + 0.03 * (2 * tile - 1))[:, None]
        colour[on_line] *= darker
    elif kind == "wood":
        grain = 1.0 + 0.07 * np.sin(2 * math.pi * (local[:, 1] / 0.05 + 0.8 * np.sin(local[:, 0] / 0.3)))
        colour = colour * grain[:, None]
    elif kind == "smooth":
        phase = surface.colour.sum()  # a fixed, surface-specific phase
        colour = colour * (1.0 + 0.04 * np.sin(local[:, 0] * 1.3 + phase) * np.sin(local[:, 1] * 0.9 + phase))[:, None]
    elif kind == "frame":
        height, width, border, frame_colour = surface.pattern[1:]
        on_frame = (local[:, 0] < border) | (local[:, 0] > height - border)
        on_frame |= (local[:, 1] < border) | (local[:, 1] > width - border)
        colour[on_frame] = frame_colour
        # faint marker strokes on the white surface
        strokes = (np.abs(np.sin(local[:, 1] * 9.0 + 2.0 * np.sin(local[:, 0] * 5.0))) < 0.04) & ~on_frame
        colour[strokes] *= 0.55
    elif kind == "window":
        height, width, frame_colour, mullions = surface.pattern[1:]
        border = 0.05
        on_frame = (local[:, 0] < border) | (local[:, 0] > height - border)
        on_frame |= (local[:, 1] < border) | (local[:, 1] > width - border)
        for i in range(1, mullions + 1):
            on_frame |= np.abs(local[:, 1] - i * width / (mullions + 1)) < border / 2
        glass = ~on_frame
        # glass returns sparse, noisy colours (reflections of the sky and the room)
        colour[glass] = colour[glass] * (0.8 + 0.35 * local[glass, 0:1] / height) + rng.normal(0, 18, (glass.sum(), 3))
        colour[on_frame] = frame_colour
    return colour

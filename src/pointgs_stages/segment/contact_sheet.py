"""The segment stage's contact sheet PNG: a few views with their mask boundaries per level."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from pointgs_stages.io.h5 import atomic_path
from pointgs_stages.io.masks import rle_decode
from pointgs_stages.segment.config import UNKNOWN_LEVEL, SegmentConfig
from pointgs_stages.segment.views import RenderInfo, _EncodedView, _read_view


def write_contact_sheet(
    path: Path, renders: Path, results: list[_EncodedView], info: RenderInfo, config: SegmentConfig
) -> None:
    """Writes a PNG: one row per shown view, columns = the render and its masks per level (boundaries in white).

    A graph level's tile shows that level's partition: its own masks plus the finer masks that did not grow
    (stored once, at their finest level); ``n`` counts the masks stored at that level, ``of`` the tile's regions.
    SAM masks (level -1) are drawn largest first, so small masks stay visible on top of large ones.
    """
    shown = [r for r in results][:: max(1, len(results) // max(1, config.contact_sheet_views))]
    shown = shown[: config.contact_sheet_views]
    level_values = sorted({int(v) for r in results for v in r.levels}) or (
        [UNKNOWN_LEVEL] if config.masker == "sam" else list(range(len(config.levels)))
    )
    tile_h = min(info.height, 256)
    tile_w = max(1, int(round(info.width * tile_h / info.height)))
    rng = np.random.default_rng(0)
    rows = []
    for result in shown:
        rgb, _, _ = _read_view(renders, result.view)
        base = rgb.astype(np.float32)
        dense = [rle_decode(r, info.height, info.width) for r in result.runs]
        colours = rng.uniform(60, 255, (len(dense), 3)).astype(np.float32)
        tiles = [_label_tile(rgb, f"view {result.view}", tile_w, tile_h)]
        for level in level_values:
            overlay = base * 0.45
            boundary = np.zeros((info.height, info.width), bool)
            if level == UNKNOWN_LEVEL:
                chosen = sorted(np.flatnonzero(result.levels == level), key=lambda i: -int(result.areas[i]))
            else:
                # Coarsest first; a finer mask inside an already drawn one belongs to that region at this level.
                candidates = sorted(
                    np.flatnonzero((result.levels <= level) & (result.levels >= 0)),
                    key=lambda i: (-int(result.levels[i]), -int(result.areas[i])),
                )
                covered = np.zeros((info.height, info.width), bool)
                chosen = []
                for i in candidates:
                    if not (dense[i] & covered).any():
                        chosen.append(i)
                        covered |= dense[i]
            for i in chosen:
                mask = dense[i]
                overlay[mask] = 0.45 * base[mask] + 0.55 * colours[i]
                boundary |= mask & ~cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
            overlay[boundary] = 255.0
            label = f"L{level} n={int(np.sum(result.levels == level))} of {len(chosen)}"
            tiles.append(_label_tile(overlay.astype(np.uint8), label, tile_w, tile_h))
        rows.append(np.concatenate(tiles, axis=1))
    if not rows:
        rows = [np.zeros((tile_h, tile_w, 3), np.uint8)]
    sheet = np.concatenate(rows, axis=0)
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    if not ok:  # pragma: no cover - encoding a uint8 image does not fail
        raise RuntimeError("PNG encoding failed")
    with atomic_path(path) as tmp:
        tmp.write_bytes(encoded.tobytes())


def _label_tile(image: np.ndarray, text: str, width: int, height: int) -> np.ndarray:
    if image.shape[:2] != (height, width):
        image = cv2.resize(image, (width, height), interpolation=cv2.INTER_NEAREST)
    tile = np.ascontiguousarray(image).copy()
    cv2.putText(tile, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(tile, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return tile

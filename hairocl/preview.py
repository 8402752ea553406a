"""Pictures of captures and results: contact sheets of the input views, label overlays."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .capture import Capture
from .io import to_rgb_float, write_png

LABEL_COLOURS = np.array([[0, 0, 0], [0.9, 0.7, 0.55], [0.85, 0.25, 0.1]])


def _tile(images: list[np.ndarray], names: list[str], columns: int, tile_w: int) -> np.ndarray:
    import cv2
    h0, w0 = images[0].shape[:2]
    tile_h = int(round(tile_w * h0 / w0))
    rows = math.ceil(len(images) / columns)
    sheet = np.full((rows * tile_h, columns * tile_w, 3), 0.1, dtype=np.float32)
    for i, (img, name) in enumerate(zip(images, names)):
        r, c = divmod(i, columns)
        t = cv2.resize(img, (tile_w, tile_h), interpolation=cv2.INTER_AREA)
        sheet[r * tile_h:(r + 1) * tile_h, c * tile_w:(c + 1) * tile_w] = t
    sheet = np.clip(sheet * 255 + 0.5, 0, 255).astype(np.uint8)
    for i, name in enumerate(names):
        r, c = divmod(i, columns)
        cv2.putText(sheet, name, (c * tile_w + 4, r * tile_h + 14), cv2.FONT_HERSHEY_SIMPLEX,
                    0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return sheet


def contact_sheet(capture: Capture, out: str | Path, frame: int = 0, columns: int = 4,
                  tile_width: int = 320, labels: bool = False) -> Path:
    """Every camera's view of one frame in a grid (optionally with its labels beside)."""
    imgs, names = [], []
    for j, cam in enumerate(capture.cameras):
        img = to_rgb_float(capture.image(j, frame))
        if labels:
            m = capture.mask(j, frame)
            if m is not None:
                img = np.concatenate([img, LABEL_COLOURS[m].astype(np.float32)], axis=1)
        imgs.append(img)
        names.append(f"{cam.name}  frame {capture.frames[frame]}")
    sheet = _tile(imgs, names, min(columns, len(imgs)), tile_width * (2 if labels else 1))
    return write_png(out, sheet)


def orientation_picture(theta: np.ndarray, confidence: np.ndarray) -> np.ndarray:
    """RGB float [H, W, 3]: hue = strand angle (doubled, so 0 and pi match), value = confidence."""
    import cv2
    c = confidence / max(float(np.percentile(confidence[confidence > 0], 95))
                         if np.any(confidence > 0) else 1.0, 1e-12)
    hsv = np.stack([np.degrees(theta) * 2.0, np.ones_like(theta), np.clip(c, 0, 1)], axis=-1)
    return cv2.cvtColor(hsv.astype(np.float32), cv2.COLOR_HSV2RGB)


def orientation_sheet(images: list[np.ndarray], names: list[str], out: str | Path,
                      columns: int = 4, tile_width: int = 320) -> Path:
    """A grid of orientation pictures (one per view)."""
    return write_png(out, _tile(images, names, min(columns, len(images)), tile_width))

"""Backward optical flow per camera between frames: the input of growth's position term E_F.

Hair texture is locally one-dimensional, so of a flow vector only its component across the
strand says anything (the aperture problem); the observer takes just that component, in the
cameras that see a tip, as a plane constraint on how far the tip moved (kernels/grow.cl).
Flow is OpenCV's DIS on 8-bit luminance, from frame k back to k - 1 (so it is read where the
tip is in frame k); frame 0 has none.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

from .capture import Capture
from .config import GrowthConfig
from .io import to_gray_float

PRESETS = ("ultrafast", "fast", "medium")


def uses_flow(cfg: GrowthConfig, frames: int) -> bool:
    """Whether growth has E_F: its weight is on and there are two frames for it to tie."""
    return cfg.alpha5 > 0 and frames > 1


def flow_key(cfg: GrowthConfig) -> str:
    """What the flow arrays depend on besides the images (stored beside them)."""
    return json.dumps({"method": "dis", "preset": cfg.flow_preset, "direction": "backward"})


def flow_stamp(maps_hash: str, cfg: GrowthConfig) -> str:
    """The stamp of OUT/stages/flow.npz: the maps' hash (capture, code) and the flow settings."""
    return f"{maps_hash}:{hashlib.sha256(flow_key(cfg).encode()).hexdigest()[:16]}"


def _gray8(image: np.ndarray) -> np.ndarray:
    return np.clip(to_gray_float(image) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def backward_flow(capture: Capture, cfg: GrowthConfig | None = None,
                  progress: bool = False) -> np.ndarray:
    """float16 [F, C, H, W, 2]: for each pixel of frame k, where it was in frame k - 1
    (pixels, x then y); zeros in frame 0."""
    import cv2
    cfg = cfg or GrowthConfig()
    if cfg.flow_preset not in PRESETS:
        raise ValueError(f"growth.flow_preset = '{cfg.flow_preset}': expected one of "
                         f"{', '.join(PRESETS)}")
    preset = getattr(cv2, f"DISOPTICAL_FLOW_PRESET_{cfg.flow_preset.upper()}")
    F, C = capture.n_frames, capture.n_cameras
    H = max(c.height for c in capture.cameras)
    W = max(c.width for c in capture.cameras)
    out = np.zeros((F, C, H, W, 2), np.float16)
    bar = None
    if progress and F > 1:
        from .progress import bar as progress_bar
        bar = progress_bar(total=(F - 1) * C, desc="flow", unit="pair")
    dis = cv2.DISOpticalFlow_create(preset)
    for j in range(C):
        later = _gray8(capture.image(j, 0))
        for k in range(1, F):
            earlier, later = later, _gray8(capture.image(j, k))
            f = dis.calc(later, earlier, None)
            h, w = f.shape[:2]
            out[k, j, :h, :w] = f
            if bar:
                bar.update()
    if bar:
        bar.close()
    return out

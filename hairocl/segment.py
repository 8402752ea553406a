"""Silhouette and hair masks by HSV chroma keying (paper §3.1, §4).

A background key (hue near the screen's, saturated enough, not dark) separates the
subject from the screen; within the subject a skin key (hue, saturation band, not
dark) separates skin; the rest, and every very dark pixel, is hair. Masks that the
capture provides win over keying. Labels: 0 background, 1 skin, 2 hair.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .capture import Capture
from .config import Config, SegmentConfig
from .errors import CaptureError
from .io import to_rgb_float

BACKGROUND, SKIN, HAIR = 0, 1, 2


def _hue_distance(h: np.ndarray, centre: float) -> np.ndarray:
    d = np.abs(h - centre) % 360.0
    return np.minimum(d, 360.0 - d)


def key_image(image: np.ndarray, cfg: SegmentConfig | None = None) -> np.ndarray:
    """Labels [H, W] uint8 of one image (grey, RGB or RGBA; uint8, uint16 or float)."""
    import cv2
    cfg = cfg or SegmentConfig()
    rgb = np.clip(to_rgb_float(image), 0.0, 1.0)
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)  # float input: H in degrees, S and V in [0, 1]
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    background = ((_hue_distance(h, cfg.background_hue) <= cfg.background_hue_tol)
                  & (s >= cfg.background_min_saturation) & (v >= cfg.background_min_value))
    dark = v < cfg.dark_value
    skin = ((_hue_distance(h, cfg.skin_hue) <= cfg.skin_hue_tol)
            & (s >= cfg.skin_min_saturation) & (s <= cfg.skin_max_saturation)
            & (v >= cfg.skin_min_value) & ~dark)
    labels = np.full(h.shape, HAIR, np.uint8)
    labels[skin] = SKIN
    labels[background & ~dark] = BACKGROUND
    return labels


def capture_segment_config(capture: Capture, config: Config | SegmentConfig | None) -> SegmentConfig:
    """The keying settings: the config's, with the capture's ``[chroma]`` table over them."""
    base = config.segment if isinstance(config, Config) else (config or SegmentConfig())
    fields = {f.name for f in dataclasses.fields(SegmentConfig)}
    unknown = set(capture.chroma) - fields
    if unknown:
        raise CaptureError(capture.path / "capture.toml",
                           f"[chroma] has unknown keys {', '.join(sorted(unknown))} "
                           f"(known: {', '.join(sorted(fields))})")
    return dataclasses.replace(base, **{k: float(v) for k, v in capture.chroma.items()})


def segment(capture: Capture, config: Config | SegmentConfig | None = None,
            progress: bool = False) -> np.ndarray:
    """Labels uint8 [cameras, frames, H, W]: the capture's masks where given, else keying."""
    cfg = capture_segment_config(capture, config)
    H = max(c.height for c in capture.cameras)
    W = max(c.width for c in capture.cameras)
    if any((c.height, c.width) != (H, W) for c in capture.cameras):
        raise CaptureError(capture.path / "cameras.json",
                           "cameras of different image sizes need per-camera label arrays; "
                           "hairocl.segment stacks them and needs one size")
    out = np.zeros((capture.n_cameras, capture.n_frames, H, W), np.uint8)
    jobs = [(j, k) for j in range(capture.n_cameras) for k in range(capture.n_frames)]
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(jobs), desc="segment", unit="img")
    for j, k in jobs:
        m = capture.mask(j, k)
        out[j, k] = m if m is not None else key_image(capture.image(j, k), cfg)
        if bar:
            bar.update()
    if bar:
        bar.close()
    return out

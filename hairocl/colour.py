"""Each hair's colour as the cameras see it, for the result files' displayColor.

Along each hair (frame 0, every ``STEP``-th point), every camera that has the point in
view and labels its pixel hair gives that pixel's colour; a hair's colour is the
per-channel median of those samples (hair seen over skin or background, or hidden behind
other hair of another colour, is outvoted). A hair no camera saw takes the median of all
hairs. Colours are linear RGB in [0, 1] (8- and 16-bit images are sRGB-decoded; EXR is
linear already), as USD's displayColor means them.
"""

from __future__ import annotations

import numpy as np

from .capture import Capture
from .io import to_rgb_float

STEP = 4            # every STEP-th point of a hair is sampled
HAIR = 2            # the segmentation's hair label
GREY = (0.18, 0.18, 0.18)   # a hair's colour when no camera saw any hair at all


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """The sRGB transfer function undone (IEC 61966-2-1)."""
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_image(image: np.ndarray) -> np.ndarray:
    """An image as stored, as linear RGB float32 in [0, 1]."""
    rgb = to_rgb_float(image)
    if np.asarray(image).dtype.kind in "ui":
        rgb = srgb_to_linear(rgb)
    return np.clip(rgb, 0.0, 1.0).astype(np.float32)


def _samples(positions: np.ndarray, count: np.ndarray, frame: int, step: int
             ) -> tuple[np.ndarray, np.ndarray]:
    """Points [N, 3] along every hair and the hair each belongs to [N]."""
    idx = np.arange(0, positions.shape[2], step)
    hh, ll = np.nonzero(idx[None, :] < np.asarray(count)[:, None])
    pts = positions[hh, frame, idx[ll]].astype(np.float64)
    ok = np.all(np.isfinite(pts), axis=1)
    return pts[ok], hh[ok]


def view_colours(capture: Capture, positions: np.ndarray, count: np.ndarray,
                 labels: np.ndarray | None = None, frame: int = 0, step: int = STEP
                 ) -> np.ndarray:
    """[R, 3] linear RGB per hair of positions [R, F, P, 3] (the first count[r] points).
    labels [C, F, H, W]: a sample counts only on a hair pixel (None: every pixel in view)."""
    R = len(count)
    pts, owner = _samples(positions, count, frame, step)
    hairs, cols = [], []
    for j, cam in enumerate(capture.cameras):
        ok = cam.in_view(pts)
        if not ok.any():
            continue
        uv = np.rint(cam.project(pts[ok])).astype(np.int64)
        u = np.clip(uv[:, 0], 0, cam.width - 1)
        v = np.clip(uv[:, 1], 0, cam.height - 1)
        keep = np.ones(len(u), bool) if labels is None else labels[j, frame][v, u] == HAIR
        img = linear_image(capture.image(j, frame))
        hairs.append(owner[ok][keep])
        cols.append(img[v[keep], u[keep]])
    out = np.empty((R, 3), np.float32)
    if not hairs or not sum(len(h) for h in hairs):
        out[:] = GREY
        return out
    h = np.concatenate(hairs)
    c = np.concatenate(cols)
    order = np.argsort(h, kind="stable")
    h, c = h[order], c[order]
    starts = np.searchsorted(h, np.arange(R))
    ends = np.searchsorted(h, np.arange(R), side="right")
    out[:] = np.median(c, axis=0)
    for r in np.flatnonzero(ends > starts):
        out[r] = np.median(c[starts[r]:ends[r]], axis=0)
    return out

"""Rendering a synthetic view: green screen, shaded head, anti-aliased shaded strands.

Strands are sampled at under half a pixel and splatted bilinearly. Each sample carries
coverage (width × projected spacing) and a Kajiya–Kay shaded colour, so the texture
runs along the strands. Occlusion: samples behind the head's depth are dropped, and
overlapping strands are blended with weights that fall off exponentially with depth
(a soft z-buffer: the nearest strand dominates), then composited over head or screen.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cameras import Camera
from .head import EllipsoidHead

GREEN = np.array([0.16, 0.55, 0.20])
SKIN = np.array([0.86, 0.60, 0.48])
DEPTH_FALLOFF = 2.5e-3      # m: soft z-buffer scale between overlapping strands
HAIR_ALPHA = 0.5            # a pixel is labelled hair when strand coverage passes this
SAMPLE_SPACING = 1.2        # px between strand samples: each splats a 2 px bilinear footprint


@dataclass
class HeadView:
    """Per-camera, frame-independent head buffers."""

    depth: np.ndarray   # [H, W] camera z of the head surface (inf where none)
    shade: np.ndarray   # [H, W, 3] shaded skin over the green screen


def head_view(cam: Camera, head: EllipsoidHead, light: np.ndarray) -> HeadView:
    """Depth and shaded colour of the head (and screen) for one camera."""
    H, W = cam.height, cam.width
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = cam.pixel_rays(np.stack([u, v], axis=-1)).reshape(-1, 3)
    eye = cam.center
    t, n = head.hit(np.broadcast_to(eye, rays.shape), rays)
    hit = np.isfinite(t)
    pts = eye + rays * np.where(hit, t, 0.0)[:, None]
    depth = np.where(hit, (pts - eye) @ cam.forward, np.inf).reshape(H, W)
    lam = np.clip(n @ light, 0, 1)
    rim = np.clip(1 + (n * rays).sum(1), 0, 1) ** 3
    skin = SKIN[None, :] * (0.35 + 0.65 * lam[:, None]) + 0.05 * rim[:, None]
    grad = 0.85 + 0.3 * (v.reshape(-1) / H)
    screen = GREEN[None, :] * grad[:, None]
    col = np.where(hit[:, None], skin, screen).reshape(H, W, 3)
    return HeadView(depth, col)


def _shade(tangent: np.ndarray, light: np.ndarray, view: np.ndarray,
           base: np.ndarray) -> np.ndarray:
    """Kajiya–Kay diffuse and specular for unit tangents, per sample."""
    tl = tangent @ light
    tv = np.sum(tangent * view, axis=1)
    sin_l = np.sqrt(np.clip(1 - tl * tl, 0, 1))
    sin_v = np.sqrt(np.clip(1 - tv * tv, 0, 1))
    spec = np.clip(tl * tv + sin_l * sin_v, 0, 1) ** 40
    return base * (0.3 + 0.9 * sin_l)[:, None] + 0.35 * spec[:, None]


def render_view(cam: Camera, hv: HeadView, positions: np.ndarray, colours: np.ndarray,
                light: np.ndarray, width_px: float, rng: np.random.Generator,
                noise: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """One image (uint8 RGB) and its labels (0 background, 1 skin, 2 hair).

    positions: [S, P, 3] one frame of strands (NaN past each end); colours [S, 3].
    """
    H, W = cam.height, cam.width
    S, P, _ = positions.shape
    flat = positions.reshape(-1, 3)
    ok_pt = np.isfinite(flat[:, 0])
    uv_all = np.full((S * P, 2), np.nan)
    z_all = np.full(S * P, np.nan)
    uv_all[ok_pt], z_all[ok_pt] = cam.project(flat[ok_pt], return_depth=True)
    uv_all, z_all = uv_all.reshape(S, P, 2), z_all.reshape(S, P)
    valid = np.isfinite(positions[:, :-1, 0]) & np.isfinite(positions[:, 1:, 0]) \
        & (z_all[:, :-1] > 0) & (z_all[:, 1:] > 0)
    sidx = np.nonzero(valid)
    a, b = positions[:, :-1][sidx], positions[:, 1:][sidx]
    uva, uvb = uv_all[:, :-1][sidx], uv_all[:, 1:][sidx]
    za, zb = z_all[:, :-1][sidx], z_all[:, 1:][sidx]
    tang = b - a
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    view = cam.center - 0.5 * (a + b)
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    col_seg = _shade(tang, light, view, colours[sidx[0]]).astype(np.float32)
    # sub-samples in the image (a 2 mm segment is flat there), each segment's own count,
    # so that samples sit at most SAMPLE_SPACING apart
    seg_px = np.linalg.norm(uvb - uva, axis=1)
    counts = np.clip(np.ceil(seg_px / SAMPLE_SPACING), 1, 16).astype(np.int64)
    seg_of = np.repeat(np.arange(len(seg_px)), counts)
    starts = np.cumsum(counts) - counts
    f = ((np.arange(len(seg_of)) - starts[seg_of] + 0.5) / counts[seg_of]).astype(np.float32)
    uva32, duv = uva.astype(np.float32), (uvb - uva).astype(np.float32)
    u = uva32[seg_of, 0] + duv[seg_of, 0] * f
    v = uva32[seg_of, 1] + duv[seg_of, 1] * f
    z = za[seg_of] + (zb - za)[seg_of] * f
    spacing = (seg_px / counts).astype(np.float32)[seg_of]
    inside = (u > -1) & (u < W) & (v > -1) & (v < H)
    ui = np.clip(np.rint(u), 0, W - 1).astype(np.int64)
    vi = np.clip(np.rint(v), 0, H - 1).astype(np.int64)
    inside &= z <= hv.depth[vi, ui] + 1e-4
    u, v, z, spacing = u[inside], v[inside], z[inside], spacing[inside]
    col = col_seg[seg_of[inside]]

    cover = width_px * spacing
    zref = np.median(z) if len(z) else 0.0
    wz = cover * np.exp(np.clip(-(z - zref) / DEPTH_FALLOFF, -700, 700)).astype(np.float32)
    fu0, fv0 = np.floor(u), np.floor(v)
    fu, fv = u - fu0, v - fv0
    # accumulate on a grid with a one-pixel border, so that all four bilinear corners of
    # a sample with -1 < u < W, -1 < v < H land inside it without bounds checks
    Wp = W + 2
    i00 = (fv0.astype(np.int64) + 1) * Wp + fu0.astype(np.int64) + 1
    idx = np.concatenate([i00, i00 + 1, i00 + Wp, i00 + Wp + 1])
    wb = np.concatenate([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv])
    n_bins = (H + 2) * Wp

    def acc(values: np.ndarray) -> np.ndarray:
        grid = np.bincount(idx, weights=np.tile(values, 4) * wb, minlength=n_bins)
        return grid.reshape(H + 2, Wp)[1:-1, 1:-1].ravel()

    acc_c = acc(cover)
    acc_w = acc(wz)
    acc_rgb = np.stack([acc(wz * col[:, c]) for c in range(3)])
    alpha = (1 - np.exp(-acc_c)).reshape(H, W)
    with np.errstate(invalid="ignore", divide="ignore"):
        hair = (acc_rgb / np.where(acc_w > 0, acc_w, 1)).T.reshape(H, W, 3)
    img = alpha[..., None] * hair + (1 - alpha[..., None]) * hv.shade
    img += rng.normal(0.0, noise, size=img.shape)
    img8 = np.clip(np.round(img * 255), 0, 255).astype(np.uint8)
    labels = np.where(alpha >= HAIR_ALPHA, 2, np.where(np.isfinite(hv.depth), 1, 0)).astype(np.uint8)
    return img8, labels

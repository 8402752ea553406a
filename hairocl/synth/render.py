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
from .looks import Look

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


def head_view(cam: Camera, head: EllipsoidHead, light: np.ndarray, look: Look | None = None
              ) -> HeadView:
    """Depth and shaded colour of the head (and screen) for one camera."""
    skin_rgb = SKIN if look is None else look.linear("skin")
    screen_rgb = GREEN if look is None else look.linear("screen")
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
    skin = skin_rgb[None, :] * (0.35 + 0.65 * lam[:, None]) + 0.05 * rim[:, None]
    grad = 0.85 + 0.3 * (v.reshape(-1) / H)
    screen = screen_rgb[None, :] * grad[:, None]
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


@dataclass
class _Samples:
    """Strand segments seen by one camera and their sub-pixel samples (head-culled)."""

    strand: np.ndarray    # [G] strand of each segment, and its first point
    point: np.ndarray
    a: np.ndarray         # [G, 3] segment ends (world)
    b: np.ndarray
    tangent: np.ndarray   # [G, 3] unit, root to tip
    view: np.ndarray      # [G, 3] unit, towards the camera
    seg: np.ndarray       # [N] segment of each sample
    f: np.ndarray         # [N] position along its segment, 0..1
    u: np.ndarray         # [N] image position, depth, and image length per sample (px)
    v: np.ndarray
    z: np.ndarray
    spacing: np.ndarray


def strand_samples(cam: Camera, hv: HeadView, positions: np.ndarray) -> _Samples:
    """Project the strands and cut each segment into samples under SAMPLE_SPACING apart."""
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
    return _Samples(sidx[0], sidx[1], a, b, tang, view, seg_of[inside], f[inside], u[inside],
                    v[inside], z[inside], spacing[inside])


class _Splat:
    """Bilinear accumulation of per-sample values onto the image grid."""

    def __init__(self, u: np.ndarray, v: np.ndarray, H: int, W: int):
        fu0, fv0 = np.floor(u), np.floor(v)
        fu, fv = u - fu0, v - fv0
        # a grid with a one-pixel border, so that all four bilinear corners of a sample
        # with -1 < u < W, -1 < v < H land inside it without bounds checks
        self.H, self.W, Wp = H, W, W + 2
        i00 = (fv0.astype(np.int64) + 1) * Wp + fu0.astype(np.int64) + 1
        self.idx = np.concatenate([i00, i00 + 1, i00 + Wp, i00 + Wp + 1])
        self.wb = np.concatenate([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv])
        self.n_bins = (H + 2) * Wp

    def __call__(self, values: np.ndarray) -> np.ndarray:
        grid = np.bincount(self.idx, weights=np.tile(values, 4) * self.wb,
                           minlength=self.n_bins)
        return grid.reshape(self.H + 2, self.W + 2)[1:-1, 1:-1].ravel()


def coverage(cam: Camera, hv: HeadView, positions: np.ndarray, width_m: float) -> np.ndarray:
    """Strand coverage [H, W] (pixel areas, before compositing) of strands ``width_m``
    wide: a strand's projected area (width x length in pixels), spread bilinearly."""
    sm = strand_samples(cam, hv, positions)
    sp = _Splat(sm.u, sm.v, cam.height, cam.width)
    return sp(_width_px(cam, sm.z, width_m) * sm.spacing).reshape(cam.height, cam.width)


def _width_px(cam: Camera, z: np.ndarray, width_m: float) -> np.ndarray:
    """A strand's width in pixels at depth z (the focal length in pixels x width / z)."""
    return (0.5 * (cam.K[0, 0] + cam.K[1, 1]) * width_m / np.maximum(z, 1e-6)).astype(np.float32)


def render_view(cam: Camera, hv: HeadView, positions: np.ndarray, colours: np.ndarray,
                light: np.ndarray, width_px: float, rng: np.random.Generator,
                noise: float = 0.01, look: Look | None = None,
                shadow: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One image (uint8 RGB) and its labels (0 background, 1 skin, 2 hair).

    positions: [S, P, 3] one frame of strands (NaN past each end); colours [S, 3].
    look: a photographic look renders strands at its true width with its shading and
    camera faults (None or 'classic': wisps of width_px); shadow: [S, P] the key light's
    transmittance at each point (:func:`light_transmittance`), photographic looks only.
    """
    if look is not None and look.photographic:
        return _render_photo(cam, hv, positions, colours, look, rng, shadow)
    sm = strand_samples(cam, hv, positions)
    col = _shade(sm.tangent, light, sm.view, colours[sm.strand]).astype(np.float32)[sm.seg]
    img, labels = _composite(sm, col, width_px * sm.spacing, hv)
    img += rng.normal(0.0, noise, size=img.shape)
    img8 = np.clip(np.round(img * 255), 0, 255).astype(np.uint8)
    return img8, labels


def _composite(sm: _Samples, col: np.ndarray, cover: np.ndarray, hv: HeadView
               ) -> tuple[np.ndarray, np.ndarray]:
    """Hair over head and screen: alpha from the summed coverage, colour blended by a soft
    z-buffer; labels from alpha. Returns the float image [H, W, 3] and the labels."""
    H, W = hv.depth.shape
    z = sm.z
    zref = np.median(z) if len(z) else 0.0
    wz = cover * np.exp(np.clip(-(z - zref) / DEPTH_FALLOFF, -700, 60)).astype(np.float32)
    acc = _Splat(sm.u, sm.v, H, W)
    acc_c = acc(cover)
    acc_w = acc(wz)
    acc_rgb = np.stack([acc(wz * col[:, c]) for c in range(3)])
    alpha = (1 - np.exp(-acc_c)).reshape(H, W)
    with np.errstate(invalid="ignore", divide="ignore"):
        hair = (acc_rgb / np.where(acc_w > 0, acc_w, 1)).T.reshape(H, W, 3)
    img = alpha[..., None] * hair + (1 - alpha[..., None]) * hv.shade
    labels = np.where(alpha >= HAIR_ALPHA, 2, np.where(np.isfinite(hv.depth), 1, 0)).astype(np.uint8)
    return img, labels

SHADOW_CELL = 1.5e-3   # m: the deep shadow map's cell, seen from the key light


def light_transmittance(positions: np.ndarray, light: np.ndarray, width_m: float,
                        opacity: float) -> np.ndarray:
    """[S, P] how much key light reaches each strand point through the hair in front of it
    (a deep opacity map: the fibres' coverage of each light-space cell, summed towards
    the light, gives exp(-opacity x coverage))."""
    S, P, _ = positions.shape
    flat = positions.reshape(-1, 3)
    ok = np.isfinite(flat[:, 0])
    out = np.ones(S * P)
    if not ok.any():
        return out.reshape(S, P)
    p = flat[ok]
    L = light / np.linalg.norm(light)
    a = np.array([1.0, 0, 0]) if abs(L[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(L, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(L, e1)
    cx = np.floor(p @ e1 / SHADOW_CELL).astype(np.int64)
    cy = np.floor(p @ e2 / SHADOW_CELL).astype(np.int64)
    cell = (cx - cx.min()) * (cy.max() - cy.min() + 1) + (cy - cy.min())
    t = p @ L                                      # larger: nearer the light
    seg = np.linalg.norm(np.diff(positions, axis=1), axis=2)
    seg = np.nan_to_num(np.concatenate([seg, seg[:, -1:]], axis=1).reshape(-1)[ok], nan=0.0)
    cover = width_m * seg / SHADOW_CELL ** 2
    order = np.lexsort((-t, cell))
    c_sorted, cov_sorted = cell[order], cover[order]
    csum = np.cumsum(cov_sorted)
    first = np.r_[True, c_sorted[1:] != c_sorted[:-1]]
    group_start = np.maximum.accumulate(np.where(first, np.arange(len(order)), 0))
    before = csum - cov_sorted - (csum[group_start] - cov_sorted[group_start])
    tau = np.empty(len(order))
    tau[order] = before
    out[ok] = np.exp(-opacity * tau)
    return out.reshape(S, P)


def _shade_photo(s: _Samples, base: np.ndarray, light: np.ndarray, look: Look,
                 shadow: np.ndarray | None) -> np.ndarray:
    """Per-segment colour: Kajiya-Kay diffuse, a white primary and a coloured secondary
    specular lobe shifted along the strand (Marschner et al.'s R and TRT), the key light
    through the hair's self-shadowing, and a fill light."""
    T, V = s.tangent, s.view
    tl = T @ light
    tv = np.sum(T * V, axis=1)
    th_i, th_r = np.arcsin(np.clip(tl, -1, 1)), np.arcsin(np.clip(tv, -1, 1))
    th_h = 0.5 * (th_i + th_r)
    lp = light[None, :] - tl[:, None] * T
    vp = V - tv[:, None] * T
    cos_phi = np.sum(lp * vp, axis=1) / np.maximum(
        np.linalg.norm(lp, axis=1) * np.linalg.norm(vp, axis=1), 1e-9)
    lobe = lambda shift, width: np.exp(  # noqa: E731
        -0.5 * ((th_h - np.radians(shift)) / np.radians(width)) ** 2)
    m_r = lobe(look.spec_r_shift, look.spec_r_width) * np.sqrt(np.clip((1 + cos_phi) / 2, 0, 1))
    m_trt = lobe(look.spec_trt_shift, look.spec_trt_width)
    lit = look.key * (np.ones(len(T)) if shadow is None else shadow)
    diffuse = base * (look.ambient + lit * np.sqrt(np.clip(1 - tl * tl, 0, 1)))[:, None]
    trt_colour = np.sqrt(np.clip(base, 0, 1))
    spec = (look.spec_r * m_r)[:, None] + look.spec_trt * m_trt[:, None] * trt_colour
    return diffuse + (lit[:, None] * 0.6) * spec


def _camera_faults(img: np.ndarray, look: Look, rng: np.random.Generator) -> np.ndarray:
    """Uneven light, vignetting, defocus, sensor noise and the sRGB curve, to uint8."""
    import cv2
    H, W = img.shape[:2]
    v, u = np.mgrid[0:H, 0:W]
    x, y = u / W - 0.5, v / H - 0.5
    psi = rng.uniform(0, 2 * np.pi)
    light = 1 + look.gradient * (x * np.cos(psi) + y * np.sin(psi)) * 2
    light *= 1 - look.vignette * (x * x + y * y) * 2
    img = img * light[..., None]
    if look.defocus_px > 0:
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), look.defocus_px)
    img = np.clip(img, 0, None)
    img = img + rng.normal(0, 1, img.shape) * (look.noise + look.shot * np.sqrt(img))
    img = np.clip(img, 0, 1)
    srgb = np.where(img <= 0.0031308, 12.92 * img, 1.055 * img ** (1 / 2.4) - 0.055)
    return np.clip(np.round(srgb * 255), 0, 255).astype(np.uint8)


def fibres(positions: np.ndarray, colours: np.ndarray, shadow: np.ndarray | None, look: Look
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Each strand as look.fibres hairs: offsets within look.clump_mm, perpendicular to the
    strand, fixed per strand (the same in every frame and view), widening to the tip."""
    n = max(1, look.fibres)
    if n == 1:
        return positions, colours, shadow
    S, P, _ = positions.shape
    rng = np.random.default_rng([S, P, 60013])
    off = rng.normal(size=(S, n, 3))
    off[:, 0] = 0.0                                   # the strand itself is one of them
    r = look.clump_mm * 1e-3 * np.sqrt(rng.random((S, n, 1)))
    off *= r / np.maximum(np.linalg.norm(off, axis=2, keepdims=True), 1e-12)
    t = np.gradient(np.nan_to_num(positions), axis=1)
    t /= np.maximum(np.linalg.norm(t, axis=2, keepdims=True), 1e-12)
    grow = np.linspace(1.0, 2.0, P)[None, None, :, None]
    o = off[:, :, None, :] * grow                     # [S, n, P, 3]
    o = o - np.sum(o * t[:, None], axis=3, keepdims=True) * t[:, None]
    pos = (positions[:, None] + o).reshape(S * n, P, 3)
    col = np.repeat(colours, n, axis=0) * rng.uniform(0.85, 1.15, (S * n, 1))
    sh = None if shadow is None else np.repeat(shadow, n, axis=0)
    return pos, col, sh


def _render_photo(cam: Camera, hv: HeadView, positions: np.ndarray, colours: np.ndarray,
                  look: Look, rng: np.random.Generator, shadow: np.ndarray | None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """A photographic look: true-width coverage, hair shading, camera faults."""
    positions, colours, shadow = fibres(positions, colours, shadow, look)
    sm = strand_samples(cam, hv, positions)
    light = look.light_dir
    seg_shadow = None if shadow is None else \
        0.5 * (shadow[sm.strand, sm.point] + shadow[sm.strand, sm.point + 1])
    col = _shade_photo(sm, colours[sm.strand], light, look, seg_shadow).astype(np.float32)
    col = col[sm.seg]
    cover = _width_px(cam, sm.z, look.width_um * 1e-6) * sm.spacing
    img, labels = _composite(sm, col, cover, hv)
    return _camera_faults(img, look, rng), labels


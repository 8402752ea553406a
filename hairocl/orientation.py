"""2D hair orientation per image: the steered filter bank on the device (ALGORITHM.md).

The bank is K rotated anisotropic kernels per scale (by default even Gabors of period
lambda; else derivatives of a Gaussian of across-strand sigma = lambda, along-strand sigma
= elongation x lambda), written in an angular-harmonic basis. The odd kernel (first derivative across: a strand's edges) is
K_theta(r, phi) = sum_{m odd} a_m(r) sin(m(phi - theta)); the even one (second derivative,
zero-mean: its crest) is sum_{m even} b_m(r) cos(m(phi - theta)). ``orientation.filter``
picks odd, even, both as a quadrature pair (the response is their energy), or an even
Gabor (a cosine of period lambda across the strand under a Gaussian: it answers the
texture of locks and the gaps between them, which holds where single strands are far under
a pixel). ``orientation.scales`` keeps the more confident scale per pixel, or adds the
scales' curves before one analysis. The truncation to ``harmonics`` terms *is* the bank's
definition: the NumPy reference and the OpenCV peer use exactly these steered kernels
(``FilterBank.kernels``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pyopencl as cl

from .config import OrientationConfig
from .device import Runtime, get_runtime
from .io import to_gray_float

# work-group LX x LY work-items, each PX pixels along x (one float16) on RY rows
LX, LY, PX, RY = 8, 8, 16, 1  # measured best on PoCL (2-core AVX-512 CPU); GPUs untuned
QUADRATURE = 2048  # angular samples for the harmonic coefficients a_m(r)


def angle_error_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Undirected line-angle difference in degrees, in [0, 90] (a, b: rad; a line has no
    sign). Shared by the seeds' tests against the maps and by the accuracy measures."""
    d = np.abs(a - b) % np.pi
    return np.degrees(np.minimum(d, np.pi - d))


@dataclass(frozen=True)
class FilterBank:
    """One scale of the bank: taps inside the support disc and their basis weights."""

    sigma: float
    elongation: float
    radius: int
    harmonics: int
    taps: np.ndarray     # [T, 2] int32 (dx, dy)
    weights: np.ndarray  # [T, 2 * harmonics] float64, per m: a_m sin(m phi), a_m cos(m phi)
                         # (odd); b_m cos(m phi), -b_m sin(m phi) (even)
    parity: str = "odd"

    @property
    def orders(self) -> np.ndarray:
        start = 1 if self.parity == "odd" else 0
        return np.arange(start, 2 * self.harmonics + start - 1, 2)

    def kernels(self, angles: int) -> np.ndarray:
        """The steered kernels [K, 2R+1, 2R+1] (float64), indexed [k, dy + R, dx + R]."""
        th = np.arange(angles) * np.pi / angles
        m = self.orders
        c, s = np.cos(np.outer(th, m)), np.sin(np.outer(th, m))   # [K, M]
        S, C = self.weights[:, 0::2], self.weights[:, 1::2]        # [T, M]
        vals = S @ c.T - C @ s.T                                   # [T, K]
        n = 2 * self.radius + 1
        out = np.zeros((angles, n, n))
        out[:, self.taps[:, 1] + self.radius, self.taps[:, 0] + self.radius] = vals.T
        return out


def _dog(dx: np.ndarray, dy: np.ndarray, sigma: float, elongation: float,
         parity: str = "odd") -> np.ndarray:
    """The unrotated kernel: strand along +x, first (odd) or second (even) derivative
    across it (along y)."""
    g = np.exp(-dy ** 2 / (2 * sigma ** 2) - dx ** 2 / (2 * (elongation * sigma) ** 2))
    if parity == "odd":
        return dy / sigma ** 2 * g
    return (dy ** 2 / sigma ** 2 - 1.0) / sigma ** 2 * g


GABOR_SIGMA = 0.56   # a Gabor's across-strand sigma per unit wavelength: one octave of bandwidth


def _gabor(dx: np.ndarray, dy: np.ndarray, wavelength: float, elongation: float) -> np.ndarray:
    """The unrotated even Gabor: strand along +x, a cosine of period `wavelength` across
    it under a Gaussian of sigma GABOR_SIGMA * wavelength across, elongation times that
    along (made zero-mean with the basis)."""
    s = GABOR_SIGMA * wavelength
    g = np.exp(-dy ** 2 / (2 * s ** 2) - dx ** 2 / (2 * (elongation * s) ** 2))
    return np.cos(2 * np.pi * dy / wavelength) * g


PARITIES = {"odd": ("odd",), "even": ("even",), "quadrature": ("odd", "even"),
            "gabor": ("gabor",)}


def make_bank(sigma: float, elongation: float, radius_sigmas: float,
              harmonics: int, parity: str = "odd") -> FilterBank:
    """The harmonic basis of one scale and parity ('odd', 'even' or 'gabor'; sigma is the
    across-strand sigma, or a Gabor's period), sampled at integer taps within the support
    disc (the centre too for even kernels and Gabors, each basis function made zero-mean
    so that no steered kernel answers flat brightness)."""
    if parity not in ("odd", "even", "gabor"):
        raise ValueError(f"parity '{parity}': expected 'odd', 'even' or 'gabor'")
    gabor = parity == "gabor"
    # a Gabor's support is radius_sigmas of its across-strand sigma (OpenCV's rule): its
    # carrier has died out by then, and its length along the strand is cut at the disc
    radius = int(np.ceil(radius_sigmas * (GABOR_SIGMA * sigma if gabor
                                          else max(1.0, elongation) * sigma)))
    d = np.arange(-radius, radius + 1)
    dx, dy = (a.ravel() for a in np.meshgrid(d, d))
    r = np.hypot(dx, dy)
    keep = (r <= radius) & ((r > 0) | (parity != "odd"))
    dx, dy, r = dx[keep], dy[keep], r[keep]
    phi = np.arctan2(dy, dx)
    psi = np.linspace(0, 2 * np.pi, QUADRATURE, endpoint=False)
    rx, ry = r[:, None] * np.cos(psi), r[:, None] * np.sin(psi)
    ring = _gabor(rx, ry, sigma, elongation) if gabor else _dog(rx, ry, sigma, elongation, parity)
    parity = "even" if gabor else parity
    w = np.empty((len(r), 2 * harmonics))
    if parity == "odd":
        for h, m in enumerate(range(1, 2 * harmonics, 2)):
            a = 2.0 * (ring * np.sin(m * psi)).mean(axis=1)
            w[:, 2 * h] = a * np.sin(m * phi)
            w[:, 2 * h + 1] = a * np.cos(m * phi)
    else:
        for h, m in enumerate(range(0, 2 * harmonics - 1, 2)):
            b = (1.0 if m == 0 else 2.0) * (ring * np.cos(m * psi)).mean(axis=1)
            w[:, 2 * h] = b * np.cos(m * phi)
            w[:, 2 * h + 1] = -b * np.sin(m * phi)
        w -= w.mean(axis=0, keepdims=True)
    return FilterBank(float(sigma), float(elongation), radius, int(harmonics),
                      np.stack([dx, dy], axis=1).astype(np.int32), w, parity)


@dataclass
class OrientationMaps:
    """Per-pixel strand-line angle in [0, pi) from +x towards +y (rows down), variance, confidence."""

    theta: np.ndarray
    variance: np.ndarray
    confidence: np.ndarray


def smooth_orientation(theta: np.ndarray, confidence: np.ndarray, sigma: float) -> np.ndarray:
    """theta [..., H, W] re-read from its doubled-angle field (cos 2theta, sin 2theta) averaged
    under a Gaussian of sigma px, each pixel weighted by its confidence: a lock's pixels
    agree, and one pixel's angle carries the sensor noise. Pixels with no confident
    neighbour (and pixels outside the hair, whose weight is 0) keep their own angle."""
    if sigma <= 0:
        return theta
    from scipy.ndimage import gaussian_filter
    def blur(a: np.ndarray) -> np.ndarray:   # zero outside the image, cut at 3 sigma
        return gaussian_filter(a, sigma, mode="constant", truncate=3.0)

    flat_t = theta.reshape((-1,) + theta.shape[-2:])
    flat_w = confidence.reshape(flat_t.shape)
    out = np.empty_like(flat_t)
    for i, (t, w) in enumerate(zip(flat_t, flat_w)):
        w = w.astype(np.float32)
        c, s, n = blur(w * np.cos(2 * t)), blur(w * np.sin(2 * t)), blur(w)
        ok = np.hypot(c, s) > 1e-6 * np.maximum(n, 1e-30)
        out[i] = np.where(ok, np.mod(0.5 * np.arctan2(s, c), np.pi), t)
    out[out >= np.pi] = 0.0
    return out.reshape(theta.shape).astype(theta.dtype, copy=False)


def _as_images(images) -> np.ndarray:
    """[N, H, W] grey or [N, H, W, C] colour (uint8, uint16 or float), or a list of images
    of one size in any of those forms, as float32 luminance [N, H, W]."""
    if isinstance(images, np.ndarray):
        arr = images[None] if images.ndim == 2 else images
        if arr.ndim not in (3, 4):
            raise ValueError(f"images must be [N, H, W] or [N, H, W, C], got shape {arr.shape}")
        items = list(arr)
    else:
        items = [np.asarray(i) for i in images]
    grey = [to_gray_float(i) for i in items]
    if len({g.shape for g in grey}) > 1:
        raise ValueError(f"images differ in size: {sorted({g.shape for g in grey})}")
    return np.nan_to_num(np.stack(grey), nan=0.0, posinf=0.0, neginf=0.0)


def _half_plane(taps: np.ndarray) -> np.ndarray:
    """Which taps lie in the half plane the kernel reads (each with its mirror image)."""
    return (taps[:, 1] > 0) | ((taps[:, 1] == 0) & (taps[:, 0] > 0))


class OrientationBank:
    """The filter-bank stage for one device and configuration; call it on image batches."""

    def __init__(self, config: OrientationConfig | None = None,
                 device: str | int | Runtime | None = None):
        self.config = config or OrientationConfig()
        self.rt = get_runtime(device)
        c = self.config
        if c.angles < 2:
            raise ValueError(f"orientation.angles = {c.angles}: need at least 2")
        if c.filter not in PARITIES:
            raise ValueError(f"orientation.filter = '{c.filter}': expected one of "
                             f"{', '.join(PARITIES)}")
        # per scale, the banks whose responses make one curve (two: a quadrature pair)
        self.banks = [[make_bank(s, c.elongation, c.radius_sigmas, c.harmonics, p)
                       for p in PARITIES[c.filter]] for s in c.wavelengths]

    @cached_property
    def _device_banks(self):
        th = np.arange(self.config.angles) * np.pi / self.config.angles
        trig = lambda m: np.stack([np.cos(np.outer(th, m)), np.sin(np.outer(th, m)),  # noqa: E731
                                   ], axis=-1).astype(np.float32)
        if self.config.scales == "sum":   # one launch: every scale on the largest's taps
            launches = [self.banks]
        else:                             # a launch per scale, the more confident kept
            launches = [[g] for g in self.banks]
        out = []
        for i, groups in enumerate(launches):
            big = max((g[0] for g in groups), key=lambda b: b.radius)
            taps = np.ascontiguousarray(big.taps[_half_plane(big.taps)])
            where = {tuple(t): k for k, t in enumerate(taps)}
            w, centre, tables = [], [], {}
            for group in groups:
                for b in group:   # one half-plane tap list; the even bank adds the centre
                    sel = _half_plane(b.taps)
                    wb = np.zeros((len(taps), b.weights.shape[1]))
                    wb[[where[tuple(t)] for t in b.taps[sel]]] = b.weights[sel]
                    w.append(wb)
                    at0 = np.all(b.taps == 0, axis=1)
                    centre.append(b.weights[at0][0] if at0.any() else np.zeros(b.weights.shape[1]))
                    tables[b.parity] = trig(b.orders)
            group = groups[0]
            parity = sum({"odd": 1, "even": 2}[b.parity] for b in group)
            nb = 2 * big.harmonics
            defines = {"RADIUS": big.radius, "NTAPS": len(taps), "NB": nb, "PARITY": parity,
                       "NANGLES": self.config.angles, "LX": LX, "LY": LY, "PX": PX, "RY": RY,
                       "MAX_CONF": float(self.config.max_confidence),
                       "MIN_RESPONSE": float(self.config.min_response), "COMBINE": int(i > 0),
                       "NSC": len(groups)}
            k = self.rt.kernel("orientation", "orientation_bank", defines)
            dummy = np.zeros((1, 1, 2), np.float32)
            out.append((k, self.rt.to_device(taps, "taps"),
                        self.rt.to_device(np.ascontiguousarray(np.concatenate(w, 1), np.float32),
                                          "basis weights"),
                        self.rt.to_device(np.concatenate(centre).astype(np.float32),
                                          "centre weights"),
                        self.rt.to_device(tables.get("odd", dummy), "angle table"),
                        self.rt.to_device(tables.get("even", dummy), "even angle table")))
        return out

    def __call__(self, images, masks: np.ndarray | None = None) -> OrientationMaps:
        img = _as_images(images)
        N, H, W = img.shape
        if masks is not None:
            masks = np.asarray(masks)
            if masks.shape != img.shape:
                raise ValueError(f"masks have shape {masks.shape}, images {img.shape}")
            masks = np.ascontiguousarray(masks, dtype=np.uint8)
        out = OrientationMaps(*(np.empty((N, H, W), np.float32) for _ in range(3)))
        per_image = H * W * (4 * 4 + 1)
        chunk = max(1, min(N, self.rt.fit_count(per_image, fraction=0.25)))
        for s in range(0, N, chunk):
            self._run(img[s:s + chunk], None if masks is None else masks[s:s + chunk],
                      out, s)
        out.theta = smooth_orientation(out.theta, out.confidence, self.config.smooth)
        if masks is not None:
            for i in np.nonzero(~(masks == 2).reshape(N, -1).any(axis=1))[0]:
                warnings.warn(f"image {i}: no hair pixels in its mask (confidence is 0)",
                              stacklevel=2)
        return out

    def _run(self, img: np.ndarray, masks: np.ndarray | None, out: OrientationMaps,
             start: int) -> None:
        rt = self.rt
        n, H, W = img.shape
        d_img = rt.to_device(np.ascontiguousarray(img, dtype=np.float32), "images")
        d_mask = rt.to_device(masks if masks is not None else np.zeros(1, np.uint8), "masks")
        nbytes = n * H * W * 4
        d_th, d_var, d_conf = (rt.empty(nbytes, "orientation maps") for _ in range(3))
        gsize = (-(-W // (LX * PX)) * LX, -(-H // (LY * RY)) * LY, n)
        for k, taps, weights, centre, trig, trig_e in self._device_banks:
            k(rt.queue, gsize, (LX, LY, 1), d_img, d_mask, np.int32(masks is not None),
              taps, weights, centre, trig, trig_e, np.int32(W), np.int32(H), d_th, d_var,
              d_conf)
        for dst, src in ((out.theta, d_th), (out.variance, d_var), (out.confidence, d_conf)):
            host = np.empty((n, H, W), np.float32)
            cl.enqueue_copy(rt.queue, host, src)
            dst[start:start + n] = host
        rt.queue.finish()


def orientation_maps(images, masks=None, config: OrientationConfig | None = None,
                     device=None) -> OrientationMaps:
    """Orientation, variance and confidence of every image ([N, H, W] or [N, H, W, C])."""
    from .config import Config
    if isinstance(config, Config):
        config = config.orientation
    return OrientationBank(config, device)(images, masks)

"""NumPy float64 reference of the orientation filter bank: direct correlation, no steering."""

from __future__ import annotations

import numpy as np

from hairocl.orientation import FilterBank


def correlate_clamped(img: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """out[y, x] = sum_{dy, dx} k[dy + R, dx + R] * img[clamp(y + dy), clamp(x + dx)]."""
    R = kernel.shape[0] // 2
    H, W = img.shape
    pad = np.pad(img, R, mode="edge")
    out = np.zeros((H, W))
    for j, i in zip(*np.nonzero(kernel)):
        out += kernel[j, i] * pad[j:j + H, i:i + W]
    return out


def bank_response(img: np.ndarray, bank, angles: int) -> np.ndarray:
    """F[k, y, x] = |K_theta_k * I| for every angle; for a group of banks (a quadrature
    pair), the energy sqrt(sum over the group of (K_theta_k * I)^2)."""
    group = [bank] if isinstance(bank, FilterBank) else list(bank)
    sq = sum(np.stack([correlate_clamped(img, k) for k in b.kernels(angles)]) ** 2
             for b in group)
    return np.sqrt(sq)


def analyse(F: np.ndarray, max_conf: float, min_response: float = 1e-4):
    """theta*, variance and confidence from a response curve stack [K, H, W]."""
    K = F.shape[0]
    step = np.pi / K
    imax = np.argmax(F, axis=0)
    take = lambda i: np.take_along_axis(F, (i % K)[None], axis=0)[0]  # noqa: E731
    f0, fm, fp = take(imax), take(imax - 1), take(imax + 1)
    den = fm - 2 * f0 + fp
    with np.errstate(invalid="ignore", divide="ignore"):
        delta = np.where(den < 0, 0.5 * (fm - fp) / den, 0.0)
    theta = np.mod((imax + np.clip(delta, -0.5, 0.5)) * step, np.pi)
    Ft = F - F.min(axis=0)
    ang = (np.arange(K) * step)[:, None, None]
    d = np.abs(ang - theta[None])
    d = np.minimum(d, np.pi - d)
    num, tot = (d * d * Ft).sum(0), Ft.sum(0)
    textured = (F.max(0) - F.min(0)) > min_response
    var = np.where(textured, np.maximum(num / np.where(textured, tot, 1), 1e-12), np.pi ** 2 / 12)
    conf = np.where(textured, np.minimum(1 / var, max_conf), 0.0)
    return theta, var, conf, F.max(0)


def orientation_reference(img: np.ndarray, banks: list, angles: int,
                          max_conf: float, mask: np.ndarray | None = None, scales: str = "best"):
    """The whole bank: each scale (a bank or a group of banks), then the scale with the
    higher confidence wins; with scales = "sum", one analysis of the scales' summed curves."""
    if scales == "sum":
        F = sum(bank_response(img.astype(np.float64), b, angles) for b in banks)
        th, var, conf, _ = analyse(F, max_conf)
        if mask is not None:
            conf = np.where(mask == 2, conf, 0.0)
        return [th, var, conf]
    best = None
    for b in banks:
        th, var, conf, peak = analyse(bank_response(img.astype(np.float64), b, angles), max_conf)
        if mask is not None:
            conf = np.where(mask == 2, conf, 0.0)
        if best is None:
            best = [th, var, conf]
        else:
            win = conf > best[2]
            best = [np.where(win, a, o) for a, o in zip((th, var, conf), best)]
    return best

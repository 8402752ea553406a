"""NumPy float64 reference of the carve: the same rule as kernels/carve.cl, vectorized."""

from __future__ import annotations

import numpy as np


def _to_int_distance(x: np.ndarray) -> np.ndarray:
    """Distance of x to the nearest integer."""
    return np.abs(x - np.rint(x))


def carve_reference(cams, dist: np.ndarray, origin, voxel: float, shape, min_views: int,
                    slack: float):
    """Occupancy [F, nx, ny, nz], and per voxel the smallest margin (px) by which any of
    its decisions (in view, which pixel, distance test) missed flipping: where that is
    below float32 round-off the kernel may decide the other way."""
    F, C, H, W = dist.shape
    idx = np.stack(np.meshgrid(*(np.arange(n) for n in shape), indexing="ij"), -1).reshape(-1, 3)
    p = np.asarray(origin, np.float64) + (idx + 0.5) * voxel
    foot = voxel * np.sqrt(3) / 2
    occ = np.zeros((F, len(p)), bool)
    margin = np.full(len(p), np.inf)
    for f in range(F):
        views = np.zeros(len(p), int)
        keep = np.ones(len(p), bool)
        for j, c in enumerate(cams):
            uv, z = c.project(p, return_depth=True)
            valid = z > 1e-9
            u = np.where(valid, uv[:, 0], -1e9)
            v = np.where(valid, uv[:, 1], -1e9)
            seen = valid & (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5)
            px = np.clip(np.floor(u + 0.5), 0, W - 1).astype(int)
            py = np.clip(np.floor(v + 0.5), 0, H - 1).astype(int)
            d = dist[f, j][py, px].astype(np.float64)
            r = foot * c.K[0, 0] / np.where(valid, z, 1.0) + slack
            m_edge = np.minimum.reduce([np.abs(u + 0.5), np.abs(u - (W - 0.5)),
                                        np.abs(v + 0.5), np.abs(v - (H - 0.5))])
            m_pix = np.minimum(_to_int_distance(u + 0.5), _to_int_distance(v + 0.5))
            m_cut = np.abs(d - r)
            m = np.where(valid, np.minimum(m_edge, np.where(seen, np.minimum(m_pix, m_cut),
                                                             np.inf)), np.inf)
            margin = np.minimum(margin, m)
            views += seen
            keep &= ~(seen & (d > r))
        occ[f] = keep & (views >= min_views)
    return occ.reshape((F,) + tuple(shape)), margin.reshape(tuple(shape))

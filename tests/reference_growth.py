"""NumPy/SciPy reference of one segment step: the same residuals (float64), solved by
scipy.optimize.least_squares(method='lm') over two tangent-plane parameters per frame."""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares


def trilinear(field, frames, points, volume, outward):
    """Trilinear samples (float64) of field [F?, nx, ny, nz] at points [n, 3], frame frames[i]
    for point i (None: a single field), continued past the grid by outward x the distance:
    what Volume.ld / Volume.lh return, for all frames in one call (the LM reference calls
    it thousands of times per hair)."""
    g = volume.grid
    hi = np.array(g.shape) - 1
    c = g.to_index(points)
    cc = np.clip(c, 0, hi)
    fl = np.minimum(np.floor(cc), np.maximum(hi - 1, 0)).astype(int)
    t = cc - fl
    v = np.zeros(len(points))
    for corner in np.ndindex(2, 2, 2):
        i = fl + corner
        w = np.prod(np.where(corner, t, 1 - t), axis=1)
        at = (i[:, 0], i[:, 1], i[:, 2]) if frames is None else (frames, i[:, 0], i[:, 1], i[:, 2])
        v += w * field[at].astype(np.float64)
    return v + outward * np.linalg.norm(c - cc, axis=1) * g.voxel_size


def residuals(d, P, prev, o, has_o, grown, segment, volume, cfg, frame_ids=None, flow=None):
    """All residual rows of one hair (F frames), in the kernel's order per frame.

    flow: E_F's rows [F, 3, 4] (R | t), used when cfg.alpha5 > 0."""
    F = len(d)
    Ls = cfg.segment_length
    ids = np.arange(F) if frame_ids is None else frame_ids
    W = cfg.w_min + (1 - cfg.w_min) * np.exp(-grown / cfg.w_scale)
    X = P + cfg.segment_length * d
    lds = trilinear(volume.ld_field, ids, X, volume, -1.0)
    lhs = trilinear(volume.lh_field, None, X, volume, 1.0)
    out = []
    for k in range(F):
        r = np.zeros(17)
        if has_o[k]:
            if cfg.distance == "paper":
                r[0] = 1 - d[k] @ o[k]
            else:
                r[0:3] = d[k] - o[k]
        if k > 0:
            cs = np.sqrt(cfg.alpha1 * W)
            if cfg.distance == "paper":
                r[3] = cs * (1 - d[k] @ d[k - 1])
            else:
                r[3:6] = cs * (d[k] - d[k - 1])
            r[6:9] = np.sqrt(cfg.alpha2) * ((d[k] - prev[k]) - (d[k - 1] - prev[k - 1]))
        if segment >= 2:  # |r[9:12]|^2 = alpha3 (R0 theta / Ls)^4, as a vector (see grow.cl)
            w = d[k] - (d[k] @ prev[k]) * prev[k]
            sn = np.linalg.norm(w)
            th = np.arctan2(sn, d[k] @ prev[k])
            if sn > 1e-12:
                r[9:12] = np.sqrt(cfg.alpha3) * (cfg.r0 * th / cfg.segment_length) ** 2 * w / sn
        ld, lh = lds[k], lhs[k]
        r[12] = np.sqrt(cfg.alpha4) * max(0.0, (cfg.a2 - ld) / (cfg.a2 - cfg.a1))
        if cfg.depth_free > 0 and ld > cfg.depth_free:   # E_B^D (ld > depth_free >= a2)
            r[12] = np.sqrt(cfg.alpha4) * (ld - cfg.depth_free) / cfg.depth_ramp
        r[13] = np.sqrt(cfg.alpha4 * cfg.scalp_weight) * max(0.0, (cfg.b2 - lh) / (cfg.b2 - cfg.b1))
        if k > 0 and flow is not None and cfg.alpha5 > 0:
            # the tips' motion back a frame, in segment lengths, against frame k's planes
            D = ((P[k - 1] + Ls * d[k - 1]) - (P[k] + Ls * d[k])) / Ls
            R, t = flow[k, :, :3], flow[k, :, 3]
            r[14:17] = np.sqrt(cfg.alpha5) * (R @ D - t / Ls)
        out.append(r)
    return np.concatenate(out)


def energy(d, *args, **kw) -> float:
    r = residuals(d, *args, **kw)
    return float(r @ r)


def basis(d0):
    """A tangent basis at each unit direction (any one will do for the reference)."""
    a = np.where(np.abs(d0[:, 2:3]) < 0.9, [[0, 0, 1.0]], [[1.0, 0, 0]])
    e1 = np.cross(d0, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(d0, e1)


def solve_reference(init, P, prev, o, has_o, grown, segment, volume, cfg, tol=1e-12,
                    flow=None):
    """Directions [F, 3] minimizing the energy from init, by SciPy's LM (tight tolerances
    for the correctness tests; the benchmark passes SciPy's default, 1e-8)."""
    d0 = init / np.linalg.norm(init, axis=1, keepdims=True)
    e1, e2 = basis(d0)

    def dirs(x):
        ab = x.reshape(-1, 2)
        d = d0 + ab[:, :1] * e1 + ab[:, 1:] * e2
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def f(x):
        return residuals(dirs(x), P, prev, o, has_o, grown, segment, volume, cfg, flow=flow)

    sol = least_squares(f, np.zeros(2 * len(d0)), method="lm", xtol=tol, ftol=tol,
                        gtol=tol, max_nfev=4000)
    return dirs(sol.x)


# random problems the kernel tests and the growth benchmark share

def random_fields(rng, F, shape=(24, 24, 24), voxel=1.5e-3):
    """Smooth random ld (per frame) and lh on a grid around the origin, a few mm in range."""
    from hairocl.synth import EllipsoidHead, SynthSpec, build_rig
    from hairocl.volume import Grid, Volume
    origin = -voxel * np.array(shape) / 2
    grid = Grid(origin, voxel, shape)
    c = np.stack(np.meshgrid(*(np.arange(n) for n in shape), indexing="ij"), -1) * voxel
    ld = np.empty((F,) + shape, np.float16)
    for k in range(F):
        w = rng.normal(size=3) * 60
        ld[k] = 0.004 + 0.004 * np.sin(c @ w + rng.uniform(0, 6))
    lh = (0.003 + 0.003 * np.cos(c @ (rng.normal(size=3) * 50))).astype(np.float32)
    cams = build_rig(SynthSpec(cameras=2), EllipsoidHead())
    return Volume(grid, np.ones((F,) + shape, bool), ld, lh, np.zeros((F,) + shape, np.uint8),
                  [], 1, cams)


def random_problem(rng, H, F):
    """A random segment problem of H hairs over F frames: tips, previous directions, observed
    orientations (a fifth empty), length grown so far and segment index."""
    P = rng.normal(0, 0.002, (H, F, 3))
    base = rng.normal(size=(H, 1, 3))
    prev = base + rng.normal(0, 0.15, (H, F, 3))
    prev /= np.linalg.norm(prev, axis=-1, keepdims=True)
    o = prev + rng.normal(0, 0.4, (H, F, 3))
    o /= np.linalg.norm(o, axis=-1, keepdims=True)
    has_o = rng.random((H, F)) < 0.8
    grown = rng.uniform(0, 0.1, H)
    segment = rng.integers(1, 40, H)
    return P, prev, o, has_o, grown, segment

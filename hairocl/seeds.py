"""Hairs grown both ways from seeds on seen hair that no root's hair reached (growth.seed_*;
not in the paper: docs/DECISIONS.md, "Seeds on seen hair").

The paper grows every hair from the scalp. Where the cameras see hair that no root's hair
reaches (a ponytail's tail past the tie the rig cannot see into, hair hanging behind what
hides it), nothing is reconstructed. A seed is a point inside the hull's surface
(to growth.seed_depth), at least growth.seed_cover from every hair grown from a root, that
two cameras see, that every view seeing it labels hair (growth.seed_hair_share), and whose
observed line (Eq. 1-2) growth.seed_agree of the cameras that see it (all of them where
fewer do) agree with to growth.seed_consistency: a point of the visual hull that is not
hair gets lines from different strands, which do not agree. Nor is a seed a point whose
pixel, in growth.seed_explained of the views that see it, already shows a root's hair
drawn along that view's map (growth.seed_explained_angle): the roots' hairs explain what
those views see there, and a seed there is the hull's empty part more often than hair
(docs/DECISIONS.md, "Seeds where the roots' hairs explain the views"). Each cube of
growth.seed_spacing keeps one (growth.seed_pick: the one whose views agree best, or its
first candidate). Each seed grows two half-hairs with the same step and stop rules as a
root's, one along its line and one against it, joined into one hair that starts at the end
nearer the scalp.
"""

from __future__ import annotations

import numpy as np

from .config import Config
from .orientation import angle_error_deg
from .roots import Roots
from .volume import Volume, pixel_metres

SEED_NEAR = 0.5e-3            # (m) a seed lies at least this deep inside the hull (the far
                              # edge of its band is growth.seed_depth)
SEED_STEP = 1e-3              # (m) the line's 2D direction is read over this much of it
SEED_VIEWS = 2                # views that see a seed in frame 0 (a line needs two)


def covered(points: np.ndarray, hairs: np.ndarray, radius: float) -> np.ndarray:
    """bool [n]: points within radius of a hair point (hairs [m, 3], NaN rows ignored)."""
    from scipy.spatial import cKDTree
    hp = hairs[np.isfinite(hairs).all(axis=1)]
    if len(hp) == 0 or len(points) == 0:
        return np.zeros(len(points), bool)
    d, _ = cKDTree(hp).query(points, distance_upper_bound=radius)
    return np.isfinite(d) & (d < radius)


def candidates(volume: Volume, cfg) -> np.ndarray:
    """Voxel centres [n, 3] SEED_NEAR to growth.seed_depth inside the hull in every frame,
    growth.seed_scalp or more from the scalp (a root's hair starts there), in voxel order."""
    F = volume.occupancy.shape[0]
    pts = volume.grid.centres(np.argwhere(volume.occupancy[0]))
    ld = volume.ld(pts, 0)
    ok = (ld >= SEED_NEAR) & (ld <= cfg.seed_depth) & (volume.lh(pts) >= cfg.seed_scalp)
    for k in range(1, F):
        ok &= volume.ld(pts, k) >= SEED_NEAR
    return pts[ok]


def _cells(points: np.ndarray, origin: np.ndarray, spacing: float) -> np.ndarray:
    """int [n]: an id per cube of side spacing (ids ordered as the cubes' x, y, z)."""
    cell = np.floor((points - origin) / spacing).astype(np.int64)
    return np.unique(cell, axis=0, return_inverse=True)[1].reshape(-1)


def one_per_cell(points: np.ndarray, origin: np.ndarray, spacing: float,
                 score: np.ndarray | None = None) -> np.ndarray:
    """Indices, in the given order, of one point per cube of side spacing: the one of lowest
    score (the first in the given order where none is given or scores tie)."""
    if len(points) == 0:
        return np.zeros(0, np.int64)
    ids = _cells(points, origin, spacing)
    rank = np.zeros(len(points)) if score is None else np.asarray(score, np.float64)
    order = np.lexsort((np.arange(len(points)), rank, ids))
    first = np.r_[True, np.diff(ids[order]) != 0]
    return np.sort(order[first])


def cell_share(points: np.ndarray, passed: np.ndarray, origin: np.ndarray,
               spacing: float) -> np.ndarray:
    """[n]: the share of the points in each point's cube of side spacing that passed."""
    if len(points) == 0:
        return np.zeros(0)
    ids = _cells(points, origin, spacing)
    return (np.bincount(ids, passed.astype(np.float64)) / np.bincount(ids))[ids]


def views(volume: Volume, points: np.ndarray, frame: int, cameras: int, cfg) -> np.ndarray:
    """bool [n, C]: the cameras that see each point with a pixel there of at most
    growth.seed_pixel (0, the default: any; docs/DECISIONS.md, 'Seeds from coarse views')."""
    seen = volume.visible(points, frame)[:, :cameras]
    if cfg.seed_pixel > 0:
        seen &= pixel_metres(volume.cameras[:cameras], points) <= cfg.seed_pixel
    return seen


def hair_share(volume: Volume, labels: np.ndarray, points: np.ndarray, frame: int,
               seen: np.ndarray) -> np.ndarray:
    """[n]: the share of the seen views whose labels (2 = hair) say hair at each point
    (1 where no view sees it)."""
    from .strands import hair_labelled
    hair = hair_labelled(volume.cameras[:seen.shape[1]], labels, points, frame)
    n = seen.sum(axis=1)
    return np.where(n > 0, (hair & seen).sum(axis=1) / np.maximum(n, 1), 1.0)


def _pixel(uv: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The nearest pixel's column and row of each projection [n, 2], clamped to the image
    (NaN: the corner pixel; the callers mask those by the views that see the point)."""
    with np.errstate(invalid="ignore"):
        u = np.clip(np.nan_to_num(np.rint(uv[:, 0]), nan=-1), 0, width - 1).astype(int)
        v = np.clip(np.nan_to_num(np.rint(uv[:, 1]), nan=-1), 0, height - 1).astype(int)
    return u, v


def hair_segments(hairs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The finite points [k, 3] of hairs [n, P, 3] (NaN past each end), and the rows among
    them of each segment's first and second end (both finite)."""
    live = np.isfinite(hairs).all(axis=2)
    seg = np.flatnonzero((live[:, :-1] & live[:, 1:]).reshape(-1))
    start = seg + seg // max(hairs.shape[1] - 1, 1)    # a segment's first point, flat
    flat = live.reshape(-1)
    row = np.cumsum(flat) - 1                          # a finite point's row among them
    return (hairs.reshape(-1, 3)[flat].astype(np.float64), row[start].astype(np.int64),
            row[start + 1].astype(np.int64))


def front_directions(cam, hairs: np.ndarray, height: int, width: int,
                     segments: tuple | None = None) -> np.ndarray:
    """rad [H, W]: the image direction of the nearest hair segment drawn at each pixel and
    its 8 neighbours (NaN: none). hairs [n, P, 3], NaN past each hair's end (segments:
    hair_segments(hairs), when drawn into several views). A segment is drawn at the pixel
    of its ends' projections' mean (segments span about a pixel)."""
    out = np.full((height, width), np.nan)
    points, ia, ib = segments if segments is not None else hair_segments(hairs)
    if len(ia) == 0:
        return out
    uv, z = cam.project(points, return_depth=True)
    phi = np.arctan2(uv[ib, 1] - uv[ia, 1], uv[ib, 0] - uv[ia, 0])
    zm = 0.5 * (z[ia] + z[ib])
    with np.errstate(invalid="ignore"):
        u, v = np.rint(0.5 * (uv[ia, 0] + uv[ib, 0])), np.rint(0.5 * (uv[ia, 1] + uv[ib, 1]))
        ok = np.isfinite(phi) & np.isfinite(zm) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    pix = v[ok].astype(np.int64) * width + u[ok].astype(np.int64)
    zm, phi = zm[ok], phi[ok]
    depth = np.full(height * width, np.inf)
    np.minimum.at(depth, pix, zm)
    near = np.flatnonzero(zm <= depth[pix])              # the nearest at each pixel
    near = near[np.unique(pix[near], return_index=True)[1]]   # ties: the first segment
    out.reshape(-1)[pix[near]] = phi[near]
    depth = depth.reshape(height, width)
    pad_d = np.pad(depth, 1, constant_values=np.inf)
    pad_a = np.pad(out, 1, constant_values=np.nan)
    best_d, best_a = depth.copy(), out.copy()
    for dv in (0, 1, 2):
        for du in (0, 1, 2):
            if dv == du == 1:                            # the pixel itself: already there
                continue
            d = pad_d[dv:dv + height, du:du + width]
            nearer = d < best_d
            best_d = np.where(nearer, d, best_d)
            best_a = np.where(nearer, pad_a[dv:dv + height, du:du + width], best_a)
    return best_a


def explained_share(volume: Volume, theta: np.ndarray, points: np.ndarray,
                    hairs: np.ndarray, seen: np.ndarray, angle: float,
                    frame: int = 0) -> np.ndarray:
    """[n]: the share of the views that see each point (seen [n, C]) whose nearest hair
    drawn at its pixel (front_directions of hairs [m, P, 3]) runs within angle (deg) of
    that view's orientation map there: what those views see there, the hairs already
    draw. 0 where no view sees it."""
    cams = volume.cameras[:theta.shape[1]]
    H, W = theta.shape[2:]
    agree = np.zeros(seen.shape, bool)
    segments = hair_segments(hairs)
    for j, cam in enumerate(cams):
        if not seen[:, j].any():
            continue
        drawn = front_directions(cam, hairs, H, W, segments)
        a = cam.project(points)
        u, v = _pixel(a, W, H)
        with np.errstate(invalid="ignore"):
            agree[:, j] = seen[:, j] & (angle_error_deg(drawn[v, u], theta[frame, j, v, u]) <= angle)
    n = seen.sum(axis=1)
    return np.where(n > 0, agree.sum(axis=1) / np.maximum(n, 1), 0.0)


def explained_hair(volume: Volume, theta: np.ndarray, labels: np.ndarray,
                   hairs: np.ndarray, angle: float, frame: int = 0) -> float:
    """The share of the pixels the views label hair (labels [C, F, H, W], 2 = hair) where
    the nearest of hairs [m, P, 3] drawn there runs within angle (deg) of the view's
    orientation map: how much of the seen hair those hairs already explain (0: none
    labelled)."""
    cams = volume.cameras[:theta.shape[1]]
    H, W = theta.shape[2:]
    hit = total = 0
    segments = hair_segments(hairs)
    for j, cam in enumerate(cams):
        hair = labels[j, frame] == 2
        drawn = front_directions(cam, hairs, H, W, segments)[hair]
        with np.errstate(invalid="ignore"):
            hit += int((angle_error_deg(drawn, theta[frame, j][hair]) <= angle).sum())
        total += int(hair.sum())
    return hit / total if total else 0.0


def line_disagreement(volume: Volume, theta: np.ndarray, points: np.ndarray,
                      lines: np.ndarray, frame: int = 0, seen: np.ndarray | None = None,
                      quantile: float = 1.0, agree: int = 0) -> np.ndarray:
    """deg [n]: over the views that see each point (seen [n, C]; by default every camera
    that sees it), the angle between the point's 3D line projected into a view and that
    view's orientation map there, at this quantile (1: the largest; linear between views, as
    numpy's quantile) of its agree best-agreeing views (0: of all; fewer see it: all of
    them). So agree = k, quantile 1 reads the k-th smallest: k views must agree, however
    many see the point. A point no view sees gets 0."""
    cams = volume.cameras[:theta.shape[1]]
    H, W = theta.shape[2:]
    if seen is None:
        seen = volume.visible(points, frame)[:, :len(cams)]
    per_view = np.full((len(points), len(cams)), np.nan)
    for j, cam in enumerate(cams):
        a = cam.project(points)
        b = cam.project(points + SEED_STEP * lines)
        phi = np.arctan2(b[:, 1] - a[:, 1], b[:, 0] - a[:, 0])
        u, v = _pixel(a, W, H)
        d = angle_error_deg(phi, theta[frame, j, v, u])
        per_view[:, j] = np.where(seen[:, j] & np.isfinite(d), d, np.nan)
    return sorted_quantile(np.sort(per_view, axis=1), quantile, agree)


def sorted_quantile(rows: np.ndarray, quantile: float, first: int = 0) -> np.ndarray:
    """[n]: the quantile (linear between values, as numpy's) of each row's finite values,
    of only its first ``first`` of them when > 0; 0 for a row with none. rows [n, m] is
    sorted ascending with NaNs last (np.sort's order). Vectorized: np.nanquantile over rows
    takes seconds at a 12-view rig's 45,000 seed candidates."""
    m = np.isfinite(rows).sum(axis=1)
    if first > 0:
        m = np.minimum(m, first)
    last = np.maximum(m - 1, 0)
    pos = quantile * last
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, last)
    r = np.arange(len(rows))
    a, b = rows[r, lo], rows[r, hi]
    return np.where(m > 0, a + (pos - lo) * (b - a), 0.0)


def find_seeds(volume: Volume, labels: np.ndarray, theta: np.ndarray, observer,
               hairs: np.ndarray, config: Config) -> tuple[np.ndarray, np.ndarray]:
    """Seed points [n, 3] and their observed lines [n, 3] (frame 0): see the module.

    hairs: the roots' hairs of frame 0 as polylines [R, P, 3] (NaN past each end), for the
    cover test and growth.seed_explained; labels: [C, F, H, W] with hair grown by
    growth.seed_hair_reach, as the hair-label test reads them."""
    cfg = config.growth
    F, C = volume.occupancy.shape[0], theta.shape[1]
    pts = candidates(volume, cfg)
    pts = pts[~covered(pts, hairs.reshape(-1, 3), cfg.seed_cover)]
    seen0 = views(volume, pts, 0, C, cfg)
    ok = seen0.sum(axis=1) >= SEED_VIEWS
    for k in range(F):
        seen = seen0[ok] if k == 0 else views(volume, pts[ok], k, C, cfg)
        ok[ok] = hair_share(volume, labels, pts[ok], k, seen) >= cfg.seed_hair_share
    pts, seen0 = pts[ok], seen0[ok]
    if cfg.seed_explained > 0 and len(pts):
        ok = explained_share(volume, theta, pts, hairs, seen0,
                             cfg.seed_explained_angle) < cfg.seed_explained
        pts, seen0 = pts[ok], seen0[ok]
    if cfg.seed_pick == "first":
        keep = one_per_cell(pts, volume.grid.origin, cfg.seed_spacing)
        pts, seen0 = pts[keep], seen0[keep]
    if len(pts) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    down = np.zeros((len(pts) * F, 3), np.float32)
    down[:, 2] = -1.0                        # any sign: o is a line here
    o, used = observer(np.repeat(pts, F, axis=0).astype(np.float32),
                       np.tile(np.arange(F), len(pts)), down)
    o, used = o.reshape(len(pts), F, 3)[:, 0].astype(np.float64), used.reshape(len(pts), F)
    ok = (used >= SEED_VIEWS).all(axis=1)
    pts, o, seen0 = pts[ok], o[ok], seen0[ok]
    disagreement = line_disagreement(volume, theta, pts, o, 0, seen0, cfg.seed_quantile,
                                     cfg.seed_agree)
    ok = disagreement <= cfg.seed_consistency
    if cfg.seed_pick == "best" and cfg.seed_cell_share > 0:
        ok &= cell_share(pts, ok, volume.grid.origin, cfg.seed_spacing) >= cfg.seed_cell_share
    keep = np.flatnonzero(ok)
    if cfg.seed_pick == "best":
        keep = keep[one_per_cell(pts[keep], volume.grid.origin, cfg.seed_spacing,
                                 disagreement[keep])]
    return pts[keep], o[keep]


def join_halves(pos: np.ndarray, count: np.ndarray, stop: np.ndarray, volume: Volume,
                max_points: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One hair per seed from its two halves (rows 0..n-1 along the line, n..2n-1 against
    it; each starts at the seed), starting at the end nearer the scalp; its stop code is
    the one of the half that ends at its tip. A hair over max_points points (the roots'
    growth.max_length) loses the rest of its tip and stops by that length."""
    n = len(count) // 2
    a, b = count[:n].astype(np.int64), count[n:].astype(np.int64)   # along, against
    total = a + b - 1
    # the half against the line, from its tip back to the seed, then the half along it
    ends = np.stack([pos[n + np.arange(n), 0, b - 1], pos[np.arange(n), 0, a - 1]], axis=1)
    lh = volume.lh(ends.reshape(-1, 3).astype(np.float64)).reshape(n, 2)
    flip = lh[:, 1] < lh[:, 0]
    code = np.where(flip, stop[n:], stop[:n]).astype(np.int8)
    P = int(total.max(initial=1))
    i = np.arange(P)[None]
    k = np.where(flip[:, None], total[:, None] - 1 - i, i)   # the index along the unflipped line
    row = np.where(k < b[:, None], n + np.arange(n)[:, None], np.arange(n)[:, None])
    pt = np.where(k < b[:, None], b[:, None] - 1 - k, k - b[:, None] + 1)
    valid = i < total[:, None]
    out = pos[row, :, np.where(valid, pt, 0)].transpose(0, 2, 1, 3).copy()   # [n, F, P, 3]
    out[~np.broadcast_to(valid[:, None], out.shape[:3])] = np.nan
    if max_points is not None and P > max_points:
        from .strands import STOP_REASONS
        code = np.where(total > max_points, STOP_REASONS.index("max_length"), code).astype(np.int8)
        total = np.minimum(total, max_points)
        out = out[:, :, :max_points]
    return out, total.astype(np.int32), code


def seeded_hairs(volume: Volume, theta: np.ndarray, confidence: np.ndarray,
                 labels: np.ndarray, pos: np.ndarray, count: np.ndarray, stop: np.ndarray,
                 config: Config, device=None, flow: np.ndarray | None = None,
                 progress: bool = False, log=lambda m: None, machinery: tuple | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The roots' growth (pos [R, F, P, 3], count, stop) with the seeded hairs after it:
    positions [R + S, F, P', 3], counts and stop codes. growth.seed_spacing = 0: as given.
    machinery: growth_machinery's, when the roots' growth built it already."""
    from .segment import hair_reach
    from .strands import grow, growth_machinery, past_count_nan
    from .volume import reach_pixels
    cfg = config.growth
    if cfg.seed_spacing <= 0 or labels is None:
        return pos, count, stop
    grown = past_count_nan(pos[:, :1], np.where(count >= 2, count, 0))   # frame 0's hairs
    machinery = machinery or growth_machinery(volume, theta, confidence, config, device, flow)
    lab = hair_reach(labels, reach_pixels(volume, cfg.seed_hair_reach))
    pts, lines = find_seeds(volume, lab, theta, machinery[0], grown[:, 0], config)
    log(f"seeds: {len(pts)} on seen hair no root's hair reached")
    if len(pts) == 0:
        return pos, count, stop
    z = np.zeros((2 * len(pts), 3))
    seeds = Roots(np.r_[pts, pts], np.r_[lines, -lines], z, z,
                  np.full(2 * len(pts), -1, np.int32), np.ones(2 * len(pts), bool))
    sp, sc, ss = grow(volume, seeds, theta, confidence, config, device, progress,
                      machinery=machinery, labels=labels, flow=flow)
    max_points = int(np.floor(cfg.max_length / cfg.segment_length)) + 1
    jp, jc, js = join_halves(sp, sc, ss, volume, max_points)
    short = (jc - 1) * cfg.segment_length < cfg.seed_min_length
    jc = np.where(short, 1, jc)                  # finish() drops hairs of one point
    P = max(pos.shape[2], jp.shape[2])
    out = np.full((len(count) + len(jc),) + pos.shape[1:2] + (P, 3), np.nan, np.float32)
    out[:len(count), :, :pos.shape[2]] = pos
    out[len(count):, :, :jp.shape[2]] = jp
    return out, np.r_[count, jc].astype(count.dtype), np.r_[stop, js].astype(stop.dtype)

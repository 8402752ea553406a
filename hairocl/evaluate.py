"""Accuracy against ground truth (DESIGN.md, Accuracy): oriented-point precision, recall
and F1 at three thresholds, angle error, length ratio, drift (beside its floor), motion error
and jitter."""

from __future__ import annotations

import sys

import numpy as np
from scipy.spatial import cKDTree

from .accuracy import seen_twice
from .capture import Capture
from .strands import Strands

THRESHOLDS = ((2e-3, 20.0), (3e-3, 30.0), (4e-3, 40.0))  # (m, deg)
SPACING = 1e-3  # m: both strand sets resampled to points this far apart


def _points(pos: np.ndarray, count=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points, unit tangents and hair index of polylines [H, P, 3] resampled at SPACING
    (a polyline's finite points, or its first count[h]; those with under 2 give none).

    All polylines at once; each point is what resampling that polyline alone gives, to
    the last bit (the same sums in the same order)."""
    H, P = pos.shape[:2]
    if count is None:
        valid = np.isfinite(pos[..., 0])
        pos = np.take_along_axis(pos, np.argsort(~valid, axis=1, kind="stable")[..., None], 1)
    else:
        valid = np.arange(P)[None] < np.asarray(count)[:, None]
    n = valid.sum(axis=1)
    n = np.where(n >= 2, n, 0)                                   # points per usable line
    if H == 0 or not n.any():
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, int)
    seg = np.diff(pos, axis=1)                                   # [H, P-1, 3]
    has_seg = np.arange(P - 1)[None] < (n - 1)[:, None]
    L = np.zeros((H, P - 1))
    L[has_seg] = np.linalg.norm(seg[has_seg], axis=1)
    s = np.concatenate([np.zeros((H, 1)), np.cumsum(L, axis=1)], axis=1)   # arc length [H, P]
    length = s[np.arange(H), np.maximum(n - 1, 0)]
    nq = np.where(n > 0, np.ceil(length / SPACING), 0).astype(np.int64)  # np.arange's count
    hq = np.repeat(np.arange(H), nq)
    q = (np.arange(len(hq)) - np.repeat(np.cumsum(nq) - nq, nq)) * SPACING
    i = _count_at_most(s, n, hq, q) - 1           # np.searchsorted(s, q, side="right") - 1
    i = np.clip(i, 0, np.maximum(n[hq] - 2, 0))
    Li = np.maximum(L[hq, i], 1e-12)
    si = seg[hq, i]
    pts = pos[hq, i] + ((q - s[hq, i]) / Li)[:, None] * si
    return pts, si / Li[:, None], hq


def _count_at_most(s: np.ndarray, n: np.ndarray, hq: np.ndarray, q: np.ndarray) -> np.ndarray:
    """For each query q (of line hq, ascending within a line): how many of that line's
    first n[hq] arc lengths s[hq] are <= q. One stable sort of every value and query."""
    hs, js = np.nonzero(np.arange(s.shape[1])[None] < n[:, None])
    hair = np.concatenate([hs, hq])
    value = np.concatenate([s[hs, js], q])
    is_query = np.concatenate([np.zeros(len(hs), bool), np.ones(len(hq), bool)])
    order = np.lexsort((is_query, value, hair))   # ties: arc lengths before queries
    below = np.cumsum(~is_query[order])[is_query[order]]   # queries stay in their order
    return below - (np.cumsum(n) - n)[hq]


def _matched(a_pts, a_tan, b_tree, b_tan, thresholds=THRESHOLDS, k: int = 32) -> list:
    """For each threshold (dist, ang) and each point of a: is there a point of b within dist
    whose line is within ang? One neighbour query at the largest distance serves all.

    The k nearest neighbours within dist are checked (vectorized); at 1 mm spacing and
    up to 4 mm, more than k candidates only occur where many strands cross, where one of
    the k nearest nearly always matches already. The 4 nearest are asked first: a point
    they match at every threshold, or that has no more candidates, needs no more.
    """
    out = [np.zeros(len(a_pts), bool) for _ in thresholds]
    if len(a_pts) == 0 or b_tree is None:
        return out
    dmax = max(d for d, _ in thresholds)
    todo = np.arange(len(a_pts))
    for kk in sorted({min(4, k, b_tree.n), min(k, b_tree.n)}):
        d, idx = b_tree.query(a_pts[todo], k=kk, distance_upper_bound=dmax, workers=-1)
        d, idx = d.reshape(len(todo), -1), idx.reshape(len(todo), -1)
        valid = np.isfinite(d)
        safe = np.where(valid, idx, 0)
        cos = np.abs(np.einsum("nkc,nc->nk", b_tan[safe], a_tan[todo],
                               optimize=True)).astype(np.float32)
        done = ~valid[:, -1]                       # fewer than kk candidates: all were seen
        hits = [np.any(valid & (d <= dist) & (cos >= np.cos(np.radians(ang))), axis=1)
                for dist, ang in thresholds]
        for m, hit in zip(out, hits):
            m[todo] = hit
        todo = todo[~(done | np.logical_and.reduce(hits))]
        if len(todo) == 0:
            break
    return out


def evaluate(strands: Strands, capture: Capture, frames=None, progress: bool = False) -> dict:
    """The measures per frame, averaged over frames (recall over truth two cameras see:
    on their hair masks, not hidden by the scalp or by other hair; recall_masks counts
    all true hair on two cameras' masks, hidden or not).

    ``frames``: the frame indices to measure (all by default; the per-frame ray casts for
    visibility make a 30-frame paper-scale evaluation take minutes). ``progress``: a bar
    over the measured frames on stderr, then a line for the temporal measures.
    """
    gt = capture.groundtruth()
    if gt is None:
        raise ValueError(f"{capture.path}: no groundtruth/strands.npz to evaluate against")
    G = gt["positions"].astype(np.float64)
    F = G.shape[1]
    keys = [f"@{int(d * 1e3)}mm,{int(a)}deg" for d, a in THRESHOLDS]
    res = {m + key: [] for key in keys for m in ("precision", "recall", "f1")}
    res.update({"recall_masks" + key: [] for key in keys})
    angle_err = []
    todo = list(range(F) if frames is None else frames)
    if progress:
        from .progress import bar as progress_bar
        todo = progress_bar(todo, desc="evaluate", unit="frame")
    for k in todo:
        rp, rt, _ = _points(strands.positions[:, k].astype(np.float64), strands.point_count)
        gp, gtan, _ = _points(G[:, k])
        # seen (not hidden by other hair) is a subset of masked: match the masked points once
        masked, seen = seen_twice(capture, gp, k)
        seen = seen[masked]
        gtree, rtree = cKDTree(gp), cKDTree(rp) if len(rp) else None
        mp = _matched(rp, rt, gtree, gtan)
        mm = _matched(gp[masked], gtan[masked], rtree, rt)
        for key, pm, rm in zip(keys, mp, mm):
            p = pm.mean() if len(pm) else 0.0
            r = rm[seen].mean() if seen.any() else 0.0
            res["precision" + key].append(p)
            res["recall" + key].append(r)
            res["recall_masks" + key].append(rm.mean() if len(rm) else 0.0)
            res["f1" + key].append(2 * p * r / (p + r) if p + r > 0 else 0.0)
        if len(rp):
            _, nn = gtree.query(rp)
            angle_err.append(np.degrees(np.arccos(np.clip(np.abs(np.sum(gtan[nn] * rt, 1)), 0, 1))).mean())
    out = {k: float(np.mean(v)) for k, v in res.items()}
    out["angle_error_deg"] = float(np.mean(angle_err)) if angle_err else float("nan")
    seg = np.linalg.norm(np.diff(G[:, 0], axis=1), axis=-1)
    true_len = np.nansum(seg, axis=1)
    rec_len = (strands.point_count - 1) * _segment_length(strands)
    out["length_ratio"] = float(np.median(rec_len) / np.median(true_len)) if len(rec_len) else 0.0
    if progress:
        print("evaluate: drift, motion, jitter over all frames ...", file=sys.stderr, flush=True)
    out.update(_temporal(strands, G))
    out["hairs"] = int(len(strands))
    return out


def _segment_length(strands: Strands) -> float:
    p = strands.positions
    if p.shape[2] < 2:
        return 0.0
    d = np.linalg.norm(p[:, 0, 1] - p[:, 0, 0], axis=-1)
    return float(np.nanmedian(d))


DRIFT_TRUTH_SAMPLE = 1000  # true strands measured for drift_truth_mm (a fixed, seeded sample)


def _match(lines: np.ndarray, counts: np.ndarray, tree0, gid: np.ndarray,
           exclude: np.ndarray | None = None) -> np.ndarray:
    """Per polyline [F, P, 3] (first counts[i] points): the true strand most of its frame-0
    points are nearest to (never strand exclude[i]); -1 where there is none."""
    match = np.full(len(lines), -1)
    counts = np.asarray(counts, int)
    if len(lines) == 0 or counts.sum() == 0:
        return match
    hair = np.repeat(np.arange(len(lines)), counts)           # one query for every point
    idx = np.arange(lines.shape[2])[None] < counts[:, None]
    pts = lines[:, 0][idx]
    if exclude is None:
        _, nn = tree0.query(pts, workers=-1)
        near, owner = gid[nn], hair
    else:
        _, nn = tree0.query(pts, k=64, workers=-1)
        ids = gid[nn]
        own = ids == np.asarray(exclude)[hair][:, None]
        first = np.argmax(~own, axis=1)
        keep = ~own.all(axis=1)
        near, owner = ids[np.arange(len(ids)), first][keep], hair[keep]
    for h, ids_h in zip(*_split(owner, near)):
        match[h] = np.bincount(ids_h).argmax()
    return match


def _split(owner: np.ndarray, values: np.ndarray):
    """values grouped by owner (owner sorted ascending): the owners and their runs."""
    if len(owner) == 0:
        return [], []
    starts = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
    return owner[starts], np.split(values, starts[1:])


def _drift(lines: np.ndarray, counts: np.ndarray, G: np.ndarray, match: np.ndarray
           ) -> np.ndarray:
    """Per polyline [F, P, 3] (first counts[i] points) matched to true strand match[i] (see
    _match): the mean over frames of |d_k - d_0|, d_k its points' mean distance to that
    strand in frame k; NaN where unmatched."""
    F = G.shape[1]
    out = np.full(len(lines), np.nan)
    counts = np.asarray(counts, int)
    for m in np.unique(match[match >= 0]):   # one tree per matched strand and frame
        hairs = np.nonzero(match == m)[0]
        n = counts[hairs]
        idx = np.arange(lines.shape[2])[None] < n[:, None]
        dists = np.empty((len(hairs), F))
        for k in range(F):
            gk = G[m, k]
            tree = cKDTree(gk[np.isfinite(gk[:, 0])])
            d = tree.query(lines[hairs, k][idx])[0]
            dists[:, k] = [part.mean() for part in np.split(d, np.cumsum(n)[:-1])]
        out[hairs] = np.mean(np.abs(dists - dists[:, :1]), axis=1)
    return out


def nearest_true_points(R: np.ndarray, counts: np.ndarray, G: np.ndarray):
    """Every reconstructed point (hair hh, index ll; the first counts[h] of R [H, F, Q, 3])
    and the true point nearest it in frame 0 (strand ts, index tp of G [S, F, P, 3]), with
    that distance d0; None when either side has no points."""
    si, pi = np.nonzero(np.isfinite(G[:, 0, :, 0]))
    hh, ll = np.nonzero(np.arange(R.shape[2])[None] < counts[:, None])
    if len(hh) == 0 or len(si) == 0:
        return None
    d0, nn = cKDTree(G[si, 0, pi]).query(R[hh, 0, ll])
    return hh, ll, si[nn], pi[nn], d0


def _motion(R: np.ndarray, counts: np.ndarray, G: np.ndarray) -> tuple[float, float]:
    """Does each point move as the truth under it moves? Mean over reconstructed points and
    frames of |(P_k - P_0) - (T_k - T_0)|, T the true point nearest P_0 in frame 0; beside it
    the mean |T_k - T_0| (what a reconstruction that stood still would score)."""
    pairs = nearest_true_points(R, counts, G)
    if pairs is None:
        return 0.0, 0.0
    hh, ll, ts, tp, _ = pairs
    err = still = 0.0
    for k in range(1, G.shape[1]):  # a frame at a time: [points, 3] arrays, not [points, F, 3]
        ours = R[hh, k, ll] - R[hh, 0, ll]
        truth = G[ts, k, tp] - G[ts, 0, tp]
        err += np.linalg.norm(ours - truth, axis=-1).mean()
        still += np.linalg.norm(truth, axis=-1).mean()
    return float(err / (G.shape[1] - 1)), float(still / (G.shape[1] - 1))


def _temporal(strands: Strands, G: np.ndarray) -> dict:
    """drift: how far a hair's distance to its frame-0 true strand changes over frames
    (mean |d_k - d_0|, m); drift_truth: the same measure taken on true strands, each matched
    to the nearest *other* true strand (the drift a reconstruction scores whose every hair is
    a true strand, one strand over: the floor set by how independently neighbouring strands
    move); motion error (see _motion); jitter: mean |P_k - 2 P_k+1 + P_k+2| of points,
    ours and truth; drift_still: drift of the same hairs held at their frame-0 shape (what
    standing still scores, the control for drift as motion_truth is for the motion error)."""
    F = G.shape[1]
    R = strands.positions.astype(np.float64)
    if F < 2 or len(R) == 0:
        return {"drift_mm": 0.0, "drift_still_mm": 0.0, "drift_truth_mm": 0.0,
                "motion_error_mm": 0.0, "motion_truth_mm": 0.0, "jitter_mm": 0.0,
                "jitter_truth_mm": 0.0}
    g0, _, gid = _points(G[:, 0])
    tree0 = cKDTree(g0)
    match = _match(R, strands.point_count, tree0, gid)
    drift = _drift(R, strands.point_count, G, match)
    # the same hairs held at frame 0 (same match): what drift standing still scores
    still = _drift(np.broadcast_to(R[:, :1], R.shape), strands.point_count, G, match)
    counts = np.isfinite(G[:, 0, :, 0]).sum(axis=1)
    usable = np.flatnonzero(counts >= 2)
    rng = np.random.default_rng(0)
    sample = np.sort(rng.choice(usable, size=min(DRIFT_TRUTH_SAMPLE, len(usable)), replace=False))
    floor = _drift(G[sample], counts[sample], G,
                   _match(G[sample], counts[sample], tree0, gid, exclude=sample))
    jit = lambda P: np.nanmean(np.linalg.norm(P[:, :-2] - 2 * P[:, 1:-1] + P[:, 2:], axis=-1))  # noqa: E731
    motion, motion_truth = _motion(R, strands.point_count, G)
    return {"drift_mm": float(np.mean(drift) * 1e3),
            "drift_still_mm": float(np.mean(still) * 1e3),
            "drift_truth_mm": (float(np.nanmean(floor) * 1e3) if np.isfinite(floor).any()
                               else float("nan")),  # nan: no strand has another to match
            "motion_error_mm": motion * 1e3, "motion_truth_mm": motion_truth * 1e3,
            "jitter_mm": float(jit(R) * 1e3) if F >= 3 else 0.0,
            "jitter_truth_mm": float(jit(G) * 1e3) if F >= 3 else 0.0}

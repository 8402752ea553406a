"""Accuracy against ground truth (DESIGN.md, Accuracy): oriented-point precision, recall
and F1 at three thresholds, angle error, length ratio, drift and jitter."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .accuracy import seen_by_masks, seen_by_views
from .capture import Capture
from .strands import Strands

THRESHOLDS = ((2e-3, 20.0), (3e-3, 30.0), (4e-3, 40.0))  # (m, deg)
SPACING = 1e-3  # m: both strand sets resampled to points this far apart


def _points(pos: np.ndarray, count=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points, unit tangents and hair index of polylines [H, P, 3] resampled at SPACING."""
    pts, tans, ids = [], [], []
    for h, line in enumerate(pos):
        line = line[np.isfinite(line[:, 0])] if count is None else line[: count[h]]
        if len(line) < 2:
            continue
        seg = np.diff(line, axis=0)
        L = np.linalg.norm(seg, axis=1)
        s = np.concatenate([[0], np.cumsum(L)])
        q = np.arange(0, s[-1], SPACING)
        i = np.clip(np.searchsorted(s, q, side="right") - 1, 0, len(seg) - 1)
        f = ((q - s[i]) / np.maximum(L[i], 1e-12))[:, None]
        pts.append(line[i] + f * seg[i])
        tans.append(seg[i] / np.maximum(L[i], 1e-12)[:, None])
        ids.append(np.full(len(q), h))
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, int)
    return np.concatenate(pts), np.concatenate(tans), np.concatenate(ids)


def _matched(a_pts, a_tan, b_tree, b_tan, thresholds=THRESHOLDS, k: int = 32) -> list:
    """For each threshold (dist, ang) and each point of a: is there a point of b within dist
    whose line is within ang? One neighbour query at the largest distance serves all.

    The k nearest neighbours within dist are checked (vectorized); at 1 mm spacing and
    up to 4 mm, more than k candidates only occur where many strands cross, where one of
    the k nearest nearly always matches already.
    """
    if len(a_pts) == 0 or b_tree is None:
        return [np.zeros(len(a_pts), bool) for _ in thresholds]
    k = min(k, b_tree.n)
    dmax = max(d for d, _ in thresholds)
    d, idx = b_tree.query(a_pts, k=k, distance_upper_bound=dmax, workers=-1)
    d, idx = d.reshape(len(a_pts), -1), idx.reshape(len(a_pts), -1)
    valid = np.isfinite(d)
    safe = np.where(valid, idx, 0)
    cos = np.abs(np.einsum("nkc,nc->nk", b_tan[safe], a_tan, optimize=True)).astype(np.float32)
    return [np.any(valid & (d <= dist) & (cos >= np.cos(np.radians(ang))), axis=1)
            for dist, ang in thresholds]


def evaluate(strands: Strands, capture: Capture, frames=None) -> dict:
    """The measures per frame, averaged over frames (recall over truth two cameras see:
    on their hair masks, not hidden by the scalp or by other hair; recall_masks counts
    all true hair on two cameras' masks, hidden or not).

    ``frames``: the frame indices to measure (all by default; the per-frame ray casts for
    visibility make a 30-frame paper-scale evaluation take minutes).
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
    for k in (range(F) if frames is None else frames):
        rp, rt, _ = _points(strands.positions[:, k].astype(np.float64), strands.point_count)
        gp, gtan, _ = _points(G[:, k])
        in_masks = seen_by_masks(capture, gp, k)
        masked = in_masks.sum(axis=1) >= 2
        # seen (not hidden by other hair) is a subset of masked: match the masked points once
        seen = (seen_by_views(capture, gp, k, in_masks).sum(axis=1) >= 2)[masked]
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
    out.update(_temporal(strands, G))
    out["hairs"] = int(len(strands))
    return out


def _segment_length(strands: Strands) -> float:
    p = strands.positions
    if p.shape[2] < 2:
        return 0.0
    d = np.linalg.norm(p[:, 0, 1] - p[:, 0, 0], axis=-1)
    return float(np.nanmedian(d))


def _temporal(strands: Strands, G: np.ndarray) -> dict:
    """drift: how far a hair's distance to its frame-0 true strand changes over frames
    (mean |d_k - d_0|, m); jitter: mean |P_k - 2 P_k+1 + P_k+2| of points, ours and truth."""
    F = G.shape[1]
    R = strands.positions.astype(np.float64)
    if F < 2 or len(R) == 0:
        return {"drift_mm": 0.0, "jitter_mm": 0.0, "jitter_truth_mm": 0.0}
    g0, _, gid = _points(G[:, 0])
    tree0 = cKDTree(g0)
    drift = []
    for h in range(len(R)):
        line0 = R[h, 0, : strands.point_count[h]]
        _, nn = tree0.query(line0)
        match = np.bincount(gid[nn]).argmax()
        dists = []
        for k in range(F):
            gk = G[match, k]
            gk = gk[np.isfinite(gk[:, 0])]
            d, _ = cKDTree(gk).query(R[h, k, : strands.point_count[h]])
            dists.append(d.mean())
        drift.append(np.mean(np.abs(np.array(dists) - dists[0])))
    jit = lambda P: np.nanmean(np.linalg.norm(P[:, :-2] - 2 * P[:, 1:-1] + P[:, 2:], axis=-1))  # noqa: E731
    return {"drift_mm": float(np.mean(drift) * 1e3),
            "jitter_mm": float(jit(R) * 1e3) if F >= 3 else 0.0,
            "jitter_truth_mm": float(jit(G) * 1e3) if F >= 3 else 0.0}

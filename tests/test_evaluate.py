"""The temporal measures of hairocl.evaluate on hand-made strands whose answers are known:
drift, its truth floor (drift_truth_mm), jitter; and the resampling and oriented matching
under precision and recall against plain one-at-a-time references."""

from __future__ import annotations

import numpy as np
import pytest

from scipy.spatial import cKDTree

from hairocl.evaluate import SPACING, THRESHOLDS, _matched, _points, _temporal
from hairocl.strands import Strands

F, P = 6, 41  # frames, points per strand (40 mm at 1 mm)


def _line(x: float, y: float) -> np.ndarray:
    """A straight 40 mm strand along z at (x, y), points 1 mm apart."""
    z = np.linspace(0, 0.04, P)
    return np.stack([np.full(P, x), np.full(P, y), z], axis=-1)


def _strands(G: np.ndarray) -> Strands:
    n = np.isfinite(G[:, 0, :, 0]).sum(axis=1)
    return Strands(G.astype(np.float32), n, np.zeros(len(G)), np.arange(len(G)))


def _grid(n: int = 4, spacing: float = 3e-3) -> np.ndarray:
    """n x n parallel strands, static over F frames: [n*n, F, P, 3]."""
    lines = [_line(i * spacing, j * spacing) for i in range(n) for j in range(n)]
    return np.repeat(np.stack(lines)[:, None], F, axis=1)


def test_truth_against_itself_has_no_drift():
    rng = np.random.default_rng(3)
    G = _grid() + rng.normal(scale=1e-4, size=(16, F, P, 3))
    m = _temporal(_strands(G), G)
    assert m["drift_mm"] == pytest.approx(0.0, abs=1e-5)  # mm: float32 positions
    assert m["jitter_mm"] == pytest.approx(m["jitter_truth_mm"], rel=1e-5)
    assert m["jitter_truth_mm"] > 0.1  # the noise is there: 1e-4 m steps, second differences


def test_strands_moving_together_leave_no_drift_floor():
    G = _grid()
    G = G + (np.arange(F)[:, None, None] * np.array([2e-3, -1e-3, 0.5e-3]))[None]
    m = _temporal(_strands(G[:3]), G)
    assert m["drift_truth_mm"] == pytest.approx(0.0, abs=1e-5)  # mm: float32 positions
    assert m["drift_mm"] == pytest.approx(0.0, abs=1e-5)  # mm: float32 positions


def test_drift_floor_of_two_strands_parting():
    """Two parallel strands 3 mm apart; one slides away 0.5 mm a frame: each is matched to
    the other, d_k = 3 + 0.5 k mm, so the floor is 0.5 * mean(k) mm."""
    G = np.repeat(np.stack([_line(0, 0), _line(3e-3, 0)])[:, None], F, axis=1)
    G[1, :, :, 0] += 0.5e-3 * np.arange(F)[:, None]
    m = _temporal(_strands(G), G)
    assert m["drift_truth_mm"] == pytest.approx(0.5 * np.mean(np.arange(F)), rel=1e-6)
    assert m["drift_mm"] == pytest.approx(0.0, abs=1e-5)  # mm: float32 positions  # each hair is its own strand


def test_a_hair_sliding_off_its_strand_drifts():
    """A reconstructed hair on strand 0 in frame 0 that moves 1 mm a frame across a static
    grid, away from it, drifts by the mean of its distance change."""
    G = _grid(spacing=10e-3)
    R = np.repeat(_line(0, 0)[None, None], F, axis=1)
    R[0, :, :, 0] -= 1e-3 * np.arange(F)[:, None]
    m = _temporal(_strands(R), G)
    assert m["drift_mm"] == pytest.approx(np.mean(np.arange(F)), rel=1e-6)


def test_motion_error_tells_a_still_hair_from_a_moving_one():
    """Strands swinging 1 mm a frame along x: a copy scores 0, a hair that stands still
    scores the truth's mean displacement, which is motion_truth_mm."""
    G = _grid()
    G[:, :, :, 0] += 1e-3 * np.arange(F)[:, None] * np.linspace(0, 1, P)[None]
    moving = _temporal(_strands(G[:4]), G)
    still = _temporal(_strands(np.repeat(G[:4, :1], F, axis=1)), G)
    assert moving["motion_error_mm"] == pytest.approx(0.0, abs=1e-5)
    assert still["motion_error_mm"] == pytest.approx(still["motion_truth_mm"], rel=1e-5)
    assert still["motion_truth_mm"] == pytest.approx(0.5 * np.mean(np.arange(1, F)), rel=1e-6)


def test_drift_still_is_the_drift_of_standing_still():
    """Strands sliding 1 mm a frame along x: a copy of them scores no drift while the same
    hairs held at frame 0 score the mean distance change (drift_still_mm); a hair that
    stands still scores drift_still_mm as its drift."""
    G = _grid(spacing=10e-3)
    G[:, :, :, 0] += 1e-3 * np.arange(F)[:, None]
    moving = _temporal(_strands(G[:4]), G)
    still = _temporal(_strands(np.repeat(G[:4, :1], F, axis=1)), G)
    assert moving["drift_mm"] == pytest.approx(0.0, abs=1e-5)
    assert moving["drift_still_mm"] == pytest.approx(np.mean(np.arange(F)), rel=1e-6)
    assert still["drift_mm"] == pytest.approx(still["drift_still_mm"], rel=1e-9)


def _points_one_by_one(pos, count=None):
    """Reference: each polyline resampled on its own (what _points does for all at once)."""
    pts, tans, ids = [np.zeros((0, 3))], [np.zeros((0, 3))], [np.zeros(0, int)]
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
    return np.concatenate(pts), np.concatenate(tans), np.concatenate(ids)


@pytest.mark.parametrize("seed", [0, 1])
def test_resampling_matches_one_polyline_at_a_time(seed):
    """Random walks with NaN tails, NaN holes, repeated points (zero-length segments) and
    lines of 0 or 1 point: every resampled point and tangent, to the last bit."""
    rng = np.random.default_rng(seed)
    H, P = 300, 60
    pos = np.cumsum(rng.normal(scale=1.5e-3, size=(H, P, 3)), axis=1)
    count = rng.integers(0, P + 1, H)
    count[:3] = [0, 1, 2]
    pos[np.arange(P)[None] >= count[:, None]] = np.nan
    rep = rng.random((H, P)) < 0.1                           # repeated points
    pos[:, 1:][rep[:, 1:]] = pos[:, :-1][rep[:, 1:]]
    holed = pos.copy()
    holed[rng.random((H, P)) < 0.05] = np.nan                # holes for the finite-points path
    for args in ((pos, count), (holed, None)):
        got, want = _points(*args), _points_one_by_one(*args)
        assert len(want[0]) > 1000
        for g, w in zip(got, want):
            assert g.shape == w.shape and np.array_equal(g, w)


def test_oriented_match_agrees_with_brute_force():
    """_matched against every pair's distance and angle, the k = 32 nearest within the
    largest distance: clusters dense enough that many points have more than 32 candidates
    and the first 4 alone would not decide."""
    rng = np.random.default_rng(5)
    centres = rng.uniform(0, 0.03, (40, 3))
    b = (centres[rng.integers(0, 40, 4000)] + rng.normal(scale=2e-3, size=(4000, 3)))
    a = (centres[rng.integers(0, 40, 1500)] + rng.normal(scale=3e-3, size=(1500, 3)))
    unit = lambda v: v / np.linalg.norm(v, axis=1, keepdims=True)  # noqa: E731
    bt, at = unit(rng.normal(size=(4000, 3))), unit(rng.normal(size=(1500, 3)))
    got = _matched(a, at, cKDTree(b), bt)
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    near = np.argsort(d, axis=1)[:, :32]
    dn = np.take_along_axis(d, near, axis=1)
    cos = np.abs(np.einsum("nkc,nc->nk", bt[near], at)).astype(np.float32)
    dmax = max(t for t, _ in THRESHOLDS)
    assert (dn[:, -1] <= dmax).mean() > 0.3                  # many have over 32 candidates
    for g, (dist, ang) in zip(got, THRESHOLDS):
        want = np.any((dn <= dmax) & (dn <= dist) & (cos >= np.cos(np.radians(ang))), axis=1)
        assert 0.05 < want.mean() < 0.95 and np.array_equal(g, want)

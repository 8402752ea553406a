"""The temporal measures of hairocl.evaluate on hand-made strands whose answers are known:
drift, its truth floor (drift_truth_mm), jitter."""

from __future__ import annotations

import numpy as np
import pytest

from hairocl.evaluate import _temporal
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

"""The accuracy benchmark's stage measures (bench/accuracy.py) on the small preset: the
observer's error at true hair points is a measure that can fail (random maps are far
worse)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import hairocl
from hairocl.pipeline import Pipeline
from devices import DEVICE

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # the repo root: bench/
from bench.accuracy import observer_error  # noqa: E402


@pytest.fixture(scope="module")
def prepared(small_capture_dir):
    cap = hairocl.load_capture(small_capture_dir)
    cfg = hairocl.Config().with_overrides(["roots.count=600"])
    return cap, cfg, Pipeline(cap, cfg, DEVICE).prepare()


def test_observer_error_tells_good_maps_from_random(prepared):
    cap, cfg, p = prepared
    good = observer_error(cap, p.volume, p.theta, p.confidence, cfg, DEVICE, samples=3000)
    assert 0.2 < good["observed_share"] <= 1.0, good
    assert good["observed_error_deg"] < 25 and good["observed_error_seen_deg"] < 25, good
    rng = np.random.default_rng(3)
    noise = rng.uniform(0, np.pi, p.theta.shape).astype(np.float32)
    bad = observer_error(cap, p.volume, noise, p.confidence, cfg, DEVICE, samples=3000)
    assert bad["observed_error_deg"] > good["observed_error_deg"] + 15, (good, bad)
    # the seen hair lies inside the hull, less deep than the grid is wide
    depth = good["seen_hull_depth_mm"]
    assert 0.0 < depth < 1e3 * p.volume.grid.voxel_size * max(p.volume.grid.shape), good

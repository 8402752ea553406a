"""Backward optical flow (hairocl.flow) and the position term E_F end to end."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

import hairocl
from hairocl.config import GrowthConfig
from hairocl.flow import backward_flow
from devices import DEVICE

SHIFT = np.array([1.5, -0.75])   # px a frame: frame k is frame 0 moved by k * SHIFT
FLOW_TOL_PX = 0.15               # median error of the recovered backward flow


def _moving_texture(frames: int, H: int = 72, W: int = 96):
    """A capture stand-in: one camera seeing smooth random texture translate rigidly."""
    import cv2
    rng = np.random.default_rng(4)
    base = cv2.GaussianBlur(rng.random((H + 40, W + 40)).astype(np.float32), (0, 0), 1.5)
    base = (base - base.min()) / (base.max() - base.min())

    def image(j, k):
        M = np.float32([[1, 0, k * SHIFT[0] - 20], [0, 1, k * SHIFT[1] - 20]])
        return cv2.warpAffine(base, M, (W, H), flags=cv2.INTER_CUBIC)

    cam = SimpleNamespace(width=W, height=H)
    return SimpleNamespace(n_frames=frames, n_cameras=1, cameras=[cam], image=image)


def test_backward_flow_finds_a_known_shift():
    flow = backward_flow(_moving_texture(3))
    assert flow.shape == (3, 1, 72, 96, 2) and flow.dtype == np.float16
    flow = flow.astype(np.float64)
    assert np.all(flow[0] == 0)
    inner = flow[1:, 0, 12:-12, 12:-12]      # where frame k - 1 holds the same texture
    err = np.linalg.norm(inner + SHIFT, axis=-1)   # backward: where it was, -SHIFT away
    assert np.median(err) < FLOW_TOL_PX, np.median(err)


def test_flow_preset_is_checked():
    with pytest.raises(ValueError, match="growth.flow_preset"):
        backward_flow(_moving_texture(2), GrowthConfig(flow_preset="slow"))


def test_growth_needs_the_flow_when_the_term_is_on():
    from hairocl.strands import growth_machinery
    vol = SimpleNamespace(occupancy=np.zeros((3, 2, 2, 2), bool))
    cfg = hairocl.Config().with_overrides(["growth.alpha5=0.1"])
    with pytest.raises(ValueError, match="optical flow"):
        growth_machinery(vol, None, None, cfg)


def test_reconstruct_with_the_flow_term(small_capture_dir, tmp_path):
    """E_F on: the flow is computed once, kept beside the maps, and changes the hairs."""
    cap = hairocl.load_capture(small_capture_dir)
    fast = ["roots.count=300", "growth.max_length=0.04", "run.formats=data",
            "run.previews=false", "growth.seed_spacing=0"]     # seeds: test_seeds.py
    on = hairocl.Config().with_overrides(fast + ["growth.alpha5=0.1"])
    out = tmp_path / "out"
    s = hairocl.reconstruct(cap, on, DEVICE, progress=False, out=out)
    assert (out / "stages" / "flow.npz").is_file()
    report = json.loads((out / "report.json").read_text())
    assert report["seconds"]["flow"] > 0
    with np.load(out / "stages" / "flow.npz") as z:
        assert z["flow"].shape == (cap.n_frames, cap.n_cameras, cap.cameras[0].height,
                                   cap.cameras[0].width, 2)
        assert np.abs(z["flow"][1:]).max() > 0.1 and np.all(z["flow"][0] == 0)
    off = hairocl.reconstruct(cap, hairocl.Config().with_overrides(fast), DEVICE,
                              progress=False)
    assert len(s) > 20 and np.isfinite(s.noise).all()
    n = min(len(s), len(off))
    assert not np.array_equal(np.nan_to_num(s.positions[:n]), np.nan_to_num(off.positions[:n]))

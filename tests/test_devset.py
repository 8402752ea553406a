"""A groom nobody on this project made, rendered small and reconstructed with its masks
withheld: keying, whole-head roots, orientation and growth together (issue 14).

The groom is read from ``../shared/devset/`` (never shipped); the test is skipped where
that folder is absent. Floors, measured at the commit that added them (4 views at
320x240, 2 frames, look 'studio', ruby's 4,867 guides, frame 0): F1 0.574 at (3 mm, 30
deg), length ratio 0.40, 4% stubs, keyed hair IoU 0.78 (the HSV rule alone: 0.52). The
bank, keying and root rules before issue
14 (`orientation.filter=odd`, wavelengths [2, 4], elongation 2, `segment.method=hsv`, the
whole head taken for a scalp) scored F1 0.000 and length 0.02 on the same capture.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import hairocl
from hairocl.segment import segment

DEVSET = Path(os.environ.get("HAIROCL_DEVSET", Path(__file__).resolve().parents[2] / "shared" / "devset"))
RUBY = DEVSET / "ruby"
# E_B^H's weight 5 over 1.5 mm (sixth stop of 2026-12-16): F1 0.576, length 0.39 (0.592, 0.42 before)
# Eq. 2's tangent prior 0.1 (first stop of 2026-12-17): F1 0.603, length 0.52
# the Gabor bank (second stop of 2026-12-17): F1 0.577, length 0.76 (at 320x240 its periods
# of 4 and 8 px are coarse: one of the two captures measured that lost F1; docs/DECISIONS.md)
# roots 120° from up behind the face, 20° off it (third stop of 2026-12-17): F1 0.621,
# length 0.76, stubs 5.2% (docs/DECISIONS.md, "Roots behind and beside the face")
# stubs the hair-label test ended dropped, its vote at 0.4 (fourth and fifth stops of
# 2026-12-17): F1 0.621, length 0.78, stubs 2.9%; the unobserved stop at 0.9: F1 0.621,
# length 0.79, stubs 1.9%
# 20,000 root directions (fourth stop of 2026-12-20): F1 0.662 -> 0.671, length 0.76 -> 0.75
# the hair-label window of 1.6 mm (third stop of 2026-12-21): F1 0.671 -> 0.670, length 0.75 -> 0.77
# every view counting for a seed (growth.seed_pixel = 0, fifth session of 2026-12-25; 218 seeded
# hairs, none before): F1 0.668 -> 0.672, length 0.78 -> 0.78
# the views showing the whole bust, not only the part near the hair (sixth session of
# 2026-12-25): F1 0.672 -> 0.671, length 0.77 -> 0.68, keyed hair IoU 0.78 -> 0.74
F1_FLOOR = 0.60        # measured 0.671 (20,000 roots); 0.655 (roots.beyond_cap); 0.621 before it, 0.577 before the cap; the old defaults 0.000
LENGTH_FLOOR = 0.6     # measured 0.76, 0.68 with the whole bust in view; the quadrature bank 0.52; the old defaults 0.02
IOU_FLOOR = 0.70       # measured 0.78 (frame 0), 0.74 with the whole bust in view; the HSV rule alone 0.52


@pytest.fixture(scope="module")
def ruby_capture(tmp_path_factory):
    if not (RUBY / "ruby_head.obj").is_file():
        pytest.skip(f"no dev set at {DEVSET}")
    out = tmp_path_factory.mktemp("devset") / "ruby"
    with pytest.warns(UserWarning, match="ruby_head.obj: 11539 of 34831 triangles"):  # the bust
        hairocl.synth.make_capture(
            out, "small", groom=[RUBY / "ruby_long_hair_16_guide.tfx",
                                 RUBY / "ruby_short_hair_16_guide.tfx"],
            head_mesh=RUBY / "ruby_head.obj", units="0.002", up="+y", face="+z", follow=0,
            look="studio", cameras=4, width=320, height=240, frames=2, seed=3,
            withhold_masks=True, progress=False)
    return out


def test_devset_groom_reconstructs_with_masks_withheld(ruby_capture, runtime):
    cap = hairocl.load_capture(ruby_capture)
    assert cap.mask_paths is None and cap.scalp_kind == "head"      # detected, not told
    truth = hairocl.load_capture(hairocl.synth.with_true_masks(ruby_capture))
    labels = segment(cap)
    inter = union = 0
    for j in range(cap.n_cameras):
        a, b = labels[j, 0] == 2, truth.mask(j, 0) == 2
        inter, union = inter + int((a & b).sum()), union + int((a | b).sum())
    assert inter / union >= IOU_FLOOR, inter / union
    s = hairocl.reconstruct(cap, hairocl.Config().with_overrides(["run.previews=false"]),
                            device=runtime, progress=False)
    e = hairocl.evaluate(s, truth, frames=[0])
    assert e["f1@3mm,30deg"] >= F1_FLOOR, e
    assert e["length_ratio"] >= LENGTH_FLOOR, e
    reasons = s.report["stop_reasons"]
    assert sum(reasons.values()) == s.report["hairs_grown"]
    assert np.isclose(sum(s.report["length_histogram_mm"]["counts"]), len(s))

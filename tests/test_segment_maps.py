"""Chroma keying, given masks winning over keying, and the maps stage on disk."""

from __future__ import annotations

import numpy as np
import pytest

import hairocl
from hairocl.segment import BACKGROUND, HAIR, SKIN, key_image, segment


def _patch(rgb):
    return np.tile(np.asarray(rgb, np.float32), (4, 4, 1))


@pytest.mark.parametrize("rgb,label", [
    ((0.16, 0.55, 0.20), BACKGROUND),   # green screen
    ((0.10, 0.40, 0.15), BACKGROUND),   # shaded screen
    ((0.86, 0.60, 0.48), SKIN),         # lit skin
    ((0.45, 0.31, 0.25), SKIN),         # shaded skin
    ((0.30, 0.17, 0.08), HAIR),         # brown hair: skin's hue, more saturated
    ((0.55, 0.36, 0.17), HAIR),         # light brown
    ((0.05, 0.06, 0.05), HAIR),         # very dark: hair, even if greenish
])
def test_key_colours(rgb, label):
    assert np.all(key_image(_patch(rgb)) == label)
    assert np.all(key_image((_patch(rgb) * 255).astype(np.uint8)) == label)
    assert np.all(key_image((_patch(rgb) * 65535).astype(np.uint16)) == label)


def test_given_masks_win_and_chroma_settings_apply(capture_copy):
    cap = hairocl.load_capture(capture_copy)
    labels = segment(cap)
    assert labels.shape == (cap.n_cameras, cap.n_frames, cap.cameras[0].height, cap.cameras[0].width)
    assert np.array_equal(labels[2, 1], cap.mask(2, 1))
    toml = capture_copy / "capture.toml"
    toml.write_text(toml.read_text() + "\n[chroma]\nbogus_key = 1\n")
    with pytest.raises(hairocl.CaptureError, match=r"\[chroma\] has unknown keys bogus_key"):
        segment(hairocl.load_capture(capture_copy))


def test_maps_cli_writes_exr_and_masks(tmp_path):
    from click.testing import CliRunner
    from hairocl.cli import main
    from hairocl.io import read_exr, read_image
    cap_dir = hairocl.synth.make_capture(tmp_path / "cap", "small", progress=False, cameras=2,
                                         frames=1, width=96, height=72, hairs=80)
    r = CliRunner().invoke(main, ["maps", str(cap_dir), str(tmp_path / "out"),
                                  "--set", "orientation.angles=16", "--device", "portable"])
    assert r.exit_code == 0, r.output
    ch = read_exr(tmp_path / "out" / "maps" / "cam01" / "000000.exr")
    assert set(ch) == {"theta", "variance", "confidence"}
    m = read_image(tmp_path / "out" / "masks" / "cam01" / "000000.png")
    assert m.shape == (72, 96) and set(np.unique(m)) <= {0, 1, 2}
    assert np.all(ch["confidence"][m != 2] == 0) and ch["confidence"].max() > 0
    assert np.all((ch["theta"] >= 0) & (ch["theta"] < np.pi))

"""Chroma keying, given masks winning over keying, and the maps stage on disk."""

from __future__ import annotations

import numpy as np
import pytest

import hairocl
from hairocl.segment import BACKGROUND, HAIR, SKIN, key_image, segment
from devices import DEVICE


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
                                  "--set", "orientation.angles=16", "--device", DEVICE])
    assert r.exit_code == 0, r.output
    ch = read_exr(tmp_path / "out" / "maps" / "cam01" / "000000.exr")
    assert set(ch) == {"theta", "variance", "confidence"}
    m = read_image(tmp_path / "out" / "masks" / "cam01" / "000000.png")
    assert m.shape == (72, 96) and set(np.unique(m)) <= {0, 1, 2}
    assert np.all(ch["confidence"][m != 2] == 0) and ch["confidence"].max() > 0
    assert np.all((ch["theta"] >= 0) & (ch["theta"] < np.pi))


def test_image_formats_are_accepted(capture_copy, tmp_path):
    """Grey, RGBA 16-bit and float EXR views in one capture: maps are finite everywhere."""
    import cv2
    from hairocl.io import write_exr
    from hairocl.maps import write_maps
    cap = hairocl.load_capture(capture_copy)
    for k in range(cap.n_frames):
        src = capture_copy / "images"
        rgb = cap.image(0, k)
        (src / "cam00" / f"{k:06d}.png").unlink()
        cv2.imwrite(str(src / "cam00" / f"{k:06d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
        rgba16 = np.concatenate([cap.image(1, k), np.full(rgb.shape[:2] + (1,), 255, np.uint8)],
                                axis=-1).astype(np.uint16) * 257
        cv2.imwrite(str(src / "cam01" / f"{k:06d}.png"), cv2.cvtColor(rgba16, cv2.COLOR_RGBA2BGRA))
        f = cap.image(2, k).astype(np.float32) / 255
        (src / "cam02" / f"{k:06d}.png").unlink()
        write_exr(src / "cam02" / f"{k:06d}.exr", {"R": f[..., 0], "G": f[..., 1], "B": f[..., 2]})
    cap2 = hairocl.load_capture(capture_copy)
    assert cap2.image(0, 0).ndim == 2 and cap2.image(1, 0).dtype == np.uint16
    assert cap2.image(2, 0).dtype == np.float32
    cfg = hairocl.Config().with_overrides(["orientation.angles=16"])
    write_maps(cap2, tmp_path / "out", cfg, DEVICE, progress=False)
    from hairocl.io import read_exr
    for cam in ("cam00", "cam01", "cam02"):
        ch = read_exr(tmp_path / "out" / "maps" / cam / "000001.exr")
        assert all(np.all(np.isfinite(v)) for v in ch.values())
        assert ch["confidence"].max() > 0


def _close_pair_image(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Green screen, a smooth tan face and brown hair of nearly its colour (lit strands
    as bright and as saturated as the skin), densely stranded: an image, true labels."""
    import cv2
    rng = np.random.default_rng(seed)
    H, W = 120, 160
    img = np.empty((H, W, 3), np.float32)
    img[:] = (0.16, 0.55, 0.20)
    lab = np.zeros((H, W), np.uint8)
    yy, xx = np.mgrid[0:H, 0:W]
    head = ((xx - 80) / 38.0) ** 2 + ((yy - 64) / 48.0) ** 2 < 1
    shade = (0.8 + 0.2 * (xx - 42) / 76.0)[..., None]
    img[head] = (np.array([0.62, 0.44, 0.32]) * shade)[head]
    lab[head] = SKIN
    # hair: the crown and a fall down each side, strands over a darker base of the same hue
    hair = (((xx - 80) / 44.0) ** 2 + ((yy - 60) / 54.0) ** 2 < 1) & \
        ((yy < 40) | (np.abs(xx - 80) > 24)) & (yy < 100)
    brown = np.array([0.40, 0.29, 0.21])
    strands = np.zeros((H, W, 3), np.float32)
    strands[:] = brown * 0.7
    for _ in range(900):
        x0, y0 = rng.uniform(30, 130), rng.uniform(5, 60)
        ang = np.pi / 2 + rng.normal(0, 0.35) * np.sign(x0 - 80)
        pts = np.array([[x0 + t * np.cos(ang), y0 + t * np.sin(ang)]
                        for t in np.linspace(0, 40, 12)], np.int32)
        cv2.polylines(strands, [pts], False, (brown * rng.uniform(0.7, 1.55)).tolist(), 1,
                      cv2.LINE_AA)
    img[hair] = strands[hair]
    lab[hair] = HAIR
    img += rng.normal(0, 0.015, img.shape).astype(np.float32)
    return np.clip(img, 0, 1), lab


def test_keying_learns_a_close_hair_and_skin_pair():
    """Brown hair on tan skin: the fixed HSV rule takes lit hair for skin; the model learnt
    from the capture's own images (colour and oriented texture) does not (issue 14)."""
    from hairocl.config import SegmentConfig
    from hairocl.segment import adaptive_key, fit_model
    imgs, labs = zip(*(_close_pair_image(s) for s in (1, 2)))
    cfg = SegmentConfig()
    model = fit_model(list(imgs), cfg)

    def iou(pred, true):
        a, b = pred == HAIR, true == HAIR
        return (a & b).sum() / (a | b).sum()
    rule = np.mean([iou(key_image(i, cfg), t) for i, t in zip(imgs, labs)])
    learnt = np.mean([iou(adaptive_key(i, model, cfg), t) for i, t in zip(imgs, labs)])
    assert learnt >= 0.8 and learnt > rule + 0.1, (learnt, rule)


def test_small_skin_holes_in_hair_become_hair():
    """A highlight on hair keys as skin per pixel; fill_enclosed_skin gives such holes back
    to the hair, and keeps skin that borders the screen, large skin and skin beside skin."""
    from hairocl.segment import BACKGROUND, fill_enclosed_skin
    rng = np.random.default_rng(7)
    H, W = 120, 160
    lab = np.full((H, W), BACKGROUND, np.uint8)
    lab[10:110, 20:140] = HAIR
    lab[40:110, 60:100] = SKIN                    # a face, open to the screen below
    holes = []
    for _ in range(6):                            # highlights: small holes inside the hair
        y, x = rng.integers(14, 30), rng.integers(24, 130)
        h, w = rng.integers(2, 6, size=2)
        lab[y:y + h, x:x + w] = SKIN
        holes.append((slice(y, y + h), slice(x, x + w)))
    lab[60:64, 138:142] = SKIN                    # small, but on the silhouette: open to the screen
    lab[50:90, 24:50] = SKIN                      # enclosed, but large (an ear, a hand): kept
    out = fill_enclosed_skin(lab)
    for ys, xs in holes:
        assert (out[ys, xs] == HAIR).all()
    assert (out[40:110, 60:100] == SKIN).all()
    assert (out[60:64, 138:142] == SKIN).all()
    assert (out[50:90, 24:50] == SKIN).all()
    changed = out != lab
    assert (lab[changed] == SKIN).all() and (out[changed] == HAIR).all()


@pytest.mark.parametrize("share,smoother,chroma,lit", [
    (0.15, 1.2, 0.10, True),    # a fringe's highlight: few, not smoother, the hair's chroma
    (0.05, 1.0, 0.05, True),    # a head seen from behind: a few lit strands
    (0.12, 1.0, 0.75, False),   # a blond groom's small face: its own chroma
    (0.35, 1.2, 0.10, False),   # plenty of skin (a face in view)
    (0.10, 2.0, 0.10, False),   # few, but clearly smoother than the hair: skin
])
def test_lit_hair_seeds_learn_no_skin_class(share, smoother, chroma, lit):
    """_no_skin drops the skin class only when its seeds look like lit hair on all three
    counts: few, not clearly smoother than the hair seeds, and of the hair's chroma."""
    from hairocl.segment import _no_skin
    rng = np.random.default_rng(3)
    n_hair = 4000
    n_skin = int(round(share * n_hair / (1 - share)))
    hair = rng.normal([0.8, 0.4, 0.6, 0.0, 0.7], 0.15, (n_hair, 5))
    direction = np.array([0.6, 0.8])                      # a chroma offset of unit length
    skin = rng.normal([1.9, 0.4, 0.6, -smoother, 1.0], 0.15, (n_skin, 5))
    skin[:, 1:3] += chroma * direction
    feats = np.concatenate([hair, skin])
    seeds = np.concatenate([np.full(n_hair, HAIR), np.full(n_skin, SKIN)]).astype(np.uint8)
    assert _no_skin(feats, seeds) == lit

"""The orientation kernel against its NumPy float64 reference, and its accuracy on lines."""

from __future__ import annotations

import numpy as np
import pytest

from hairocl.config import OrientationConfig
from hairocl.accuracy import line_angle_errors
from hairocl.orientation import OrientationBank, make_bank, orientation_maps
from reference_orientation import bank_response, orientation_reference

# float32 accumulation over up to ~2,000 taps against float64: responses agree to ~1e-5
# relative. Angles can only differ where two response peaks nearly tie, so the test asks
# for agreement on all but a small share of pixels, and tight agreement on that share.
ANGLE_TOL_DEG = 0.05
VAR_RTOL = 1e-3
MAX_DISAGREE = 0.01   # share of pixels allowed a near-tie flip (measured: well under)
LINE_MEDIAN_DEG = 1.0  # issue 3
LINE_P95_DEG = 3.0


def _angle_diff(a, b):
    d = np.abs(a - b) % np.pi
    return np.degrees(np.minimum(d, np.pi - d))


@pytest.mark.parametrize("angles,h,w,dtype,kind", [
    (8, 45, 67, np.uint8, "odd"), (17, 31, 29, np.float32, "odd"), (64, 23, 40, np.uint8, "odd"),
    (8, 45, 67, np.uint8, "even"), (17, 31, 29, np.float32, "quadrature"),
    (64, 23, 40, np.uint8, "quadrature"), (64, 37, 52, np.uint8, "gabor"),
    (19, 29, 33, np.float32, "quadrature-sum")])
def test_kernel_matches_reference(runtime, angles, h, w, dtype, kind):
    rng = np.random.default_rng(angles * 1000 + h + len(kind))
    kind, _, scales = kind.partition("-")
    wavelengths = {"odd": [2.0, 3.0], "gabor": [4.0, 8.0]}.get(kind, [1.0, 2.0])
    cfg = OrientationConfig(angles=angles, wavelengths=wavelengths, max_confidence=50.0,
                            filter=kind, elongation={"odd": 2.0, "gabor": 2.0}.get(kind, 3.0),
                            scales="sum" if kind == "gabor" else (scales or "best"),
                            radius_sigmas=4.0 if kind == "gabor" else 3.0)
    n = 2
    base = rng.random((n, h, w))
    # smooth random texture with a direction, plus noise: a realistic, non-degenerate curve
    yy, xx = np.mgrid[0:h, 0:w]
    base += np.sin(0.9 * (np.cos(0.7) * xx + np.sin(0.7) * yy))[None]
    imgs = (base / base.max() * 255).astype(np.uint8) if dtype == np.uint8 \
        else (base / base.max()).astype(np.float32)
    mask = (rng.random((n, h, w)) < 0.8).astype(np.uint8) * 2
    got = OrientationBank(cfg, runtime)(imgs, mask)
    bank = OrientationBank(cfg, runtime).banks
    for i in range(n):
        src = imgs[i].astype(np.float64) / (255.0 if dtype == np.uint8 else 1.0)
        th, var, conf = orientation_reference(src, bank, angles, cfg.max_confidence, mask[i],
                                              cfg.scales)
        dth = _angle_diff(got.theta[i], th)
        bad = (dth > ANGLE_TOL_DEG) | (np.abs(got.variance[i] - var) > VAR_RTOL * var + 1e-6)
        assert bad.mean() <= MAX_DISAGREE, (bad.mean(), dth.max())
        ok = ~bad
        assert np.allclose(got.confidence[i][ok], conf[ok], rtol=2e-3, atol=1e-5)
        assert np.all(got.confidence[i][mask[i] != 2] == 0)
        assert np.all(np.isfinite(got.theta[i])) and np.all((got.theta[i] >= 0) & (got.theta[i] < np.pi))


def _rotated_frames(radius: int, angles: int = 8):
    """Per angle theta_k = k pi / angles: (along s, across t) coordinates of a kernel's
    taps, and its support disc."""
    d = np.arange(-radius, radius + 1)
    dx, dy = np.meshgrid(d, d)
    disc = np.hypot(dx, dy) <= radius
    for k in range(angles):
        th = k * np.pi / angles
        yield k, dx * np.cos(th) + dy * np.sin(th), -dx * np.sin(th) + dy * np.cos(th), disc


def _zero_mean_on(exact: np.ndarray, disc: np.ndarray) -> np.ndarray:
    exact = exact * disc
    exact[disc] -= exact[disc].mean()
    return exact


def test_steered_kernels_are_the_rotated_dog():
    """The harmonic truncation is within 1% (L2) of the exactly rotated kernel."""
    b = make_bank(4.0, 2.0, 3.0, 5)
    K = b.kernels(8)
    for k, s, t, disc in _rotated_frames(b.radius):
        exact = t / 16 * np.exp(-t ** 2 / 32 - s ** 2 / 128) * disc
        assert np.linalg.norm(K[k] - exact) / np.linalg.norm(exact) < 0.01


def test_even_kernels_are_the_rotated_second_derivative():
    """Even harmonics steer the zero-mean second derivative of a Gaussian: within 1% (L2)
    of the exactly rotated kernel (with its mean removed) at every angle."""
    b = make_bank(2.0, 3.0, 3.0, 11, "even")
    K = b.kernels(8)
    for k, s, t, disc in _rotated_frames(b.radius):
        exact = _zero_mean_on((t ** 2 / 4 - 1) / 4 * np.exp(-t ** 2 / 8 - s ** 2 / 72), disc)
        assert abs(K[k][disc].sum()) < 1e-9                 # zero-mean: flat regions answer 0
        assert np.linalg.norm(K[k] - exact) / np.linalg.norm(exact) < 0.01


def test_gabor_kernels_are_the_rotated_gabor():
    """The even Gabor (period 8 px, sigma 0.56 x 8 across, twice that along, cut at 4 sigma)
    steers within 3% (L2) of the exactly rotated, zero-mean kernel at 9 harmonics, and
    within 10% at the default 7 (whose truncation is the bank's definition)."""
    sig = 0.56 * 8
    for harmonics, tol in ((9, 0.03), (7, 0.10)):
        b = make_bank(8.0, 2.0, 4.0, harmonics, "gabor")
        assert b.radius == 18 and b.parity == "even"
        K = b.kernels(8)
        for k, s, t, disc in _rotated_frames(b.radius):
            exact = _zero_mean_on(np.cos(2 * np.pi * t / 8)
                                  * np.exp(-t ** 2 / (2 * sig ** 2) - s ** 2 / (8 * sig ** 2)), disc)
            assert abs(K[k][disc].sum()) < 1e-9
            assert np.linalg.norm(K[k] - exact) / np.linalg.norm(exact) < tol, (harmonics, k)


def test_quadrature_finds_a_thin_line_crest(runtime):
    """On one-pixel lines the odd kernel has no response on the crest; the pair has."""
    h = w = 41
    img = np.zeros((h, w), np.float32)
    img[:, 20] = 1.0                                          # a vertical line, theta = 90 deg
    for kind, want in (("odd", False), ("quadrature", True), ("even", True)):
        cfg = OrientationConfig(angles=32, wavelengths=[1.0], elongation=3.0, filter=kind,
                                harmonics=7)
        m = OrientationBank(cfg, runtime)(img[None])
        crest = _angle_diff(m.theta[0, 10:30, 20], np.full(20, np.pi / 2))
        assert (np.median(crest) < 2.0) == want, (kind, np.median(crest))


def test_line_angles_every_degree(runtime):
    """Median <= 1 deg, p95 <= 3 deg over the confident half of each image's pixels.

    A first-derivative (odd) filter has no response on a line's crest, so those pixels
    carry no direction and get low confidence; the measure, like the capture measure of
    issue 3, is taken where the confidence is in the top half.
    """
    err, conf = line_angle_errors(runtime, OrientationConfig())
    top = conf >= np.median(conf, axis=1, keepdims=True)
    assert np.median(err[top]) <= LINE_MEDIAN_DEG, np.median(err[top])
    assert np.percentile(err[top], 95) <= LINE_P95_DEG, np.percentile(err[top], 95)
    assert np.median(err) <= LINE_MEDIAN_DEG  # and over all pixels, the median holds too


def test_flat_image_gives_zero_confidence_and_a_warning(runtime):
    imgs = np.full((1, 20, 24), 0.3, np.float32)
    maps = orientation_maps(imgs, device=runtime)
    assert np.all(maps.confidence == 0) and np.all(np.isfinite(maps.variance))
    with pytest.warns(UserWarning, match="no hair pixels"):
        orientation_maps(imgs, masks=np.zeros((1, 20, 24), np.uint8), device=runtime)


def test_mask_of_another_size_is_refused(runtime):
    with pytest.raises(ValueError, match="masks have shape"):
        orientation_maps(np.zeros((1, 20, 24)), masks=np.zeros((1, 20, 23)), device=runtime)


def test_response_reference_is_exact_on_a_delta():
    """A unit impulse returns the (flipped) kernel itself: the reference's own sanity."""
    b = make_bank(2.0, 2.0, 3.0, 5)
    img = np.zeros((2 * b.radius + 1,) * 2)
    img[b.radius, b.radius] = 1.0
    F = bank_response(img, b, 4)
    assert np.allclose(F, np.abs(b.kernels(4)[:, ::-1, ::-1]))


def _smooth_reference(theta: np.ndarray, w: np.ndarray, sigma: float) -> np.ndarray:
    """smooth_orientation in float64 by an explicit sum over the Gaussian's taps (zero
    outside the image, cut at 3 sigma as the host code's filter is)."""
    r = int(3.0 * sigma + 0.5)
    g = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    g /= g.sum()
    H, W = theta.shape
    c = np.zeros((H, W))
    s = np.zeros((H, W))
    wc, ws = w * np.cos(2 * theta), w * np.sin(2 * theta)
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            k = g[dy + r] * g[dx + r]
            ys, xs = slice(max(dy, 0), H + min(dy, 0)), slice(max(dx, 0), W + min(dx, 0))
            yd, xd = slice(max(-dy, 0), H + min(-dy, 0)), slice(max(-dx, 0), W + min(-dx, 0))
            c[yd, xd] += k * wc[ys, xs]
            s[yd, xd] += k * ws[ys, xs]
    return np.where(np.hypot(c, s) > 0, np.mod(0.5 * np.arctan2(s, c), np.pi), theta)


@pytest.mark.parametrize("sigma", [0.8, 2.0, 3.3])
def test_smoothing_matches_its_reference(sigma):
    from hairocl.orientation import smooth_orientation
    rng = np.random.default_rng(int(sigma * 10))
    theta = rng.uniform(0, np.pi, (2, 29, 37)).astype(np.float32)
    w = (rng.random((2, 29, 37)) * (rng.random((2, 29, 37)) < 0.7) * 50).astype(np.float32)
    got = smooth_orientation(theta, w, sigma)
    assert got.shape == theta.shape and got.dtype == np.float32
    for i in range(2):
        ref = _smooth_reference(theta[i].astype(np.float64), w[i].astype(np.float64), sigma)
        d = _angle_diff(got[i], ref)
        # random angles make some neighbourhoods nearly cancel, where the angle is ill
        # conditioned: tight agreement on all but those
        assert np.mean(d > 0.01) < 0.01 and np.median(d) < 1e-3, (np.mean(d > 0.01), d.max())
    assert np.all((got >= 0) & (got < np.pi))
    assert smooth_orientation(theta, w, 0.0) is theta


def test_smoothing_reads_a_lock_through_noise_and_keeps_its_edges():
    """A noisy field of two locks at 30 and 120 deg: smoothing shrinks the error inside each
    by more than half, leaves the boundary's far side alone, and pixels with no confident
    neighbour (outside the hair) keep their own angle."""
    from hairocl.orientation import smooth_orientation
    rng = np.random.default_rng(5)
    H, W = 60, 80
    truth = np.where(np.arange(W)[None, :] < W // 2, np.radians(30), np.radians(120)) * np.ones((H, 1))
    theta = np.mod(truth + rng.normal(0, np.radians(15), (H, W)), np.pi).astype(np.float32)
    w = np.full((H, W), 10.0, np.float32)
    w[:, -10:] = 0.0                                      # no hair at the right edge
    got = smooth_orientation(theta, w, 2.0)
    inside = np.zeros((H, W), bool)
    inside[8:-8, 8:W // 2 - 8] = True
    inside[8:-8, W // 2 + 8:W - 18] = True
    before, after = _angle_diff(theta, truth)[inside], _angle_diff(got, truth)[inside]
    assert np.median(after) < 0.5 * np.median(before), (np.median(before), np.median(after))
    assert np.all(got[:, -3:] == theta[:, -3:])           # 10 px from any weight: untouched
    assert np.median(_angle_diff(got[:, W // 2 + 8:W - 18], truth[:, W // 2 + 8:W - 18])) < 5.0

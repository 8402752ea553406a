"""Silhouette and hair masks by chroma keying (paper §3.1, §4), learnt per capture.

The rule (:func:`key_image`): a background key (hue near the screen's, saturated
enough, not dark) separates the subject from the screen; within the subject a skin key
(hue, saturation band, not dark) separates skin; the rest, and every very dark pixel, is
hair. Fixed thresholds fail where this capture's hair and skin colours are close, so by
default (``segment.method = "adaptive"``) the rule only seeds a model learnt from the
capture itself: one Gaussian per class over colour (CIE Lab) and oriented texture (hair
has it, skin and screen do not), fitted to the seeds the rule is surest of, refitted to
its own labels, applied to every image, with the class posteriors smoothed so that sensor
noise does not key as speckle. Masks that the capture provides win over keying. Labels:
0 background, 1 skin, 2 hair.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .capture import Capture
from .config import Config, SegmentConfig
from .errors import CaptureError
from .io import to_rgb_float

BACKGROUND, SKIN, HAIR = 0, 1, 2


def _hue_distance(h: np.ndarray, centre: float) -> np.ndarray:
    d = np.abs(h - centre) % 360.0
    return np.minimum(d, 360.0 - d)


def key_image(image: np.ndarray, cfg: SegmentConfig | None = None) -> np.ndarray:
    """Labels [H, W] uint8 of one image (grey, RGB or RGBA; uint8, uint16 or float)."""
    import cv2
    cfg = cfg or SegmentConfig()
    rgb = np.clip(to_rgb_float(image), 0.0, 1.0)
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)  # float input: H in degrees, S and V in [0, 1]
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    background = ((_hue_distance(h, cfg.background_hue) <= cfg.background_hue_tol)
                  & (s >= cfg.background_min_saturation) & (v >= cfg.background_min_value))
    dark = v < cfg.dark_value
    skin = ((_hue_distance(h, cfg.skin_hue) <= cfg.skin_hue_tol)
            & (s >= cfg.skin_min_saturation) & (s <= cfg.skin_max_saturation)
            & (v >= cfg.skin_min_value) & ~dark)
    labels = np.full(h.shape, HAIR, np.uint8)
    labels[skin] = SKIN
    labels[background & ~dark] = BACKGROUND
    return labels


def _denoised(image: np.ndarray, sigma: float) -> np.ndarray:
    import cv2
    rgb = np.clip(to_rgb_float(image), 0.0, 1.0).astype(np.float32)
    return cv2.GaussianBlur(rgb, (0, 0), sigma) if sigma > 0 else rgb


def features(rgb: np.ndarray) -> np.ndarray:
    """[H, W, 5] per pixel: L*, a*, b* (scaled to about unit range) and two texture cues
    of the luminance: the log of its local gradient energy relative to its brightness,
    and how coherent the gradients' direction is (strands: one direction; noise: none)."""
    import cv2
    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2Lab)            # float: L 0..100, a, b about +-100
    grey = lab[..., 0] / 100.0
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
    box = lambda a: cv2.GaussianBlur(a, (0, 0), 2.0)  # noqa: E731
    jxx, jyy, jxy = box(gx * gx), box(gy * gy), box(gx * gy)
    trace = jxx + jyy
    coherence = np.sqrt((jxx - jyy) ** 2 + 4 * jxy ** 2) / (trace + 1e-6)
    energy = np.log(trace / (box(grey) ** 2 + 1e-2) + 1e-4)
    return np.stack([lab[..., 0] / 25.0, lab[..., 1] / 25.0, lab[..., 2] / 25.0,
                     energy / 2.0, coherence * 2.0], axis=-1).astype(np.float32)


class ColourModel:
    """One full-covariance Gaussian per label over :func:`features`, with priors."""

    def __init__(self, samples: np.ndarray, labels: np.ndarray):
        self.classes, self.mean, self.icov, self.logc = [], [], [], []
        for c in (BACKGROUND, SKIN, HAIR):
            x = samples[labels == c]
            if len(x) < 50:          # a capture without skin (or screen) in view
                continue
            cov = np.cov(x.T) + np.eye(x.shape[1]) * 1e-3
            self.classes.append(c)
            self.mean.append(x.mean(0))
            self.icov.append(np.linalg.inv(cov))
            self.logc.append(np.log(len(x) / len(samples)) - 0.5 * np.linalg.slogdet(cov)[1])

    def log_posteriors(self, f: np.ndarray) -> np.ndarray:
        """[..., 3] unnormalized log posteriors (-inf for a class absent from the model)."""
        out = np.full(f.shape[:-1] + (3,), -np.inf, np.float32)
        for c, m, ic, lc in zip(self.classes, self.mean, self.icov, self.logc):
            d = f - m
            out[..., c] = lc - 0.5 * np.einsum("...i,ij,...j->...", d, ic, d)
        return out


def _classify(model: ColourModel, f: np.ndarray, smooth: float) -> np.ndarray:
    import cv2
    lp = model.log_posteriors(f)
    lp = lp - lp.max(axis=-1, keepdims=True)
    post = np.exp(lp)
    post /= post.sum(axis=-1, keepdims=True)
    if smooth > 0:
        post = np.stack([cv2.GaussianBlur(post[..., c], (0, 0), smooth) for c in range(3)], -1)
    return post.argmax(axis=-1).astype(np.uint8)


SKIN_MIN_SHARE = 0.2    # skin seeds under this share of the foreground's ...
SKIN_SMOOTHER = 1.5     # ... not this much smoother than hair (feature units) ...
SKIN_CHROMA = 0.55      # ... and this near the hair's chroma (a*, b* / 25): no skin class
REFITS = 0              # refits of the model to its own labels (1 measured worse: it drifts)
SEED_ERODE = 2           # px: seeds keep this far from the rule's label edges
MODEL_SAMPLES = 200_000  # pixels drawn (over the capture's first frame) to fit the model
ENCLOSED_RING = 0.9      # a skin region this much ringed by hair ...
ENCLOSED_AREA = 0.05     # ... and under this share of the image's skin is lit hair (issue 14)


def fill_enclosed_skin(labels: np.ndarray) -> np.ndarray:
    """Labels with small skin regions inside hair relabelled hair. A highlight on hair is
    bright, smooth and of the hair's own chroma; per pixel it keys as skin (ruby: 3.6% of
    its hair pixels), and those holes end hairs and take roots. Skin in view (face, neck,
    hands) borders the screen or other skin and is large: kept. A region counts as
    enclosed when ENCLOSED_RING of the pixels around it are hair, and as small under
    ENCLOSED_AREA of the image's skin."""
    import cv2
    skin = (labels == SKIN).astype(np.uint8)
    n, cc, stats, _ = cv2.connectedComponentsWithStats(skin, connectivity=8)
    if n <= 2:
        return labels
    out, total, k = labels.copy(), int(skin.sum()), np.ones((3, 3), np.uint8)
    H, W = labels.shape
    for c in np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] <= ENCLOSED_AREA * total) + 1:
        x, y, w, h = stats[c, :4]
        ys, xs = slice(max(y - 1, 0), min(y + h + 1, H)), slice(max(x - 1, 0), min(x + w + 1, W))
        region = cc[ys, xs] == c
        ring = cv2.dilate(region.astype(np.uint8), k).astype(bool) & ~region
        if np.mean(labels[ys, xs][ring] == HAIR) >= ENCLOSED_RING:
            out[ys, xs][region] = HAIR
    return out


def _model_labels(model: ColourModel, feats: np.ndarray, cfg: SegmentConfig) -> np.ndarray:
    """A view's labels from the capture's model: the argmax, then lit holes in hair filled."""
    return fill_enclosed_skin(_classify(model, feats, cfg.smooth))


def _texture_split(energy: np.ndarray) -> float:
    """Otsu's threshold of the texture energy: where textured (hair) and smooth (skin,
    screen, clothes) pixels part."""
    lo, hi = np.percentile(energy, [1, 99])
    if not hi > lo:
        return float(hi)
    q = np.clip((energy - lo) / (hi - lo) * 255, 0, 255).astype(np.uint8)
    import cv2
    t, _ = cv2.threshold(q.reshape(-1, 1), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return float(lo + t / 255.0 * (hi - lo))


def _seeds(labels: np.ndarray, energy: np.ndarray) -> np.ndarray:
    """The rule's labels where it is surest, else 255: away from its class edges; its
    skin only where smooth and its hair only where textured (by the foreground's texture
    split), and textured pixels the rule calls skin as hair: lit hair passes the skin
    rule's colour test, but its texture gives it away."""
    import cv2
    out = np.full(labels.shape, 255, np.uint8)
    k = np.ones((2 * SEED_ERODE + 1,) * 2, np.uint8)
    inner = {c: cv2.erode((labels == c).astype(np.uint8), k) > 0
             for c in (BACKGROUND, SKIN, HAIR)}
    out[inner[BACKGROUND]] = BACKGROUND
    fg = inner[SKIN] | inner[HAIR]
    if fg.sum() < 100:
        return out
    t = _texture_split(energy[fg])
    out[inner[SKIN] & (energy < t)] = SKIN
    out[fg & (energy >= t)] = HAIR
    return out


def _no_skin(feats: np.ndarray, seeds: np.ndarray) -> bool:
    """Whether what the rule's seeds call skin is lit hair: few of them (under
    SKIN_MIN_SHARE of the foreground's seeds), not clearly smoother than the hair seeds
    (median texture energy less than SKIN_SMOOTHER below theirs) and of the hair's own
    chroma (medians of a*, b* within SKIN_CHROMA): a highlight is the hair's colour,
    brighter. A head seen mostly from behind then learns no skin class (a built-in wavy
    groom: hair IoU 0.68 -> 0.95), nor does a fringe lit from above (bangs: 0.73 -> 0.92),
    while a blond groom's small face keeps its own (docs/DECISIONS.md, "Lit hair keyed as
    skin"). feats: [N, 5] features of the seeds [N]."""
    skin, hair = feats[seeds == SKIN], feats[seeds == HAIR]
    if not len(skin) or not len(hair):
        return False
    ms, mh = np.median(skin, axis=0), np.median(hair, axis=0)
    return len(skin) < SKIN_MIN_SHARE * (len(skin) + len(hair)) and \
        mh[3] - ms[3] < SKIN_SMOOTHER and float(np.hypot(*(ms[1:3] - mh[1:3]))) < SKIN_CHROMA


def fit_model(images: list[np.ndarray], cfg: SegmentConfig, seed: int = 0
              ) -> ColourModel | None:
    """The colour and texture model of these images: fitted to the rule's seeds, then
    refitted once to its own labels. None when the rule finds no class to seed."""
    feats, rule = [], []
    for im in images:
        rgb = _denoised(im, cfg.denoise)
        feats.append(features(rgb))
        rule.append(key_image(rgb, cfg))
    return _fit(feats, rule, cfg, seed)


def _fit(feats: list[np.ndarray], rule: list[np.ndarray], cfg: SegmentConfig, seed: int = 0
         ) -> ColourModel | None:
    """fit_model on images' features and rule labels already computed."""
    rng = np.random.default_rng(seed)
    labels = [_seeds(r, f[..., 3]) for f, r in zip(feats, rule)]
    model = None
    for _ in range(REFITS + 1):
        xs, ys = [], []
        per = max(1, MODEL_SAMPLES // len(feats))
        for f, lab in zip(feats, labels):
            ok = np.flatnonzero(lab.ravel() != 255)
            pick = rng.choice(ok, size=min(per, len(ok)), replace=False) if len(ok) else ok
            xs.append(f.reshape(-1, f.shape[-1])[pick])
            ys.append(lab.ravel()[pick])
        x, y = np.concatenate(xs), np.concatenate(ys)
        if _no_skin(x, y):
            y = np.where(y == SKIN, 255, y)
        fitted = ColourModel(x, y)
        if not fitted.classes:
            return model
        model = fitted
        labels = [_seeds(_classify(model, f, cfg.smooth), f[..., 3]) for f in feats]
    return model


def adaptive_key(image: np.ndarray, model: ColourModel | None, cfg: SegmentConfig
                 ) -> np.ndarray:
    """Labels [H, W] of one image by a fitted model (the rule where there is none)."""
    rgb = _denoised(image, cfg.denoise)
    if model is None:
        return key_image(rgb, cfg)
    return _model_labels(model, features(rgb), cfg)


def hair_reach(labels: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Labels [C, F, H, W] with hair (2) grown by radius[C] pixels over the other labels,
    for the hair-label tests of growth and roots: a strand is far under a pixel wide, and a
    tip or a root a millimetre or two off its line in a view is still on it (sparse hair:
    its pixels are all edges, with skin between)."""
    if not np.any(np.asarray(radius) > 0):
        return labels
    import cv2
    out = labels.copy()
    for j in range(labels.shape[0]):
        if radius[j] <= 0:
            continue
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * int(radius[j]) + 1,) * 2)
        for f in range(labels.shape[1]):
            grown = cv2.dilate((labels[j, f] == HAIR).astype(np.uint8), k).astype(bool)
            out[j, f][grown] = HAIR
    return out


def capture_segment_config(capture: Capture, config: Config | SegmentConfig | None) -> SegmentConfig:
    """The keying settings: the config's, with the capture's ``[chroma]`` table over them."""
    base = config.segment if isinstance(config, Config) else (config or SegmentConfig())
    fields = {f.name for f in dataclasses.fields(SegmentConfig)}
    unknown = set(capture.chroma) - fields
    if unknown:
        raise CaptureError(capture.path / "capture.toml",
                           f"[chroma] has unknown keys {', '.join(sorted(unknown))} "
                           f"(known: {', '.join(sorted(fields))})")
    return dataclasses.replace(base, **{k: type(getattr(base, k))(v)
                                        for k, v in capture.chroma.items()})


def segment(capture: Capture, config: Config | SegmentConfig | None = None,
            progress: bool = False) -> np.ndarray:
    """Labels uint8 [cameras, frames, H, W]: the capture's masks where given, else keying."""
    cfg = capture_segment_config(capture, config)
    H = max(c.height for c in capture.cameras)
    W = max(c.width for c in capture.cameras)
    if any((c.height, c.width) != (H, W) for c in capture.cameras):
        raise CaptureError(capture.path / "cameras.json",
                           "cameras of different image sizes need per-camera label arrays; "
                           "hairocl.segment stacks them and needs one size")
    if cfg.method not in ("adaptive", "hsv"):
        raise ValueError(f"segment.method = '{cfg.method}': expected 'adaptive' or 'hsv'")
    out = np.zeros((capture.n_cameras, capture.n_frames, H, W), np.uint8)
    C, F = capture.n_cameras, capture.n_frames
    bar = None
    if progress:
        from .progress import bar as progress_bar
        bar = progress_bar(total=C * F, desc="segment", unit="img")
    model, first = None, {}
    masks0 = [capture.mask(j, 0) for j in range(C)]
    if cfg.method == "adaptive":   # fitted once, on frame 0's keyed views, for every frame
        for j in range(C):         # their features and rule labels serve frame 0's keying too
            if masks0[j] is None:
                rgb = _denoised(capture.image(j, 0), cfg.denoise)
                first[j] = (features(rgb), key_image(rgb, cfg))
        if first:
            model = _fit([f for f, _ in first.values()], [r for _, r in first.values()], cfg)
    for k in range(F):
        for j in range(C):
            m = masks0[j] if k == 0 else capture.mask(j, k)
            if m is not None:
                out[j, k] = m
            elif cfg.method == "hsv":
                out[j, k] = key_image(capture.image(j, k), cfg)
            elif k == 0:
                f, rule = first.pop(j)
                out[j, k] = rule if model is None else _model_labels(model, f, cfg)
            else:
                out[j, k] = adaptive_key(capture.image(j, k), model, cfg)
        if bar:
            bar.update(C)
    if bar:
        bar.close()
    return out

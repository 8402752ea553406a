"""End to end on the small preset: accuracy with the default parameters, the result
contract, the noise measure, a static capture, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

import hairocl
from hairocl.strands import (STOP_REASONS, end_counts, finish, hair_reach, label_stubs,
                             lift_along, lift_ramps, noise_measure, noise_threshold, not_hair,
                             reach_pixels, run_noise, trim_tips)
from hairocl.config import NoiseConfig
from devices import DEVICE

FAST = ["roots.count=600", "growth.max_length=0.06"]


@pytest.fixture(scope="module")
def result(small_capture_dir):
    cap = hairocl.load_capture(small_capture_dir)
    cfg = hairocl.Config().with_overrides(FAST)
    return cap, hairocl.reconstruct(cap, cfg, DEVICE, progress=False)


def test_strands_keep_the_contract(result, tmp_path):
    cap, s = result
    H, F, P, _ = s.positions.shape
    assert H == len(s.point_count) == len(s.noise) == len(s.root_index) > 20
    assert F == cap.n_frames and s.positions.dtype == np.float32
    for h in range(H):
        c = s.point_count[h]
        assert np.all(np.isfinite(s.positions[h, :, :c])) and np.all(np.isnan(s.positions[h, :, c:]))
    seg = np.linalg.norm(np.diff(s.positions, axis=2), axis=-1)
    Ls = hairocl.Config().growth.segment_length
    assert np.allclose(seg[np.isfinite(seg)], Ls, rtol=1e-3)
    assert np.all((s.point_count - 1) * Ls <= 0.06 + 1e-9)
    out = s.save(tmp_path / "out")
    with np.load(out / "strands.npz") as z:
        assert set(z.files) >= {"positions", "point_count", "noise", "root_index"}
        assert np.array_equal(z["positions"], s.positions, equal_nan=True)
    rep = json.loads((out / "report.json").read_text())
    assert set(rep["seconds"]) == {"segment", "orientation", "volume", "roots", "growth", "noise"}
    assert rep["hairs_kept"] == H and "config" in rep and rep["device"]
    assert 0 <= rep["hairs_off_hair"] <= rep["hairs_grown"] - H       # dropped, not kept
    assert 0 <= rep["hairs_off_hair"] + rep["hairs_unobserved_stub"] <= rep["hairs_grown"] - H


@pytest.mark.slow
def test_default_reconstruction_is_accurate(small_capture_dir):
    """Issue 5's floor on the small preset (3,000 strands, 5 views, 240x180, 4 frames), with
    every parameter at its default: the issue asked for precision at (3 mm, 30 deg) >= 0.6
    and a median length within 30% of the truth's, and to raise them when we could.
    Measured at the defaults of the first stop of 2026-12-17 (Eq. 2's tangent prior 0.1):
    P 0.697, R 0.847, F1 0.765, length 1.15, jitter 0.45 mm against 0.69 true; precision,
    recall and F1 are held 0.035-0.05 under that. The prior trades precision for recall
    here (before it: P 0.770, R 0.772, F1 0.771), so the precision floor moved down from
    0.73 and the recall floor up from 0.71 (F1's from 0.72): the defaults before it fail the
    recall floor, and the quick set's grooms gained 0.02-0.07 (docs/DECISIONS.md, "A prior
    on Eq. 2"). The Gabor bank (second stop of 2026-12-17) measured P 0.693, R 0.851,
    F1 0.764, length 1.14, jitter 0.48 mm: the floors stay. Roots lower behind the face
    and 20° off it (third stop of 2026-12-17) measured P 0.676, R 0.846, F1 0.752,
    length 1.05, jitter 0.45 mm: this generator grows no hair past 95° from up, so the
    roots added behind cost it precision; the floors stay (docs/DECISIONS.md). Stubs the
    hair-label test ended dropped and its vote at 0.4 (fourth and fifth stops of 2026-12-17):
    P 0.676, R 0.847, F1 0.752, length 1.06; the unobserved stop at 0.9 (same stop):
    P 0.672, R 0.848, F1 0.750, length 1.08: the floors stay. 20,000 root directions
    (fourth stop of 2026-12-20; 10,000 measured P 0.672, R 0.856, F1 0.753 just before):
    P 0.667, R 0.882, F1 0.759, length 1.09, jitter 0.46 mm: the floors stay. The
    hair-label window of 1.6 mm (third stop of 2026-12-21): P 0.664, R 0.885, F1 0.759,
    length 1.11, jitter 0.47 mm; at 4 mm P fell to 0.65997 and this test failed, so that
    window was not adopted (docs/DECISIONS.md, "The hair-label window"). The 200 mm
    unobserved window inside the hull (first stop of 2026-12-22): P 0.657, R 0.898, F1
    0.759 (0.7588 -> 0.7587), length 1.11, jitter 0.47 mm; it trades precision for recall
    here as the tangent prior did, with F1 unchanged, and took ratboy from 0.02-0.03 to
    0.18-0.20 and the ponytail up 0.03-0.04. So, as then, the precision floor moved down
    (0.66 -> 0.65) and the recall floor up (0.80 -> 0.85); F1's stays (docs/DECISIONS.md,
    "A deep layer hides hair for longer"). Noise removal off by default (first stop of
    2026-12-24; it removed 395 hairs here): P 0.649, R 0.908, F1 0.757 (0.7587 before),
    length 1.12, jitter 0.51 mm. It gained 0.06 F1 on average over 13 captures of
    third-party and built-in grooms filmed for 4 frames (fibermesh +0.24, the ponytail
    +0.21), so once more the precision floor moves down (0.65 -> 0.64) and the recall floor
    up (0.85 -> 0.88); F1's stays (docs/DECISIONS.md, "Noise removal off by default").
    Every view counting for a seed (growth.seed_pixel = 0, fifth session of 2026-12-25;
    19 seeded hairs, none before): P 0.647, R 0.909, F1 0.756, length 1.12, jitter
    0.51 mm: the floors stay (docs/DECISIONS.md, "Seeds from coarse views")."""
    cap = hairocl.load_capture(small_capture_dir)
    s = hairocl.reconstruct(cap, device=DEVICE, progress=False)
    m = hairocl.evaluate(s, cap)
    assert m["precision@3mm,30deg"] >= 0.64, m
    assert 0.7 <= m["length_ratio"] <= 1.3, m
    assert m["recall@3mm,30deg"] >= 0.88, m
    assert m["f1@3mm,30deg"] >= 0.73, m
    assert m["jitter_mm"] <= 3 * m["jitter_truth_mm"], m


def test_batches_do_not_change_the_result(result):
    """growth.batch_size splits each segment's launches; every hair is its own problem, so
    any batch size gives the same strands, bit for bit."""
    cap, s = result
    cfg = hairocl.Config().with_overrides(FAST + ["growth.batch_size=37"])
    b = hairocl.reconstruct(cap, cfg, DEVICE, progress=False)
    assert len(s) > 100 and np.array_equal(b.root_index, s.root_index)
    assert np.array_equal(b.positions, s.positions, equal_nan=True)


def test_roots_stay_on_the_scalp_in_every_frame(result):
    """Every hair grown from a root has its first point on the capture's scalp mesh, in
    every frame (the same point: roots are fixed to the scalp), not merely equal across
    frames. A hair grown from a seed (root_index past the roots: hairocl.seeds; this run
    has some since growth.seed_pixel = 0) starts at its end nearer the scalp, which need
    not be on it."""
    cap, s = result
    rooted = s.root_index < s.report["roots"]
    assert rooted.sum() > 100
    roots = s.positions[rooted, :, 0].reshape(-1, 3).astype(np.float64)
    assert np.all(np.isfinite(roots))
    _, dist, _ = cap.scalp.nearest.on_surface(roots)
    assert dist.max() < 1e-5, dist.max()                   # on the mesh (float32 positions)
    assert np.allclose(s.positions[rooted, :, 0], s.positions[rooted, :1, 0])
    # and the test can fail: a hair's first point lifted 1 mm off the scalp is noticed
    lifted = roots + 1e-3 * cap.scalp.face_normals[cap.scalp.nearest.on_surface(roots)[2]]
    assert cap.scalp.nearest.on_surface(lifted)[1].min() > 5e-4


def test_noise_measure_matches_eq10():
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(5, 6, 7, 3))
    pos[2, :, 4:] = np.nan
    Ls = 0.8e-3
    got = noise_measure(pos, np.array([7, 7, 4, 7, 7]), Ls)
    for h in range(5):
        e = 0.0
        for l in range(7):
            for k in range(4):
                v = pos[h, k, l] - 2 * pos[h, k + 1, l] + pos[h, k + 2, l]
                if np.all(np.isfinite(v)):
                    e += np.linalg.norm(v) / (Ls * (l + 1))
        assert got[h] == pytest.approx(e)
    # float32 results are measured in float64 a slice of hairs at a time: bit for bit the
    # measure of the whole array in one piece
    p32 = rng.normal(size=(300, 4, 9, 3)).astype(np.float32)
    p32[::5, :, 6:] = np.nan
    whole = noise_measure(p32, None, Ls, chunk=len(p32))
    assert whole.dtype == np.float64 and np.isfinite(whole).all()
    assert np.array_equal(noise_measure(p32, None, Ls, chunk=7), whole)
    assert np.array_equal(noise_measure(p32.astype(np.float64), None, Ls), whole)
    # a hair ends at its point count, whatever the array holds past it (not NaN here)
    junk = pos.copy()
    junk[2, :, 4:] = rng.normal(size=(6, 3, 3))
    counted = noise_measure(junk, np.array([7, 7, 4, 7, 7]), Ls)
    assert np.array_equal(counted, got)
    assert noise_measure(junk, None, Ls)[2] > got[2]
    # the result's copy: float32, NaN past each hair's count in every frame, the rest as given
    from hairocl.strands import past_count_nan
    c = rng.integers(0, 10, len(p32))
    out = past_count_nan(p32.astype(np.float64), c)
    for h in (0, 1, 5, 77):
        assert np.isnan(out[h, :, c[h]:]).all()
        assert np.array_equal(out[h, :, :c[h]], p32[h, :, :c[h]], equal_nan=True)
    assert out.dtype == np.float32 and np.isnan(out).sum() >= 3 * 4 * (9 - c).clip(0).sum()
    noise = np.array([1.0, 2, 3, 4, 100])
    assert noise_threshold(noise, NoiseConfig()) == pytest.approx(3 + 3 * 1)
    assert noise_threshold(noise, NoiseConfig(threshold=7.0)) == 7.0


def test_noise_removal_is_off_unless_asked():
    """At the defaults every hair of two or more points is kept and report.json names no
    threshold (null) but the paper's rule's value; noise.remove = true applies median +
    3 MAD, and a threshold given outright applies itself."""
    rng = np.random.default_rng(3)
    H, F, P, Ls = 40, 5, 20, 0.8e-3                          # hairs of 15.2 mm
    line = (Ls * np.arange(P))[None, None, :, None] * np.array([0, 0, 1.0])
    pos = np.broadcast_to(line, (H, F, P, 3)).copy()
    shake = np.zeros(H)
    shake[[3, 17, 29]] = [5e-3, 8e-3, 1.2e-2]                 # three hairs vibrate
    pos += shake[:, None, None, None] * rng.normal(size=(H, F, P, 3))
    pos += 2e-5 * rng.normal(size=(H, F, P, 3))               # the rest barely move
    count = np.full(H, P)
    count[5] = 1                                              # a single point: never kept
    e = noise_measure(pos, count, Ls)
    med = np.median(e[count >= 2])
    c = hairocl.Config()
    s = finish(pos, count, c)
    assert len(s) == H - 1 and s.report["hairs_removed_noise"] == 0
    assert s.report["noise_threshold"] is None
    assert s.report["noise_threshold_auto"] == pytest.approx(
        noise_threshold(e[count >= 2], c.noise, (count[count >= 2] - 1) * Ls))
    assert np.array_equal(s.noise, e[count >= 2].astype(np.float32))
    on = hairocl.Config().with_overrides(["noise.remove=true"])
    s = finish(pos, count, on)
    assert sorted(set(range(H)) - set(s.root_index.tolist())) == [3, 5, 17, 29]
    assert s.report["hairs_removed_noise"] == 3
    assert s.report["noise_threshold"] == s.report["noise_threshold_auto"] > med
    given = hairocl.Config().with_overrides([f"noise.threshold={float(e[17]) * 1.01!r}"])
    s = finish(pos, count, given)                             # 29 only: 17 is under it
    assert sorted(set(range(H)) - set(s.root_index.tolist())) == [5, 29]
    assert s.report["noise_threshold"] == pytest.approx(e[17] * 1.01)
    assert s.report["noise_threshold_auto"] == pytest.approx(      # the rule's, not the given
        noise_threshold(e[count >= 2], c.noise, (count[count >= 2] - 1) * Ls))


class _PixelCamera:
    """Projects a point to pixel (x, y) of its first two coordinates (the vote's geometry
    does not matter here, only which label each camera reads)."""

    def project(self, p: np.ndarray) -> np.ndarray:
        return np.asarray(p)[:, :2]


class _VoteVolume:
    """The two things not_hair reads of a Volume: the cameras and their visibility bits."""

    def __init__(self, vis: np.ndarray):
        self.vis, self.cameras = vis, [_PixelCamera() for _ in range(vis.shape[1])]

    def visible(self, points: np.ndarray, frame: int) -> np.ndarray:
        return self.vis


def test_hair_label_vote_counts_only_the_cameras_that_see_the_tip():
    """growth.hair_stop: a tip is off hair when fewer than min_share of the cameras that see
    it label it hair; a camera that does not see it has no vote, an unseen tip is never off
    hair, and a tip that projects outside a camera's image reads not-hair there."""
    rng = np.random.default_rng(7)
    n, C, W = 400, 5, 8
    vis = rng.random((n, C)) < 0.6
    labels = rng.integers(0, 3, size=(C, 1, 1, W)).astype(np.uint8)     # 0 bg, 1 skin, 2 hair
    x = rng.integers(-2, W + 2, size=n)                                   # some off the image
    pts = np.stack([x, np.zeros(n), np.zeros(n)], -1).astype(float)[:, None]   # [n, F=1, 3]
    inside = (x >= 0) & (x < W)
    hair = np.array([[inside[i] and labels[j, 0, 0, x[i]] == 2 for j in range(C)] for i in range(n)])
    seen = vis.sum(1)
    for share in (0.3, 0.4, 0.5, 0.6):
        got = not_hair(_VoteVolume(vis), labels, pts, share)[:, 0]
        want = (seen > 0) & ((hair & vis).sum(1) / np.maximum(seen, 1) < share)
        assert np.array_equal(got, want), share
    assert not not_hair(_VoteVolume(np.zeros((n, C), bool)), labels, pts, 1.0).any()
    # two of five seeing cameras say hair: off hair under a majority vote, kept at 0.4
    one = np.array([[[1.0, 0, 0]]])
    five = _VoteVolume(np.ones((1, C), bool))
    two = np.zeros((C, 1, 1, W), np.uint8)
    two[:2, 0, 0, 1] = 2
    assert not_hair(five, two, one, 0.5)[0, 0] and not not_hair(five, two, one, 0.4)[0, 0]


def test_lift_follows_the_hull_depth_over_each_root():
    """growth.lift_depth: b2 where the hull over the root is at least lift_depth deep, b2 in
    proportion to the depth under it, never under a quarter of it; off (None) at 0."""
    from hairocl.config import GrowthConfig
    depth = np.array([30e-3, 12e-3, 6e-3, 3e-3, 1e-3, -1e-3])
    assert lift_ramps(depth, GrowthConfig(lift_depth=0.0)) is None
    got = lift_ramps(depth, GrowthConfig(lift_depth=12e-3, b2=1.5e-3))
    assert np.allclose(got, [1.5e-3, 1.5e-3, 0.75e-3, 0.375e-3, 0.375e-3, 0.375e-3])
    got = lift_ramps(depth, GrowthConfig(lift_depth=12e-3, b1=0.5e-3, b2=1.5e-3))
    assert np.allclose(got[:3], [1.5e-3, 1.5e-3, 1.0e-3]) and (got > 0.5e-3).all()


def test_lift_rises_along_the_hair():
    """growth.lift_run: b2 (each hair's, or growth.b2) scaled by s / lift_run above b1 up to
    s = lift_run, then the hair's own; off (the ramps untouched) at 0."""
    from hairocl.config import GrowthConfig
    own = np.array([1.5e-3, 0.5e-3], np.float32)
    assert lift_along(own, 2, 1e-3, GrowthConfig(lift_run=0.0)) is own
    assert lift_along(None, 2, 1e-3, GrowthConfig(lift_run=0.0)) is None
    cfg = GrowthConfig(lift_run=8e-3, b2=1.5e-3)
    assert np.allclose(lift_along(own, 2, 2e-3, cfg), own / 4)
    assert np.allclose(lift_along(None, 2, 4e-3, cfg), [0.75e-3, 0.75e-3])
    assert lift_along(own, 2, 8e-3, cfg) is own and lift_along(None, 2, 9e-3, cfg) is None
    cfg = GrowthConfig(lift_run=8e-3, b1=0.5e-3, b2=1.5e-3)
    got = lift_along(np.array([1.5e-3, 1.0e-3], np.float32), 2, 2e-3, cfg)
    assert np.allclose(got, [0.75e-3, 0.625e-3]) and (got > cfg.b1).all()


class _DepthOnlyVolume:
    """What grow() asks of a volume when the machinery is given and no labels are: the
    frame count, and the hull's depth over the roots."""

    def __init__(self, frames: int):
        self.occupancy = np.zeros((frames, 1, 1, 1), bool)

    def ld(self, points, frame):
        return np.full(len(points), 20e-3)


def test_unobserved_stop_looks_further_inside_the_layer_and_cuts_the_unseen_tail(monkeypatch):
    """growth.unobserved_deep_length / _depth / _cut, with the segment step scripted: three
    hairs observed for 20 segments, then lost. Near the hull's surface (2 mm) the 10 mm
    window ends the hair after 11 unobserved segments; 10 mm inside, the 30 mm window waits
    35; a deep hair seen again after 24 runs on to max_length. The cut takes each ended hair
    back to its last observed point; with the three off, every hair ends as before."""
    import hairocl.strands as S
    from hairocl.roots import Roots
    F, seen_again = 2, 45
    depth = np.array([2e-3, 10e-3, 10e-3])

    def scripted(obs, step, P, pd, l, ls, trust=None, lift=None):
        hair = np.rint(P[:, 0, 1] * 1e3).astype(int)     # each root's y is its index (mm)
        n = len(P)
        d = np.zeros((n, F, 3), np.float32)
        d[..., 0] = 1.0
        observed = (l <= 20) | ((hair == 2) & (l >= seen_again))
        return d, np.repeat(depth[hair][:, None], F, 1).astype(np.float32), \
            np.repeat(observed[:, None], F, 1)

    monkeypatch.setattr(S, "_segment", scripted)
    pos = np.array([[0.0, i * 1e-3, 0.0] for i in range(3)])
    z = np.tile([0.0, 0.0, 1.0], (3, 1))
    roots = Roots(pos, np.tile([1.0, 0.0, 0.0], (3, 1)), z, z, np.zeros(3, np.int32),
                  np.ones(3, bool))
    theta = np.zeros((F, 1, 1, 1), np.float32)
    base = ["growth.batch_size=64", "growth.max_length=0.0565"]      # 70 segments of 0.8 mm

    def run(*sets):
        cfg = hairocl.Config().with_overrides(base + list(sets))
        _, count, stop = S.grow(_DepthOnlyVolume(F), roots, theta, theta, cfg,
                                progress=False, machinery=(None, None))
        return count.tolist(), [STOP_REASONS[c] for c in stop]

    unobserved, done = "unobserved", "max_length"
    assert run("growth.unobserved_deep_length=0", "growth.unobserved_cut=0") == \
        ([31, 31, 31], [unobserved] * 3)
    assert run("growth.unobserved_deep_length=0.03", "growth.unobserved_deep_depth=0.005",
               "growth.unobserved_cut=0") == ([31, 55, 71], [unobserved, unobserved, done])
    assert run("growth.unobserved_deep_length=0.03", "growth.unobserved_deep_depth=0.005",
               "growth.unobserved_cut=0.5") == ([21, 21, 71], [unobserved, unobserved, done])


def test_hair_label_window_lets_a_tip_find_hair_again_and_cuts_back_a_hair_that_does_not(
        monkeypatch):
    """growth.hair_stop_window, with the segment step and the vote scripted: hair 0's tips
    fail the vote from segment 20 on, hair 1's only at segments 20-23, hair 2's never. At 0
    the first failed test (segment 20) ends hairs 0 and 1; at 4 mm (5 segments) hair 1 finds
    hair again and grows on, and hair 0 ends at the test 5 segments into its failing run,
    cut back to where the run began; at 1.6 mm the window is too short for hair 1."""
    import hairocl.strands as S
    from hairocl.roots import Roots
    F, ls = 2, 0.8e-3

    def scripted(obs, step, P, pd, l, ls_, trust=None, lift=None):
        d = np.zeros((len(P), F, 3), np.float32)
        d[..., 0] = 1.0
        return d, np.full((len(P), F), 20e-3, np.float32), np.ones((len(P), F), bool)

    def vote(volume, labels, points, share):
        hair = np.rint(points[:, 0, 1] * 1e3).astype(int)
        l = np.rint(points[:, 0, 0] / ls).astype(int)
        failed = ((hair == 0) & (l >= 20)) | ((hair == 1) & (l >= 20) & (l <= 23))
        return np.repeat(failed[:, None], F, 1)

    monkeypatch.setattr(S, "_segment", scripted)
    monkeypatch.setattr(S, "not_hair", vote)
    monkeypatch.setattr(S, "reach_pixels", lambda volume, reach: np.zeros(1, np.int64))
    pos = np.array([[0.0, i * 1e-3, 0.0] for i in range(3)])
    z = np.tile([0.0, 0.0, 1.0], (3, 1))
    roots = Roots(pos, np.tile([1.0, 0.0, 0.0], (3, 1)), z, z, np.zeros(3, np.int32),
                  np.ones(3, bool))
    theta = np.zeros((F, 1, 1, 1), np.float32)
    labels = np.zeros((1, F, 1, 1), np.uint8)
    base = ["growth.batch_size=64", "growth.max_length=0.0565", "growth.unobserved_stop=1.01"]

    def run(*sets):
        cfg = hairocl.Config().with_overrides(base + list(sets))
        _, count, stop = S.grow(_DepthOnlyVolume(F), roots, theta, theta, cfg,
                                progress=False, machinery=(None, None), labels=labels)
        return count.tolist(), [STOP_REASONS[c] for c in stop]

    label, done = "hair_label", "max_length"
    assert run("growth.hair_stop_window=0") == ([20, 20, 71], [label, label, done])
    assert run("growth.hair_stop_window=0.004") == ([20, 71, 71], [label, done, done])
    assert run("growth.hair_stop_window=0.0016") == ([20, 20, 71], [label, label, done])


def test_unobserved_share_is_the_mean_of_each_hairs_last_k_segments():
    """unobserved_share against a direct loop over a ring of random shares."""
    from hairocl.strands import unobserved_share
    rng = np.random.default_rng(11)
    ring = 9
    missing = rng.random((40, ring)).astype(np.float32)
    for l in (8, 9, 23):
        k = rng.integers(1, ring + 1, 40)
        want = [np.mean([missing[i, (l - j) % ring] for j in range(k[i])]) for i in range(40)]
        assert np.allclose(unobserved_share(missing, l, k), want, rtol=0, atol=1e-6)
    assert np.allclose(unobserved_share(missing, 5, np.full(40, ring)), missing.mean(axis=1))
    # shares of frames (j/F, float32) sum exactly in float64 in any order: hairs that look
    # back over the whole ring and those that look back less give the cumulative sum's value
    shares = (rng.integers(0, 4, (40, ring)) / 3).astype(np.float32)
    k = rng.integers(1, ring + 1, 40)
    k[:5] = ring
    newest = shares[:, (23 - np.arange(ring)) % ring]
    want = np.cumsum(newest, axis=1, dtype=np.float64)[np.arange(40), k - 1] / k
    assert np.array_equal(unobserved_share(shares, 23, k), want)


def test_hair_reach_grows_hair_labels_by_each_views_radius():
    """growth.hair_stop_reach: hair (2) grows over the other labels by each view's radius in
    pixels, as a Euclidean disc to within the half pixel a digital disc takes; nothing else
    changes; radius 0 leaves that view as it was, and a thin strand's neighbours then vote
    hair."""
    rng = np.random.default_rng(11)
    C, F, H, W = 3, 2, 40, 50
    labels = rng.choice(np.array([0, 1, 2], np.uint8), size=(C, F, H, W), p=[0.6, 0.38, 0.02])
    radius = np.array([0, 1, 3])
    out = hair_reach(labels, radius)
    assert out.shape == labels.shape and out.dtype == labels.dtype
    assert np.array_equal(out[0], labels[0])
    yy, xx = np.mgrid[:H, :W]
    for j in (1, 2):
        r = radius[j]
        for f in range(F):
            hy, hx = np.nonzero(labels[j, f] == 2)
            d = np.sqrt((yy[..., None] - hy) ** 2 + (xx[..., None] - hx) ** 2).min(-1)
            grown = out[j, f] == 2
            assert grown[d <= r - 0.5].all() and not grown[d > r + 0.5].any(), (j, f)
            keep = ~grown
            assert np.array_equal(out[j, f][keep], labels[j, f][keep])
    assert hair_reach(labels, np.zeros(C, int)) is labels
    # a strand one pixel wide: a tip one pixel beside it is off hair, unless the reach holds it
    strand = np.ones((C, 1, 1, 8), np.uint8)
    strand[:, 0, 0, 3] = 2
    beside = np.array([[[4.0, 0, 0]]])
    seen = _VoteVolume(np.ones((1, C), bool))
    assert not_hair(seen, strand, beside, 0.4)[0, 0]
    assert not not_hair(seen, hair_reach(strand, np.ones(C, int)), beside, 0.4)[0, 0]


def test_reach_in_pixels_counts_the_whole_pixels_within_reach_at_the_hull_centre():
    """growth.hair_stop_reach in each view's pixels: the reach over the size of a pixel at
    the hull's centre (focal length over depth), rounded down; coarser pixels give 0."""
    from types import SimpleNamespace
    from hairocl.synth import EllipsoidHead, SynthSpec, build_rig
    from hairocl.volume import Grid
    cams = build_rig(SynthSpec(cameras=4, width=320, height=240, rig="ring"), EllipsoidHead())
    grid = Grid(EllipsoidHead().centre - 0.1, 0.005, (40, 40, 40))
    vol = SimpleNamespace(grid=grid, cameras=cams)
    centre = grid.origin + 0.5 * np.array(grid.shape) * grid.voxel_size
    per_m = np.array([c.K[0, 0] / c.project(centre[None], return_depth=True)[1][0] for c in cams])
    for reach in (0.0, 0.5e-3, 2e-3, 5e-3):
        got = reach_pixels(vol, reach)
        assert np.array_equal(got, np.floor(reach * per_m + 1e-9).astype(int)), reach
    small = reach_pixels(vol, 0.9 / per_m.max())
    assert (small == 0).all()


def test_tip_trim_takes_the_tips_off_hairs_a_stop_rule_ended():
    """noise.tip_trim: every reason but max_length loses round(trim / Ls) points, a hair
    never falls under one point, 0 keeps every point; finish() keeps the trimmed counts."""
    rng = np.random.default_rng(1)
    n = len(STOP_REASONS) * 3
    stop = np.tile(np.arange(len(STOP_REASONS)), 3).astype(np.int8)
    count = rng.integers(2, 40, n).astype(np.int32)
    Ls = 0.8e-3
    cfg = NoiseConfig(tip_trim=7.9e-3)                  # rounds to 10 segments
    got = trim_tips(count, stop, cfg, Ls)
    ended = stop != STOP_REASONS.index("max_length")
    assert np.array_equal(got[~ended], count[~ended])
    assert np.array_equal(got[ended], np.maximum(1, count[ended] - 10))
    assert np.array_equal(trim_tips(count, stop, NoiseConfig(), Ls), count)
    c = hairocl.Config()
    c.noise.tip_trim = 7.9e-3
    pos = np.cumsum(rng.normal(size=(n, 2, 40, 3)) * 1e-4, axis=2).astype(np.float32)
    s = finish(pos, trim_tips(count, stop, c.noise, Ls), c)
    kept = got >= 2
    assert np.array_equal(s.root_index, np.nonzero(kept)[0])
    assert np.array_equal(s.point_count, got[kept])
    # the result's contract: a hair's points past its count are NaN, its own points are not
    for h, c in enumerate(s.point_count):
        assert np.isnan(s.positions[h, :, c:]).all() and np.isfinite(s.positions[h, :, :c]).all()


def test_label_stubs_are_the_short_hairs_the_hair_label_test_ended():
    """noise.label_stub: a hair the hair-label test ended shorter than the limit is marked,
    one that long or longer is not, nor a short hair any other rule ended; 0 marks none."""
    Ls = 0.8e-3
    stop = np.repeat(np.arange(len(STOP_REASONS)), 4).astype(np.int8)
    count = np.tile(np.array([2, 12, 14, 40], np.int32), len(STOP_REASONS))  # 0.8 .. 31 mm
    got = label_stubs(count, stop, NoiseConfig(label_stub=10e-3), Ls)
    want = (stop == STOP_REASONS.index("hair_label")) & ((count - 1) * Ls < 10e-3)
    assert np.array_equal(got, want) and got.sum() == 2      # 0.8 and 8.8 mm; 10.4 mm stays
    assert not label_stubs(count, stop, NoiseConfig(label_stub=0.0), Ls).any()
    # what reconstruct and export --max-noise both apply: the stubs cut to one point
    ended, drop, unseen = end_counts(count, stop, NoiseConfig(label_stub=10e-3,
                                                              unobserved_stub=0.0), Ls)
    assert np.array_equal(drop, want) and np.array_equal(ended, np.where(want, 1, count))
    assert not unseen.any()
    # a result written before the parameter existed kept its stubs
    assert run_noise({}).label_stub == 0.0 and run_noise({"label_stub": 0.01}).label_stub == 0.01


def test_unobserved_stubs_are_the_short_hairs_the_unobserved_stop_ended():
    """noise.unobserved_stub marks the hairs the unobserved stop ended short (the cut took
    them back to a stub), and end_counts drops them beside the hair-label stubs; 0 marks
    none, and a result from before the parameter keeps them."""
    from hairocl.strands import unobserved_stubs
    Ls = 0.8e-3
    stop = np.repeat(np.arange(len(STOP_REASONS)), 4).astype(np.int8)
    count = np.tile(np.array([2, 12, 14, 40], np.int32), len(STOP_REASONS))
    cfg = NoiseConfig(label_stub=10e-3, unobserved_stub=10e-3)
    want = (stop == STOP_REASONS.index("unobserved")) & ((count - 1) * Ls < 10e-3)
    assert np.array_equal(unobserved_stubs(count, stop, cfg, Ls), want) and want.sum() == 2
    assert not unobserved_stubs(count, stop, NoiseConfig(unobserved_stub=0.0), Ls).any()
    ended, off_hair, unseen = end_counts(count, stop, cfg, Ls)
    assert np.array_equal(unseen, want) and not (off_hair & unseen).any()
    assert np.array_equal(ended, np.where(want | off_hair, 1, count))
    assert run_noise({}).unobserved_stub == 0.0
    assert run_noise({"unobserved_stub": 0.01}).unobserved_stub == 0.01


def test_static_capture(tmp_path):
    """Nf = 1: a static capture reconstructs (no temporal terms, no noise measure)."""
    path = hairocl.synth.make_capture(tmp_path / "static", "small", progress=False, frames=1,
                                      hairs=150)
    cap = hairocl.load_capture(path)
    s = hairocl.reconstruct(cap, hairocl.Config().with_overrides(
        ["roots.count=300", "growth.max_length=0.03"]), DEVICE, progress=False)
    assert s.positions.shape[1] == 1 and len(s) > 5
    assert np.all(s.noise == 0)


def test_cli_reconstruct_and_evaluate(small_capture_dir, tmp_path):
    from click.testing import CliRunner
    from hairocl.cli import main
    out = tmp_path / "out"
    args = ["reconstruct", str(small_capture_dir), str(out), "--device", DEVICE]
    for o in FAST + ["growth.seed_spacing=0"]:        # seeds: test_seeds.py
        args += ["--set", o.replace("roots.count=600", "roots.count=300")]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    assert (out / "strands.npz").is_file() and (out / "config.toml").is_file()
    r = CliRunner().invoke(main, ["evaluate", str(out), str(small_capture_dir),
                                  "--json", str(tmp_path / "m.json")])
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "m.json").read_text())
    for key in ("precision@3mm,30deg", "recall@3mm,30deg", "f1@3mm,30deg", "angle_error_deg",
                "length_ratio", "drift_mm", "jitter_mm"):
        assert np.isfinite(m[key])
    assert 0 <= m["precision@3mm,30deg"] <= 1
    r = CliRunner().invoke(main, ["evaluate", str(tmp_path / "nothing"), str(small_capture_dir)])
    assert r.exit_code != 0 and "strands.npz: file is missing" in r.output


def test_trust_root_depth_picks_the_hairs_that_keep_their_course(small_capture_dir):
    """growth.trust_root_depth: a hair whose root lies no deeper in the hull than it grows
    as without growth.trust_decay, bit for bit; the deeper ones keep their course."""
    from hairocl.pipeline import Pipeline
    from hairocl.strands import grow
    cap = hairocl.load_capture(small_capture_dir)
    plain_cfg = hairocl.Config().with_overrides(FAST)
    p = Pipeline(cap, plain_cfg, DEVICE).prepare()
    depth = p.volume.ld(p.roots.positions, 0)
    cut = float(np.median(depth))
    cfg = hairocl.Config().with_overrides(FAST + [
        "growth.trust_decay=0.01", "growth.trust_depth=0.0", f"growth.trust_root_depth={cut}"])
    runs = [grow(p.volume, p.roots, p.theta, p.confidence, c, DEVICE, progress=False,
                 labels=p.labels) for c in (plain_cfg, cfg)]
    (pos0, n0, _), (pos1, n1, _) = runs
    same = np.array([n0[h] == n1[h] and np.array_equal(pos0[h, :, :n0[h]], pos1[h, :, :n1[h]])
                     for h in range(len(n0))])
    shallow = depth <= cut
    assert shallow.sum() > 100 and (~shallow).sum() > 100
    assert same[shallow].all()
    assert (~same[~shallow]).mean() > 0.5, (~same[~shallow]).mean()

"""Seeds on seen hair (hairocl.seeds, growth.seed_*): the halves joined root end first, the
line test against the views' maps, and a reconstruction that keeps the roots' hairs as
they were and adds seeded hairs only where no root's hair reached."""

from __future__ import annotations

import numpy as np
import pytest

import hairocl
from hairocl.cameras import look_at
from hairocl.seeds import (cell_share, covered, explained_hair, explained_share, front_directions,
                           join_halves, line_disagreement, one_per_cell, sorted_quantile, views)
from hairocl.volume import pixel_metres
from devices import DEVICE


class _Scalp:
    """A stand-in volume whose scalp is the plane z = 0 (lh = z) and that every camera sees."""

    def __init__(self, cameras=()):
        self.cameras = list(cameras)

    def lh(self, points):
        return np.asarray(points)[..., 2]

    def visible(self, points, frame):
        return np.ones((len(points), len(self.cameras)), bool)


def test_halves_are_joined_from_the_end_nearer_the_scalp_with_the_tips_stop_code():
    F, P = 2, 6
    pos = np.full((4, F, P, 3), np.nan, np.float32)
    z = np.arange(P, dtype=np.float32)
    # seed 0: its forward half climbs away from the scalp (3 points), its back half goes down (4)
    pos[0, :, :3] = np.stack([0 * z[:3], 0 * z[:3], 5 + z[:3]], -1)
    pos[2, :, :4] = np.stack([0 * z[:4], 0 * z[:4], 5 - z[:4]], -1)
    # seed 1: its forward half goes down (5 points), its back half climbs (2)
    pos[1, :, :5] = np.stack([0 * z[:5] + 1, 0 * z[:5], 9 - z[:5]], -1)
    pos[3, :, :2] = np.stack([0 * z[:2] + 1, 0 * z[:2], 9 + z[:2]], -1)
    count = np.array([3, 5, 4, 2], np.int32)
    stop = np.array([1, 2, 3, 4], np.int8)
    out, n, code = join_halves(pos, count, stop, _Scalp())
    assert n.tolist() == [6, 6]
    assert np.array_equal(out[0, 0, :6, 2], [2, 3, 4, 5, 6, 7])      # from z = 2 up to 7
    assert np.array_equal(out[1, 0, :6, 2], [5, 6, 7, 8, 9, 10])
    assert code.tolist() == [1, 4]             # the half that ends at the tip
    assert np.isfinite(out[:, :, :6]).all()


def test_line_disagreement_is_near_zero_for_the_line_the_views_saw(small_capture_dir):
    """Maps painted with the projection of one 3D line at a point: that line agrees with
    every view, lines turned from it do not; the measure is the largest angle over the views
    (growth.seed_quantile's 1), a quantile of them, or the k-th smallest (growth.seed_agree)."""
    cap = hairocl.load_capture(small_capture_dir)
    cams = cap.cameras
    H, W = cams[0].height, cams[0].width
    rng = np.random.default_rng(7)
    centre = np.asarray(cap.scalp.vertices, float).mean(axis=0)
    p = centre + rng.normal(0, 0.01, size=(1, 3))
    line = rng.normal(size=3)
    line /= np.linalg.norm(line)
    theta = np.zeros((1, len(cams), H, W), np.float32)
    for j, cam in enumerate(cams):
        a, b = cam.project(p)[0], cam.project(p + 1e-3 * line[None])[0]
        theta[0, j] = np.arctan2(b[1] - a[1], b[0] - a[0]) % np.pi
    vol = _Scalp(cams)
    assert line_disagreement(vol, theta, p, line[None])[0] < 0.05
    off = np.cross(line, rng.normal(size=3))
    off /= np.linalg.norm(off)
    turned = np.cos(np.radians(40)) * line + np.sin(np.radians(40)) * off
    worst = line_disagreement(vol, theta, p, turned[None])[0]
    assert 5.0 < worst <= 90.0, worst
    # one view's map turned across the line: the worst view says so, the median view not
    seen = vol.visible(p, 0)[:, :len(cams)]
    assert seen.sum() >= 3, seen
    j = int(np.flatnonzero(seen[0])[0])
    theta[0, j] = (theta[0, j] + np.pi / 2) % np.pi
    assert line_disagreement(vol, theta, p, line[None])[0] > 89.0
    assert line_disagreement(vol, theta, p, line[None], quantile=0.5)[0] < 0.05
    # growth.seed_agree k: the k-th best-agreeing view, so k = n - 1 drops the turned view
    # and k = n (or more: all the views there are) keeps it
    n = int(seen.sum())
    assert line_disagreement(vol, theta, p, line[None], agree=n - 1)[0] < 0.05
    assert line_disagreement(vol, theta, p, line[None], agree=n)[0] > 89.0
    assert line_disagreement(vol, theta, p, line[None], agree=n + 5)[0] > 89.0
    # two views turned: one fewer agreeing view is needed to pass
    j2 = int(np.flatnonzero(seen[0])[1])
    theta[0, j2] = (theta[0, j2] + np.radians(30)) % np.pi
    assert line_disagreement(vol, theta, p, line[None], agree=n - 1)[0] > 25.0
    assert line_disagreement(vol, theta, p, line[None], agree=n - 2)[0] < 0.05


def test_sorted_quantile_matches_numpy_on_random_rows():
    """The line test's vectorized quantile against np.nanquantile (float64) on fresh random
    rows with NaN gaps, whole rows and their first k values; the largest is exact."""
    rng = np.random.default_rng()
    d = rng.uniform(0, 90, (400, 9))
    d[rng.random(d.shape) < 0.5] = np.nan
    d[:5] = np.nan
    rows = np.sort(d, axis=1)
    for q in (0.0, 0.3, 0.5, 1.0):
        for k in (0, 1, 2, 4, 9, 12):
            part = rows[:, :k] if k else rows
            some = np.isfinite(part).any(axis=1)
            ref = np.zeros(len(rows))
            ref[some] = np.nanquantile(part[some], q, axis=1)
            got = sorted_quantile(rows, q, k)
            assert np.allclose(got, ref, rtol=0, atol=1e-9), (q, k)
            if q == 1.0:
                assert np.array_equal(got, ref)


def test_cover_and_one_seed_per_cell():
    hairs = np.array([[0.0, 0, 0], [np.nan, np.nan, np.nan]])
    pts = np.array([[0.003, 0, 0], [0.005, 0, 0], [0.0101, 0, 0], [0.0109, 0, 0], [0.019, 0, 0]])
    assert covered(pts, hairs, 0.004).tolist() == [True, False, False, False, False]
    kept = one_per_cell(pts, np.zeros(3), 0.01)
    assert kept.tolist() == [0, 2]
    assert one_per_cell(pts[::-1], np.zeros(3), 0.01).tolist() == [0, 3]   # 0.019 and 0.005
    # with a score, each cell keeps its lowest (ties: the first); the order stays the given one
    score = np.array([5.0, 1.0, 2.0, 2.0, 3.0])
    assert one_per_cell(pts, np.zeros(3), 0.01, score).tolist() == [1, 2]
    assert one_per_cell(pts[::-1], np.zeros(3), 0.01, score[::-1]).tolist() == [1, 3]
    # growth.seed_cell_share reads the share of a cube's candidates that passed
    passed = np.array([True, False, True, False, False])
    assert np.allclose(cell_share(pts, passed, np.zeros(3), 0.01), [0.5, 0.5, 1 / 3, 1 / 3, 1 / 3])


def test_a_joined_hair_over_the_length_limit_loses_its_tip_and_stops_by_length():
    F, P = 1, 8
    pos = np.full((2, F, P, 3), np.nan, np.float32)
    z = np.arange(P, dtype=np.float32)
    pos[0, 0] = np.stack([0 * z, 0 * z, 10 + z], -1)          # along: climbs to z = 17
    pos[1, 0, :5] = np.stack([0 * z[:5], 0 * z[:5], 10 - z[:5]], -1)   # against: down to 6
    out, n, code = join_halves(pos, np.array([8, 5], np.int32), np.array([1, 3], np.int8),
                               _Scalp(), max_points=9)
    from hairocl.strands import STOP_REASONS
    assert n.tolist() == [9] and out.shape[2] == 9
    assert np.array_equal(out[0, 0, :, 2], np.arange(6, 15))    # from the scalp end, 9 points
    assert code.tolist() == [STOP_REASONS.index("max_length")]
    _, n, code = join_halves(pos, np.array([8, 5], np.int32), np.array([1, 3], np.int8),
                             _Scalp(), max_points=12)
    assert n.tolist() == [12] and code.tolist() == [1]


def test_a_view_counts_for_a_seed_only_where_it_resolves_it(small_capture_dir):
    """pixel_metres is what one pixel spans there (a 1-pixel step across the image moves the
    point that far); views() drops the cameras whose pixels are over growth.seed_pixel."""
    cap = hairocl.load_capture(small_capture_dir)
    cam = cap.cameras[0]
    centre = np.asarray(cap.scalp.vertices, float).mean(axis=0)
    p = centre[None] + np.random.default_rng(3).normal(0, 0.01, size=(5, 3))
    size = pixel_metres(cap.cameras, p)
    right = cam.R[0] / np.linalg.norm(cam.R[0])                 # the camera's x axis, world
    du = cam.project(p + 1e-4 * right)[:, 0] - cam.project(p)[:, 0]
    assert np.allclose(size[:, 0], 1e-4 / du, rtol=0.02)
    assert (size > 1.5e-3).all()                                 # the small preset: ~2 mm

    vol = _Scalp(cap.cameras)
    strict = hairocl.Config().with_overrides(["growth.seed_pixel=0.0015"]).growth
    assert not views(vol, p, 0, len(cap.cameras), strict).any()
    loose = hairocl.Config().growth                              # 0, the default: every view
    assert loose.seed_pixel == 0
    assert views(vol, p, 0, len(cap.cameras), loose).all()


@pytest.fixture(scope="module")
def seeded(small_capture_dir):
    from hairocl.pipeline import Pipeline
    cap = hairocl.load_capture(small_capture_dir)
    fast = ["roots.count=600", "growth.max_length=0.04"]
    runs = []
    for extra in (["growth.seed_spacing=0"], ["growth.seed_spacing=0.012"]):
        pl = Pipeline(cap, hairocl.Config().with_overrides(fast + extra), DEVICE)
        p = pl.prepare()
        g = pl.grow(p)
        runs.append((p, g, pl.finish(g, p.roots, p.labels)))
    return cap, runs


def test_seeds_add_hairs_after_the_roots_and_leave_the_roots_hairs_as_they_were(seeded):
    cap, ((p, g0, s0), (_, g1, s1)) = seeded
    R = len(p.roots)
    assert len(g0.count) == R and len(g1.count) > R
    assert np.array_equal(g1.count[:R], g0.count) and np.array_equal(g1.stop[:R], g0.stop)
    P = g0.positions.shape[2]
    assert np.array_equal(g1.positions[:R, :, :P], g0.positions, equal_nan=True)
    seeded_rows = s1.root_index >= R
    assert s1.report["hairs_seeded"] == int(seeded_rows.sum()) > 0
    assert s0.report["hairs_seeded"] == 0
    cfg = hairocl.Config().growth
    for h in np.flatnonzero(seeded_rows)[:50]:
        n = s1.point_count[h]
        line = s1.positions[h, 0, :n].astype(np.float64)
        assert (n - 1) * cfg.segment_length >= cfg.seed_min_length - 1e-9
        lh = p.volume.lh(line[[0, -1]])
        assert lh[0] <= lh[1] + 1e-9                     # the end nearer the scalp first
    # every seeded hair passes a seed: a point seed_cover or more from the roots' hairs
    from hairocl.strands import past_count_nan
    root_pts = past_count_nan(g0.positions[:, :1], np.where(g0.count >= 2, g0.count, 0))
    rows = np.flatnonzero(seeded_rows)
    far = [~covered(s1.positions[h, 0, :s1.point_count[h]].astype(np.float64),
                    root_pts.reshape(-1, 3), cfg.seed_cover - 1e-6) for h in rows]
    assert all(f.any() for f in far)


def test_merged_ranges_get_the_seeded_hairs_one_run_grows(seeded, tmp_path):
    """The batch host grows ranges of the roots and merges them; the merge seeds as one
    run does, so the growth stage is the same bit for bit."""
    from hairocl.pipeline import Pipeline
    cap, (_, (_, g1, _)) = seeded
    cfg = hairocl.Config().with_overrides(["roots.count=600", "growth.max_length=0.04",
                                           "growth.seed_spacing=0.012"])
    with Pipeline(cap, cfg, DEVICE, out=tmp_path / "out") as pl:
        p = pl.prepare()
        R = len(p.roots)
        ranges = [(0, R // 2), (R // 2, R)]
        for lo, hi in ranges:
            pl.grow(p, lo, hi)
        g = pl.merge(ranges)
    assert np.array_equal(g.count, g1.count) and np.array_equal(g.stop, g1.stop)
    assert g.positions.shape == g1.positions.shape
    assert np.array_equal(g.positions, g1.positions, equal_nan=True)


def test_a_seed_is_hair_in_every_view_that_sees_it(seeded):
    """growth.seed_hair_share = 1 on the labels as keyed (growth.seed_hair_reach = 0): a view
    that labels a point skin rules it out as a seed; at share 0.5 the other views outvote it."""
    from hairocl.seeds import find_seeds
    from hairocl.strands import growth_machinery
    _, ((p, _, _), _) = seeded
    base = ["growth.seed_spacing=0.012"]
    cfg = hairocl.Config().with_overrides(base)
    assert (cfg.growth.seed_hair_share, cfg.growth.seed_hair_reach) == (1.0, 0.0)
    observer = growth_machinery(p.volume, p.theta, p.confidence, cfg, DEVICE)[0]
    none = np.full((1, 2, 3), np.nan)                  # no root's hair: every candidate is open
    pts, _ = find_seeds(p.volume, p.labels, p.theta, observer, none, cfg)
    assert len(pts) > 0
    seen0 = views(p.volume, pts, 0, p.theta.shape[1], cfg.growth)
    j = int(np.argmax(seen0.sum(axis=0)))               # the view that sees the most seeds
    skin = p.labels.copy()
    skin[j][skin[j] == 2] = 1                          # that view keys no hair at all
    pts2, _ = find_seeds(p.volume, skin, p.theta, observer, none, cfg)
    assert not views(p.volume, pts2, 0, p.theta.shape[1], cfg.growth)[:, j].any()
    half = hairocl.Config().with_overrides(base + ["growth.seed_hair_share=0.5"])
    pts3, _ = find_seeds(p.volume, skin, p.theta, observer, none, half)
    assert views(p.volume, pts3, 0, p.theta.shape[1], half.growth)[:, j].any()


def _overhead(width: int = 64, height: int = 48):
    """A pinhole 1 m above the origin looking down -z (1 cm near z = 0 spans 1 pixel)."""
    return look_at("top", [0, 0, 1.0], [0, 0, 0], [0, 1, 0], width, height, focal=100.0)


def _hair(start, end, n=40):
    t = np.linspace(0, 1, n)[:, None]
    return np.asarray(start, float) + t * (np.asarray(end, float) - np.asarray(start, float))


def test_front_directions_draw_the_nearest_hair_and_its_neighbours_only():
    """Two hairs cross over one pixel column at different depths: where both are drawn the
    nearer one's image direction wins, each is drawn one pixel either side, and two pixels
    off any hair nothing is; a speck of hair nearer still takes its pixel and the 8 around."""
    cam = _overhead()
    H, W = cam.height, cam.width
    along_x = _hair([-0.2, 0.0, 0.10], [0.2, 0.0, 0.10], 400)   # nearer the camera
    along_y = _hair([0.0, -0.15, 0.0], [0.0, 0.15, 0.0], 400)
    hairs = np.full((2, 450, 3), np.nan)     # segments of 1 mm: several drawn per pixel
    hairs[0, :400], hairs[1, :400] = along_x, along_y
    drawn = front_directions(cam, hairs, H, W)
    uv = lambda p: np.rint(cam.project(np.asarray([p], float))[0]).astype(int)
    phi = lambda a, b: np.arctan2(*(cam.project(np.asarray([b], float))[0]
                                    - cam.project(np.asarray([a], float))[0])[::-1])
    u, v = uv([0.0, 0.0, 0.10])
    ax, ay = phi(along_x[0], along_x[-1]), phi(along_y[0], along_y[-1])
    assert np.isclose(drawn[v, u], ax, atol=1e-6)            # the crossing: the nearer hair
    for dv in (-1, 1):
        assert np.isclose(drawn[v + dv, u], ax, atol=1e-6)   # its neighbours too
    u2, v2 = uv([0.0, 0.1, 0.0])                             # only the far hair here
    assert np.isclose(drawn[v2, u2], ay, atol=1e-6)
    assert np.isclose(drawn[v2, u2 + 1], ay, atol=1e-6)
    assert np.isnan(drawn[v2, u2 + 2]) and np.isnan(drawn[v2, u2 - 2])
    assert np.isnan(drawn[2, 2])                             # a corner far from both
    assert np.isfinite(drawn).sum() < 0.25 * H * W
    # a 1 mm hair nearer still, over the far hair only: drawn there, as the far one around
    speck = np.full((1, 450, 3), np.nan)
    speck[0, :2] = [[0.0005, 0.08, 0.2], [-0.0005, 0.08, 0.2]]   # in line with (0, 0.1, 0)
    drawn = front_directions(cam, np.concatenate([hairs, speck]), H, W)
    sx = phi(speck[0, 0], speck[0, 1])
    assert np.isclose(drawn[v2, u2], sx, atol=1e-6) and np.isclose(drawn[v2 + 1, u2], sx, atol=1e-6)
    assert np.isclose(drawn[v2 + 2, u2], ay, atol=1e-6)


def test_explained_share_counts_the_views_whose_map_runs_along_the_drawn_hair():
    """Three views see a point on a hair; maps painted along the drawn hair in two of them
    and across it in the third explain it in 2 of 3 views; a point off the hair in none."""
    cams = [look_at(f"c{j}", [0.05 * (j - 1), 0.02 * j, 1.0], [0, 0, 0], [0, 1, 0], 64, 48,
                    focal=100.0) for j in range(3)]
    hairs = _hair([-0.2, 0.01, 0.0], [0.2, -0.01, 0.0])[None]
    theta = np.zeros((1, 3, 48, 64))
    for j, cam in enumerate(cams):
        drawn = front_directions(cam, hairs, 48, 64)
        theta[0, j] = np.where(np.isfinite(drawn), drawn, 0.0) + (np.pi / 2 if j == 2 else 0.0)
    points = np.array([[0.0, 0.0, 0.0], [0.0, 0.15, 0.0]])
    seen = np.ones((2, 3), bool)
    vol = _Scalp(cams)
    share = explained_share(vol, theta, points, hairs, seen, angle=20.0)
    assert np.allclose(share, [2 / 3, 0.0])
    assert np.allclose(explained_share(vol, theta, points, hairs, seen, angle=91.0), [1, 0])
    seen[0, 2] = False                                # the view that disagrees does not see it
    assert np.allclose(explained_share(vol, theta, points, hairs, seen, angle=20.0), [1, 0])
    assert np.allclose(explained_share(vol, theta, points, hairs[:, :0], seen, 20.0), [0, 0])


def test_explained_hair_is_the_share_of_hair_pixels_the_drawn_hairs_run_along():
    """Per capture: of the pixels labelled hair, those where the drawn hair runs along the
    map. The hair's own pixels in two views of three (the third's map is across it) count;
    a patch labelled hair that no hair is drawn over never does; no hair labelled gives 0."""
    cams = [look_at(f"c{j}", [0.05 * (j - 1), 0.02 * j, 1.0], [0, 0, 0], [0, 1, 0], 64, 48,
                    focal=100.0) for j in range(3)]
    hairs = _hair([-0.2, 0.01, 0.0], [0.2, -0.01, 0.0])[None]
    theta = np.zeros((1, 3, 48, 64))
    labels = np.zeros((3, 1, 48, 64), np.uint8)
    on_hair = []
    for j, cam in enumerate(cams):
        drawn = front_directions(cam, hairs, 48, 64)
        theta[0, j] = np.where(np.isfinite(drawn), drawn, 0.0) + (np.pi / 2 if j == 2 else 0.0)
        labels[j, 0][np.isfinite(drawn)] = 2
        labels[j, 0, :4, :4] = 2                        # hair no drawn hair explains
        on_hair.append(int(np.isfinite(drawn).sum()))
    vol = _Scalp(cams)
    total = sum(on_hair) + 3 * 16
    assert explained_hair(vol, theta, labels, hairs, 20.0) == pytest.approx(
        (on_hair[0] + on_hair[1]) / total)
    assert explained_hair(vol, theta, labels, hairs, 91.0) == pytest.approx(sum(on_hair) / total)
    assert explained_hair(vol, theta, np.zeros_like(labels), hairs, 20.0) == 0.0

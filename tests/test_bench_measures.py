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


def test_ray_depth_is_the_shallowest_view_behind_the_front():
    """bench.seen_depth's ray depth on flat depth maps: per point, the least (z_j - front_j)
    over the cameras that image it; inf where none does."""
    from types import SimpleNamespace
    from bench.seen_depth import ray_depth
    from hairocl.synth import EllipsoidHead, SynthSpec, build_rig
    cams = build_rig(SynthSpec(cameras=3, width=67, height=45), EllipsoidHead())
    fronts = [0.6, 0.7, 0.8]
    vol = SimpleNamespace(cameras=cams, depth_scale=1,
                          depth_maps=[[np.full((45, 67), f, np.float32) for f in fronts]])
    rng = np.random.default_rng(2)
    aim = np.mean([c.center + c.forward for c in cams], axis=0)   # 1 m in front of the rig
    pts = aim + rng.normal(scale=0.05, size=(400, 3))
    pts[:20] = aim + rng.normal(scale=20.0, size=(20, 3))     # mostly out of every view
    want = np.full(len(pts), np.inf)
    for c, f in zip(cams, fronts):
        uv, z = c.project(pts, return_depth=True)
        want = np.where((z > 0) & c.in_image(uv), np.minimum(want, z - f), want)
    got = ray_depth(vol, pts, 0)
    assert 0.5 < np.isfinite(want).mean() < 1 and np.array_equal(np.isinf(got), np.isinf(want))
    assert np.allclose(got, want, rtol=0, atol=1e-6)
    assert not np.allclose(got, ray_depth(SimpleNamespace(**{**vars(vol), "depth_maps": [
        [np.full((45, 67), f, np.float32) for f in fronts[::-1]]]}), pts, 0), atol=1e-3)


def test_hairline_bands_count_and_measure_what_falls_in_them():
    """bench.hairline's band table: each band counts the candidates and true roots whose
    polar angle falls in it (the last band closed at 180 deg), and gives the candidates'
    median distance to a true root and their share within 5 mm."""
    from bench.hairline import NEAR, band_table, polar_deg
    up = np.array([0.0, 0.0, 1.0])
    pts = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 0, -1.0], [1.0, 0, 1.0]])
    assert np.allclose(polar_deg(pts + 2.0, np.full(3, 2.0), up), [0, 90, 180, 45])
    rng = np.random.default_rng(5)
    cp = np.concatenate([rng.uniform(0, 30, 50), rng.uniform(30, 60, 40), [180.0]])
    gap = np.concatenate([rng.uniform(0, 0.004, 50), rng.uniform(0.02, 0.03, 40), [0.1]])
    tp = rng.uniform(0, 30, 70)
    rows = {tuple(r["polar_deg"]): r for r in band_table(cp, gap, tp, width=30)}
    assert set(rows) == {(0.0, 30.0), (30.0, 60.0), (150.0, 180.0)}
    a, b, c = rows[(0.0, 30.0)], rows[(30.0, 60.0)], rows[(150.0, 180.0)]
    assert (a["candidates"], a["true_roots"], b["candidates"], b["true_roots"]) == (50, 70, 40, 0)
    assert a["near_share"] == 1.0 and b["near_share"] == 0.0 and c["candidates"] == 1
    assert np.isclose(b["gap_mm"], round(np.median(gap[50:90]) * 1e3, 1))
    assert a["gap_mm"] < NEAR * 1e3 < b["gap_mm"]


def test_where_lost_bands_precision_along_a_hair_and_says_which_way_it_strays():
    """bench.where_lost on a hair that follows a true line for 20 mm and then runs 5 mm in
    front of it (towards the camera): precision by arc length from the root and from the
    tip, the misplaced share and distance, and the offset along the line of sight with the
    true hair behind; a hair crossing the truth at right angles is the wrong direction."""
    from bench.where_lost import arc_lengths, where_lost
    assert np.allclose(np.array(arc_lengths(np.array([0, 0, 0, 2, 2]), 1e-3)) * 1e3,
                       [[0, 1, 2, 0, 1], [2, 1, 0, 1, 0]])
    x = np.arange(-50, 100) * 1e-3
    true_pts = np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1)
    true_tan = np.tile([1.0, 0, 0], (len(x), 1))
    i = np.arange(40)
    ours = np.stack([i * 1e-3, np.zeros(40), np.where(i < 20, 0.0, -5e-3)], 1)
    cross = np.stack([np.full(5, 0.07), (np.arange(5) - 2) * 1e-3, np.zeros(5)], 1)
    pts = np.concatenate([ours, cross])
    tan = np.concatenate([np.tile([1.0, 0, 0], (40, 1)), np.tile([0, 1.0, 0], (5, 1))])
    owner = np.r_[np.zeros(40, int), np.ones(5, int)]
    got = where_lost(pts, tan, owner, true_pts, true_tan, np.array([[0.02, 0, -1.0]]), 1e-3)
    assert got["points"] == 45 and np.isclose(got["precision"], 20 / 45, atol=1e-4)
    root = {tuple(r["mm"]): r for r in got["from_root"]}
    assert np.isclose(root[(0, 10)]["precision"], 10 / 15, atol=1e-4)   # the crossing hair's 5
    assert np.isclose(root[(10, 30)]["precision"], 0.5) and root[(30, 60)]["precision"] == 0
    tip = {tuple(r["mm"]): r for r in got["from_tip"]}
    assert tip[(30, 60)]["precision"] == 1 and np.isclose(tip[(0, 10)]["precision"], 0)
    assert np.isclose(got["wrong_direction_share"], 5 / 45, atol=1e-4)
    assert np.isclose(got["misplaced_share"], 20 / 45, atol=1e-4)
    assert np.isclose(got["misplaced_median_mm"], 5.0)
    off = got["misplaced_offsets"]
    assert off["points"] == 20 and off["in_front_share"] == 1.0 and off["view_cos_median"] > 0.99
    ahead = where_lost(pts, tan, owner, true_pts, true_tan, np.array([[0.02, 0, 1.0]]), 1e-3)
    assert ahead["misplaced_offsets"]["in_front_share"] == 0.0
    from bench.where_lost import summary
    assert summary(got) == {"precision_first_10mm": root[(0, 10)]["precision"],
                            "wrong_direction_share": got["wrong_direction_share"],
                            "misplaced_share": got["misplaced_share"],
                            "misplaced_in_front_share": 1.0}


def test_oracle_puts_the_truth_in_place_of_the_maps_and_the_roots(prepared):
    """bench.oracle's substitutes: the maps take the front-most true strand's angle where
    one falls and keep ours elsewhere; the roots are first points of true hairs that two
    cameras see, with their first segments' directions, drawn the same way for one seed."""
    from bench.accuracy import true_orientation
    from bench.oracle import true_maps, true_roots
    from hairocl.accuracy import seen_twice
    from hairocl.evaluate import _points
    cap, cfg, p = prepared
    theta, share = true_maps(cap, p.theta)
    G = np.asarray(cap.groundtruth()["positions"], np.float64)
    for k, j in ((0, 0), (p.theta.shape[0] - 1, cap.n_cameras - 1)):
        t = true_orientation(cap.cameras[j], G[:, k])
        ok = np.isfinite(t)
        assert ok.any()
        np.testing.assert_allclose(theta[k, j][ok], t[ok], atol=1e-6)
        np.testing.assert_array_equal(theta[k, j][~ok], p.theta[k, j][~ok])
        assert np.mean(np.abs(theta[k, j][ok] - p.theta[k, j][ok]) > 1e-3) > 0.5
    assert 0.0 < share < 1.0
    r = true_roots(cap, 150, seed=1)
    assert len(r) == 150
    G0 = G[:, 0]
    hair = np.argmin(np.linalg.norm(G0[:, 0][None] - r.positions[:, None], axis=2), axis=1)
    np.testing.assert_allclose(r.positions, G0[hair, 0], atol=1e-9)
    d = G0[hair, 1] - G0[hair, 0]
    np.testing.assert_allclose(r.directions, d / np.linalg.norm(d, axis=1, keepdims=True), atol=1e-9)
    pts, _, owner = _points(G0)
    masked, seen = seen_twice(cap, pts, 0)
    assert set(hair) <= set(owner[masked & seen])
    assert len(np.unique(owner[masked & seen])) < len(G0)     # the draw did leave hairs out
    np.testing.assert_array_equal(true_roots(cap, 150, seed=1).positions, r.positions)
    assert not np.array_equal(true_roots(cap, 150, seed=2).positions, r.positions)


def test_accuracy_capture_cut_off_is_made_again_not_reused(tmp_path, monkeypatch):
    """A render stopped halfway (capture.toml written, frames missing) must not pass for a
    made capture on the next run: make() renders into NAME.partial and renames when whole."""
    from bench import accuracy
    calls = []

    def render(path, preset, **kw):
        calls.append(Path(path).name)
        Path(path).mkdir(parents=True)
        (Path(path) / "capture.toml").write_text("frames = 2\n")
        if len(calls) == 1:
            raise KeyboardInterrupt          # cut off after the manifest, before the images
        (Path(path) / "images").mkdir()

    monkeypatch.setattr(hairocl.synth, "make_capture", render)
    s = accuracy.SETS["quick"]
    with pytest.raises(KeyboardInterrupt):
        accuracy.make(accuracy.GROOMS["wavy"], "studio", s, tmp_path)
    assert [p.name for p in tmp_path.iterdir()] == ["wavy-studio-6c640-f2.partial"]
    path = accuracy.make(accuracy.GROOMS["wavy"], "studio", s, tmp_path)
    assert path.name == "wavy-studio-6c640-f2" and (path / "images").is_dir()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["wavy-studio-6c640-f2"]
    assert calls == ["wavy-studio-6c640-f2.partial"] * 2
    assert accuracy.make(accuracy.GROOMS["wavy"], "studio", s, tmp_path) == path   # reused
    assert len(calls) == 2


def test_accuracy_ring_set_films_from_all_around_under_its_own_name(tmp_path, monkeypatch):
    """The ring set renders on the ring rig, under a name of its own: a one-sided quick-set
    capture in the same work folder is not taken for it, nor it for one."""
    from bench import accuracy
    rigs = {}

    def render(path, preset, **kw):
        rigs[Path(path).name] = kw["rig"]
        Path(path).mkdir(parents=True)
        (Path(path) / "capture.toml").write_text("frames = 2\n")

    monkeypatch.setattr(hairocl.synth, "make_capture", render)
    quick = accuracy.make(accuracy.GROOMS["wavy"], "studio", accuracy.SETS["quick"], tmp_path)
    ring = accuracy.make(accuracy.GROOMS["wavy"], "studio", accuracy.SETS["ring"], tmp_path)
    assert quick.name == "wavy-studio-6c640-f2" and ring.name == "wavy-studio-12c640-f2-ring"
    assert rigs == {"wavy-studio-6c640-f2.partial": "paper",
                    "wavy-studio-12c640-f2-ring.partial": "ring"}


def test_stop_tips_say_which_rule_ended_hairs_on_true_hair_with_much_of_it_left():
    """bench.stop_tips on a true hair 100 mm long along x: a hair the hair-label test ended
    at 30 mm on it (70 mm left: early), one that left the volume at 98 mm (2 mm left), and
    one the unobserved stop ended 10 mm off the hair; the true hair resampled every 1 mm."""
    from bench.stop_tips import true_points, stop_tips
    from hairocl.strands import STOP_REASONS
    line = np.stack([np.linspace(0, 0.1, 11), np.zeros(11), np.zeros(11)], 1)
    pts, left = true_points(line[None], np.array([11]))
    assert len(pts) == 101 and np.allclose(left[[0, 30, 100]], [0.1, 0.07, 0.0])
    assert np.allclose(np.diff(pts[:, 0]), 1e-3)
    tips = np.array([[0.030, 0.001, 0], [0.098, 0, 0.002], [0.050, 0.010, 0]])
    code = {n: i for i, n in enumerate(STOP_REASONS)}
    stop = np.array([code["hair_label"], code["left_volume"], code["unobserved"]])
    got = stop_tips(tips, np.array([0.03, 0.1, 0.05]), stop, pts, left)
    lab, out, unseen = got["hair_label"], got["left_volume"], got["unobserved"]
    assert (lab["near_share"], lab["early_share"], lab["left_mm"]) == (1.0, 1.0, 70.0)
    assert (out["near_share"], out["early_share"], out["left_mm"]) == (1.0, 0.0, 2.0)
    assert unseen["near_share"] == 0.0 and "left_mm" not in unseen
    assert got["max_length"] == {"hairs": 0} and lab["length_mm"] == 30.0


def test_accuracy_size_names_the_capture_and_refuses_what_is_not_w_by_h(tmp_path, monkeypatch,
                                                                         capsys):
    """--size WxH renders the set's scene at another pixel; a 4:3 size keeps the set's
    naming (the width), another aspect adds its height, so no two sizes share a folder."""
    from bench import accuracy
    sizes = []

    def render(path, preset, **kw):
        sizes.append((kw["width"], kw["height"]))
        (Path(path) / "images").mkdir(parents=True)
        (Path(path) / "capture.toml").write_text("frames = 2\n")

    monkeypatch.setattr(hairocl.synth, "make_capture", render)
    q = accuracy.SETS["quick"]
    a = accuracy.make(accuracy.GROOMS["wavy"], "studio", {**q, "width": 480, "height": 360}, tmp_path)
    b = accuracy.make(accuracy.GROOMS["wavy"], "studio", {**q, "width": 480, "height": 270}, tmp_path)
    assert (a.name, b.name) == ("wavy-studio-6c480-f2", "wavy-studio-6c480x270-f2")
    assert sizes == [(480, 360), (480, 270)]
    assert accuracy.main(["--size", "480by360", "--work", str(tmp_path)]) == 2
    assert "--size: '480by360' is not WxH" in capsys.readouterr().err

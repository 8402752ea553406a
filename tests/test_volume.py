"""The hair volume: carve kernel vs NumPy, hull and distance fields vs brute force,
visibility vs ray casts, roots vs ground truth, bad input."""

from __future__ import annotations

import dataclasses
import importlib

import numpy as np
import pytest
import trimesh

import hairocl
from hairocl.accuracy import seen_by_masks
from hairocl.config import Config
from hairocl.errors import CaptureError
from hairocl.roots import roots, saff_kuijlaars, scalp_region
from hairocl.synth import EllipsoidHead, SynthSpec, build_rig
from hairocl.volume import Carver, Grid, carve, silhouette_distance
from reference_carve import carve_reference
from devices import DEVICE

ROUNDOFF_PX = 1e-3      # float32 projection of ~1 m points to ~500 px: errors near 1e-4 px
HULL_HOLDS = 0.99       # issue 4
VIS_AGREE = 0.985   # measured 0.991 on the 300-strand preset, 0.989 on the 3,000-strand one (finer hull
                    # detail at the silhouettes, where voxel bits and exact rays part); see the issue 6-7 note
VIS_TWO = 0.50


@pytest.fixture(scope="module")
def small_volume(small_capture_dir):
    cap = hairocl.load_capture(small_capture_dir)
    return cap, carve(cap)


@pytest.mark.parametrize("n_cams,shape,frames", [(3, (15, 17, 13), 1), (5, (9, 21, 7), 3)])
def test_carve_kernel_matches_numpy(runtime, n_cams, shape, frames):
    rng = np.random.default_rng(n_cams * 100 + shape[0])
    cams = build_rig(SynthSpec(cameras=n_cams, width=67, height=45), EllipsoidHead())
    H, W = 45, 67
    labels = np.zeros((frames, n_cams, H, W), np.uint8)
    yy, xx = np.mgrid[0:H, 0:W]
    for f in range(frames):
        for j in range(n_cams):  # a few random blobs per image
            for _ in range(4):
                cx, cy, r = rng.uniform(0, W), rng.uniform(0, H), rng.uniform(4, 14)
                labels[f, j][(xx - cx) ** 2 + (yy - cy) ** 2 < r * r] = 2
    dist = silhouette_distance(labels)
    centre = EllipsoidHead().centre
    voxel = 0.3 / max(shape)
    origin = centre - voxel * np.array(shape) / 2 + rng.uniform(-0.01, 0.01, 3)
    grid = Grid(origin, voxel, shape)
    got = Carver(cams, grid, 2, runtime, slack_px=0.5)(dist)
    ref, margin = carve_reference(cams, dist, origin, voxel, shape, 2, 0.5)
    differ = got.astype(bool) != ref
    assert ref.any() and (~ref).any(), "the test needs both kept and carved voxels"
    assert np.all(margin[np.any(differ, axis=0)] < ROUNDOFF_PX), int(differ.sum())


def test_hull_holds_the_seen_truth(small_volume):
    cap, vol = small_volume
    gt = cap.groundtruth()["positions"]
    for k in range(cap.n_frames):
        p = gt[:, k].reshape(-1, 3).astype(np.float64)
        p = p[np.isfinite(p[:, 0])]
        two = seen_by_masks(cap, p, k).sum(axis=1) >= 2
        idx = np.rint(vol.grid.to_index(p[two])).astype(int)
        inside = vol.occupancy[k][tuple(idx.T)]
        assert inside.mean() >= HULL_HOLDS, (k, inside.mean())


def test_ld_within_a_voxel_of_the_hull_surface(small_volume):
    cap, vol = small_volume
    from hairocl.volume import hull_mesh
    rng = np.random.default_rng(0)
    k = 1
    mesh = hull_mesh(vol.occupancy[k], vol.grid)
    pts = mesh.sample(400, seed=1) + rng.normal(0, 6e-3, (400, 3))
    _, dist, _ = trimesh.proximity.closest_point(mesh, pts)
    ld = vol.ld(pts, k)
    assert np.all(np.abs(np.abs(ld) - dist) <= vol.voxel_size), np.abs(np.abs(ld) - dist).max()
    inside = mesh.contains(pts)
    far = dist > vol.voxel_size
    assert np.all((ld[far] > 0) == inside[far])


def test_lh_within_a_voxel_of_the_scalp(small_volume):
    cap, vol = small_volume
    rng = np.random.default_rng(2)
    pts = cap.scalp.sample(400, seed=3) + rng.normal(0, 8e-3, (400, 3))
    _, dist, _ = trimesh.proximity.closest_point(cap.scalp, pts)
    signed = np.where(cap.scalp.contains(pts), -dist, dist)
    lh = vol.lh(pts)
    assert np.abs(lh - signed).max() <= vol.voxel_size


def test_surface_visibility_agrees_with_ray_casts(small_volume):
    """The depth-map rule against exact rays to each surface voxel, with the same slack and
    the same normals (central differences of ld at the voxel): only the depth map differs."""
    cap, vol = small_volume
    from hairocl.volume import _gradient_at, hull_mesh, surface
    eps = Config().volume.visibility_eps_voxels * vol.voxel_size
    agree = total = 0
    for k in (0, 2):
        mesh = hull_mesh(vol.occupancy[k], vol.grid)
        surf = np.argwhere(surface(vol.occupancy[k]))
        pick = surf[np.random.default_rng(4 + k).choice(len(surf), 600, replace=False)]
        pts = vol.grid.centres(pick)
        n = -_gradient_at(vol.ld_field[k].astype(np.float32), pick, vol.voxel_size)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        got = vol.visible(pts, k)
        for j, c in enumerate(cap.cameras):
            uv, z = c.project(pts, return_depth=True)
            inview = (z > 0) & c.in_image(uv)
            d = pts - c.center
            dist = np.linalg.norm(d, axis=1)
            d /= dist[:, None]
            hit = np.full(len(pts), np.inf)
            locs, rays, _ = mesh.ray.intersects_location(
                np.broadcast_to(c.center, d.shape).copy(), d, multiple_hits=False)
            hit[rays] = np.linalg.norm(locs - c.center, axis=1)
            cosang = np.maximum(np.abs(np.sum(n * -d, axis=1)), 0.2)
            ref = inview & (dist <= hit + eps / cosang)
            agree += int(np.sum(ref == got[:, j]))
            total += len(pts)
    assert agree / total >= VIS_AGREE, agree / total


def test_seen_truth_gets_two_visible_cameras(small_volume):
    cap, vol = small_volume
    gt = cap.groundtruth()["positions"]
    p = gt[:, 0].reshape(-1, 3).astype(np.float64)
    p = p[np.isfinite(p[:, 0])]
    two = seen_by_masks(cap, p, 0).sum(axis=1) >= 2
    share = np.mean(vol.visible(p[two], 0).sum(axis=1) >= 2)
    assert share >= VIS_TWO, share


def test_roots_on_scalp_near_true_roots(tmp_path):
    from scipy.spatial import cKDTree
    path = hairocl.synth.make_capture(tmp_path / "dense", "small", progress=False, hairs=3000,
                                      frames=1)
    cap = hairocl.load_capture(path)
    # the generator grows no hair within 65 deg of the face below the brow, nor past 95 deg
    # from up all round; the defaults (20 deg; 100 deg beside the face, 120 behind it: for
    # grooms made elsewhere, docs/DECISIONS.md) put roots under the hair that covers this
    # head's temples and nape, so the placement is checked at the head's own region
    cfg = hairocl.Config().with_overrides(["roots.face_exclusion=65", "roots.scalp_polar_back=100"])
    r = roots(cap, config=cfg)
    wide = roots(cap, config=hairocl.Config().with_overrides(["roots.face_exclusion=65"]))
    up = cap.up / np.linalg.norm(cap.up)
    assert len(wide) > len(r) and (wide.positions @ up).min() < (r.positions @ up).min()
    assert len(r) > 500
    _, dist, _ = trimesh.proximity.closest_point(cap.scalp, r.positions)
    assert dist.max() < 0.5e-3
    d, _ = cKDTree(cap.groundtruth()["roots"]).query(r.positions)
    assert np.mean(d < 5e-3) >= 0.90, np.mean(d < 5e-3)
    assert np.allclose(np.linalg.norm(r.directions, axis=1), 1.0)
    # the paper's heuristic: below the equator straight down, above it down the tangent
    assert np.all(r.directions @ cap.up <= 1e-9)


def test_the_scalp_region_reaches_lower_behind_the_face():
    """roots.scalp_polar_back: the polar limit is scalp_polar_max beside the face and
    scalp_polar_back straight behind it, on the cosine of the azimuth between (issue 14)."""
    up, face = np.array([0.0, 0, 1]), np.array([0.0, -1, 0])

    def at(polar, azimuth):          # azimuth in degrees from the face, about up
        p, a = np.radians(polar), np.radians(azimuth)
        return np.array([[np.sin(p) * np.sin(a), -np.sin(p) * np.cos(a), np.cos(p)]])

    cfg = Config().with_overrides(["roots.scalp_polar_max=100", "roots.scalp_polar_back=130"]).roots
    region = lambda pt, f=face: bool(scalp_region(pt * 0.1 + 1.0, np.ones(3), up, f, cfg, True)[0])
    assert region(at(128, 180)) and not region(at(132, 180))          # straight behind
    assert region(at(98, 90)) and not region(at(102, 90))             # beside: the old cap
    lim = 100 + 30 * np.cos(np.radians(45))                           # half-way round the back
    assert region(at(lim - 1, 135)) and not region(at(lim + 1, 135))
    assert region(at(lim - 1, -135)) and not region(at(lim + 1, -135))
    assert not region(at(128, 180), None)                             # no face: the plain cap
    tilted = np.array([0.0, -np.cos(0.5), -np.sin(0.5)])              # a face looking down
    assert region(at(128, 180), tilted) and not region(at(102, 90), tilted)


class _ShellVolume:
    """A hull that is a shell about a unit-radius head at the origin, its outer radius
    1 + thin above the equator (z > 0) and 1 + thick below it: ld, exact."""

    voxel_size = 0.01

    def __init__(self, thin: float, thick: float):
        self.thin, self.thick = thin, thick
        self.grid = type("G", (), {"shape": (400, 400, 400)})()

    def ld(self, points, frame):
        p = np.asarray(points, float)
        outer = np.where(p[..., 2] > 0, 1 + self.thin, 1 + self.thick)
        return outer - np.linalg.norm(p, axis=-1)


def test_hull_thickness_steps_out_along_the_normal():
    """hull_thickness: the distance along the outward normal to where the hull ends, to
    within a step (the voxel size), and 0 where the point is outside already."""
    from hairocl.roots import hull_thickness
    vol = _ShellVolume(0.2, 0.55)
    rng = np.random.default_rng(8)
    n = rng.normal(size=(300, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n[:, 2] = np.where(np.abs(n[:, 2]) < 0.2, 0.5, n[:, 2])     # away from the step at z = 0
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    got = hull_thickness(vol, n * 1.0, n)
    want = np.where(n[:, 2] > 0, 0.2, 0.55)
    assert np.all(got <= want + 1e-9) and np.all(got >= want - vol.voxel_size - 1e-9)
    assert np.all(hull_thickness(vol, n * 2.0, n) == 0)


def test_roots_below_the_cap_need_a_hull_as_thin_as_the_crowns():
    """roots.beyond_cap: a hair-labelled candidate below the whole head's cap is kept where
    the hull over it is as thick as the cap's median within a factor beyond_cap (1.2)
    either way, never on the face, never where the label is not hair; inside the cap
    nothing changes."""
    from hairocl.roots import beyond_cap
    up, face = np.array([0.0, 0, 1]), np.array([0.0, -1, 0])
    pts = saff_kuijlaars(2000)
    cfg = Config().roots
    in_cap = scalp_region(pts, np.zeros(3), up, None, cfg, True)
    hair = np.random.default_rng(9).random(len(pts)) < 0.8
    below = (pts[:, 2] < -0.05) & ~in_cap
    for thick, kept in ((0.22, True), (0.18, True), (0.5, False), (0.1, False)):  # crown 0.2
        vol = _ShellVolume(0.2, thick)
        got = beyond_cap(vol, pts, pts, hair, in_cap & hair, np.zeros(3), up, face, cfg)
        assert not np.any(got & (in_cap | ~hair))
        off_face = scalp_region(pts, np.zeros(3), up, face,
                                dataclasses.replace(cfg, scalp_polar_max=180.0,
                                                    scalp_polar_back=180.0), True)
        assert not np.any(got & ~off_face)
        want = below & hair & off_face
        assert np.array_equal(got[below], want[below]) if kept else not got[below].any()
        assert want[below].sum() > 50


def test_sparse_hair_keeps_its_roots_within_the_hair_reach(small_volume, monkeypatch):
    """roots.hair_reach: a candidate whose pixel is skin but lies within the reach of a hair
    pixel is labelled hair, as growth's hair-label test reads it. Sparse hair shows skin
    between its strands (a one-pixel strand at VGA); here every other pixel of frame 0's hair
    becomes skin, which halves the roots at reach 0 and restores every one at one pixel."""
    from hairocl.volume import reach_pixels
    cap, vol = small_volume
    labels = np.stack([[cap.mask(j, k) for k in range(cap.n_frames)]
                       for j in range(cap.n_cameras)])
    cfg = lambda reach: Config().with_overrides([f"roots.hair_reach={reach}",  # noqa: E731
                                                 "roots.initial=heuristic"])
    px = reach_pixels(vol, 3e-3)
    assert np.all(px == 1) and np.all(reach_pixels(vol, 2e-3) == 0)   # 2.2 mm pixels here
    sparse = labels.copy()
    yy, xx = np.mgrid[0:labels.shape[2], 0:labels.shape[3]]
    sparse[:, 0][(sparse[:, 0] == 2) & ((yy + xx) % 2 == 1)[None]] = 1
    full = roots(cap, vol, labels, cfg(0))
    thin = roots(cap, vol, sparse, cfg(0))
    reached = roots(cap, vol, sparse, cfg(3e-3))
    assert 0.35 < len(thin) / len(full) < 0.65, (len(thin), len(full))
    # every root of the solid masks comes back; what the reach adds lies at the hair's edge
    have = {tuple(p) for p in reached.positions.round(9)}
    assert all(tuple(p) in have for p in full.positions.round(9))
    assert len(full) <= len(reached) < 1.1 * len(full)
    # below the reach's whole pixel nothing changes
    assert np.array_equal(roots(cap, vol, sparse, cfg(2e-3)).positions, thin.positions)
    # a whole head without a face direction infers it from where skin is, reach or not
    module = importlib.import_module("hairocl.roots")     # hairocl.roots is also the function
    seen, infer = [], module.infer_face
    monkeypatch.setattr(module, "infer_face",
                        lambda locs, c, up, skin: seen.append(skin.copy()) or infer(locs, c, up, skin))
    faceless = dataclasses.replace(cap, face=None)
    assert faceless.scalp_kind == "head"
    roots(faceless, vol, sparse, cfg(0))
    roots(faceless, vol, sparse, cfg(3e-3))
    assert len(seen) == 2 and seen[0].sum() > 100 and np.array_equal(seen[0], seen[1])


def test_observed_root_directions(small_volume, small_capture_dir):
    cap, vol = small_volume
    labels = np.stack([[cap.mask(j, k) for k in range(cap.n_frames)]
                       for j in range(cap.n_cameras)])
    r = roots(cap, vol, labels, device=DEVICE)
    assert r.observed.mean() > 0.3
    assert np.allclose(np.linalg.norm(r.directions, axis=1), 1.0, atol=1e-5)
    # observed starts never point into the scalp
    assert np.all(np.sum(r.directions * r.normals, axis=1)[r.observed] >= -1e-5)
    h = roots(cap, vol, labels, Config().with_overrides(["roots.initial=heuristic"]))
    assert not h.observed.any() and np.array_equal(h.positions, r.positions)


def test_scalp_outside_the_hull_is_refused(small_volume):
    cap, _ = small_volume
    labels = np.stack([[cap.mask(j, k) for k in range(cap.n_frames)]
                       for j in range(cap.n_cameras)])
    # camera cam01 sees only hair hanging below the head in frame 0: it cuts the scalp away
    lab = labels[1, 0]
    rows = np.nonzero((lab > 0).any(axis=1))[0]
    lab[: rows.min() + int(0.7 * (rows.max() - rows.min()))] = 0
    with pytest.raises(CaptureError, match=r"frame 0: only \d+% of the scalp lies inside the "
                                           r"visual hull; camera 'cam01' cuts"):
        carve(cap, labels)


def test_saff_kuijlaars_spread():
    from scipy.spatial import cKDTree
    p = saff_kuijlaars(2000)
    assert np.allclose(np.linalg.norm(p, axis=1), 1)
    d, _ = cKDTree(p).query(p, k=2)
    nn = d[:, 1]
    assert nn.max() / nn.min() < 2.0 and abs(p.mean(axis=0)).max() < 0.01


def test_empty_silhouette_is_refused(small_volume):
    cap, _ = small_volume
    labels = np.stack([[cap.mask(j, k) for k in range(cap.n_frames)] for j in range(cap.n_cameras)])
    labels[2, 1] = 0
    with pytest.raises(CaptureError, match=r"frame 1: .*camera 'cam02'"):
        carve(cap, labels)


def test_one_camera_is_told_that_two_are_needed(capture_copy, runtime):
    """Issue 15: with one camera the empty hull blamed the calibration."""
    import json
    p = capture_copy / "cameras.json"
    cams = json.loads(p.read_text())
    p.write_text(json.dumps(cams[:1]))
    for extra in cams[1:]:
        import shutil
        shutil.rmtree(capture_copy / "images" / extra["name"])
        shutil.rmtree(capture_copy / "masks" / extra["name"])
    cap = hairocl.load_capture(capture_copy)
    from hairocl.segment import segment
    with pytest.raises(hairocl.CaptureError, match="needs at least two cameras, the capture has 1"):
        hairocl.carve(cap, segment(cap), device=runtime)

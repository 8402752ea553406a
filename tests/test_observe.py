"""Eq. 1-2 on the device (grow_observe in kernels/grow.cl) against the NumPy reference."""

from __future__ import annotations

import numpy as np

from hairocl.config import GrowthConfig
from hairocl.observe import Observer, pyramid_cells
from hairocl.synth import EllipsoidHead, SynthSpec, build_rig
from hairocl.volume import Grid, Volume
from reference_observe import flow_reference, hull_normal, observe_reference

ANGLE_TOL_DEG = 0.1      # issue 5
GAP_MARGIN = 2e-3        # sets this close to the degeneracy threshold may go either way


def _problem(seed: int, n_cams: int, frames: int):
    rng = np.random.default_rng(seed)
    cams = build_rig(SynthSpec(cameras=n_cams, width=96, height=72, rig="ring"), EllipsoidHead())
    for c in cams:
        c.dist = np.array([rng.normal(0, 0.05), rng.normal(0, 0.02), rng.normal(0, 2e-3),
                           rng.normal(0, 2e-3), 0.0])
    shape = (12, 14, 10)
    grid = Grid(EllipsoidHead().centre - 0.06 + rng.uniform(-0.005, 0.005, 3), 0.01, shape)
    # random camera sets per voxel: empty, single cameras and larger sets all occur
    vis = rng.integers(0, 2 ** n_cams, size=(frames,) + shape).astype(np.uint16)
    vis[:, ::3] &= 1 << int(rng.integers(n_cams))   # single-camera slabs
    x = np.linspace(0, 1, shape[0])[:, None, None]
    ld = (0.02 * np.sin(6 * x + np.arange(frames)[:, None, None, None])
          * np.ones(shape)).astype(np.float16)
    vol = Volume(grid, np.ones((frames,) + shape, bool), ld, np.zeros(shape, np.float32), vis,
                 [], 1, cams)
    H, W = 72, 96
    yy, xx = np.mgrid[0:H, 0:W]
    theta = np.empty((frames, n_cams, H, W), np.float32)
    conf = np.empty_like(theta)
    for f in range(frames):
        for j in range(n_cams):
            a, b, ph = rng.uniform(-0.1, 0.1, 3)
            theta[f, j] = np.mod(ph + a * xx + b * yy, np.pi)
            conf[f, j] = 1 + 0.5 * np.sin(xx / 9 + j) * np.cos(yy / 7 + f)
    return rng, cams, vol, theta, conf


def _pyramids(theta, conf):
    F, C, H, W = theta.shape
    cells, info = pyramid_cells(theta.reshape(F * C, H, W), conf.reshape(F * C, H, W))
    out = []
    for f in range(F):
        row = []
        for j in range(C):
            row.append([cells[o:o + w * h].reshape(h, w, 4).astype(np.float64)
                        for o, w, h, _ in info[f * C + j]])
        out.append(row)
    return out


def _observe_random(rng, vol, theta, conf, cfg, runtime, n, trust=None):
    """n random tips inside the grid (frames, previous directions) observed on the device
    (trust: the per-tip flag of growth.trust_decay), with the pyramids the reference reads."""
    lo = vol.grid.origin + vol.grid.voxel_size
    hi = vol.grid.origin + (np.array(vol.grid.shape) - 1) * vol.grid.voxel_size
    P = rng.uniform(lo, hi, (n, 3))
    fr = rng.integers(0, theta.shape[0], n)
    prev = rng.normal(size=(n, 3))
    o, used = Observer(vol, theta, conf, cfg, runtime)(P, fr, prev, trust)
    return P, fr, prev, o, used, _pyramids(theta, conf)


def _assert_agrees(o, used, ref, ref_used, why) -> None:
    """The device's o and camera count at one tip against the reference's."""
    assert used == ref_used, why
    ang = np.degrees(np.arccos(np.clip(np.dot(o, ref), -1, 1)))
    assert ang < ANGLE_TOL_DEG, (why, ang)


def test_observed_orientation_matches_reference(runtime):
    cfg = GrowthConfig()
    for seed, n_cams, frames in [(1, 6, 2), (2, 9, 1), (3, 4, 3)]:
        rng, cams, vol, theta, conf = _problem(seed, n_cams, frames)
        n = 400
        P, fr, prev, o, used, pyr = _observe_random(rng, vol, theta, conf, cfg, runtime, n)
        checked = empties = 0
        for i in range(n):
            if abs(hull_normal(vol, P[i], fr[i])[1] - 0.25) < 0.05:   # the prior's on/off edge
                continue
            ref, ref_used, gap = observe_reference(vol, pyr, cams, P[i], fr[i], prev[i],
                                                   cfg.degeneracy, cfg.tangent_prior,
                                                   cfg.coherence_power)
            if abs(gap - cfg.degeneracy) < GAP_MARGIN:
                continue
            if ref is None:
                empties += 1
                assert used[i] == 0, (seed, i, ref_used)
                continue
            _assert_agrees(o[i], used[i], ref, ref_used, (seed, i, gap))
            checked += 1
        assert checked > 100 and empties > 20, (checked, empties)


def _variant_against_reference(runtime, cfg, seed: int, n_cams: int, frames: int, mu: float,
                               p: float, moved_grad: float, views: int = 0) -> tuple[int, int]:
    """The device's o under cfg against the reference's with (tangent prior mu, coherence
    power p, tangent views), on random tips of one seed's problem; returns how many were checked and how
    many the variant moved more than 1 deg from the plain reference (mu = 0, p = 1), counted
    where |grad ld| exceeds moved_grad."""
    checked = moved = 0
    rng, cams, vol, theta, conf = _problem(seed, n_cams, frames)
    P, fr, prev, o, used, pyr = _observe_random(rng, vol, theta, conf, cfg, runtime, 300)
    for i in range(len(P)):
        _, grad = hull_normal(vol, P[i], fr[i])
        if abs(grad - 0.25) < 0.05:     # the prior's on/off edge: either way is right
            continue
        ref, ref_used, gap = observe_reference(vol, pyr, cams, P[i], fr[i], prev[i],
                                               cfg.degeneracy, mu, p, tangent_views=views)
        if ref is None or abs(gap - cfg.degeneracy) < GAP_MARGIN:
            continue
        _assert_agrees(o[i], used[i], ref, ref_used, (seed, i, gap))
        plain, _, _ = observe_reference(vol, pyr, cams, P[i], fr[i], prev[i],
                                        cfg.degeneracy)
        if plain is not None and grad > moved_grad:
            moved += np.degrees(np.arccos(np.clip(abs(plain @ ref), -1, 1))) > 1.0
        checked += 1
    return checked, moved


def test_tangent_prior_matches_reference(runtime):
    """growth.tangent_prior: M / tr M + mu n n^T on the device as in the reference, and it
    moves o (against the prior's absence) wherever the hull's normal is defined."""
    mu = 0.3
    for seed, n_cams, frames in [(11, 6, 2), (12, 4, 1)]:
        checked, moved = _variant_against_reference(
            runtime, GrowthConfig(tangent_prior=mu), seed, n_cams, frames, mu, 1.0, 0.3)
        assert checked > 80 and moved > 20, (seed, checked, moved)


def test_tangent_prior_by_views_matches_reference(runtime):
    """growth.tangent_views: mu * max(1, V / cameras used) on the device as in the
    reference; at V cameras or more it is the plain prior's o, with fewer the prior holds o
    to the hull's tangent plane harder than mu does."""
    mu, views = 0.1, 4
    for seed, n_cams, frames in [(13, 6, 2), (14, 5, 1)]:
        rng, cams, vol, theta, conf = _problem(seed, n_cams, frames)
        cfg = GrowthConfig(tangent_prior=mu, tangent_views=views)
        checked, _ = _variant_against_reference(runtime, cfg, seed, n_cams, frames, mu, 1.0,
                                                0.3, views)
        assert checked > 80, (seed, checked)
        P, fr, prev, o, used, pyr = _observe_random(np.random.default_rng(seed + 100), vol,
                                                    theta, conf, cfg, runtime, 300)
        plain = Observer(vol, theta, conf, GrowthConfig(tangent_prior=mu), runtime)(P, fr, prev)[0]
        at_v = (used >= views) & (np.linalg.norm(o, axis=1) > 0)
        assert at_v.sum() > 10, seed
        np.testing.assert_allclose(o[at_v], plain[at_v], atol=1e-5)
        fewer = np.flatnonzero((used == 2) | (used == 3))
        assert len(fewer) > 10, seed
        off_plane = []
        for i in fewer:
            n, grad = hull_normal(vol, P[i], fr[i])
            if grad > 0.3 and np.linalg.norm(plain[i]) > 0 and np.linalg.norm(o[i]) > 0:
                off_plane.append((abs(o[i] @ n), abs(plain[i] @ n)))
        off = np.array(off_plane)
        assert len(off) > 10 and np.mean(off[:, 0] <= off[:, 1] + 1e-6) > 0.9, (seed, off)
        assert np.mean(off[:, 0]) < np.mean(off[:, 1]), seed


def test_coherence_power_matches_reference(runtime):
    """growth.coherence_power: each view weighed by confidence x coherence^p on the device
    as in the reference, and p = 3 moves o (against p = 1) where the views disagree."""
    cfg = GrowthConfig(coherence_power=3.0, tangent_prior=0.0)
    for seed, n_cams, frames in [(21, 6, 2), (22, 4, 1)]:
        checked, moved = _variant_against_reference(runtime, cfg, seed, n_cams, frames,
                                                    0.0, 3.0, -1.0)
        assert checked > 80 and moved >= 10, (seed, checked, moved)   # measured 14, 20


def test_depth_trust_matches_reference(runtime):
    """growth.trust_decay: deeper than trust_depth inside the hull, o gives way to the
    previous direction on the device as in the reference; it moves o there and nowhere
    shallower, nor at the tips the caller marks as not trusting (growth.trust_root_depth)."""
    for seed, n_cams, frames in [(31, 6, 2), (32, 4, 1)]:
        rng, cams, vol, theta, conf = _problem(seed, n_cams, frames)
        inside = vol.ld_field[vol.ld_field > 0].astype(np.float64)
        depth = float(np.quantile(inside, 0.3))
        decay = float(np.quantile(inside, 0.7)) - depth
        cfg = GrowthConfig(tangent_prior=0.0, trust_depth=depth, trust_decay=decay)
        may = rng.random(300) < 0.7          # the tips the blend may apply to
        P, fr, prev, o, used, pyr = _observe_random(rng, vol, theta, conf, cfg, runtime, 300,
                                                    may)
        ld = np.array([float(vol.ld(P[i][None], fr[i])[0]) for i in range(len(P))])
        checked = deep_moved = shallow_moved = 0
        for i in range(len(P)):
            ref, ref_used, gap = observe_reference(vol, pyr, cams, P[i], fr[i], prev[i],
                                                   cfg.degeneracy,
                                                   trust=(depth, decay) if may[i] else None)
            if ref is None or abs(gap - cfg.degeneracy) < GAP_MARGIN:
                continue
            if abs(ld[i] - depth) < 1e-3 * decay:     # at the edge either way is right
                continue
            _assert_agrees(o[i], used[i], ref, ref_used, (seed, i, gap))
            plain, _, _ = observe_reference(vol, pyr, cams, P[i], fr[i], prev[i],
                                            cfg.degeneracy)
            moved = np.degrees(np.arccos(np.clip(plain @ ref, -1, 1))) > 1.0
            if ld[i] > depth and may[i]:
                deep_moved += moved
            else:
                shallow_moved += moved     # shallower, or a tip the blend may not touch
            checked += 1
        assert checked > 60 and deep_moved > 20 and shallow_moved == 0, \
            (seed, checked, deep_moved, shallow_moved)


def test_tangent_prior_keeps_o_along_the_hull(runtime):
    """Maps that put the line 30 deg out of the hull's tangent plane: with a strong prior,
    o comes back towards the plane (ld varies along x here, so n is x)."""
    rng, cams, vol, theta, conf = _problem(7, 4, 1)
    P = vol.grid.centres(np.array([[6, 7, 5]]))[0]
    n, grad = hull_normal(vol, P, 0)
    assert grad > 0.5 and abs(abs(n[0]) - 1) < 1e-3
    true = np.array([0.0, 0.6, 0.8])          # in the tangent plane
    noisy = np.array([0.5, 0.6, 0.8])         # what the maps say: tilted out of it
    noisy /= np.linalg.norm(noisy)
    for j, c in enumerate(cams):
        a, b = c.project(np.stack([P - 1e-3 * noisy, P + 1e-3 * noisy]))
        theta[0, j] = np.mod(np.arctan2(b[1] - a[1], b[0] - a[0]), np.pi)
        conf[0, j] = 1.0
    vol.vis_bits[:] = 0b0011
    off = lambda o: np.degrees(np.arcsin(min(1.0, abs(o @ n))))  # noqa: E731
    plain, _ = Observer(vol, theta, conf, GrowthConfig(tangent_prior=0.0), runtime)(
        P[None], np.zeros(1, int), true[None])
    prior, _ = Observer(vol, theta, conf, GrowthConfig(tangent_prior=1.0), runtime)(
        P[None], np.zeros(1, int), true[None])
    assert off(plain[0]) > 20 and off(prior[0]) < 0.5 * off(plain[0]), (off(plain[0]), off(prior[0]))


def test_one_camera_gives_empty(runtime):
    rng, cams, vol, theta, conf = _problem(5, 5, 1)
    vol.vis_bits[:] = 1 << 2
    obs = Observer(vol, theta, conf, GrowthConfig(), runtime)
    P = vol.grid.centres(np.argwhere(np.ones(vol.grid.shape, bool))[:200])
    o, used = obs(P, np.zeros(200, int), np.tile([0, 0, -1.0], (200, 1)))
    assert np.all(used == 0) and np.all(o == 0)


def test_two_cameras_on_a_known_line(runtime):
    """Two views of a straight 3D line: o is the line's direction, signed like the previous."""
    rng, cams, vol, theta, conf = _problem(7, 4, 1)
    P = vol.grid.centres(np.array([[6, 7, 5]]))[0]
    true = np.array([0.3, -0.5, 0.8])
    true /= np.linalg.norm(true)
    for j, c in enumerate(cams):  # paint each camera's projected line angle everywhere
        a, b = c.project(np.stack([P - 1e-3 * true, P + 1e-3 * true]))
        theta[0, j] = np.mod(np.arctan2(b[1] - a[1], b[0] - a[0]), np.pi)
        conf[0, j] = 1.0
    vol.vis_bits[:] = 0b0011  # cameras 90 deg apart (opposite ones share a plane)
    obs = Observer(vol, theta, conf, GrowthConfig(tangent_prior=0.0), runtime)  # Eq. 2 alone
    o, used = obs(P[None], np.zeros(1, int), -true[None])
    assert used[0] == 2
    assert np.degrees(np.arccos(np.clip(-o[0] @ true, -1, 1))) < 0.2


def test_opposite_cameras_are_degenerate(runtime):
    """Two cameras facing each other, seeing one 3D line: both planes hold the baseline and
    the line, so they coincide and o is empty."""
    rng, cams, vol, theta, conf = _problem(7, 4, 1)
    P = vol.grid.centres(np.array([[6, 7, 5]]))[0]
    line = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    for j, c in enumerate(cams):
        a, b = c.project(np.stack([P - 1e-3 * line, P + 1e-3 * line]))
        theta[0, j] = np.mod(np.arctan2(b[1] - a[1], b[0] - a[0]), np.pi)
    vol.vis_bits[:] = 0b0101  # cameras 0 and 2 of a four-camera ring
    conf[:] = 1.0
    obs = Observer(vol, theta, conf, GrowthConfig(tangent_prior=0.0), runtime)  # Eq. 2 alone
    o, used = obs(P[None], np.zeros(1, int), np.array([[0, 0, 1.0]]))
    assert used[0] == 0
    # with the tangent prior, the pair's (nearly) one plane and the hull's tangent plane
    # meet in a line, and that is o: the prior decides what the cameras cannot
    n, grad = hull_normal(vol, P, 0)
    assert grad > 0.5
    o, used = Observer(vol, theta, conf, GrowthConfig(tangent_prior=0.1), runtime)(
        P[None], np.zeros(1, int), np.array([[0, 0, 1.0]]))
    plane = np.cross(line, P - cams[0].center)
    plane /= np.linalg.norm(plane)
    assert used[0] == 2
    assert abs(o[0] @ plane) < 0.05 and abs(o[0] @ n) < 0.05, (o[0] @ plane, o[0] @ n)  # 3 deg


def _smooth_flow(rng, frames, n_cams, H=72, W=96):
    """Backward flow fields of a few pixels, affine in the image, stored as half."""
    yy, xx = np.mgrid[0:H, 0:W]
    flow = np.zeros((frames, n_cams, H, W, 2), np.float16)
    for f in range(1, frames):
        for j in range(n_cams):
            c = rng.normal(0, 2, 2)
            A = rng.normal(0, 0.03, (2, 2))
            flow[f, j] = np.stack([c[0] + A[0, 0] * xx + A[0, 1] * yy,
                                   c[1] + A[1, 0] * xx + A[1, 1] * yy], -1)
    return flow


def _quadratic(rows, ridge):
    """M and b from grow_observe's rows (R | t): R^T R = M + ridge I, R^T t = b."""
    R, t = rows[:, :, :3].astype(np.float64), rows[:, :, 3].astype(np.float64)
    return (np.einsum("nri,nrj->nij", R, R) - ridge * np.eye(3), np.einsum("nri,nr->ni", R, t))


def test_flow_rows_match_reference(runtime):
    cfg = GrowthConfig()
    for seed, n_cams, frames in [(21, 6, 3), (22, 4, 2)]:
        rng, cams, vol, theta, conf = _problem(seed, n_cams, frames)
        flow = _smooth_flow(rng, frames, n_cams)
        obs = Observer(vol, theta, conf, cfg, runtime, flow=flow)
        n = 400
        lo = vol.grid.origin + vol.grid.voxel_size
        hi = vol.grid.origin + (np.array(vol.grid.shape) - 1) * vol.grid.voxel_size
        P = rng.uniform(lo, hi, (n, 3))
        fr = rng.integers(0, frames, n)
        o, used, rows = obs.observe(P, fr, rng.normal(size=(n, 3)))
        M, b = _quadratic(rows, cfg.flow_ridge)
        pyr = _pyramids(theta, conf)
        flows = flow.astype(np.float64)
        checked = unseen = 0
        for i in range(n):
            ref = flow_reference(vol, pyr, flows, cams, P[i], fr[i]) if fr[i] > 0 else None
            if ref is None:
                assert np.all(rows[i] == 0), (seed, i)
                unseen += fr[i] > 0
                continue
            Mr, br = ref
            assert np.allclose(M[i], Mr, atol=2e-4), (seed, i, M[i], Mr)
            assert np.allclose(b[i], br, atol=1e-3 * np.abs(br).max() + 1e-7), (seed, i, b[i], br)
            checked += 1
        assert checked > 100 and unseen > 5, (checked, unseen)


def test_flow_rows_recover_a_known_motion(runtime):
    """Every camera's flow is the image motion of a point moved by T: the rows' least-squares
    motion D = X_0 - X_1 is -T, though each camera sees only the part across its line."""
    rng, cams, vol, theta, conf = _problem(8, 6, 2)
    P = vol.grid.centres(np.array([[6, 7, 5]]))[0]
    T = np.array([4e-3, -2.5e-3, 3e-3])
    flow = np.zeros((2, 6, 72, 96, 2), np.float16)
    for j, c in enumerate(cams):
        flow[1, j] = c.project((P - T)[None])[0] - c.project(P[None])[0]
    conf[:] = 1.0
    vol.vis_bits[:] = 0b111111
    obs = Observer(vol, theta, conf, GrowthConfig(flow_ridge=1e-7), runtime, flow=flow)
    _, used, rows = obs.observe(P[None], np.ones(1, int), np.array([[0, 0, 1.0]]))
    assert used[0] == 6
    R, t = rows[0, :, :3].astype(np.float64), rows[0, :, 3].astype(np.float64)
    D = np.linalg.lstsq(R, t, rcond=None)[0]
    assert np.linalg.norm(D + T) < 0.03 * np.linalg.norm(T), (D, T)

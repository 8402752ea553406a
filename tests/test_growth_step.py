"""The LM segment step (grow_step, grow_linearize in kernels/grow.cl) against SciPy."""

from __future__ import annotations

import numpy as np
import pytest

from hairocl.config import GrowthConfig
from hairocl.growth import SegmentStep, initial_directions
from reference_growth import energy, random_fields as _fields, random_problem as _problem, \
    residuals, solve_reference

ENERGY_RTOL, ENERGY_ATOL = 1e-3, 1e-6   # issue 5: E_kernel <= E_ref (1 + 1e-3) + 1e-6
JAC_RTOL = 2e-2                          # float32 central differences, h = 1e-3 rad


def _flow_rows(rng, H, F, ridge=1e-3):
    """Random E_F rows (R | t) as grow_observe writes them: R = L^T, L the Cholesky factor of
    a trace-one PSD matrix plus the ridge; t a few millimetres; frame 0 and a fifth of the
    rest zero (no camera saw the tip)."""
    A = rng.normal(size=(H, F, 3, rng.integers(1, 4)))
    M = A @ np.swapaxes(A, -1, -2)
    M /= np.trace(M, axis1=-2, axis2=-1)[..., None, None]
    L = np.linalg.cholesky(M + ridge * np.eye(3))
    rows = np.concatenate([np.swapaxes(L, -1, -2), rng.normal(0, 2e-3, (H, F, 3, 1))], -1)
    rows[:, 0] = 0
    rows[rng.random((H, F)) < 0.2] = 0
    return rows


# E_B^D on where the random ld (0-8 mm) is deeper than 5 mm: row 12 holds either ramp
DEPTH = {"depth_free": 5e-3, "depth_ramp": 2e-3}


@pytest.mark.parametrize("distance,alpha5,depth", [("chord", 0.0, False), ("paper", 0.0, False),
                                                   ("chord", 0.5, False), ("chord", 0.0, True)])
def test_jacobian_matches_finite_differences(runtime, distance, alpha5, depth):
    rng = np.random.default_rng(11)
    F, H = 5, 40
    vol = _fields(rng, F)
    cfg = GrowthConfig(distance=distance, alpha5=alpha5, **(DEPTH if depth else {}))
    step = SegmentStep(vol, F, cfg, runtime)
    P, prev, o, has_o, grown, segment = _problem(rng, H, F)
    P *= 0.2   # tips a fraction of a segment apart: E_F's rows stay of order one
    flow = _flow_rows(rng, H, F) * [1, 1, 1, 0.2]
    segment[:] = 5
    d = prev + rng.normal(0, 0.2, prev.shape)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    r, J, basis = step.linearize(P, prev, o, has_o, grown, segment, d, flow)
    if depth:   # the kernel's row 12 is the reference's, and E_B^D is in it
        for i in range(H):
            want = residuals(d[i], P[i], prev[i], o[i], has_o[i], grown[i], segment[i], vol,
                             cfg).reshape(F, -1)[:, 12]
            assert np.allclose(r[i, :, 12], want, rtol=1e-3, atol=2e-3), i
        ld = np.stack([vol.ld(P[:, k] + cfg.segment_length * d[:, k], k) for k in range(F)], 1)
        assert (r[:, :, 12][ld > 5.5e-3] > 0.4).all() and (ld > 5.5e-3).sum() > 20
    if alpha5 > 0:   # the kernel's E_F rows are the reference's
        for i in range(0, H, 7):
            want = residuals(d[i], P[i], prev[i], o[i], has_o[i], grown[i], segment[i], vol,
                             cfg, flow=flow[i]).reshape(F, -1)[:, 14:]
            assert np.allclose(r[i, :, 14:], want, rtol=1e-4, atol=1e-4), i
        assert np.abs(r[:, 1:, 14:]).max() > 0.1
    h = 1e-3
    checked = 0
    for k in range(F):
        for c in range(2):
            dp, dm = d.copy(), d.copy()
            e = basis[:, k, c]
            dp[:, k] = (d[:, k] + h * e) / np.linalg.norm(d[:, k] + h * e, axis=-1, keepdims=True)
            dm[:, k] = (d[:, k] - h * e) / np.linalg.norm(d[:, k] - h * e, axis=-1, keepdims=True)
            rp = step.linearize(P, prev, o, has_o, grown, segment, dp, flow)[0]
            rm = step.linearize(P, prev, o, has_o, grown, segment, dm, flow)[0]
            fd = (rp - rm) / (2 * h)                       # [H, F, NROW]
            # frame k's rows depend on d_k through columns 2, 3; frame k+1's through 0, 1
            for kk, col in ((k, 2 + c), (k + 1, c)):
                if kk >= F:
                    continue
                got, want = J[:, kk, :, col], fd[:, kk]
                # the ramps have a kink at zero: skip rows within a step of it
                smooth = np.ones_like(got, bool)
                smooth[:, 12:14] = ((np.abs(rp[:, kk, 12:14]) > 1e-4)
                                    == (np.abs(rm[:, kk, 12:14]) > 1e-4))
                err = np.abs(got - want)[smooth]
                scale = np.maximum(np.abs(want[smooth]), 1.0)
                assert np.all(err <= JAC_RTOL * scale), (k, c, kk, err.max())
                checked += smooth.sum()
    assert checked > 1000


@pytest.mark.parametrize("F,alpha5,depth", [(1, 0.0, False), (2, 0.0, False), (5, 0.0, False),
                                            (12, 0.0, False), (2, 0.3, False), (12, 0.3, False),
                                            (5, 0.0, True)])
def test_energy_no_worse_than_scipy(runtime, F, alpha5, depth):
    rng = np.random.default_rng(100 + F)
    H = 12 if F < 12 else 6
    vol = _fields(rng, F)
    cfg = GrowthConfig(max_iterations=60, tolerance=1e-9, alpha5=alpha5,
                       **(DEPTH if depth else {}))
    step = SegmentStep(vol, F, cfg, runtime)
    P, prev, o, has_o, grown, segment = _problem(rng, H, F)
    flow = _flow_rows(rng, H, F) if alpha5 > 0 else None
    if alpha5 > 0:
        P *= 0.2
        flow[..., 3] *= 0.2
    init = initial_directions(o, has_o, prev)
    d, E_kernel, iters = step(P, prev, o, has_o, grown, segment, flow=flow)
    for i in range(H):
        args = (P[i], prev[i], o[i], has_o[i], grown[i], segment[i], vol, cfg)
        fl = None if flow is None else flow[i]
        e_k = energy(d[i].astype(np.float64), *args, flow=fl)
        ref = solve_reference(init[i], *args, flow=fl)
        e_r = energy(ref, *args, flow=fl)
        assert np.isclose(e_k, E_kernel[i], rtol=1e-3, atol=1e-5), (e_k, E_kernel[i])
        assert e_k <= e_r * (1 + ENERGY_RTOL) + ENERGY_ATOL, (F, i, e_k, e_r, iters[i])
    assert np.allclose(np.linalg.norm(d, axis=-1), 1, atol=1e-5)


def _scalp_problem(rng, F: int = 3, H: int = 40):
    """Fields, a random problem and directions near the previous ones, with the random lh
    (0-6 mm) lowered 3 mm so that most tips are in a 3 mm E_B^H ramp."""
    vol = _fields(rng, F)
    vol.lh_field = vol.lh_field - np.float32(3e-3)
    P, prev, o, has_o, grown, segment = _problem(rng, H, F)
    d = prev + rng.normal(0, 0.2, prev.shape)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return vol, (P, prev, o, has_o, grown, segment), d


def test_scalp_weight_scales_only_the_scalp_row(runtime):
    """growth.scalp_weight multiplies E_B^H's weight (row 13) and nothing else, as in the
    float64 reference. The random lh (0-6 mm) is lowered 3 mm so that most tips are in its
    3 mm ramp."""
    rng = np.random.default_rng(23)
    F, H = 3, 40
    vol, (P, prev, o, has_o, grown, segment), d = _scalp_problem(rng, F, H)
    cfg1, cfg2 = (GrowthConfig(alpha4=4.0, b2=3e-3, scalp_weight=w) for w in (1.0, 0.3))
    r1 = SegmentStep(vol, F, cfg1, runtime).linearize(P, prev, o, has_o, grown, segment, d)[0]
    r2 = SegmentStep(vol, F, cfg2, runtime).linearize(P, prev, o, has_o, grown, segment, d)[0]
    on = r1[:, :, 13] > 1e-3
    assert on.sum() > 20
    assert np.allclose(r2[:, :, 13], np.sqrt(0.3) * r1[:, :, 13], rtol=1e-5, atol=1e-7)
    assert np.array_equal(np.delete(r1, 13, axis=2), np.delete(r2, 13, axis=2))
    for i in range(0, H, 5):
        want = residuals(d[i], P[i], prev[i], o[i], has_o[i], grown[i], segment[i], vol,
                         cfg2).reshape(F, -1)[:, 13]
        assert np.allclose(r2[i, :, 13], want, rtol=1e-3, atol=2e-3), i


def test_each_hairs_lift_sets_its_own_scalp_ramp(runtime):
    """A per-hair E_B^H ramp start (growth.lift_depth's, carried in the tips' w) moves row 13
    only, to what the float64 reference gives with that hair's b2, with the slope to match;
    every hair given growth.b2 is the same as no per-hair lift at all."""
    rng = np.random.default_rng(29)
    F, H = 3, 40
    vol, (P, prev, o, has_o, grown, segment), d = _scalp_problem(rng, F, H)
    cfg = GrowthConfig(b2=3e-3)
    step = SegmentStep(vol, F, cfg, runtime)
    lift = rng.uniform(0.4e-3, 2.5e-3, H)
    r0, J0, _ = step.linearize(P, prev, o, has_o, grown, segment, d)
    r1, J1, _ = step.linearize(P, prev, o, has_o, grown, segment, d, lift=lift)
    same = step.linearize(P, prev, o, has_o, grown, segment, d, lift=np.full(H, cfg.b2))
    assert np.array_equal(same[0], r0) and np.array_equal(same[1], J0)
    assert np.array_equal(np.delete(r1, 13, axis=2), np.delete(r0, 13, axis=2))
    on = r1[:, :, 13] > 1e-3
    assert on.sum() > 20 and (np.abs(r1[:, :, 13] - r0[:, :, 13]) > 1e-3).sum() > 20
    for i in range(H):
        c = GrowthConfig(b2=float(lift[i]))
        want = residuals(d[i], P[i], prev[i], o[i], has_o[i], grown[i], segment[i], vol,
                         c).reshape(F, -1)[:, 13]
        assert np.allclose(r1[i, :, 13], want, rtol=1e-3, atol=2e-3), i
    # the slope scales with 1 / b2 where the ramp is on in both
    both = on & (r0[:, :, 13] > 1e-3)
    ratio = J1[:, :, 13, 2][both] / J0[:, :, 13, 2][both]
    want = np.broadcast_to((cfg.b2 / lift)[:, None], both.shape)[both]
    big = np.abs(J0[:, :, 13, 2][both]) > 1e-3
    assert big.sum() > 10 and np.allclose(ratio[big], want[big], rtol=1e-3)


def test_depth_ramp_inside_the_surface_ramp_is_refused(runtime):
    """E_B^D and E_B^S share a residual row: a depth_free under a2 would overlap them."""
    vol = _fields(np.random.default_rng(0), 2)
    with pytest.raises(ValueError, match="depth_free"):
        SegmentStep(vol, 2, GrowthConfig(depth_free=2e-3, a2=3e-3), runtime)


def test_initial_directions_follow_eq9():
    o = np.array([[[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]])
    prev = np.array([[[0, 0, -1.0]] * 3])
    has = np.array([[False, True, False]])
    init = initial_directions(o, has, prev)
    assert np.allclose(init[0, 0], prev[0, 0]) and np.allclose(init[0, 1], o[0, 1])
    assert np.allclose(init[0, 2], o[0, 1])   # carried from k - 1


@pytest.mark.parametrize("F", [1, 3])
def test_flow_term_without_rows_adds_nothing(runtime, F):
    """E_F on with no rows (a static capture, or no camera saw any tip): the step is the
    step without it (and reads no rows it was not given)."""
    rng = np.random.default_rng(40 + F)
    vol = _fields(rng, F)
    P, prev, o, has_o, grown, segment = _problem(rng, 16, F)
    d0, E0, _ = SegmentStep(vol, F, GrowthConfig(), runtime)(P, prev, o, has_o, grown, segment)
    d1, E1, _ = SegmentStep(vol, F, GrowthConfig(alpha5=0.5), runtime)(P, prev, o, has_o, grown,
                                                                       segment, flow=None)
    assert np.allclose(d0, d1, atol=1e-6) and np.allclose(E0, E1, rtol=1e-5, atol=1e-7)

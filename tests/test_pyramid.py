"""The orientation pyramid: levels against a NumPy reference, disk lookups against brute force."""

from __future__ import annotations

import numpy as np
import pytest

from hairocl.pyramid import build_pyramid, level_shapes

LEVEL_TOL = 1e-5      # float32 means of means of unit-scale values
# A box pyramid read trilinearly approximates a disk. On smooth fields (features of
# 30-40 px) it was measured within 1.0 deg and 2% of the brute-force disk mean up to
# rho = 15 px (3.2 deg, 5% at 30 px); the tolerances leave room for other seeds.
DISK_ANGLE_DEG = 2.0
DISK_WEIGHT_RTOL = 0.03


def _reference_levels(theta, conf):
    lv = [np.stack([conf * np.cos(2 * theta), conf * np.sin(2 * theta), conf,
                    np.zeros_like(conf)], axis=-1).astype(np.float64)]
    for h, w in level_shapes(*theta.shape)[1:]:
        s = lv[-1]
        sh, sw = s.shape[:2]
        ys = np.minimum(np.arange(2 * h), sh - 1)
        xs = np.minimum(np.arange(2 * w), sw - 1)
        t = s[ys][:, xs]
        lv.append(0.25 * (t[0::2, 0::2] + t[0::2, 1::2] + t[1::2, 0::2] + t[1::2, 1::2]))
    return lv


def test_levels_match_reference(runtime):
    rng = np.random.default_rng(3)
    theta = rng.uniform(0, np.pi, (37, 53)).astype(np.float32)
    conf = rng.uniform(0, 5, (37, 53)).astype(np.float32)
    got = build_pyramid(theta, conf, runtime).read()
    ref = _reference_levels(theta.astype(np.float64), conf.astype(np.float64))
    assert len(got) == len(ref) and got[-1].shape[:2] == (1, 1)
    for g, r in zip(got, ref):
        assert np.abs(g - r).max() < LEVEL_TOL * max(1.0, np.abs(r).max())


def _smooth_field(h, w, rng):
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    theta = np.mod(0.6 + 0.8 * np.sin(xx / 37.0) + 0.5 * np.cos(yy / 29.0), np.pi)
    conf = 2.0 + np.sin(xx / 23.0 + 1.0) * np.cos(yy / 31.0)
    return theta, conf


@pytest.mark.parametrize("rho", [1.0, 2.5, 6.0, 15.0])
def test_disk_lookup_against_brute_force(runtime, rho):
    rng = np.random.default_rng(int(rho * 10))
    h, w = 120, 160
    theta, conf = _smooth_field(h, w, rng)
    pyr = build_pyramid(theta.astype(np.float32), conf.astype(np.float32), runtime)
    u = rng.uniform(rho + 2, w - rho - 3, 200)
    v = rng.uniform(rho + 2, h - rho - 3, 200)
    got = pyr.lookup(u, v, np.full(200, rho))
    yy, xx = np.mgrid[0:h, 0:w]
    c2, s2 = conf * np.cos(2 * theta), conf * np.sin(2 * theta)
    for i in range(200):
        disk = (xx - u[i]) ** 2 + (yy - v[i]) ** 2 <= max(rho, 0.5) ** 2
        if not disk.any():
            continue
        ref = np.array([c2[disk].mean(), s2[disk].mean(), conf[disk].mean()])
        a_got = 0.5 * np.arctan2(got[i, 1], got[i, 0])
        a_ref = 0.5 * np.arctan2(ref[1], ref[0])
        d = np.degrees(abs((a_got - a_ref + np.pi / 2) % np.pi - np.pi / 2))
        assert d < DISK_ANGLE_DEG, (i, d)
        assert abs(got[i, 2] - ref[2]) <= DISK_WEIGHT_RTOL * ref[2]

"""Accuracy of the per-image maps against a synthetic capture's ground truth.

The true image orientation at a pixel is the projected tangent of the nearest visible
ground-truth segment there (the scalp/head mesh hides what is behind it). Used by the
benchmark and the tests; every function works on any capture with ``groundtruth/``.
"""

from __future__ import annotations

import numpy as np

from .capture import Capture
from .orientation import angle_error_deg


def true_orientation(capture: Capture, j: int, k: int) -> np.ndarray:
    """[H, W] angle in [0, pi) of the nearest visible true strand per pixel (NaN where none)."""
    gt = capture.groundtruth()
    if gt is None:
        raise ValueError(f"{capture.path}: no groundtruth/strands.npz")
    cam = capture.cameras[j]
    pos = gt["positions"][:, k]
    a, b = pos[:, :-1].reshape(-1, 3), pos[:, 1:].reshape(-1, 3)
    ok = np.isfinite(a[:, 0]) & np.isfinite(b[:, 0])
    a, b = a[ok], b[ok]
    mid = 0.5 * (a + b)
    uv, z = cam.project(mid, return_depth=True)
    ua, ub = cam.project(a), cam.project(b)
    keep = (z > 0) & cam.in_image(uv)
    to_cam = cam.center - mid
    dist = np.linalg.norm(to_cam, axis=1)
    dirs = to_cam / dist[:, None]
    hidden = np.zeros(len(mid), bool)
    idx = np.nonzero(keep)[0]
    if len(idx):
        locs, rays, _ = capture.scalp.ray.intersects_location(
            mid[idx] + dirs[idx] * 1e-4, dirs[idx], multiple_hits=False)
        if len(rays):
            hit_d = np.linalg.norm(locs - mid[idx][rays], axis=1)
            hidden[idx[rays[hit_d < dist[idx][rays]]]] = True
    keep &= ~hidden
    d = (ub - ua)[keep]
    ang = np.mod(np.arctan2(d[:, 1], d[:, 0]), np.pi)
    px = np.rint(uv[keep]).astype(np.int64)
    flat = px[:, 1] * cam.width + px[:, 0]
    order = np.argsort(-z[keep], kind="stable")  # far first: the nearest is written last
    out = np.full(cam.height * cam.width, np.nan)
    out[flat[order]] = ang[order]
    return out.reshape(cam.height, cam.width)


def _view(cam, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where a camera sees points: in front of it and in its image (ok [P]), on which pixel
    (flat index [P], clipped to the image) and at what depth (z [P])."""
    uv, z = cam.project(points, return_depth=True)
    ok = (z > 0) & cam.in_image(uv)
    uv = np.clip(np.nan_to_num(uv), -1, max(cam.width, cam.height))  # no overflowing cast
    px = np.rint(uv).astype(np.int64)
    flat = (np.clip(px[:, 1], 0, cam.height - 1) * cam.width
            + np.clip(px[:, 0], 0, cam.width - 1))
    return ok, flat, z


def _in_mask(capture: Capture, j: int, k: int, points: np.ndarray, ok: np.ndarray,
             flat: np.ndarray) -> np.ndarray:
    """bool [P]: seen by camera j (ok), not hidden by the scalp mesh, on a hair pixel of its
    frame-k labels. Rays are cast only from the points on hair pixels."""
    c = capture.cameras[j]
    ok = ok & (capture.mask(j, k).reshape(-1)[flat] == 2)
    idx = np.nonzero(ok)[0]
    if len(idx):
        d = c.center - points[idx]
        dist = np.linalg.norm(d, axis=1)
        d /= dist[:, None]
        locs, rays, _ = capture.scalp.ray.intersects_location(
            points[idx] + d * 1e-4, d, multiple_hits=False)
        if len(rays):
            hidden = np.linalg.norm(locs - points[idx][rays], axis=1) < dist[rays]
            ok[idx[rays[hidden]]] = False
    return ok


def views(capture: Capture, points: np.ndarray) -> list:
    """Per camera, where it sees points: _view's (ok, flat, z), computed once for
    seen_by_masks and seen_by_views."""
    return [_view(c, points) for c in capture.cameras]


def seen_by_masks(capture: Capture, points: np.ndarray, k: int,
                  in_view: list | None = None) -> np.ndarray:
    """bool [P, C]: in the camera's view, not hidden by the scalp mesh, on a hair pixel of
    that camera's frame-k labels (the capture's masks). in_view: views(capture, points)."""
    in_view = views(capture, points) if in_view is None else in_view
    out = np.zeros((len(points), capture.n_cameras), bool)
    for j, (ok, flat, _) in enumerate(in_view):
        out[:, j] = _in_mask(capture, j, k, points, ok, flat)
    return out


HAIR_DEPTH_TOL = 3e-3   # m: a true point within this of the nearest hair along its pixel is seen


def seen_by_views(capture: Capture, points: np.ndarray, k: int,
                  masks: np.ndarray | None = None, tol: float = HAIR_DEPTH_TOL,
                  in_view: list | None = None) -> np.ndarray:
    """bool [P, C]: seen_by_masks (or the given masks), and not behind other hair: within tol
    of the nearest of the points (the true hair of frame k, densely sampled) that fall on the
    same pixel. A hair mask says where hair is; this says which hair a camera sees.
    in_view: views(capture, points)."""
    in_view = views(capture, points) if in_view is None else in_view
    seen = np.zeros((len(points), capture.n_cameras), bool)
    for j, (c, (ok, flat, z)) in enumerate(zip(capture.cameras, in_view)):
        front = np.full(c.height * c.width, np.inf)
        np.minimum.at(front, flat[ok], z[ok])
        vis = ok & (z <= front[flat] + tol)
        seen[:, j] = vis & (_in_mask(capture, j, k, points, ok, flat) if masks is None
                            else masks[:, j])
    return seen


SEEN_BY = 2   # cameras: true hair counts as seen when this many see it (the recall's rule)


def seen_twice(capture: Capture, points: np.ndarray, k: int,
               cameras: int = SEEN_BY) -> tuple[np.ndarray, np.ndarray]:
    """(masked, seen), bool [P] each: on the hair masks of at least `cameras` cameras, and
    seen by that many (seen_by_views: not behind other hair). points: the whole true hair of
    frame k, densely sampled, since the hair hides itself; seen is a subset of masked."""
    in_view = views(capture, points)
    in_masks = seen_by_masks(capture, points, k, in_view)
    seen = seen_by_views(capture, points, k, in_masks, in_view=in_view)
    return in_masks.sum(axis=1) >= cameras, seen.sum(axis=1) >= cameras


def orientation_error(capture: Capture, theta: np.ndarray, confidence: np.ndarray,
                      labels: np.ndarray, j: int, k: int) -> np.ndarray:
    """Angle errors (deg) over hair pixels with a true strand, in the top half of confidence."""
    truth = true_orientation(capture, j, k)
    hair = (labels == 2) & np.isfinite(truth) & (confidence > 0)
    if not hair.any():
        return np.zeros(0)
    top = hair & (confidence >= np.median(confidence[hair]))
    return angle_error_deg(theta[top], truth[top])


def segmentation_iou(labels: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(hair IoU, silhouette IoU) of label images against true labels."""
    def iou(a, b):
        u = np.sum(a | b)
        return float(np.sum(a & b) / u) if u else 1.0
    return iou(labels == 2, truth == 2), iou(labels > 0, truth > 0)


def line_image(theta: float, size: int, period: float, rng: np.random.Generator,
               noise: float = 0.05) -> np.ndarray:
    """A noisy grating whose lines run at angle theta (from +x towards +y)."""
    yy, xx = np.mgrid[0:size, 0:size].astype(float)
    c = size / 2
    t = -(xx - c) * np.sin(theta) + (yy - c) * np.cos(theta)   # across the lines
    return 0.5 + 0.4 * np.cos(2 * np.pi * t / period) + rng.normal(0, noise, (size, size))


def line_angle_errors(device=None, config=None, period: float = 6.0, seed: int = 7):
    """Angle errors (deg) [180, pixels] and confidences on gratings at 0..179 degrees.

    The central 16 x 16 pixels of a 48 x 48 grating, far from the clamped border.
    """
    from .orientation import orientation_maps
    rng = np.random.default_rng(seed)
    degs = np.arange(180)
    imgs = np.stack([line_image(np.radians(a), 48, period, rng) for a in degs]).astype(np.float32)
    maps = orientation_maps(imgs, config=config, device=device)
    c = slice(16, 32)
    est = maps.theta[:, c, c].reshape(180, -1)
    conf = maps.confidence[:, c, c].reshape(180, -1)
    return angle_error_deg(est, np.radians(degs)[:, None]), conf

"""NumPy float64 reference of Eq. 1-2 (visibility, disk averages, planes, eigenvector) and
of the position term's flow rows."""

from __future__ import annotations

import numpy as np


def pyr_disk(levels: list[np.ndarray], u: float, v: float, rho: float) -> np.ndarray:
    """The pyramid's disk average: level log2(rho), bilinear within, linear between levels."""
    L = np.clip(np.log2(max(rho, 1.0)), 0, len(levels) - 1)
    l0 = int(np.floor(L))
    l1 = min(l0 + 1, len(levels) - 1)
    f = L - l0

    def bil(lv, s):
        return bilinear(lv, (u + 0.5) * s - 0.5, (v + 0.5) * s - 0.5)

    return bil(levels[l0], 2.0 ** -l0) * (1 - f) + bil(levels[l1], 2.0 ** -l1) * f


def plane_normal(cam, uv: np.ndarray, theta: float, step: float = 0.25) -> np.ndarray:
    """Normal of the plane through the camera centre and the image line at uv, angle theta:
    the cross product of the rays through two points of the line (distortion undone)."""
    e = np.array([np.cos(theta), np.sin(theta)])
    r = cam.pixel_rays(np.stack([uv - step * e, uv + step * e]))
    n = np.cross(r[0], r[1])
    return n / np.linalg.norm(n)


def seeing_cameras(volume, pyramids, cams, P, frame, coherence_power=1.0):
    """Eq. 1's cameras at P: (camera, pixel, weight, line angle) for each whose visibility
    bit is set, that images P, and whose disk average has a direction. The weight is the
    disc's mean confidence times its coherence to coherence_power."""
    vis = volume.visible(P[None], frame)[0]
    rho = abs(float(volume.ld(P[None], frame)[0]))
    for j, c in enumerate(cams):
        if not vis[j]:
            continue
        uv, z = c.project(P[None], return_depth=True)
        uv, z = uv[0], z[0]
        if not (z > 1e-9 and c.in_image(uv[None])[0]):
            continue
        a = pyr_disk(pyramids[frame][j], uv[0], uv[1], max(rho * c.K[0, 0] / z, 1.0))
        w = np.hypot(a[0], a[1])
        if w > 0 and coherence_power != 1.0:
            w *= (w / a[2]) ** (coherence_power - 1.0)
        if w > 0:
            yield j, c, uv, w, 0.5 * np.arctan2(a[1], a[0])


def hull_normal(volume, P, frame):
    """(n, |grad ld|): the unit gradient of ld at P (Volume.gradient: central differences
    half a voxel either side, as the kernel takes them) and its length (about 1 off the
    hull's medial axis, near 0 on it)."""
    g = np.asarray(volume.gradient("ld", P[None], frame)[0], np.float64)
    gl = np.linalg.norm(g)
    return (g / gl if gl > 0 else g), gl


def observe_reference(volume, pyramids, cams, P, frame, prev, degeneracy, tangent_prior=0.0,
                      coherence_power=1.0, trust=None, tangent_views=0):
    """o (or None), cameras used, and the eigenvalue gap; pyramids[frame][camera] = levels.
    tangent_prior mu adds mu n n^T (n: hull_normal, where |grad ld| > 1/4) to M / tr M;
    with tangent_views V > 0, mu max(1, V / (cameras used)) instead.
    trust = (depth, decay): deeper than depth inside the hull, o becomes w o + (1 - w) prev
    (prev normalised), normalised, w = exp(-(ld - depth) / decay)."""
    M = np.zeros((3, 3))
    used = 0
    for _, c, uv, w, theta in seeing_cameras(volume, pyramids, cams, P, frame, coherence_power):
        n = plane_normal(c, uv, theta)
        M += w * np.outer(n, n)
        used += 1
    if used < 2 or np.trace(M) <= 0:
        return None, used, 0.0
    A = M / np.trace(M)
    if tangent_prior > 0:
        n, grad = hull_normal(volume, P, frame)
        if grad > 0.25:
            mu = tangent_prior * (max(1.0, tangent_views / used) if tangent_views > 0 else 1.0)
            A = A + mu * np.outer(n, n)
    lam, vec = np.linalg.eigh(A)
    gap = lam[1] - lam[0]
    if gap < degeneracy:
        return None, used, gap
    o = vec[:, 0]
    o = o if o @ prev >= 0 else -o
    ld = float(volume.ld(P[None], frame)[0])
    if trust is not None and ld > trust[0] and np.linalg.norm(prev) > 0:
        w = np.exp(-(ld - trust[0]) / trust[1])
        o = w * o + (1 - w) * prev / np.linalg.norm(prev)
        o /= np.linalg.norm(o)
    return o, used, gap


def bilinear(img: np.ndarray, u: float, v: float) -> np.ndarray:
    """Clamp-to-edge bilinear read of an [H, W, ...] array at pixel (u, v)."""
    h, w = img.shape[:2]
    x, y = np.clip(u, 0, w - 1), np.clip(v, 0, h - 1)
    x0, y0 = min(int(np.floor(x)), w - 1), min(int(np.floor(y)), h - 1)
    x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
    fx, fy = x - x0, y - y0
    return ((img[y0, x0] * (1 - fx) + img[y0, x1] * fx) * (1 - fy)
            + (img[y1, x0] * (1 - fx) + img[y1, x1] * fx) * fy)


def flow_reference(volume, pyramids, flows, cams, P, frame, step: float = 1e-5,
                   coherence_power=1.0):
    """E_F's quadratic at P in frame k >= 1, or None where no camera sees P: M (trace one)
    and b, so that sum_j w_j (n_j . D - s_j)^2 / sum w = D^T M D - 2 b . D + const, with
    s_j camera j's backward flow across its line over the pixels per metre that moving
    along n_j gives (central differences of the projection); flows[k][j] = [H, W, 2]."""
    M, b, wsum = np.zeros((3, 3)), np.zeros(3), 0.0
    for j, c, uv, w, theta in seeing_cameras(volume, pyramids, cams, P, frame, coherence_power):
        n = plane_normal(c, uv, theta)
        e = np.array([-np.sin(theta), np.cos(theta)])
        du = (c.project((P + step * n)[None])[0] - c.project((P - step * n)[None])[0]) / (2 * step)
        s = e @ bilinear(flows[frame][j], uv[0], uv[1]) / (e @ du)
        M += w * np.outer(n, n)
        b += w * s * n
        wsum += w
    if wsum <= 0:
        return None
    return M / wsum, b / wsum

"""A groom on the synthetic head and its motion in a fan's wind.

Strands are chains of unit tangents of one fixed segment length; motion rotates the
tangents (never the lengths) and re-integrates from the fixed root, pushing points out
of the head, so every segment keeps its length exactly in every frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .head import EllipsoidHead

STYLES = ("straight", "wavy", "curly", "long", "bangs", "ponytail")
LONG = 2.2             # 'long': this many times the preset's length, hanging past the chin
BANGS_ANGLE = 55.0     # deg: 'bangs' roots this close to the face direction comb forwards
PONYTAIL_RADIUS = 0.012  # m: 'ponytail' strands run over the scalp to within this of the tie
COLLISION_MARGIN = 1.5e-3  # m: strands stay this far outside the head


@dataclass
class Groom:
    """Rest-shape tangents and per-strand attributes (NaN past a strand's end)."""

    roots: np.ndarray        # [S, 3]
    tangents: np.ndarray     # [S, P-1, 3] rest tangents
    point_count: np.ndarray  # [S] points per strand
    segment_length: float
    colours: np.ndarray      # [S, 3] linear RGB base colour
    phase: np.ndarray        # [S] motion phase


def _orthonormal(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to each unit vector in t."""
    a = np.where(np.abs(t[:, 2:3]) < 0.9, np.array([[0, 0, 1.0]]), np.array([[1.0, 0, 0]]))
    e1 = np.cross(t, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(t, e1)


def sample_roots(head: EllipsoidHead, n: int, rng: np.random.Generator) -> np.ndarray:
    """n root positions spread over the scalp region (area-weighted rejection sampling)."""
    out: list[np.ndarray] = []
    need = n
    while need > 0:
        d = rng.normal(size=(max(4 * need, 64), 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        p = head.surface_point(d)
        # the radial map from the sphere stretches area by roughly |p-c|^2 / r_n: keep
        # each point with that relative probability so the density is even on the head
        g = np.linalg.norm((p - head.centre) / head.radii ** 2, axis=1)
        w = np.sum((p - head.centre) ** 2, axis=1) * g
        keep = head.in_scalp(p) & (rng.random(len(p)) < w / w.max())
        out.append(p[keep][:need])
        need -= int(min(keep.sum(), need))
    return np.concatenate(out)[:n]


def _downhill(head: EllipsoidHead, roots: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Unit tangents pointing down the scalp; at the crown, away from it (to the back at the pole)."""
    up = head.up
    down = -up - (normals @ -up)[:, None] * normals
    radial = roots - head.centre
    radial = radial - (radial @ up)[:, None] * up
    small = np.linalg.norm(radial, axis=1) < 1e-6
    radial[small] = -head.face
    radial = radial - np.sum(radial * normals, axis=1, keepdims=True) * normals
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    n_down = np.linalg.norm(down, axis=1, keepdims=True)
    w = np.clip(n_down / 0.3, 0, 1)
    t = w * down / np.maximum(n_down, 1e-12) + (1 - w) * radial
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def _style_tangent(base: np.ndarray, style: str, s: float, phase: np.ndarray,
                   side: np.ndarray, amp: np.ndarray) -> np.ndarray:
    if style == "straight":
        return base
    if style == "wavy":
        ang = amp * np.sin(2 * np.pi * s / 0.028 + phase)
        ax = np.cross(base, side)
        ax /= np.maximum(np.linalg.norm(ax, axis=1, keepdims=True), 1e-12)
        t = base * np.cos(ang)[:, None] + np.cross(ax, base) * np.sin(ang)[:, None]
    else:  # curly: a helix about the drooping direction
        e1, e2 = _orthonormal(base)
        psi = 2 * np.pi * s / 0.014 + phase
        beta = 1.6 * amp
        t = base * np.cos(beta)[:, None] + (e1 * np.cos(psi)[:, None] + e2 * np.sin(psi)[:, None]) \
            * np.sin(beta)[:, None]
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def make_groom(head: EllipsoidHead, n: int, style: str, length: float, segment: float,
               rng: np.random.Generator) -> Groom:
    """Strands grown from the scalp with gravity droop and a style, kept off the head."""
    if style not in STYLES:
        raise ValueError(f"style '{style}' is not one of {', '.join(STYLES)}")
    roots = sample_roots(head, n, rng)
    normals = head.normal(roots)
    if style in ("long", "ponytail"):   # a tail needs hair long enough to reach the tie
        length *= LONG
    lengths = length * rng.uniform(0.75, 1.2, size=n)
    counts = np.maximum(2, np.round(lengths / segment).astype(int) + 1)
    P = int(counts.max())
    up = head.up
    droop = rng.uniform(18.0, 30.0, size=n)     # 1/m: how fast strands turn downwards
    phase = rng.uniform(0, 2 * np.pi, size=n)
    amp = rng.uniform(0.25, 0.45, size=n)
    side = np.cross(normals, up)
    side = np.where(np.linalg.norm(side, axis=1, keepdims=True) < 1e-6, np.array([[1.0, 0, 0]]), side)
    side /= np.linalg.norm(side, axis=1, keepdims=True)

    base = normals * 0.35 + _downhill(head, roots, normals)
    front = np.zeros(n, bool)
    if style == "bangs":  # the front of the scalp combed forwards and down over the forehead
        d = roots - head.centre
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        front = np.degrees(np.arccos(np.clip(d @ head.face, -1, 1))) < BANGS_ANGLE
        base[front] = head.face * 0.9 + normals[front] * 0.4 - up * 0.1
        droop[front] *= 0.5           # combed forwards, they fall later
    base /= np.linalg.norm(base, axis=1, keepdims=True)
    tie = head.centre - head.face * head.radii[1] * 1.02 + up * head.radii[2] * 0.1
    p = head.push_out(roots + normals * 1e-4, COLLISION_MARGIN * 0.2)
    tangents = np.full((n, P - 1, 3), np.nan)
    tied = np.zeros(n, bool)
    for i in range(P - 1):
        s = i * segment
        t = _style_tangent(base, "straight" if style in ("long", "bangs", "ponytail") else style,
                           s, phase, side, amp)
        if style == "ponytail":   # over the scalp to the tie, then down as one tail
            to_tie = tie - p
            dist = np.linalg.norm(to_tie, axis=1)
            tied |= dist < PONYTAIL_RADIUS
            nrm = head.normal(p)
            over = to_tie - np.sum(to_tie * nrm, axis=1, keepdims=True) * nrm * 0.7
            over /= np.maximum(np.linalg.norm(over, axis=1, keepdims=True), 1e-12)
            tail = -up + 0.25 * (p - tie) / np.maximum(dist, 1e-6)[:, None] - head.face * 0.3
            tail /= np.linalg.norm(tail, axis=1, keepdims=True)
            t = np.where(tied[:, None], tail, over)
        q = p + segment * t
        for _ in range(3):  # keep the new point off the head, at the same distance
            q = head.push_out(q, COLLISION_MARGIN * min(1.0, (i + 1) / 3))
            t = q - p
            t /= np.linalg.norm(t, axis=1, keepdims=True)
            q = p + segment * t
        alive = i < counts - 1
        tangents[alive, i] = t[alive]
        p = np.where(alive[:, None], q, p)
        base = base - up * (droop * segment)[:, None]
        base /= np.linalg.norm(base, axis=1, keepdims=True)
        # the base direction follows the collision-corrected strand so it slides on the head
        base = 0.85 * base + 0.15 * t
        base /= np.linalg.norm(base, axis=1, keepdims=True)

    palette = np.array([[0.18, 0.10, 0.05], [0.30, 0.17, 0.08], [0.45, 0.28, 0.13],
                        [0.12, 0.07, 0.04], [0.55, 0.36, 0.17], [0.38, 0.15, 0.07]])
    colours = palette[rng.integers(0, len(palette), size=n)] * rng.uniform(0.7, 1.3, size=(n, 1))
    return Groom(roots, tangents, counts, segment, np.clip(colours, 0, 1), phase)


def wind_rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] about one unit axis by many angles (Rodrigues)."""
    k = axis / np.linalg.norm(axis)
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = np.asarray(angle)[..., None, None]
    return np.eye(3) + np.sin(a) * Kx + (1 - np.cos(a)) * (Kx @ Kx)


def animate_frame(groom: Groom, head: EllipsoidHead, k: int, fps: float, wind: np.ndarray,
                  strength: float = 0.45, frequency: float = 1.3,
                  strand_phase: float = 0.3) -> np.ndarray:
    """Positions [S, P, 3] of frame k in a gusting wind: tips move centimetres, roots stay.

    strand_phase scales each strand's own phase offset from the travelling wave (0: strands
    move as one coherent wave; 0.3, the presets', makes neighbours nearly independent)."""
    S, Pm1, _ = groom.tangents.shape
    seg = groom.segment_length
    axis = np.cross(wind, head.up)
    axis /= np.linalg.norm(axis)
    s = np.arange(Pm1) * seg
    total = (groom.point_count - 1) * seg
    frac = np.clip(s[None, :] / np.maximum(total[:, None], 1e-9), 0, 1)  # [S, P-1]
    # coherent phase: neighbours move together (a wave travelling with the wind)
    wave = 18.0 * (groom.roots @ (wind / np.linalg.norm(wind))) + strand_phase * groom.phase
    tsec = k / fps
    gust = 0.55 + 0.45 * np.sin(2 * np.pi * frequency * tsec + wave)  # [S]
    flutter = 0.08 * np.sin(2 * np.pi * 2.7 * frequency * tsec + 2 * wave)[:, None] * frac
    angle = strength * gust[:, None] * frac ** 1.3 + flutter        # [S, P-1]
    R = wind_rotation(axis, angle)                                  # [S, P-1, 3, 3]
    t = np.einsum("spij,spj->spi", R, groom.tangents)
    out = np.full((S, Pm1 + 1, 3), np.nan)
    p = groom.roots.copy()
    out[:, 0] = p
    for i in range(Pm1):
        ti = t[:, i]
        alive = np.isfinite(ti[:, 0])
        ti = np.where(alive[:, None], ti, 0.0)
        q = p + seg * ti
        for _ in range(3):
            q = head.push_out(q, COLLISION_MARGIN * min(1.0, (i + 1) / 3))
            d = q - p
            d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
            q = p + seg * d
        q = np.where(alive[:, None], q, np.nan)
        out[:, i + 1] = q
        p = np.where(alive[:, None], q, p)
    return out


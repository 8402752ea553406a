"""A groom made elsewhere, placed in the synthetic world and made ready to animate.

The world of ``hairocl.synth`` is metres, +z up, the face towards -y, the head near
(0, 0, 1.6). A groom file comes in its own units and axes: it is scaled, turned so that
its up and face axes match, and moved so that its hair sits where the rig looks. Strands
are checked (root first, no zero length), guides densified with follow hairs, and every
strand resampled to the ground truth's fixed segment length, which is what
:func:`hairocl.synth.groom.animate_frame` moves.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .groom import Groom
from .head import EllipsoidHead, MeshHead
from .readers import Curves, GroomError, read_groom, read_head

NEAR_HAIR = 0.03    # (m) a head or body mesh is kept this far around the hair's box for
#                     collisions and scalp.obj (_near_hair); the views render all of it

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
WORLD_CENTRE = np.array([0.0, 0.0, 1.6])   # the synthetic head's centre
FOLLOW_RADIUS = 4e-3                        # m: follow hairs lie within this of their guide's root
FOLLOW_TIP_SPREAD = 1.5                     # the offset grows to (1 + this) x at the tip


@dataclass
class PlacedGroom:
    """Strands in world metres (list of [n, 3], root first), the head, and what was done."""

    strands: list[np.ndarray]
    head: EllipsoidHead
    flipped: int
    dropped: int
    guides: int


def parse_units(units: str | float) -> float:
    """Metres per file unit: 'm', 'cm', 'mm' or a number."""
    if isinstance(units, (int, float)):
        v = float(units)
    elif str(units).strip().lower() in UNITS:
        return UNITS[str(units).strip().lower()]
    else:
        try:
            v = float(units)
        except ValueError:
            raise ValueError(f"units '{units}': expected m, cm, mm or metres per unit") from None
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"units {units}: metres per unit must be positive")
    return v


def axis(spec: str) -> np.ndarray:
    """'+y', '-z', … as a unit vector."""
    s = str(spec).strip().lower()
    if len(s) == 1:
        s = "+" + s
    if len(s) != 2 or s[0] not in "+-" or s[1] not in "xyz":
        raise ValueError(f"axis '{spec}': expected one of +x, -x, +y, -y, +z, -z")
    v = np.zeros(3)
    v["xyz".index(s[1])] = 1.0 if s[0] == "+" else -1.0
    return v


def world_rotation(up: np.ndarray, face: np.ndarray) -> np.ndarray:
    """The rotation taking the file's up to +z and its face direction to -y."""
    up = up / np.linalg.norm(up)
    face = face - np.dot(face, up) * up
    if np.linalg.norm(face) < 1e-9:
        raise ValueError("the face axis must not be the up axis")
    face /= np.linalg.norm(face)
    src = np.stack([np.cross(face, up), face, up])      # rows: x', y' (face), z' (up)
    dst = np.stack([np.cross([0, -1.0, 0], [0, 0, 1.0]), [0, -1.0, 0], [0, 0, 1.0]])
    return dst.T @ src


def _resample(pts: np.ndarray, step: float) -> np.ndarray:
    """A polyline at a fixed arclength step (the last point at the whole steps' end)."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = int(np.floor(s[-1] / step)) + 1
    t = np.arange(n) * step
    return np.stack([np.interp(t, s, pts[:, i]) for i in range(3)], axis=1)


def _tip_first(strands: list[np.ndarray], head: EllipsoidHead | None) -> bool:
    """Whether one file stores its strands tip first. With a head: its strands' first
    points lie farther from the head's surface than their last (medians; a hanging tip
    may touch the shoulders, so one strand says little). Without: its last points lie on
    a tighter surface (smaller spread about their centre) than its first."""
    first = np.array([s[0] for s in strands])
    last = np.array([s[-1] for s in strands])
    if head is not None:
        d0 = np.median(np.abs(head.implicit(first) - 1.0))
        d1 = np.median(np.abs(head.implicit(last) - 1.0))
        return bool(d1 < 0.5 * d0)
    spread = lambda p: np.median(np.linalg.norm(p - np.median(p, 0), axis=1))  # noqa: E731
    return bool(spread(last) < 0.7 * spread(first))


def fit_head(roots: np.ndarray) -> EllipsoidHead:
    """A head for a groom that comes without one (world axes: +z up): an ellipsoid as wide
    and deep as the roots, whose top is the highest root, a human head's height for its
    width. The hair grows out of it; collisions and the capture's scalp mesh use it."""
    lo, hi = roots.min(0), roots.max(0)
    rx, ry = max((hi[0] - lo[0]) / 2, 0.05), max((hi[1] - lo[1]) / 2, 0.06)
    rz = 1.2 * max(rx, ry)
    centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] - rz])
    return EllipsoidHead(centre=centre, radii=np.array([rx, ry, rz]) * 0.98)


def follow_hairs(strands: list[np.ndarray], n: int, rng: np.random.Generator,
                 radius: float = FOLLOW_RADIUS) -> list[np.ndarray]:
    """Each guide and n follow hairs beside it: a random offset in the guide's root plane,
    carried along the strand perpendicular to it and widening towards the tip."""
    if n <= 0:
        return strands
    out = []
    for s in strands:
        out.append(s)
        t0 = s[min(1, len(s) - 1)] - s[0]
        t0 = t0 / max(np.linalg.norm(t0), 1e-12)
        a = np.array([1.0, 0, 0]) if abs(t0[0]) < 0.9 else np.array([0, 1.0, 0])
        e1 = np.cross(t0, a)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(t0, e1)
        tang = np.gradient(s, axis=0)
        tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-12)
        frac = np.linspace(0, 1, len(s))[:, None]
        for _ in range(n):
            r = radius * np.sqrt(rng.random())
            phi = rng.uniform(0, 2 * np.pi)
            off = r * (np.cos(phi) * e1 + np.sin(phi) * e2)
            o = off[None, :] * (1 + FOLLOW_TIP_SPREAD * frac)
            o = o - np.sum(o * tang, axis=1, keepdims=True) * tang
            out.append(s + o)
    return out


def place_groom(files: list[str | Path], head_mesh: str | Path | None = None,
                units: str | float = "m", up: str = "+z", face: str = "-y",
                follow: int = 0, segment: float = 2e-3, seed: int = 0) -> PlacedGroom:
    """Read groom files (one groom, several layers), put them in the synthetic world and
    resample every strand at ``segment`` metres."""
    scale = parse_units(units)
    R = world_rotation(axis(up), axis(face))
    curves: list[Curves] = [read_groom(f) for f in files]
    layer = np.concatenate([np.full(len(c), i) for i, c in enumerate(curves)])
    strands = [s for c in curves for s in c.strands()]
    guides = len(strands)
    strands = [(s * scale) @ R.T for s in strands]
    mesh = None
    if head_mesh is not None:
        mesh = read_head(head_mesh)
        mesh.vertices = (np.asarray(mesh.vertices) * scale) @ R.T
    lengths = np.array([np.sum(np.linalg.norm(np.diff(s, axis=0), axis=1)) for s in strands])
    keep = lengths > 2 * segment
    dropped = int((~keep).sum())
    if dropped:
        warnings.warn(f"{files[0]}: {dropped} of {len(strands)} strands are shorter than "
                      f"{2 * segment * 1e3:g} mm (zero length): dropped", stacklevel=2)
    strands = [s for s, k in zip(strands, keep) if k]
    layer = layer[keep]
    if not strands:
        raise GroomError(files[0], "every strand has zero length")
    # move the hair to the world's head position: its roots' box centre at the head centre
    roots = np.array([s[0] for s in strands])
    shift = WORLD_CENTRE - (roots.min(0) + roots.max(0)) / 2
    strands = [s + shift for s in strands]
    if mesh is not None:
        mesh.vertices = np.asarray(mesh.vertices) + shift
        near = _near_hair(mesh, strands)
        cut = len(mesh.faces) - len(near.faces)
        if cut:
            warnings.warn(f"{head_mesh}: {cut} of {len(mesh.faces)} triangles lie over "
                          f"{NEAR_HAIR * 100:g} cm outside the hair's box and are left out of "
                          f"scalp.obj and the strands' collisions; the views show the whole "
                          f"mesh", stacklevel=2)
        head = MeshHead(near, shown=mesh)
    else:
        head = None
    flipped = 0
    for i, f in enumerate(files):
        idx = np.nonzero(layer == i)[0]
        if len(idx) and _tip_first([strands[q] for q in idx], head):
            for q in idx:
                strands[q] = strands[q][::-1].copy()
            flipped += len(idx)
            warnings.warn(f"{f}: strands are stored tip first: flipped", stacklevel=2)
    if head is None:
        head = fit_head(np.array([s[0] for s in strands]))
    rng = np.random.default_rng([seed, 104729])
    strands = follow_hairs(strands, follow, rng)
    strands = [_resample(s, segment) for s in strands]
    strands = [s for s in strands if len(s) >= 2]
    return PlacedGroom(strands, head, flipped, dropped, guides)


def _near_hair(mesh, strands: list[np.ndarray], margin: float = NEAR_HAIR):
    """The part of a head (or body) mesh within ``margin`` of the hair's box: what the
    strands can touch, so a whole body does not cost a fine collision grid (the views
    render the whole mesh: MeshHead's ``shown``)."""
    pts = np.concatenate(strands)
    lo, hi = pts.min(0) - margin, pts.max(0) + margin
    tri = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
    inside = np.all((tri >= lo) & (tri <= hi), axis=(1, 2))
    if inside.all():
        return mesh
    sub = mesh.submesh([np.nonzero(inside)[0]], append=True)
    return sub


def to_groom(placed: PlacedGroom, colours: np.ndarray, rng: np.random.Generator,
             segment: float = 2e-3) -> Groom:
    """The placed strands as a :class:`Groom` (tangents of fixed length, NaN past each end)."""
    S = len(placed.strands)
    counts = np.array([len(s) for s in placed.strands])
    P = int(counts.max())
    tangents = np.full((S, P - 1, 3), np.nan)
    for i, s in enumerate(placed.strands):
        d = np.diff(s, axis=0)
        tangents[i, :len(d)] = d / np.linalg.norm(d, axis=1, keepdims=True)
    roots = np.array([s[0] for s in placed.strands])
    return Groom(roots, tangents, counts, segment, colours, rng.uniform(0, 2 * np.pi, S))

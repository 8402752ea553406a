"""The synthetic head: an ellipsoid with a scalp region, a face direction, and exact geometry.

Analytic geometry keeps the generator fast and exact: ray casts for depth and
occlusion, push-out for collisions, and an icosphere mesh for the capture's scalp file.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class EllipsoidHead:
    """A head as an axis-aligned ellipsoid (x ear to ear, y front to back, z up)."""

    centre: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.6]))
    radii: np.ndarray = field(default_factory=lambda: np.array([0.078, 0.096, 0.115]))
    face: np.ndarray = field(default_factory=lambda: np.array([0.0, -1.0, 0.0]))
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    polar_max_deg: float = 95.0     # scalp: polar angle from up, at most
    face_exclusion_deg: float = 65.0  # no hair within this angle of the face below the brow
    brow: float = 0.35              # brow height, as a fraction of the z radius

    def implicit(self, p: np.ndarray) -> np.ndarray:
        """f(p) = Σ((p − c)/r)²: below 1 inside."""
        q = (np.asarray(p) - self.centre) / self.radii
        return np.sum(q * q, axis=-1)

    def normal(self, p: np.ndarray) -> np.ndarray:
        """Outward unit normal of the level set through p."""
        g = (np.asarray(p) - self.centre) / self.radii ** 2
        return g / np.linalg.norm(g, axis=-1, keepdims=True)

    def surface_point(self, directions: np.ndarray) -> np.ndarray:
        """The surface point along each direction from the centre."""
        d = np.asarray(directions, dtype=np.float64)
        s = 1.0 / np.sqrt(np.sum((d / self.radii) ** 2, axis=-1, keepdims=True))
        return self.centre + d * s

    def push_out(self, p: np.ndarray, margin: float) -> np.ndarray:
        """Points moved radially onto the surface inflated by ``margin`` where they are inside."""
        p = np.array(p, dtype=np.float64)
        r = self.radii + margin
        q = (p - self.centre) / r
        f = np.sum(q * q, axis=-1)
        inside = f < 1.0
        if np.any(inside):
            p[inside] = self.centre + (p[inside] - self.centre) / np.sqrt(f[inside])[:, None]
        return p

    def in_scalp(self, p: np.ndarray) -> np.ndarray:
        """Whether surface points lie in the hair-bearing region."""
        d = np.asarray(p) - self.centre
        dn = d / np.linalg.norm(d, axis=-1, keepdims=True)
        polar = np.degrees(np.arccos(np.clip(dn @ self.up, -1, 1)))
        to_face = np.degrees(np.arccos(np.clip(dn @ self.face, -1, 1)))
        below_brow = (d @ self.up) < self.brow * self.radii[2]
        return (polar <= self.polar_max_deg) & ~((to_face < self.face_exclusion_deg) & below_brow)

    def ray_hit(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Distance along unit rays to the first hit (inf for a miss)."""
        o = (np.asarray(origins) - self.centre) / self.radii
        d = np.asarray(dirs) / self.radii
        a = np.sum(d * d, axis=-1)
        b = 2 * np.sum(o * d, axis=-1)
        c = np.sum(o * o, axis=-1) - 1
        disc = b * b - 4 * a * c
        with np.errstate(invalid="ignore"):
            sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
            t0 = (-b - sq) / (2 * a)
            t1 = (-b + sq) / (2 * a)
        t = np.where(t0 > 0, t0, t1)
        return np.where(np.isfinite(t) & (t > 0), t, np.inf)

    def occluded(self, eye: np.ndarray, points: np.ndarray, slack: float = 1e-4) -> np.ndarray:
        """Whether the head blocks the line of sight from ``eye`` to each point."""
        v = np.asarray(points) - eye
        dist = np.linalg.norm(v, axis=-1)
        t = self.ray_hit(np.broadcast_to(eye, v.shape), v / dist[..., None])
        return t < dist - slack

    def mesh(self, subdivisions: int = 4):
        """The head as a closed triangle mesh (an icosphere mapped onto the ellipsoid)."""
        import trimesh
        s = trimesh.creation.icosphere(subdivisions=subdivisions)
        v = self.surface_point(np.asarray(s.vertices))
        return trimesh.Trimesh(v, np.asarray(s.faces), process=False)


def write_obj(path, vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """OBJ bytes that depend only on the mesh (no tool header, fixed precision)."""
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in np.asarray(vertices)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(faces)]
    return ("\n".join(lines) + "\n").encode()

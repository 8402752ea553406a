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

    def hit(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance along unit rays to the first hit (inf for a miss) and the unit surface
        normal there (for shading)."""
        t = self.ray_hit(origins, dirs)
        p = np.asarray(origins) + np.asarray(dirs) * np.where(np.isfinite(t), t, 0.0)[..., None]
        return t, self.normal(p)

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


class MeshHead(EllipsoidHead):
    """A head given as a closed triangle mesh (metres, +z up unless told).

    Collisions read a signed-distance grid (voxelized mesh, exact EDT both ways, 1.5 mm);
    ray casts (depth, occlusion, roots) use embree through trimesh. The scalp region rule
    is the ellipsoid head's, about the mesh's bounding-box centre. ``shown``: the mesh the
    cameras see, when it is more than ``mesh`` (a whole body, of which ``mesh`` is the part
    near the hair that collisions and the capture's scalp.obj use); the views' depth, shade
    and occlusion read it.
    """

    PITCH = 1.5e-3  # m, signed-distance grid spacing (coarser for a large mesh, below)
    MAX_VOXELS = 12e6  # a whole body at 1.5 mm would need 60 M voxels and gigabytes

    def __init__(self, mesh, face=(0.0, -1.0, 0.0), up=(0.0, 0.0, 1.0), shown=None):
        import trimesh
        from scipy import ndimage
        if not isinstance(mesh, trimesh.Trimesh):
            mesh = trimesh.load(str(mesh), force="mesh")
        if len(mesh.faces) == 0:
            raise ValueError("head mesh has no faces")
        self._mesh = mesh
        self._shown = mesh if shown is None else shown
        lo, hi = mesh.bounds
        super().__init__(centre=(lo + hi) / 2, radii=(hi - lo) / 2,
                         face=np.asarray(face, float), up=np.asarray(up, float))
        self.PITCH = max(self.PITCH, float(np.prod(hi - lo) / self.MAX_VOXELS) ** (1 / 3))
        vox = mesh.voxelized(self.PITCH).fill()
        occ = np.pad(vox.matrix.astype(bool), 4)
        self._origin = vox.transform[:3, 3] - 4 * self.PITCH
        inside = ndimage.distance_transform_edt(occ) * self.PITCH
        outside = ndimage.distance_transform_edt(~occ) * self.PITCH
        self._sdf = np.where(occ, -(inside - 0.5 * self.PITCH), outside - 0.5 * self.PITCH)
        self._grad = np.stack(np.gradient(self._sdf, self.PITCH), axis=-1)

    def _sample(self, grid: np.ndarray, p: np.ndarray) -> np.ndarray:
        from scipy import ndimage
        g = (np.asarray(p) - self._origin) / self.PITCH
        coords = g.reshape(-1, 3).T
        if grid.ndim == 3:
            return ndimage.map_coordinates(grid, coords, order=1, mode="nearest").reshape(g.shape[:-1])
        return np.stack([ndimage.map_coordinates(grid[..., i], coords, order=1, mode="nearest")
                         for i in range(3)], axis=-1).reshape(g.shape)

    def implicit(self, p: np.ndarray) -> np.ndarray:
        """Signed distance (m) to the mesh shifted so that the surface sits at 1, like the
        ellipsoid's f: below 1 inside."""
        return 1.0 + self._sample(self._sdf, p)

    def normal(self, p: np.ndarray) -> np.ndarray:
        g = self._sample(self._grad, p)
        return g / np.maximum(np.linalg.norm(g, axis=-1, keepdims=True), 1e-12)

    def surface_point(self, directions: np.ndarray) -> np.ndarray:
        d = np.asarray(directions, float)
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        t = self.ray_hit(np.broadcast_to(self.centre, d.shape), d)
        t = np.where(np.isfinite(t), t, 0.0)
        return self.centre + d * t[:, None]

    def push_out(self, p: np.ndarray, margin: float) -> np.ndarray:
        p = np.array(p, dtype=np.float64)
        for _ in range(3):
            sd = self._sample(self._sdf, p)
            inside = sd < margin
            if not np.any(inside):
                break
            p[inside] += (margin - sd[inside])[:, None] * self.normal(p[inside])
        return p

    @staticmethod
    def _cast(mesh, origins: np.ndarray, dirs: np.ndarray):
        """First hits of rays on mesh: distances (inf for a miss), the rays hit, their
        triangles and the hit points."""
        o = np.ascontiguousarray(np.broadcast_to(origins, np.shape(dirs)), dtype=np.float64)
        d = np.ascontiguousarray(dirs, dtype=np.float64)
        t = np.full(len(d), np.inf)
        locs, rays, tris = mesh.ray.intersects_location(o, d, multiple_hits=False)
        if len(rays):
            t[rays] = np.linalg.norm(locs - o[rays], axis=1)
        return t, rays, tris, locs

    def ray_hit(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        return self._cast(self._mesh, origins, dirs)[0]

    def hit(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ray distances to the shown mesh and its normals there, interpolated from its
        vertex normals (the views' depth and shade)."""
        import trimesh
        m = self._shown
        t, rays, tris, locs = self._cast(m, origins, dirs)
        n = np.zeros((len(t), 3))
        if len(rays):
            bary = trimesh.triangles.points_to_barycentric(m.triangles[tris], locs)
            nn = np.einsum("kj,kjc->kc", bary, m.vertex_normals[m.faces[tris]])
            n[rays] = nn / np.maximum(np.linalg.norm(nn, axis=1, keepdims=True), 1e-12)
        return t, n

    def occluded(self, eye: np.ndarray, points: np.ndarray, slack: float = 1e-4) -> np.ndarray:
        """Whether the shown mesh blocks the line of sight from ``eye`` to each point."""
        v = np.asarray(points) - eye
        dist = np.linalg.norm(v, axis=-1)
        return self._cast(self._shown, eye, v / dist[..., None])[0] < dist - slack

    def mesh(self, subdivisions: int = 4):
        return self._mesh

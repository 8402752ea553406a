"""The hair volume per frame: visual-hull carve, distance fields, visibility (paper §3.1-3.2).

carve (device) -> occupancy [F, nx, ny, nz]; then per frame, on the host:
  surface voxels -> one exact EDT with indices -> ld (signed distance to the hull
  surface, + inside) and, for every voxel, its nearest surface voxel;
  marching cubes -> hull mesh -> depth map per camera (embree) -> a visibility bit per
  camera for every surface voxel, which every voxel inherits from its nearest one.
Once: lh, the signed distance to the scalp (+ outside the head).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyopencl as cl

from .cameras import Camera
from .capture import Capture
from .config import Config, VolumeConfig
from .device import Runtime, get_runtime
from .errors import CaptureError

CAM_STRIDE = 24
MAX_DIST_PX = 255
CARVE_BATCH_BYTES = 256 << 20  # device memory for one carve launch
LD_CACHE_BYTES = 256 << 20     # float32 ld frames Volume.ld keeps widened at once


@dataclass(frozen=True)
class Grid:
    """An axis-aligned voxel grid: voxel (i, j, k) has its centre at origin + (ijk + 0.5) * size."""

    origin: np.ndarray
    voxel_size: float
    shape: tuple[int, int, int]

    def to_index(self, points: np.ndarray) -> np.ndarray:
        """Continuous voxel coordinates (0 at the first voxel's centre) of world points."""
        return (np.asarray(points, np.float64) - self.origin) / self.voxel_size - 0.5

    def centres(self, idx: np.ndarray) -> np.ndarray:
        return self.origin + (np.asarray(idx, np.float64) + 0.5) * self.voxel_size

    def crop(self, lo: np.ndarray, hi: np.ndarray) -> "Grid":
        """The sub-grid of voxels lo .. hi-1."""
        return Grid(self.origin + np.asarray(lo) * self.voxel_size, self.voxel_size,
                    tuple(int(v) for v in np.asarray(hi) - np.asarray(lo)))


def camera_records(cams: list[Camera]) -> np.ndarray:
    """Cameras packed for the kernels: [C, 24] float32 (see carve.cl)."""
    rec = np.zeros((len(cams), CAM_STRIDE), np.float32)
    for i, c in enumerate(cams):
        K = c.K
        rec[i, :10] = [K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1], *c.dist]
        rec[i, 10:19] = c.R.ravel()
        rec[i, 19:22] = c.t
        rec[i, 22:24] = [c.width, c.height]
    return rec


def silhouette_distance(labels: np.ndarray) -> np.ndarray:
    """Per image, each pixel's distance (px, clamped at 255) to the nearest silhouette pixel."""
    import cv2
    lab = np.asarray(labels)
    flat = lab.reshape(-1, *lab.shape[-2:])
    out = np.empty(flat.shape, np.uint8)
    for i, m in enumerate(flat):
        if not np.any(m > 0):
            out[i] = MAX_DIST_PX
            continue
        d = cv2.distanceTransform((m == 0).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        out[i] = np.minimum(np.ceil(d), MAX_DIST_PX).astype(np.uint8)
    return out.reshape(lab.shape)


def box_grid(capture: Capture, cfg: VolumeConfig) -> Grid:
    """The scalp mesh's box with a margin, on the configured voxel size."""
    lo, hi = np.asarray(capture.scalp.bounds)
    lo = lo - cfg.margin
    hi = hi + cfg.margin
    shape = tuple(int(v) for v in np.ceil((hi - lo) / cfg.voxel_size))
    return Grid(lo, float(cfg.voxel_size), shape)


class Carver:
    """The carve kernel for one rig and grid; call it on silhouette distance maps."""

    def __init__(self, cams: list[Camera], grid: Grid, min_views: int = 2,
                 device: str | int | Runtime | None = None, slack_px: float = 0.0):
        self.rt = get_runtime(device)
        self.cams, self.grid, self.min_views = cams, grid, int(min_views)
        self.slack_px = float(slack_px)
        self.kernel = self.rt.kernel("carve", "carve_occupancy",
                                     {"NCAM": len(cams), "MIN_VIEWS": self.min_views})
        self.d_cams = self.rt.to_device(camera_records(cams), "cameras")

    def __call__(self, dist: np.ndarray) -> np.ndarray:
        """Occupancy uint8 [F, nx, ny, nz] from distance maps [F, C, H, W] uint8."""
        F, C, H, W = dist.shape
        nx, ny, nz = self.grid.shape
        vox = nx * ny * nz
        per_frame = vox + C * H * W
        # a bounded batch of frames per launch: on a CPU device these buffers are host memory
        chunk = max(1, min(F, self.rt.fit_count(per_frame, fraction=0.25),
                           CARVE_BATCH_BYTES // per_frame))
        out = np.empty((F, nx, ny, nz), np.bool_)  # the kernel writes 0/1 bytes
        o = self.grid.origin.astype(np.float32)
        foot = np.float32(self.grid.voxel_size * np.sqrt(3) / 2)
        for s in range(0, F, chunk):
            n = min(chunk, F - s)
            d_dist = self.rt.to_device(np.ascontiguousarray(dist[s:s + n]), "silhouette maps")
            d_occ = self.rt.empty(n * vox, "occupancy")
            self.kernel(self.rt.queue, (nz, ny, nx * n), None, self.d_cams, d_dist,
                        np.int32(W), np.int32(H), o[0], o[1], o[2],
                        np.float32(self.grid.voxel_size), foot, np.float32(self.slack_px),
                        np.int32(nx), np.int32(ny), np.int32(nz), d_occ)
            cl.enqueue_copy(self.rt.queue, out[s:s + n], d_occ)
        self.rt.queue.finish()
        return out


def surface(occ: np.ndarray) -> np.ndarray:
    """Occupied voxels with an empty 6-neighbour (or on the grid's edge)."""
    p = np.pad(occ, 1)
    inner = p[1:-1, 1:-1, 1:-1]
    full = inner.copy()
    for ax in range(3):
        for sh in (1, -1):
            full &= np.roll(p, sh, axis=ax)[1:-1, 1:-1, 1:-1]
    return inner & ~full


def hull_mesh(occ: np.ndarray, grid: Grid):
    """The hull surface (marching cubes at 0.5 of the occupancy) as a trimesh, world units."""
    import trimesh
    from skimage.measure import marching_cubes
    p = np.pad(occ.astype(np.float32), 1)
    verts, faces, _, _ = marching_cubes(p, 0.5)
    verts = grid.origin + (verts - 1 + 0.5) * grid.voxel_size
    return trimesh.Trimesh(verts, faces[:, ::-1], process=False)


def depth_map(mesh, cam: Camera, scale: int = 1) -> np.ndarray:
    """Camera depth (z) of the first mesh hit per pixel [H/scale, W/scale] (inf: none)."""
    h, w = -(-cam.height // scale), -(-cam.width // scale)
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    uv = np.stack([(u + 0.5) * scale - 0.5, (v + 0.5) * scale - 0.5], axis=-1).reshape(-1, 2)
    rays = cam.pixel_rays(uv)
    origins = np.broadcast_to(cam.center, rays.shape)
    depth = np.full(len(rays), np.inf)
    locs, idx, _ = mesh.ray.intersects_location(np.ascontiguousarray(origins),
                                                np.ascontiguousarray(rays), multiple_hits=False)
    if len(idx):
        depth[idx] = (locs - cam.center) @ cam.forward
    return depth.reshape(h, w).astype(np.float32)


@dataclass
class Volume:
    """Per-frame hull and distance fields on one grid, with visibility; lh once."""

    grid: Grid
    occupancy: np.ndarray          # bool [F, nx, ny, nz]
    ld_field: np.ndarray           # float16 [F, nx, ny, nz], metres, + inside
    lh_field: np.ndarray           # float32 [nx, ny, nz], metres, + outside the head
    vis_bits: np.ndarray           # uint8..uint64 [F, nx, ny, nz]: nearest surface voxel's bits
    depth_maps: list = field(default_factory=list)   # [F][C] float32 [H/s, W/s]
    depth_scale: int = 1
    cameras: list = field(default_factory=list)

    @property
    def origin(self) -> np.ndarray:
        return self.grid.origin

    @property
    def voxel_size(self) -> float:
        return self.grid.voxel_size

    def _sample(self, field_: np.ndarray, points: np.ndarray, outward: float) -> np.ndarray:
        """Trilinear samples; past the grid, the boundary value moved by the distance to it
        (``outward`` = -1: the field falls outside, as ld does; +1: it rises, as lh does)."""
        from scipy.ndimage import map_coordinates
        c = self.grid.to_index(points).reshape(-1, 3)
        cc = np.clip(c, 0, np.array(self.grid.shape) - 1)
        out = map_coordinates(field_, cc.T, order=1, mode="nearest")
        beyond = np.linalg.norm(c - cc, axis=1) * self.voxel_size
        return out + outward * beyond

    def _ld32(self, frame: int) -> np.ndarray:
        """Frame's ld as float32 (the half field widened once, then cached)."""
        cache = self.__dict__.setdefault("_ld_cache", {})
        if frame not in cache:
            need = self.ld_field[frame].size * 4
            # as many frames as LD_CACHE_BYTES holds (a whole capture's worth can be large);
            # a count of frames instead thrashed when callers cycle over more frames than it
            while cache and need * (len(cache) + 1) > LD_CACHE_BYTES:
                cache.pop(next(iter(cache)))
            cache[frame] = self.ld_field[frame].astype(np.float32)
        return cache[frame]

    def ld(self, points: np.ndarray, frame: int) -> np.ndarray:
        """Signed distance to the hull surface (m, + inside), trilinear."""
        return self._sample(self._ld32(frame), points, -1.0).reshape(np.shape(points)[:-1])

    def lh(self, points: np.ndarray) -> np.ndarray:
        """Signed distance to the scalp (m, + outside the head), trilinear."""
        return self._sample(np.asarray(self.lh_field, np.float32), points,
                            1.0).reshape(np.shape(points)[:-1])

    def gradient(self, which: str, points: np.ndarray, frame: int = 0) -> np.ndarray:
        """Gradient [..., 3] of ld (which='ld') or lh by central differences of the trilinear field."""
        h = 0.5 * self.voxel_size
        f = (lambda p: self.ld(p, frame)) if which == "ld" else self.lh
        p = np.asarray(points, np.float64)
        return np.stack([(f(p + h * e) - f(p - h * e)) / (2 * h) for e in np.eye(3)], axis=-1)

    def visible(self, points: np.ndarray, frame: int) -> np.ndarray:
        """bool [points, cameras]: the cameras that see the nearest hull-surface voxel."""
        idx = np.rint(self.grid.to_index(points)).astype(np.int64)
        idx = np.clip(idx, 0, np.array(self.grid.shape) - 1)
        bits = self.vis_bits[frame][idx[..., 0], idx[..., 1], idx[..., 2]].astype(np.uint64)
        n = len(self.cameras)
        return ((bits[..., None] >> np.arange(n, dtype=np.uint64)) & np.uint64(1)).astype(bool)

    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.occupancy, self.ld_field, self.lh_field, self.vis_bits)) \
            + sum(d.nbytes for fr in self.depth_maps for d in fr)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Flat arrays for a stage file (cameras are the capture's, not stored)."""
        out = {"origin": self.grid.origin, "voxel_size": np.float64(self.grid.voxel_size),
               "shape": np.asarray(self.grid.shape, np.int64), "occupancy": self.occupancy,
               "ld_field": self.ld_field, "lh_field": self.lh_field, "vis_bits": self.vis_bits,
               "depth_scale": np.int64(self.depth_scale)}
        for k, frame in enumerate(self.depth_maps):
            for j, d in enumerate(frame):
                out[f"depth_{k}_{j}"] = d
        return out

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray], cameras: list) -> "Volume":
        """The inverse of to_arrays."""
        grid = Grid(np.asarray(a["origin"]), float(a["voxel_size"]),
                    tuple(int(v) for v in a["shape"]))
        F = a["occupancy"].shape[0]
        depths = [[a[f"depth_{k}_{j}"] for j in range(len(cameras)) if f"depth_{k}_{j}" in a]
                  for k in range(F)]
        return cls(grid, a["occupancy"], a["ld_field"], a["lh_field"], a["vis_bits"], depths,
                   int(a["depth_scale"]), cameras)


def bits_dtype(n_cameras: int):
    """The narrowest unsigned integer holding one bit per camera."""
    for t in (np.uint8, np.uint16, np.uint32, np.uint64):
        if n_cameras <= 8 * np.dtype(t).itemsize:
            return t
    raise ValueError(f"{n_cameras} cameras: visibility bits support at most 64")


def pixel_metres(cams: list[Camera], points: np.ndarray) -> np.ndarray:
    """m [n, C]: what one pixel of each camera spans at each point (depth over the focal
    length, sqrt(fx fy) for non-square pixels; inf where the point is not in front of it)."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    out = np.empty((len(pts), len(cams)))
    for j, cam in enumerate(cams):
        z = cam.to_camera(pts)[:, 2]
        out[:, j] = np.where(z > 1e-6, z, np.inf) / np.sqrt(cam.K[0, 0] * cam.K[1, 1])
    return out


def pixels_per_metre(cams: list[Camera], grid: Grid) -> np.ndarray:
    """[C]: how many of each camera's pixels a metre spans at the grid's centre (inf for a
    camera the centre is not in front of)."""
    centre = grid.origin + np.array(grid.shape) * grid.voxel_size / 2
    size = pixel_metres(cams, centre[None])[0]
    with np.errstate(divide="ignore"):
        return np.where(np.isfinite(size), 1.0 / size, np.inf)


def reach_pixels(volume: Volume, reach: float) -> np.ndarray:
    """Per camera, the pixels within ``reach`` (m) at the hull's centre: reach over the
    pixel's size there, rounded down, int [C] (a view whose pixels are coarser gets 0)."""
    px = reach * pixels_per_metre(volume.cameras, volume.grid)
    out = np.zeros(len(px), np.int64)
    seen = np.isfinite(px)
    out[seen] = np.floor(px[seen] + 1e-9)
    return out


def auto_depth_scale(cams: list[Camera], grid: Grid) -> int:
    """Depth-map downsampling: the largest whole number of pixels that a voxel spans in
    every camera at the grid's centre (at least 1), so a depth pixel is no larger than a voxel."""
    return max(1, int(np.floor(np.min(grid.voxel_size * pixels_per_metre(cams, grid)))))


def _gradient_at(f: np.ndarray, idx: np.ndarray, h: float) -> np.ndarray:
    """Central-difference gradient [n, 3] of a grid at integer voxel indices (one-sided at edges)."""
    g = np.empty((len(idx), 3), np.float64)
    hi = np.array(f.shape) - 1
    for a in range(3):
        up, dn = idx.copy(), idx.copy()
        up[:, a] = np.minimum(idx[:, a] + 1, hi[a])
        dn[:, a] = np.maximum(idx[:, a] - 1, 0)
        span = (up[:, a] - dn[:, a]) * h
        g[:, a] = (f[tuple(up.T)] - f[tuple(dn.T)]) / np.where(span > 0, span, 1.0)
    return g


def frame_fields(occ: np.ndarray, grid: Grid, cams: list[Camera], cfg: VolumeConfig,
                 depth_scale: int):
    """ld, visibility bits per voxel and depth maps of one frame's occupancy."""
    from scipy.ndimage import distance_transform_edt
    vs = grid.voxel_size
    surf = surface(occ)
    ind = np.empty((3,) + occ.shape, np.int32)
    d = distance_transform_edt(~surf, sampling=vs, return_indices=True, indices=ind)
    ld = np.where(occ, d + 0.5 * vs, -(d - 0.5 * vs)).astype(np.float32)
    mesh = hull_mesh(occ, grid)
    depths = [depth_map(mesh, c, depth_scale) for c in cams]
    # visibility of surface voxels: not behind the hull in each camera's depth map
    sidx = np.argwhere(surf)
    pts = grid.centres(sidx)
    normal = -_gradient_at(ld, sidx, vs)                                        # outward
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    dtype = bits_dtype(len(cams))
    bits = np.zeros(len(sidx), dtype)
    eps = cfg.visibility_eps_voxels * vs
    for j, (c, dm) in enumerate(zip(cams, depths)):
        uv, z = c.project(pts, return_depth=True)
        inside = (z > 0) & c.in_image(uv)
        px = np.clip(np.floor((uv + 0.5) / depth_scale).astype(np.int64), 0,
                     np.array(dm.shape[::-1]) - 1)
        dmap = dm[px[:, 1], px[:, 0]]
        view = c.center - pts
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        cosang = np.abs(np.sum(normal * view, axis=1))
        seen = inside & (z <= dmap + eps / np.maximum(cosang, 0.2))
        bits |= (seen.astype(dtype) << dtype(j))
    surf_bits = np.zeros(occ.shape, dtype)
    surf_bits[sidx[:, 0], sidx[:, 1], sidx[:, 2]] = bits
    vis = surf_bits[ind[0], ind[1], ind[2]]
    return ld, vis, depths, mesh


def scalp_distance(mesh, grid: Grid, centre: np.ndarray) -> np.ndarray:
    """lh on the grid: distance to the scalp surface, + on the side its normals face
    (oriented away from ``centre``), so + outside the head for a scalp or a whole head."""
    from scipy.ndimage import distance_transform_edt
    vs = grid.voxel_size
    # surface samples at about half a voxel apart (seeded: the same mesh gives the same field)
    count = int(np.clip(mesh.area / (0.5 * vs) ** 2, 1000, 2_000_000))
    pts, fidx = mesh.sample(count, return_index=True, seed=0)
    nrm = mesh.face_normals[fidx]
    if np.mean(np.sum((pts - centre) * nrm, axis=1)) < 0:
        nrm = -nrm
    idx = np.rint(grid.to_index(pts)).astype(np.int64)
    ok = np.all((idx >= 0) & (idx < np.array(grid.shape)), axis=1)
    idx, pts, nrm = idx[ok], pts[ok], nrm[ok]
    marked = np.zeros(grid.shape, bool)
    marked[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    near_pt = np.zeros(grid.shape + (3,), np.float32)
    near_n = np.zeros(grid.shape + (3,), np.float32)
    near_pt[idx[:, 0], idx[:, 1], idx[:, 2]] = pts
    near_n[idx[:, 0], idx[:, 1], idx[:, 2]] = nrm
    ind = np.empty((3,) + grid.shape, np.int32)
    distance_transform_edt(~marked, return_distances=False, return_indices=True, indices=ind)
    out = np.empty(grid.shape, np.float32)
    ax = [np.arange(k) for k in grid.shape]
    for i in range(grid.shape[0]):  # one slab at a time: full-grid float64 arrays are large
        s = near_pt[ind[0, i], ind[1, i], ind[2, i]]
        n = near_n[ind[0, i], ind[1, i], ind[2, i]]
        yy, zz = np.meshgrid(ax[1], ax[2], indexing="ij")
        c = grid.origin + (np.stack([np.full_like(yy, i), yy, zz], axis=-1) + 0.5) * vs
        diff = c - s
        sign = np.where(np.sum(diff * n, axis=-1) >= 0, 1.0, -1.0)
        out[i] = sign * np.linalg.norm(diff, axis=-1)
    return out


def carve(capture: Capture, labels: np.ndarray | None = None, config: Config | None = None,
          device=None, progress: bool = False) -> Volume:
    """The hair volume of every frame: occupancy, ld, lh, depth maps, visibility."""
    from .segment import segment
    cfg = (config or Config()).volume
    if labels is None:
        labels = segment(capture, config)
    dist = silhouette_distance(labels)                  # [C, F, H, W]
    dist = np.ascontiguousarray(dist.transpose(1, 0, 2, 3))
    grid = box_grid(capture, cfg)
    occ = Carver(capture.cameras, grid, cfg.min_views, device, cfg.silhouette_slack)(dist)
    _check_occupancy(capture, occ, labels)
    _check_scalp_inside(capture, occ, grid, dist, cfg)
    # crop to what any frame keeps, with a margin for the fields outside the hull
    any_occ = occ.any(axis=0)
    nz = np.argwhere(any_occ)
    pad = int(np.ceil(cfg.outside_band / grid.voxel_size)) + 1
    lo = np.maximum(nz.min(axis=0) - pad, 0)
    hi = np.minimum(nz.max(axis=0) + 1 + pad, np.array(grid.shape))
    occ = np.ascontiguousarray(occ[:, lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]])  # frees the box
    grid = grid.crop(lo, hi)
    F = occ.shape[0]
    scale = cfg.depth_scale or auto_depth_scale(capture.cameras, grid)
    ld = np.empty(occ.shape, np.float16)
    vis = None
    depths = []
    bar = None
    if progress:
        from .progress import bar as progress_bar
        bar = progress_bar(total=F, desc="volume", unit="frame")
    for k in range(F):
        ldk, visk, dk, _ = frame_fields(occ[k], grid, capture.cameras, cfg, scale)
        ld[k] = ldk
        if vis is None:
            vis = np.empty(occ.shape, visk.dtype)
        vis[k] = visk
        depths.append(dk)
        if bar:
            bar.update()
    if bar:
        bar.close()
    centre = capture.scalp_centre if capture.scalp_centre is not None \
        else np.asarray(capture.scalp.bounding_sphere.primitive.center)
    lh = scalp_distance(capture.scalp, grid, centre)
    return Volume(grid, occ, ld, lh, vis, depths, scale, capture.cameras)


def _check_occupancy(capture: Capture, occ: np.ndarray, labels: np.ndarray) -> None:
    """Refuse a carve that left nothing, naming the frame and the camera that emptied it."""
    for k in range(occ.shape[0]):
        if occ[k].any():
            continue
        empty = [capture.cameras[j].name for j in range(capture.n_cameras)
                 if not np.any(labels[j, k] > 0)]
        if empty:
            who = f"camera '{empty[0]}' has an empty silhouette"
        elif capture.n_cameras < 2:
            who = f"a visual hull needs at least two cameras, the capture has {capture.n_cameras}"
        else:
            who = "the silhouettes do not intersect (check the calibration)"
        path = capture.image_path(0, k) or capture.path
        raise CaptureError(path, f"frame {capture.frames[k]}: the visual hull is empty: {who}")


def _check_scalp_inside(capture: Capture, occ: np.ndarray, grid: Grid, dist: np.ndarray,
                        cfg: VolumeConfig) -> None:
    """Refuse a hull that leaves the scalp out, naming the frame and the camera that cuts it."""
    v = np.asarray(capture.scalp.vertices)
    idx = np.rint(grid.to_index(v)).astype(np.int64)
    ok = np.all((idx >= 0) & (idx < np.array(grid.shape)), axis=1)
    for k in range(occ.shape[0]):
        inside = np.zeros(len(v), bool)
        inside[ok] = occ[k][tuple(idx[ok].T)]
        if inside.mean() >= 0.5:
            continue
        worst, worst_n = None, -1
        for j, c in enumerate(capture.cameras):
            uv, z = c.project(v, return_depth=True)
            vis = (z > 0) & c.in_image(uv)
            px = np.rint(np.nan_to_num(uv[vis])).astype(np.int64)
            px[:, 0] = np.clip(px[:, 0], 0, c.width - 1)
            px[:, 1] = np.clip(px[:, 1], 0, c.height - 1)
            d = dist[k, j][px[:, 1], px[:, 0]]
            n_out = int(np.sum(d > cfg.silhouette_slack + 1))
            if n_out > worst_n:
                worst, worst_n = c.name, n_out
        path = capture.image_path(0, k) or capture.path
        raise CaptureError(path, f"frame {capture.frames[k]}: only {inside.mean():.0%} of the "
                                 f"scalp lies inside the visual hull; camera '{worst}' cuts "
                                 f"{worst_n} scalp vertices away (check its silhouette and "
                                 f"calibration)")
